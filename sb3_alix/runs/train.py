"""Train the A-LIX agents and baselines with rl-zoo3's training loop.

    python -m sb3_alix.runs.train --algo td3_alix --env dmc-cheetah-run [rl-zoo3 train options]

The same as ``sb3-alix-train`` (console script) from an installed package in any folder, or as
``python train.py`` in a checkout. This is rl-zoo3's own ``train`` (its parser, seeding, W&B tracking,
Optuna search; every ``python -m rl_zoo3.train`` option works) with our algorithm keys registered and our
``ExperimentManager`` (:mod:`sb3_alix.runs.experiment`) built by it (the seam: :mod:`sb3_alix.runs.zoo`).
We add the options of :class:`~sb3_alix.runs.options.TrainOptions` (checkpoints, ``--resume``, ``--demo``,
``--no-progress``) and our defaults of some of rl-zoo3's (the paper's evaluation protocol, the package's
configs, TensorBoard under the log folder, the progress bar; ``--help`` lists them). Every argument and
hyperparameter is checked first, before anything is built; an error is one line and exit status 2.

Checkpoints (docs/checkpoints.md): every ``--checkpoint-freq`` agent steps the run writes a resumable
checkpoint to ``<run folder>/checkpoints`` (the newest ``--keep-checkpoints`` are kept); ``--resume <run
folder>`` continues it with its original arguments (``--resume-fallback``: the newest good checkpoint if
the newest is damaged; a finished run is refused unless ``--force``). Ctrl-C (SIGINT) or SIGTERM writes a
checkpoint at the current step, leaves the final model unwritten, prints how to resume and exits with 130
/ 143. Model files are written atomically (``sb3_alix.saving``).

``--demo`` runs a reduced-scale job (2000 agent steps: 1000 of random actions, then 500 updates; the
numbers it changes are printed) instead of the paper's budget: ``make train`` (seed 0) took 3.5 min on an
idle 2-core CPU.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import io
import os
import sys
import textwrap
from pathlib import Path

from sb3_alix import layout
from sb3_alix.commands import parse_options, parser_for, run_command
from sb3_alix.fast_path import retain_freed_memory
from sb3_alix.runs.checkpoints import find_checkpoint
from sb3_alix.runs.experiment import ResumableExperimentManager, RunChecked, TrainRun
from sb3_alix.runs.interrupts import Interrupts, TrainingInterrupted
from sb3_alix.runs.options import DEFAULTS_HELP, RESUME_OPTIONS, RunPlan, TrainOptions
from sb3_alix.runs.zoo import run_zoo_command, zoo_help

COMMAND = "python -m sb3_alix.runs.train"
PROG = "train.py"
PARSER = parser_for(
    TrainOptions,
    PROG,
    "Train the A-LIX agents and baselines with rl-zoo3's training loop. The options below are "
    "sb3-alix's; every other argument is rl-zoo3's train option (listed after them).",
    add_help=False,
)


def _split(argv: list[str]) -> tuple[TrainOptions, list[str]]:
    """Our options, and rl-zoo3's arguments after our defaults of them."""
    options, rest = parse_options(TrainOptions, argv, PARSER, known=True)
    return options, [*options.zoo_defaults(), *rest]


def _checked(run: TrainRun, zoo_argv: list[str]) -> RunPlan:
    """The plan of the run: rl-zoo3's ``train`` on ``zoo_argv`` up to our manager, which checks the run and
    stops (nothing is built; rl-zoo3's output is dropped, its parser's error becomes one line)."""
    if "--track" in zoo_argv and importlib.util.find_spec("wandb") is None:
        raise ValueError("--track needs Weights & Biases: pip install wandb")
    check = TrainRun(run.options, run.argv, run.resume_from, check_only=True)
    errors = io.StringIO()
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(errors):
            run_zoo_command(
                "train",
                [a for a in zoo_argv if a != "--track"],  # no W&B run for a check
                PROG,
                functools.partial(ResumableExperimentManager, check),
            )
    except RunChecked as checked:
        return checked.plan
    except SystemExit:  # rl-zoo3's parser: usage, then "train.py: error: ..."
        lines = errors.getvalue().strip().splitlines() or ["rl-zoo3 refused the arguments"]
        raise ValueError(lines[-1].split(": error: ", 1)[-1]) from None
    except Exception as error:
        if isinstance(error, ValueError) or check.reached_manager:
            raise
        # before our manager: rl-zoo3 reading the arguments
        raise ValueError(
            _unreadable_pair(zoo_argv) or f"rl-zoo3 refused the arguments: {type(error).__name__}: {error}"
        ) from None
    raise RuntimeError("rl-zoo3's train returned without building the experiment manager")


PAIR_OPTIONS = ("-params", "--hyperparams", "--env-kwargs", "--eval-env-kwargs")


def _unreadable_pair(zoo_argv: list[str]) -> str | None:
    """Which ``key:value`` pair rl-zoo3's ``StoreDict`` could not read (it evaluates values in
    ``rl_zoo3.utils``' namespace), in words; None if all read."""
    from rl_zoo3 import utils

    flag = None
    for token in zoo_argv:
        if token.startswith("-"):
            flag = token if token in PAIR_OPTIONS else None
            continue
        if flag is None:
            continue
        key, colon, text = token.partition(":")
        if not colon or not key:
            return f"{flag} {token}: not key:value"
        try:
            eval(text, vars(utils))  # noqa: S307 (rl-zoo3's command-line convention)
        except Exception as error:  # noqa: BLE001
            return (
                f"{flag} {token}: {text!r} is not a Python value ({type(error).__name__}: {error}); numbers as "
                f"{key}:64, strings quoted as {key}:\"'text'\""
            )
    return None


def resolve(argv: list[str]) -> tuple[TrainRun, list[str], RunPlan]:
    """The run of ``argv`` (for ``--resume PATH``: the run's original arguments, from its
    ``train_args.json``), rl-zoo3's arguments for it, and its checked plan."""
    options, zoo_argv = _split(argv)
    if options.resume is None:
        run = TrainRun(options, [a for a in argv if a != "--no-progress"])
        return run, zoo_argv, _checked(run, zoo_argv)
    extra = [a for a in argv if a.startswith("-") and a.split("=")[0] not in ("--resume", *RESUME_OPTIONS)]
    if extra:
        raise ValueError(f"--resume continues a run with its own arguments; drop {' '.join(extra)}")
    checkpoint = find_checkpoint(options.resume, fallback=options.resume_fallback).resolve()
    folder = layout.run_folder_of(checkpoint)
    record = layout.read_train_args(folder)
    original, zoo_argv = _split(record["argv"] + (["--no-progress"] if options.no_progress else []))
    run = TrainRun(original, record["argv"], checkpoint)
    plan = _checked(run, zoo_argv)
    final = layout.final_model(folder, plan.args.env)
    if final.is_file() and not options.force:
        raise ValueError(
            f"--resume {options.resume}: the run is finished (its final model {final} exists); "
            "pass --force to train it again from its newest checkpoint"
        )
    if Path(record["cwd"]).resolve() != Path.cwd().resolve():
        if not Path(record["cwd"]).is_dir():
            raise ValueError(
                f"the run started in {record['cwd']}, which is gone; its arguments {record['argv']} are relative to it"
            )
        print(f"Resuming in {record['cwd']}, where the run started (its paths are relative to it)")
        os.chdir(record["cwd"])
    return run, zoo_argv, plan


def plan_of(argv: list[str]) -> RunPlan:
    """The checked plan of the training command line ``argv``, building nothing (one ``ValueError`` line);
    the sweep checks every run's command line with it before it starts one."""
    return resolve(argv)[2]


def help_text(command: str) -> str:
    defaults = textwrap.fill(DEFAULTS_HELP, 79, break_on_hyphens=False)
    return f"{PARSER.format_help()}\n{defaults}\n\nrl-zoo3's train options (its own help):\n\n{zoo_help('train', command)}"


def print_summary(manager: ResumableExperimentManager) -> None:
    """Where the run's files are; only what it wrote (no evaluations.npz without evaluations, alix/S
    only for an algorithm that logs it)."""
    run = Path(manager.save_path)
    files = [
        f"{path.relative_to(run)}"
        for path in (layout.final_model(run, manager.env_name), Path(manager.params_path, "config.yml"))
        if path.is_file()
    ]
    files += [layout.EVALUATIONS] if (run / layout.EVALUATIONS).is_file() else []
    print("\n" + "=" * 72)
    print(f"Run folder:      {run}  ({', '.join(files)})")
    tb = manager.tensorboard_dir
    if tb is not None:
        print(f"TensorBoard:     {tb}  ->  tensorboard --logdir {tb.parent}")
        logged = _logged(tb)
        if logged:
            print(f"Logged: {', '.join(logged)}.")
    print("=" * 72)


# what the summary says about the scalars a run logged, in this order
TAG_NOTES = {
    "alix/S": "alix/S (shift radius, px)",
    "alix/nd": "alix/nd (ND of the final feature gradient)",
    "train/": "train/*",
    "eval/": "eval/*",
}


def _logged(tensorboard_dir: Path) -> list[str]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = EventAccumulator(str(tensorboard_dir), size_guidance={"scalars": 1}).Reload().Tags()["scalars"]
    return [note for prefix, note in TAG_NOTES.items() if any(tag.startswith(prefix) for tag in tags)]


def main(argv: list[str] | None = None, command: str = COMMAND) -> int:
    """The training command; returns the exit status (0, 2 for bad input, 130 / 143 after SIGINT /
    SIGTERM). ``command``: how the user ran it, for ``--help`` and the resume hint after an interrupt."""
    return run_command(PROG, functools.partial(_train, command=command), argv)


def _train(argv: list[str], command: str) -> int:
    if {"-h", "--help"} & set(argv):
        print(help_text(command))
        return 0
    with Interrupts() as interrupts:
        run, zoo_argv, plan = resolve(argv)
        if plan.options.demo:
            print(
                f"Demo run (reduced scale, not the paper's budget): {plan.demo}, evaluation every "
                f"{plan.args.eval_freq} steps over {plan.args.eval_episodes} episodes"
            )
        run.interrupts = interrupts
        retain_freed_memory()  # freed activations reused, not page-faulted afresh: same results, faster
        try:
            run_zoo_command("train", zoo_argv, PROG, functools.partial(ResumableExperimentManager, run))
        except TrainingInterrupted as stop:
            print(_stopped(stop, command), file=sys.stderr)
            return stop.exit_code
    if run.model is not None:
        print_summary(run.manager)
    return 0


def _stopped(stop: TrainingInterrupted, command: str) -> str:
    if stop.checkpoint is not None:
        run = layout.run_folder_of(stop.checkpoint)
        return (
            f"train.py: {stop}: checkpoint {stop.checkpoint.resolve()}; the final model was not written.\n"
            f"Continue with: {command} --resume {run}"
        )
    return f"train.py: {stop}, without a checkpoint at the interrupt (a second signal, or before training)"


if __name__ == "__main__":
    sys.exit(main())
