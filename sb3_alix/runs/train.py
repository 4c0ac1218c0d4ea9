"""Train the A-LIX agents and baselines with rl-zoo3's training loop.

    python -m sb3_alix.runs.train --algo td3_alix --env dmc-cheetah-run [rl-zoo3 train options]

The same from an installed package in any folder, or as ``sb3-alix-train`` (console script), or as
``python train.py`` in a checkout (a shim calling :func:`main`). Our algorithm keys and env ids are
registered, the config defaults to the package's ``zoo_configs/<algo>.yml`` (:data:`sb3_alix.runs.zoo.CONFIG_DIR`),
TensorBoard logs default to ``<log folder>/tensorboard``, evaluation to the paper's protocol (every
5000 agent steps = 10k frames, 10 episodes) and the progress bar is on. rl-zoo3's options work as in
its ``train``: ``-params key:value`` overrides, ``--seed``, ``--save-freq``, ``-optimize`` (Optuna), ...
Every argument and hyperparameter is checked (type, range, cross-checks) before anything is built;
an error is one line (``sb3_alix.runs.validation``).

For ``atari100k-*`` ids the evaluation env defaults to whole games with unclipped scores.

Checkpoints (docs/checkpoints.md): every ``--checkpoint-freq`` agent steps (default 100000; 0: off) the
run writes a resumable checkpoint to ``<run folder>/checkpoints`` (the newest ``--keep-checkpoints``
are kept); ``--resume <run folder>`` continues it with its original arguments
(``--resume-fallback``: use the newest good checkpoint if the newest is damaged; a finished run is
refused unless ``--force``). Ctrl-C (SIGINT) or SIGTERM writes a checkpoint at the current step, leaves
the final model unwritten, prints how to resume and exits with 130 / 143. Model files are written
atomically (``sb3_alix.saving``): a full disk leaves the previous file, never a truncated one.

``--demo`` runs a reduced-scale job (2000 agent steps: 1000 of random actions, then 500 updates; the numbers
it changes are printed) instead of the paper's budget: ``make train`` (seed 0) took 3.5 min on an idle
2-core CPU.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from sb3_alix import layout
from sb3_alix.runs.checkpoints import CheckpointError, find_checkpoint
from sb3_alix.runs.experiment import ResumableExperimentManager, run
from sb3_alix.runs.interrupts import Interrupts, TrainingInterrupted
from sb3_alix.runs.options import RunPlan, parse, prepare

COMMAND = "python -m sb3_alix.runs.train"


def resolve(argv: list[str]) -> tuple[RunPlan, list[str], Path | None]:
    """The checked plan of the run, the arguments to save for it, and the checkpoint to resume from.
    For ``--resume PATH`` these are the run's original arguments (from its ``train_args.json``)."""
    args = parse(argv)
    if args.resume is None:
        return prepare(args), [a for a in argv if a != "--no-progress"], None
    checkpoint = find_checkpoint(args.resume, fallback=args.resume_fallback).resolve()
    run = layout.run_folder_of(checkpoint)
    record = layout.read_train_args(run)
    original = parse(record["argv"] + (["--no-progress"] if args.no_progress else []))
    final = layout.final_model(run, original.env)
    if final.is_file() and not args.force:
        raise ValueError(
            f"--resume {args.resume}: the run is finished (its final model {final} exists); "
            "pass --force to train it again from its newest checkpoint"
        )
    if Path(record["cwd"]).resolve() != Path.cwd().resolve():
        if not Path(record["cwd"]).is_dir():
            raise ValueError(
                f"the run started in {record['cwd']}, which is gone; its arguments {record['argv']} are relative to it"
            )
        print(f"Resuming in {record['cwd']}, where the run started (its paths are relative to it)")
        os.chdir(record["cwd"])
    return prepare(original), record["argv"], checkpoint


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
    SIGTERM). ``command``: how the user ran it, for the resume hint after an interrupt."""
    argv = list(sys.argv[1:] if argv is None else argv)
    with Interrupts() as interrupts:
        try:
            plan, train_argv, resume_from = resolve(argv)
            if plan.args.demo:
                print(
                    f"Demo run (reduced scale, not the paper's budget): {plan.demo}, evaluation every "
                    f"{plan.eval_freq} steps over {plan.eval_episodes} episodes"
                )
            manager, model = run(plan, train_argv, resume_from, interrupts)
        except (ValueError, CheckpointError) as error:
            print(f"train.py: error: {error}", file=sys.stderr)
            return 2
        except TrainingInterrupted as stop:
            print(_stopped(stop, command), file=sys.stderr)
            return stop.exit_code
    if model is not None:
        print_summary(manager)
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
