"""``python train.py ...`` in a checkout: :mod:`sb3_alix.runs.train` (``python -m sb3_alix.runs.train``),
which documents the options; here ``--help`` and the resume hint name ``python train.py``."""

import sys

from sb3_alix.runs.train import main

if __name__ == "__main__":
    sys.exit(main(command="python train.py"))
