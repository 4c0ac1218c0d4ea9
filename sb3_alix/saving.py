"""Atomic file writes: a file is either its previous version or the whole new one, never half-written.

:func:`atomic_write` writes to a temporary file in the target's folder, flushes it to disk and renames it
over the target (``os.replace``); on an error (a full disk) the temporary file is removed and the target
is left as it was. :class:`AtomicSave` makes an algorithm's ``save`` and ``save_replay_buffer`` use it,
so every model file a run writes (the final model, EvalCallback's ``best_model.zip``, ``--save-freq``
snapshots, a checkpoint's ``model.zip``) is atomic.
"""

from __future__ import annotations

import io
import os
import pathlib
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path


def fsync(path: str | Path) -> None:
    """Flush the file or folder ``path`` to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_write(path: str | Path) -> Iterator[io.BufferedWriter]:
    """A binary file to write ``path``'s new contents to; they replace ``path`` only if the block ends
    without an error (then they are on disk, the rename too)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask's mode, as open()
    try:
        with open(fd, "wb") as file:
            yield file
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    fsync(path.parent)


def _with_suffix(path: str | Path, suffix: str) -> Path:
    """SB3's naming: ``.<suffix>`` appended to a path that has no suffix."""
    path = Path(path)
    return path.with_name(f"{path.name}.{suffix}") if path.suffix == "" else path


class AtomicSave:
    """Mixin for an SB3 algorithm: ``save`` and ``save_replay_buffer`` write paths atomically
    (:func:`atomic_write`); buffers are written as SB3 writes them. A saved model records the class that
    saved it (``saved_by`` in the zip's data: SB3 records only the policy's), which our ``load`` checks."""

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        self.saved_by = type(self).__name__
        if not isinstance(path, (str, pathlib.Path)):
            return super().save(path, exclude, include)
        with atomic_write(_with_suffix(path, "zip")) as file:
            super().save(file, exclude, include)

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        if not isinstance(path, (str, pathlib.Path)):
            return super().save_replay_buffer(path)
        with atomic_write(_with_suffix(path, "pkl")) as file:
            super().save_replay_buffer(file)
