"""``python train.py ...`` in a checkout: :mod:`sb3_alix.runs.train` (``python -m sb3_alix.runs.train``), which
documents the options; here the resume hint after an interrupt names ``python train.py``."""

from __future__ import annotations

import sys

from sb3_alix.runs.train import main as _main
from sb3_alix.runs.train import print_summary, resolve

__all__ = ["main", "print_summary", "resolve"]


def main(argv: list[str] | None = None) -> int:
    """:func:`sb3_alix.runs.train.main`, as ``python train.py``."""
    return _main(argv, command="python train.py")


if __name__ == "__main__":
    sys.exit(main())
