"""Algorithm x env x seed sweeps of ``train.py`` (``python -m sb3_alix.runs.train``) on Ray, on this machine or
on a cluster.

    python -m sb3_alix.runs.sweep --algos td3_alix td3_noaug --envs pixel-reach --seeds 0 1 --out logs/sweep \\
        [--address auto | ray://HEAD:10001] [--cpus-per-run 1 --gpus-per-run 0.25] [--max-retries 2] \\
        [-- extra train.py arguments, e.g. -n 5000 -params batch_size:64]

Every run's train.py arguments are checked before Ray starts (as train.py checks them). Each run is
one ``python -m sb3_alix.runs.train`` subprocess inside a Ray task that holds ``--cpus-per-run`` CPUs and
``--gpus-per-run`` GPUs, with its own train.py log folder (``-f``)::

    <out>/<algo>/<env>/seed_<S>/
        train.log, train.err      stdout and stderr of the latest attempt
        sweep_complete.json       completion marker (below)
        <algo>/<env>_1/           rl-zoo3's run: evaluations.npz, <env>.zip, config.yml, ...
        tensorboard/

An attempt starts from an empty run folder, unless an earlier attempt (or an interrupted sweep) left
train.py checkpoints (``-- --checkpoint-freq N``) made with the same arguments: then it continues
that run with ``train.py --resume``. After an attempt exits 0 with its final model
``<env>.zip`` in place, the sweep writes ``sweep_complete.json`` (train.py arguments, attempt,
seconds, final evaluation); a re-launch skips runs whose marker and model exist. A failed attempt is
retried (resumed from its checkpoints if it has any, else from a clean folder) up to
``--max-retries`` times; runs that still fail are listed at the end with the tail of their stderr.
The exit status is 1 if any run failed.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sb3_alix import layout
from sb3_alix.algorithms import check_algo
from sb3_alix.envs import check_env_id
from sb3_alix.layout import MARKER
from sb3_alix.runs.checkpoints import CheckpointError, find_checkpoint
from sb3_alix.runs.options import parse, prepare

# what every run executes (with the worker's Python): the installed package's module, no file path
TRAIN_MODULE = "sb3_alix.runs.train"
# set by the sweep for every run; -uuid would change rl-zoo3's run folder name
RESERVED_ARGS = ("--algo", "--env", "--seed", "-f", "--log-folder", "-uuid", "--uuid")
RAY_MISSING = (
    'the sweep needs Ray: pip install "sb3-alix[sweep]" (in this checkout: pip install -e ".[sweep]")'
)
STDERR_TAIL_LINES = 15


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid."""

    algo: str
    env: str
    seed: int

    def folder(self, out: Path) -> Path:
        """The run's train.py log folder ``<out>/<algo>/<env>/seed_<S>``."""
        return layout.seed_folder(out, self.algo, self.env, self.seed)

    def __str__(self) -> str:
        return f"{self.algo} {self.env} seed {self.seed}"


@dataclass(frozen=True)
class Attempt:
    """The outcome of one ``train.py`` subprocess; ``error`` is empty when it succeeded."""

    spec: RunSpec
    number: int
    seconds: float
    error: str = ""
    stderr_tail: str = ""
    final_eval: float | None = None


def grid(algos: Sequence[str], envs: Sequence[str], seeds: Sequence[int]) -> list[RunSpec]:
    """Every (algo, env, seed), seeds outermost so that a partial sweep covers every algorithm."""
    return [RunSpec(a, e, s) for s, e, a in itertools.product(seeds, envs, algos)]


def final_eval(zoo_dir: Path) -> float | None:
    """Mean return of the last evaluation in ``evaluations.npz``; None without evaluations."""
    path = zoo_dir / layout.EVALUATIONS
    if not path.is_file():
        return None
    with np.load(path) as data:
        results = np.asarray(data["results"], dtype=np.float64)
    return float(results[-1].mean()) if results.size else None


def read_marker(spec: RunSpec, out: Path) -> dict | None:
    """The run's completion marker if it parses and the final model it names exists, else None."""
    folder = spec.folder(out)
    try:
        marker = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    model = marker.get("model") if isinstance(marker, dict) else None
    return marker if isinstance(model, str) and (folder / model).is_file() else None


def train_py_args(spec: RunSpec, out: Path, train_args: list[str]) -> list[str]:
    """The arguments of the run's ``train.py`` (besides ``--no-progress``)."""
    folder = str(spec.folder(out))
    return ["--algo", spec.algo, "--env", spec.env, "--seed", str(spec.seed), "-f", folder, *train_args]


def resumable_run(spec: RunSpec, out: Path, train_args: list[str]) -> Path | None:
    """The rl-zoo3 run folder an earlier attempt left with a usable checkpoint and the same train.py
    arguments (``train.py --resume`` continues it), else None."""
    zoo_dirs = layout.zoo_run_dirs(spec.folder(out), spec.algo, spec.env)
    if len(zoo_dirs) != 1:
        return None
    try:
        saved = layout.read_train_args(zoo_dirs[0])["argv"]
        find_checkpoint(zoo_dirs[0], fallback=True)
    except (OSError, ValueError, CheckpointError):
        return None
    return zoo_dirs[0] if saved == train_py_args(spec, out, train_args) else None


def _tail(text: str) -> str:
    return "\n".join(text.splitlines()[-STDERR_TAIL_LINES:])


def train_command(train_script: Path | None) -> list[str]:
    """How a run starts train.py: :data:`TRAIN_MODULE`, or a stand-in script (``--train-script``)."""
    return [sys.executable, *(["-m", TRAIN_MODULE] if train_script is None else [str(train_script)])]


def run_attempt(
    spec: RunSpec, out: Path, train_args: list[str], train_script: Path | None, number: int
) -> Attempt:
    """Run train.py (:func:`train_command`) for ``spec`` (resuming an earlier attempt's checkpoints, else
    in an emptied run folder); write the marker if it succeeds."""
    folder = spec.folder(out)
    args = train_py_args(spec, out, train_args)
    resume_from = resumable_run(spec, out, train_args)
    if resume_from is None:
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        cmd = [*train_command(train_script), *args, "--no-progress"]
    else:
        print(f"{spec}: resuming {resume_from} from its last good checkpoint")
        cmd = [
            *train_command(train_script),
            "--resume",
            str(resume_from),
            "--resume-fallback",
            "--no-progress",
        ]
    mode = "w" if resume_from is None else "a"
    start = time.monotonic()
    if resume_from is not None and layout.final_model(resume_from, spec.env).is_file():
        # it finished but stopped before its marker (train.py refuses to resume a finished run)
        print(f"{spec}: {resume_from} already finished; writing its completion marker")
        returncode = 0
    else:
        with open(folder / "train.log", mode) as stdout, open(folder / "train.err", mode) as stderr:
            returncode = subprocess.run(cmd, stdout=stdout, stderr=stderr, cwd=folder).returncode
    seconds = time.monotonic() - start
    zoo_dirs = layout.zoo_run_dirs(folder, spec.algo, spec.env)
    model = layout.final_model(zoo_dirs[0], spec.env) if len(zoo_dirs) == 1 else None
    if returncode != 0:
        error = f"exit code {returncode}"
    elif model is None or not model.is_file():
        error = f"exit code 0 but no final model {folder / spec.algo}/{spec.env}_<N>/{spec.env}.zip"
    else:
        value = final_eval(model.parent)
        marker = {"algo": spec.algo, "env": spec.env, "seed": spec.seed, "train_args": train_args}
        marker |= {"attempt": number, "seconds": round(seconds, 1), "final_eval": value}
        marker["model"] = str(model.relative_to(folder))
        tmp = folder / f"{MARKER}.tmp"
        tmp.write_text(json.dumps(marker, indent=2) + "\n")
        os.replace(tmp, folder / MARKER)
        return Attempt(spec, number, seconds, final_eval=value)
    stderr_tail = _tail((folder / "train.err").read_text(errors="replace"))
    return Attempt(spec, number, seconds, error=error, stderr_tail=stderr_tail)


def _format_eval(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def _parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    train_args: list[str] = []
    if "--" in argv:
        split = argv.index("--")
        argv, train_args = argv[:split], argv[split + 1 :]
    parser = argparse.ArgumentParser(
        prog="python -m sb3_alix.runs.sweep",
        description=__doc__.splitlines()[0],
        epilog="arguments after -- go to every train.py run",
    )
    parser.add_argument("--algos", nargs="+", required=True)
    parser.add_argument("--envs", nargs="+", required=True)
    parser.add_argument("--seeds", nargs="+", type=int, required=True)
    parser.add_argument("--out", type=Path, required=True, help="sweep folder (on storage every node sees)")
    parser.add_argument("--address", help="Ray cluster address (auto, ray://HEAD:10001); default: local Ray")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray runtime (default: all)")
    parser.add_argument("--cpus-per-run", type=float, default=1.0)
    parser.add_argument("--gpus-per-run", type=float, default=0.0)
    parser.add_argument("--max-retries", type=int, default=2, help="extra attempts for a failed run")
    parser.add_argument(
        "--train-script", type=Path, help=f"a script run instead of python -m {TRAIN_MODULE} (tests)"
    )
    return parser.parse_args(argv), train_args


def _validate(args: argparse.Namespace, train_args: list[str]) -> None:
    for algo in args.algos:
        check_algo(algo)
    for env in args.envs:
        check_env_id(env)
    for name in ("algos", "envs", "seeds"):
        values = getattr(args, name)
        if len(set(values)) < len(values):
            raise ValueError(f"--{name} has duplicates: {values}")
    if min(args.seeds) < 0:
        raise ValueError(f"seeds must be >= 0, got {args.seeds}")
    if args.cpus_per_run <= 0 or args.gpus_per_run < 0 or args.max_retries < 0:
        raise ValueError("need --cpus-per-run > 0, --gpus-per-run >= 0 and --max-retries >= 0")
    if args.address is not None and args.num_cpus is not None:
        raise ValueError("--num-cpus sizes the local Ray runtime; a cluster (--address) has its own")
    reserved = [a for a in train_args if a.split("=")[0] in RESERVED_ARGS]
    if reserved:
        raise ValueError(f"the sweep sets {', '.join(RESERVED_ARGS)} itself; remove {reserved} after --")
    if args.train_script is not None and not args.train_script.is_file():
        raise ValueError(f"--train-script {args.train_script}: no such file")
    if args.train_script is None:  # every run's arguments, checked as train.py does
        for algo, env in itertools.product(args.algos, args.envs):
            prepare(parse(train_py_args(RunSpec(algo, env, args.seeds[0]), args.out, train_args)))


def _pending(specs: list[RunSpec], out: Path, train_args: list[str]) -> list[RunSpec]:
    """Runs without a valid marker; prints the skipped ones. Refuses markers made with other train args."""
    todo, other_args = [], []
    for spec in specs:
        marker = read_marker(spec, out)
        if marker is None:
            todo.append(spec)
        elif marker.get("train_args") != train_args:
            other_args.append(f"{spec}: {marker.get('train_args')}")
        else:
            print(f"skip {spec}: finished earlier, final eval {_format_eval(marker.get('final_eval'))}")
    if other_args:
        raise ValueError(
            f"finished runs in {out} used other train.py arguments than {train_args}: "
            + "; ".join(other_args)
            + ". Use another --out, or delete those run folders to rerun them."
        )
    return todo


def _start_ray(args: argparse.Namespace):
    import ray

    if args.address is None:
        ray.init(address="local", num_cpus=args.num_cpus, include_dashboard=False)
    else:
        ray.init(address=args.address)
    have = ray.cluster_resources()
    need = {"CPU": args.cpus_per_run, "GPU": args.gpus_per_run}
    short = {k: (v, have.get(k, 0.0)) for k, v in need.items() if v > have.get(k, 0.0)}
    if short:
        text = ", ".join(f"{v:g} {k} per run but the cluster has {h:g}" for k, (v, h) in short.items())
        if args.address is None:
            ray.shutdown()
            raise ValueError(f"runs could never start: {text}")
        print(f"warning: {text}; runs wait until the cluster grows", flush=True)
    return ray


def _execute(
    args: argparse.Namespace, todo: list[RunSpec], out: Path, train_args: list[str]
) -> list[Attempt]:
    """Run ``todo`` on Ray with retries; returns the final attempt of every run that still failed."""
    ray = _start_ray(args)
    task = ray.remote(run_attempt).options(
        num_cpus=args.cpus_per_run, num_gpus=args.gpus_per_run, max_retries=0
    )

    def submit(spec: RunSpec, number: int):
        return task.remote(spec, out, train_args, args.train_script, number)

    started = time.monotonic()
    pending = {submit(spec, 1): (spec, 1) for spec in todo}
    failed: list[Attempt] = []
    finished = 0
    try:
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            spec, number = pending.pop(ref)
            try:
                attempt = ray.get(ref)
            except ray.exceptions.RayError as err:  # the task or its node died
                attempt = Attempt(
                    spec, number, 0.0, error=f"Ray: {type(err).__name__}", stderr_tail=_tail(str(err))
                )
            if attempt.error and number <= args.max_retries:
                print(
                    f"{spec}: attempt {number}/{args.max_retries + 1} failed ({attempt.error}) after "
                    f"{attempt.seconds:.0f} s; retrying",
                    flush=True,
                )
                pending[submit(spec, number + 1)] = (spec, number + 1)
                continue
            finished += 1
            prefix = f"[{finished}/{len(todo)}] {spec}:"
            if attempt.error:
                failed.append(attempt)
                print(f"{prefix} FAILED after {number} attempt(s) ({attempt.error})", flush=True)
            else:
                print(
                    f"{prefix} done in {attempt.seconds:.0f} s, final eval {_format_eval(attempt.final_eval)}",
                    flush=True,
                )
    finally:
        ray.shutdown()
    print(f"{len(todo) - len(failed)}/{len(todo)} runs done in {time.monotonic() - started:.0f} s")
    return failed


def _report_command(args: argparse.Namespace, out: Path) -> str | None:
    from sb3_alix.evaluation.score_ranges import check_supported

    try:
        check_supported(args.envs)
    except ValueError:
        return None
    return (
        f"python -m sb3_alix.evaluation.report --log-folder {out} --algos {' '.join(args.algos)} "
        f"--envs {' '.join(args.envs)} --out {out / 'report'}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (1 if a run failed)."""
    args, train_args = _parse(list(sys.argv[1:] if argv is None else argv))
    try:
        _validate(args, train_args)
        out = args.out.resolve()
        if args.train_script is not None:
            args.train_script = args.train_script.resolve()
        specs = grid(args.algos, args.envs, args.seeds)
        todo = _pending(specs, out, train_args)
        failed: list[Attempt] = []
        if todo:
            try:
                import ray  # noqa: F401
            except ImportError:
                print(RAY_MISSING, file=sys.stderr)
                return 1
            print(
                f"{len(specs)} runs: {len(specs) - len(todo)} finished earlier, {len(todo)} to run",
                flush=True,
            )
            failed = _execute(args, todo, out, train_args)
        else:
            print(f"nothing to run: all {len(specs)} runs finished earlier")
    except (ValueError, ConnectionError) as err:
        print(f"sweep: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "\ninterrupted: finished runs keep their markers; re-launch the same command to go on",
            file=sys.stderr,
        )
        return 130
    for attempt in failed:
        folder = attempt.spec.folder(out)
        print(f"\nFAILED {attempt.spec} ({attempt.error}); full logs: {folder}/train.log, {folder}/train.err")
        print("    " + (attempt.stderr_tail or "(stderr empty)").replace("\n", "\n    "))
    command = _report_command(args, out)
    if command and len(failed) < len(specs):
        print(f"\nReport: {command}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
