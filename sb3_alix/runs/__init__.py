"""The run subsystem: everything that turns a command line into training runs and their files.

* :mod:`~sb3_alix.runs.train`: the training command (``python -m sb3_alix.runs.train``,
  ``sb3-alix-train``; root ``train.py`` in a checkout);
* :mod:`~sb3_alix.runs.options`: the training command's own options (rl-zoo3 parses the rest);
* :mod:`~sb3_alix.runs.zoo`: the one seam into rl-zoo3 (our algorithms and manager, the options we
  rely on), shared by train, enjoy and record_video;
* :mod:`~sb3_alix.runs.experiment`: our ``ExperimentManager`` subclass (checks, run folders,
  checkpoints, resume);
* :mod:`~sb3_alix.runs.validation`: the checks of a run's inputs that only the command line knows;
* :mod:`~sb3_alix.runs.checkpoints`: resumable checkpoints (env snapshots: :mod:`sb3_alix.envs.snapshots`);
* :mod:`~sb3_alix.runs.interrupts`: SIGINT / SIGTERM turned into a checkpoint and a clean exit;
* :mod:`~sb3_alix.runs.sweep`: algorithm x env x seed sweeps on Ray;
* :mod:`~sb3_alix.runs.enjoy`, :mod:`~sb3_alix.runs.record_video`: watch or record a trained agent.

Nothing else in the package imports from here; the folder layout the runs write (and the report
reads) is :mod:`sb3_alix.layout`.
"""
