"""SIGINT (Ctrl-C) and SIGTERM (what ``timeout``, Slurm and Kubernetes send) during a train.py run.

While the model learns, the first signal is only recorded: the run's
:class:`~sb3_alix.runs.checkpoints.ResumableCheckpointCallback` writes a checkpoint at the start of the next
rollout (the point its periodic checkpoints are taken at, so ``--resume`` continues exactly there,
bitwise on CPU) and stops the run by raising :class:`TrainingInterrupted`. The final-model path is
left untouched, and train.py exits with ``128 + signal number`` (130 for SIGINT, 143 for SIGTERM)
after printing how to resume. A second signal, or one outside of learning (while the envs and the
model are built), stops at once without a checkpoint.

An evaluation in progress is finished first (the checkpoint needs its results): with the paper's
10 evaluation episodes on DMC that can take a minute, longer than some schedulers wait between
SIGTERM and SIGKILL; the periodic checkpoints (``--checkpoint-freq``) still bound what is lost then.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType, TracebackType

SIGNALS = (signal.SIGINT, signal.SIGTERM)


def exit_code(signum: int) -> int:
    """The shell's status for a process stopped by ``signum``: 130 for SIGINT, 143 for SIGTERM."""
    return 128 + signum


class TrainingInterrupted(Exception):
    """The run was stopped by ``signum``; ``checkpoint``: the checkpoint written at ``step`` (None: none)."""

    def __init__(self, signum: int, checkpoint: Path | None = None, step: int | None = None) -> None:
        self.signum, self.checkpoint, self.step = signum, checkpoint, step
        self.signal_name = signal.Signals(signum).name
        where = f" at step {step}" if step is not None else ""
        super().__init__(f"stopped by {self.signal_name}{where}")

    @property
    def exit_code(self) -> int:
        return exit_code(self.signum)


class Interrupts:
    """Handlers for SIGINT and SIGTERM while the ``with`` block runs (the previous ones come back after).

    Outside :meth:`deferred` a signal raises :class:`TrainingInterrupted` at once; inside it the first
    one is stored in :attr:`pending` for the checkpoint callback, and a second one raises.
    """

    def __init__(self) -> None:
        self.pending: int | None = None
        self._deferring = False
        self._previous: dict[int, object] = {}

    def __enter__(self) -> Interrupts:
        for signum in SIGNALS:
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self._deferring and self.pending is None:
            self.pending = signum
            name = signal.Signals(signum).name
            print(
                f"\n{name} received: writing a checkpoint at the end of this step "
                f"(send {name} again to stop without one)",
                file=sys.stderr,
                flush=True,
            )
            return
        raise TrainingInterrupted(signum)

    @contextmanager
    def deferred(self) -> Iterator[None]:
        """Inside: the first signal waits for the checkpoint callback (see the module docstring)."""
        self._deferring = True
        try:
            yield
        finally:
            self._deferring = False
