"""Where a training run keeps its files: the one place that knows the run, checkpoint and sweep paths.

A train.py run (rl-zoo3's layout)::

    <log folder>/<algo>/<env>_<N>/        the run folder (N: 1 + the highest N already there, claimed)
        <env>.zip                         the final model (written only when the run finishes)
        evaluations.npz                   EvalCallback's history
        train_args.json                   train.py's arguments, for ``--resume``
        checkpoints/step_<10 digits>/     resumable checkpoints (sb3_alix.runs.checkpoints)
        <env>/config.yml, args.yml, ...   rl-zoo3's record of the hyperparameters
    <tensorboard root>/<env>/<ALGO>_<k>/  the run's TensorBoard events (root: ``<log folder>/tensorboard``;
                                          a resumed copy of the run folder writes ``<run>/tensorboard/``)

A sweep (``python -m sb3_alix.runs.sweep``) gives every run its own log folder::

    <out>/<algo>/<env>/seed_<S>/          the run's train.py log folder (``-f``)
        sweep_complete.json               completion marker
        <algo>/<env>_1/                   the run folder above
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

from sb3_alix.saving import atomic_write

TRAIN_ARGS = "train_args.json"
EVALUATIONS = "evaluations.npz"
CHECKPOINTS_DIR = "checkpoints"
MARKER = "sweep_complete.json"
TENSORBOARD_DIR = "tensorboard"

_STEP = re.compile(r"step_(\d{10})")
_SEED = re.compile(r"seed_(\d+)")


# ---------------------------------------------------------------- train.py runs (rl-zoo3's layout)
def run_folder(log_folder: str | Path, algo: str, env: str, number: int) -> Path:
    """``<log folder>/<algo>/<env>_<N>``, the folder rl-zoo3's ExperimentManager names ``save_path``."""
    return Path(log_folder, algo, f"{env}_{number}")


def run_number(folder: str | Path) -> int:
    """``N`` of a run folder ``<env>_<N>``."""
    return int(Path(folder).name.rsplit("_", 1)[1])


def zoo_run_dirs(folder: str | Path, algo: str, env: str) -> list[Path]:
    """The run folders ``<algo>/<env>_<N>`` inside a log folder, oldest first."""
    pattern = re.compile(rf"^{re.escape(env)}_\d+$")
    parent = Path(folder, algo)
    if not parent.is_dir():
        return []
    return sorted((p for p in parent.iterdir() if p.is_dir() and pattern.match(p.name)), key=run_number)


def final_model(run: str | Path, env: str) -> Path:
    """The final model ``<run>/<env>.zip``."""
    return Path(run, f"{env}.zip")


def default_tensorboard_root(log_folder: str | Path) -> Path:
    """TensorBoard's root when ``-tb`` is not given: ``<log folder>/tensorboard``."""
    return Path(log_folder, TENSORBOARD_DIR)


def claim_numbered(parent: str | Path, name: str, suffix: str = "") -> Path:
    """Create and return ``<parent>/<name>_<k><suffix>`` for the first ``k`` above the highest there (SB3's
    numbering); the ``mkdir`` claims it, so runs started at once never share one."""
    from stable_baselines3.common.utils import get_latest_run_id

    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    k = get_latest_run_id(str(parent), name) + 1
    while True:
        folder = parent / f"{name}_{k}{suffix}"
        try:
            folder.mkdir()
        except FileExistsError:
            k += 1
            continue
        return folder


def claim_run_folder(log_folder: str | Path, algo: str, env: str, suffix: str = "") -> Path:
    """A new run's folder ``<log folder>/<algo>/<env>_<N><suffix>``, created (:func:`claim_numbered`)."""
    return claim_numbered(Path(log_folder, algo), env, suffix)


def claim_tensorboard_dir(root: str | Path, env: str, name: str) -> Path:
    """A new run's TensorBoard folder ``<root>/<env>/<name>_<k>``, created (:func:`claim_numbered`)."""
    return claim_numbered(Path(root, env), name)


def write_train_args(run: str | Path, argv: list[str], tensorboard: Path | None) -> None:
    """Record in ``<run>/train_args.json`` what ``--resume`` needs: train.py's arguments, the directory
    they are relative to, the run folder itself (to tell a copy) and its TensorBoard folder."""
    record = {
        "argv": argv,
        "cwd": os.getcwd(),
        "run_folder": str(Path(run).resolve()),
        "tensorboard": None if tensorboard is None else str(Path(tensorboard).resolve()),
    }
    with atomic_write(Path(run, TRAIN_ARGS)) as file:
        file.write(json.dumps(record, indent=1).encode())


def read_train_args(run: str | Path) -> dict[str, Any]:
    """The record :func:`write_train_args` made (``ValueError`` naming the file if it is missing)."""
    path = Path(run, TRAIN_ARGS)
    try:
        record = json.loads(path.read_text())
        record["argv"], record["cwd"], record["run_folder"], record["tensorboard"]
    except FileNotFoundError:
        raise ValueError(f"{path} is missing: the run folder was not made by train.py") from None
    except (ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{path} is damaged ({type(error).__name__}: {error})") from None
    return record


def resumed_tensorboard_dir(run: str | Path, record: dict[str, Any]) -> Path | None:
    """Where a resumed run writes TensorBoard: its own folder when resumed in place; a copied or moved
    run folder writes into itself (``<run>/tensorboard/<name>``), never into the original's."""
    if record["tensorboard"] is None:
        return None
    if record["run_folder"] == str(Path(run).resolve()):
        return Path(record["tensorboard"])
    return Path(run, TENSORBOARD_DIR, Path(record["tensorboard"]).name)


# ---------------------------------------------------------------- checkpoints inside a run folder
def checkpoints_folder(run: str | Path) -> Path:
    """``<run>/checkpoints``."""
    return Path(run, CHECKPOINTS_DIR)


def step_dir(folder: str | Path, step: int) -> Path:
    """The checkpoint of agent step ``step`` in a ``checkpoints`` folder: ``step_<10 digits>``."""
    return Path(folder, f"step_{step:010d}")


def checkpoint_step(checkpoint: str | Path) -> int:
    """The agent step of a checkpoint folder ``step_<N>``."""
    match = _STEP.fullmatch(Path(checkpoint).name)
    if match is None:
        raise ValueError(f"{checkpoint} is not a checkpoint folder (step_<10 digits>)")
    return int(match.group(1))


def partial_dir(final: Path, pid: int) -> Path:
    """The hidden folder a checkpoint is written to before it is renamed to ``final``."""
    return final.parent / f".{final.name}.partial-{pid}"


def partial_dirs(folder: str | Path) -> list[Path]:
    """Hidden checkpoint folders left by a crash mid-write."""
    return sorted(Path(folder).glob(".step_*.partial-*"))


def list_checkpoints(folder: str | Path) -> list[Path]:
    """Checkpoint folders under ``folder`` (a run's ``checkpoints/``), oldest first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_dir() and _STEP.fullmatch(p.name))


def checkpoints_of(path: str | Path) -> Path:
    """The checkpoints folder meant by ``path``: a run folder's ``checkpoints/``, or ``path`` itself."""
    path = Path(path)
    return checkpoints_folder(path) if checkpoints_folder(path).is_dir() else path


def run_folder_of(checkpoint: str | Path) -> Path:
    """``<run>/checkpoints/step_N`` -> ``<run>``."""
    return Path(checkpoint).resolve().parent.parent


# ---------------------------------------------------------------- sweeps
def seed_folder(out: str | Path, algo: str, env: str, seed: int) -> Path:
    """A sweep run's train.py log folder ``<out>/<algo>/<env>/seed_<S>``."""
    return Path(out, algo, env, f"seed_{seed}")


def seed_folders(out: str | Path, algo: str, env: str) -> dict[int, Path]:
    """The sweep run folders ``<out>/<algo>/<env>/seed_<S>`` on disk, by seed."""
    parent = Path(out, algo, env)
    if not parent.is_dir():
        return {}
    folders = {}
    for path in parent.iterdir():
        match = _SEED.fullmatch(path.name)
        if match and path.is_dir():
            folders[int(match.group(1))] = path
    return dict(sorted(folders.items()))
