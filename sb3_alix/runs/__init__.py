"""Training runs: their folder layout, the checks of train.py's inputs, and interrupt handling.

* :mod:`sb3_alix.runs.layout`: the only module that knows run folders, checkpoint folders,
  ``train_args.json``, sweep seed folders and completion markers (re-exported here);
* :mod:`sb3_alix.runs.options`: train.py's command line, parsed once into real Python values;
* :mod:`sb3_alix.runs.validation`: every hyperparameter and option checked (type, range,
  cross-checks) before any env or model is built;
* :mod:`sb3_alix.runs.interrupts`: SIGINT / SIGTERM turned into a checkpoint and a clean exit.

Importing this package loads only the layout; the other modules are imported where they are used.
"""

from sb3_alix.runs.layout import (
    CHECKPOINTS_DIR,
    EVALUATIONS,
    MARKER,
    TRAIN_ARGS,
    checkpoint_step,
    checkpoints_folder,
    checkpoints_of,
    final_model,
    list_checkpoints,
    run_folder,
    run_folder_of,
    run_number,
    seed_folder,
    seed_folders,
    zoo_run_dirs,
)

__all__ = [
    "CHECKPOINTS_DIR",
    "EVALUATIONS",
    "MARKER",
    "TRAIN_ARGS",
    "checkpoint_step",
    "checkpoints_folder",
    "checkpoints_of",
    "final_model",
    "list_checkpoints",
    "run_folder",
    "run_folder_of",
    "run_number",
    "seed_folder",
    "seed_folders",
    "zoo_run_dirs",
]
