"""Train the A-LIX agents and baselines with rl-zoo3's training loop.

    python -m sb3_alix.runs.train --algo td3_alix --env dmc-cheetah-run [rl-zoo3 train options]

The same as ``sb3-alix-train`` (console script) from an installed package in any folder, or as
``python train.py`` in a checkout. This is rl-zoo3's own ``train`` (its parser, seeding, W&B tracking,
Optuna search; every ``python -m rl_zoo3.train`` option works) with our algorithm keys registered and our
``ExperimentManager`` (:mod:`sb3_alix.runs.experiment`) built by it (the seam: :mod:`sb3_alix.runs.zoo`).
We add the options of :class:`~sb3_alix.runs.options.TrainOptions` (checkpoints, ``--resume``, ``--demo``,
``--no-progress``) and our defaults of some of rl-zoo3's (the paper's evaluation protocol, the package's
configs, TensorBoard under the log folder, the progress bar; ``--help`` lists them). Every argument and
hyperparameter is checked before anything is built (our manager's preparation, in the one pass through
rl-zoo3's ``train()``); an error is one line and exit status 2.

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

import functools
import importlib.util
import os
import sys
import textwrap
from pathlib import Path
from typing import Any

from sb3_alix import layout
from sb3_alix.commands import parse_options, parser_for, run_command
from sb3_alix.fast_path import retain_freed_memory
from sb3_alix.runs.checkpoints import find_checkpoint
from sb3_alix.runs.experiment import ResumableExperimentManager, TrainRun
from sb3_alix.runs.interrupts import Interrupts, TrainingInterrupted
from sb3_alix.runs.options import DEFAULTS_HELP, RESUME_OPTIONS, RunPlan, TrainOptions, prepare
from sb3_alix.runs.validation import CheckedTrainParser, check_zoo_options
from sb3_alix.runs.zoo import pair_value, parse_train_arguments, run_zoo_command, zoo_help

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


PAIR_OPTIONS = ("-params", "--hyperparams", "--env-kwargs", "--eval-env-kwargs")


def _unreadable_pair(zoo_argv: list[str]) -> str | None:
    """Which ``key:value`` pair rl-zoo3's ``StoreDict`` could not read (it evaluates values in
    ``rl_zoo3.utils``' namespace), in words; None if all read."""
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
            pair_value(text)
        except Exception as error:  # noqa: BLE001
            return (
                f"{flag} {token}: {text!r} is not a Python value ({type(error).__name__}: {error}); numbers as "
                f"{key}:64, strings quoted as {key}:\"'text'\""
            )
    return None


def resumed(options: TrainOptions, argv: list[str]) -> tuple[TrainRun, list[str]]:
    """The run ``--resume PATH`` continues, with its original arguments (its ``train_args.json``), and
    rl-zoo3's arguments for it; runs in the folder the run started in."""
    extra = [a for a in argv if a.startswith("-") and a.split("=")[0] not in ("--resume", *RESUME_OPTIONS)]
    if extra:
        raise ValueError(f"--resume continues a run with its own arguments; drop {' '.join(extra)}")
    _check_has_checkpoints(Path(options.resume))
    checkpoint = find_checkpoint(options.resume, fallback=options.resume_fallback).resolve()
    folder = layout.run_folder_of(checkpoint)
    record = layout.read_train_args(folder)
    original, zoo_argv = _split(record["argv"] + (["--no-progress"] if options.no_progress else []))
    if Path(record["cwd"]).resolve() != Path.cwd().resolve():
        if not Path(record["cwd"]).is_dir():
            raise ValueError(
                f"the run started in {record['cwd']}, which is gone; its arguments {record['argv']} are relative to it"
            )
        print(f"Resuming in {record['cwd']}, where the run started (its paths are relative to it)")
        os.chdir(record["cwd"])
    return TrainRun(original, record["argv"], checkpoint, force=options.force), zoo_argv


def _check_has_checkpoints(run: Path) -> None:
    """A run folder train.py made without a checkpoint in it: say why it has none, and what ``--force``
    can and cannot do."""
    if not (run / layout.TRAIN_ARGS).is_file() or layout.list_checkpoints(layout.checkpoints_of(run)):
        return
    record = layout.read_train_args(run)
    original, zoo_argv = _split(record["argv"])
    final = layout.final_model(run, parse_train_arguments(zoo_argv, PROG).env)
    every = (
        f"--checkpoint-freq {original.checkpoint_freq}"
        if original.checkpoint_freq
        else "--checkpoint-freq 0: none"
    )
    if final.is_file():
        raise ValueError(
            f"--resume {run}: the run finished before its first checkpoint ({every}); its final model {final} "
            "is the whole run. --force retrains a finished run from its newest checkpoint, and this one has "
            "none: start a new run to train longer"
        )
    raise ValueError(f"--resume {run}: the run stopped before its first checkpoint ({every}): start it again")


def plan_of(argv: list[str]) -> RunPlan:
    """The checked plan of the training command line ``argv`` of a new run, building nothing: rl-zoo3's
    parser alone (:func:`~sb3_alix.runs.zoo.parse_train_arguments`), then our manager's preparation;
    one ``ValueError`` line. The sweep checks every run's command line with it before it starts one."""
    options, zoo_argv = _split(argv)
    if options.resume is not None:
        raise ValueError("--resume: a resumed run is checked as it starts, not planned")
    args = parse_train_arguments(zoo_argv, PROG)
    check_zoo_options(args)
    return prepare(args, options)


def help_text(command: str) -> str:
    defaults = textwrap.fill(DEFAULTS_HELP, 79, break_on_hyphens=False)
    return f"{PARSER.format_help()}\n{defaults}\n\nrl-zoo3's train options (its own help):\n\n{zoo_help('train', command)}"


def main(argv: list[str] | None = None, command: str = COMMAND) -> int:
    """The training command; returns the exit status (0, 2 for bad input, 130 / 143 after SIGINT /
    SIGTERM). ``command``: how the user ran it, for ``--help`` and the resume hint after an interrupt."""
    return run_command(PROG, functools.partial(_train, command=command), argv)


def _train(argv: list[str], command: str) -> int:
    if {"-h", "--help"} & set(argv):
        print(help_text(command))
        return 0
    options, zoo_argv = _split(argv)
    if options.resume is None:
        run = TrainRun(options, [a for a in argv if a != "--no-progress"])
    else:
        run, zoo_argv = resumed(options, argv)
    if "--track" in zoo_argv:
        if importlib.util.find_spec("wandb") is None:
            raise ValueError("--track needs Weights & Biases: pip install wandb")
        if run.resume_from is None:  # rl-zoo3 starts the W&B run before it builds our manager
            plan_of(run.argv)
    reached_manager = []  # rl-zoo3 read the arguments and builds our manager

    def manager(*args: Any, **kwargs: Any) -> ResumableExperimentManager:
        reached_manager.append(True)
        return ResumableExperimentManager(run, *args, **kwargs)

    with Interrupts() as interrupts:
        run.interrupts = interrupts
        retain_freed_memory()  # freed activations reused, not page-faulted afresh: same results, faster
        try:
            run_zoo_command("train", zoo_argv, PROG, manager, parser=CheckedTrainParser)
        except TrainingInterrupted as stop:
            print(_stopped(stop, command), file=sys.stderr)
            return stop.exit_code
        except ValueError:
            raise
        except Exception as error:
            if reached_manager:
                raise
            # rl-zoo3 reading the arguments, before our manager
            raise ValueError(
                _unreadable_pair(zoo_argv)
                or f"rl-zoo3 refused the arguments: {type(error).__name__}: {error}"
            ) from None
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
