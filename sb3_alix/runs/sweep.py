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
from sb3_alix.checks import MAX_SEED, require
from sb3_alix.commands import check_options, option, parse_options, parser_for, run_command
from sb3_alix.envs import check_env_id
from sb3_alix.layout import MARKER
from sb3_alix.runs.checkpoints import find_checkpoint
from sb3_alix.runs.train import plan_of

PROG = "python -m sb3_alix.runs.sweep"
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
    except (OSError, ValueError):  # a CheckpointError too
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


@dataclass(frozen=True, kw_only=True)
class SweepOptions:
    """The sweep's options, checked when made (train.py's arguments after ``--``: :func:`parse`)."""

    algos: tuple[str, ...] = option(help="algorithm keys, e.g. td3_alix drqv2", metavar="ALGO")
    envs: tuple[str, ...] = option(help="env ids, e.g. dmc-cheetah-run pixel-reach", metavar="ENV")
    seeds: tuple[int, ...] = option(
        help="seeds of every (algo, env)", at_least=0, at_most=MAX_SEED, metavar="SEED"
    )
    out: Path = option(help="sweep folder (on storage every node sees)")
    address: str | None = option(
        None, help="Ray cluster address (auto, HOST:PORT, ray://HEAD:10001); None: a local Ray runtime"
    )
    num_cpus: int | None = option(None, help="CPUs of the local Ray runtime; None: all", at_least=1)
    cpus_per_run: float = option(1.0, help="CPUs Ray holds for each run", above=0)
    gpus_per_run: float = option(0.0, help="GPUs Ray holds for each run (0.25: four share one)", at_least=0)
    max_retries: int = option(2, help="extra attempts for a failed run", at_least=0)
    train_script: Path | None = option(
        None, help=f"a script run instead of python -m {TRAIN_MODULE} (tests); None: that module"
    )

    def __post_init__(self) -> None:
        check_options(SweepOptions, vars(self))  # a command line's were checked when parsed; Python's here
        for flag, check, values in (("--algos", check_algo, self.algos), ("--envs", check_env_id, self.envs)):
            for value in values:
                try:
                    check(value)
                except ValueError as error:
                    raise ValueError(f"{flag}: {error}") from None
        for name in ("algos", "envs", "seeds"):
            values = getattr(self, name)
            if len(set(values)) < len(values):
                raise ValueError(f"--{name} = {values!r}: must be distinct values")
        if self.address is not None and self.num_cpus is not None:
            raise ValueError(
                f"--num-cpus = {self.num_cpus} with --address = {self.address!r}: --num-cpus sizes the "
                "local Ray runtime, a cluster has its own; pass one of them"
            )
        existing = next(path for path in (self.out, *self.out.parents) if path.exists())
        require(
            existing.is_dir(), "--out", str(self.out), f"a folder or a path for one ({existing} is a file)"
        )
        if self.train_script is not None and not self.train_script.is_file():
            raise ValueError(f"--train-script {self.train_script}: no such file")


PARSER = parser_for(
    SweepOptions,
    PROG,
    f"Algorithm x env x seed sweeps of train.py (python -m {TRAIN_MODULE}) on Ray, on this machine or on "
    "a cluster.",
    epilog=f"Arguments after -- go to every train.py run, checked as train.py checks them; the sweep "
    f"sets {', '.join(RESERVED_ARGS)} itself.",
)


def parse(argv: Sequence[str]) -> tuple[SweepOptions, list[str]]:
    """The sweep's options and the train.py arguments after ``--``, every run's checked as train.py
    checks them (none with ``--train-script``)."""
    argv = list(argv)
    split = argv.index("--") if "--" in argv else len(argv)
    options, train_args = parse_options(SweepOptions, argv[:split], PARSER), argv[split + 1 :]
    reserved = [a for a in train_args if a.split("=")[0] in RESERVED_ARGS]
    if reserved:
        raise ValueError(
            f"train.py arguments {reserved} after --: the sweep sets {', '.join(RESERVED_ARGS)} itself; remove them"
        )
    if options.train_script is None:
        for algo, env in itertools.product(options.algos, options.envs):
            plan_of(train_py_args(RunSpec(algo, env, options.seeds[0]), options.out, train_args))
    return options, train_args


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


def _start_ray(options: SweepOptions):
    import ray

    try:
        if options.address is None:
            ray.init(address="local", num_cpus=options.num_cpus, include_dashboard=False)
        else:
            ray.init(address=options.address)
    except ConnectionError as error:
        raise ValueError(f"--address = {options.address!r}: {error}") from None
    have = ray.cluster_resources()
    need = {"CPU": options.cpus_per_run, "GPU": options.gpus_per_run}
    short = {k: (v, have.get(k, 0.0)) for k, v in need.items() if v > have.get(k, 0.0)}
    if short:
        text = ", ".join(f"{v:g} {k} per run but the cluster has {h:g}" for k, (v, h) in short.items())
        if options.address is None:
            ray.shutdown()
            raise ValueError(f"runs could never start: {text}")
        print(f"warning: {text}; runs wait until the cluster grows", flush=True)
    return ray


def _execute(options: SweepOptions, todo: list[RunSpec], out: Path, train_args: list[str]) -> list[Attempt]:
    """Run ``todo`` on Ray with retries; returns the final attempt of every run that still failed."""
    ray = _start_ray(options)
    task = ray.remote(run_attempt).options(
        num_cpus=options.cpus_per_run, num_gpus=options.gpus_per_run, max_retries=0
    )
    script = None if options.train_script is None else options.train_script.resolve()

    def submit(spec: RunSpec, number: int):
        return task.remote(spec, out, train_args, script, number)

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
            if attempt.error and number <= options.max_retries:
                print(
                    f"{spec}: attempt {number}/{options.max_retries + 1} failed ({attempt.error}) after "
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


def _report_command(options: SweepOptions, out: Path) -> str | None:
    from sb3_alix.evaluation.score_ranges import check_supported

    try:
        check_supported(options.envs)
    except ValueError:
        return None
    return (
        f"python -m sb3_alix.evaluation.report --log-folder {out} --algos {' '.join(options.algos)} "
        f"--envs {' '.join(options.envs)} --out {out / 'report'}"
    )


def run_sweep(argv: list[str]) -> int:
    """The sweep of the command line ``argv``; returns the exit status (1 if a run failed)."""
    options, train_args = parse(argv)
    out = options.out.resolve()
    specs = grid(options.algos, options.envs, options.seeds)
    todo = _pending(specs, out, train_args)
    failed: list[Attempt] = []
    if todo:
        try:
            import ray  # noqa: F401
        except ImportError:
            print(RAY_MISSING, file=sys.stderr)
            return 1
        print(f"{len(specs)} runs: {len(specs) - len(todo)} finished earlier, {len(todo)} to run", flush=True)
        try:
            failed = _execute(options, todo, out, train_args)
        except KeyboardInterrupt:
            print(
                "\ninterrupted: finished runs keep their markers; re-launch the same command to go on",
                file=sys.stderr,
            )
            return 130
    else:
        print(f"nothing to run: all {len(specs)} runs finished earlier")
    for attempt in failed:
        folder = attempt.spec.folder(out)
        print(f"\nFAILED {attempt.spec} ({attempt.error}); full logs: {folder}/train.log, {folder}/train.err")
        print("    " + (attempt.stderr_tail or "(stderr empty)").replace("\n", "\n    "))
    command = _report_command(options, out)
    if command and len(failed) < len(specs):
        print(f"\nReport: {command}")
    return 1 if failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (2: a bad input or an unreachable cluster)."""
    return run_command(PROG, run_sweep, argv)


if __name__ == "__main__":
    sys.exit(main())
