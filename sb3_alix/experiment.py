"""rl-zoo3's ExperimentManager with resumable checkpoints (:mod:`sb3_alix.checkpoints`), used by train.py.

New runs write ``train_args.json`` (the train.py arguments) in the run folder and, with
``checkpoint_freq > 0``, checkpoints under ``<run>/checkpoints``. A resumed run builds the same
experiment from those arguments in the same run folder, loads the checkpoint into it and continues to
the same total number of steps (``reset_num_timesteps=False``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback

from sb3_alix.checkpoints import CHECKPOINTS_DIR, ResumableCheckpointCallback, restore_checkpoint

TRAIN_ARGS = "train_args.json"


class ResumableExperimentManager(ExperimentManager):
    """:param checkpoint_freq: agent steps between checkpoints (0: none).
    :param keep_checkpoints: how many of the newest checkpoints to keep.
    :param train_argv: the train.py arguments, saved for ``--resume``.
    :param resume_from: a checkpoint folder to continue from (its run folder is reused), already
        checked by :func:`~sb3_alix.checkpoints.find_checkpoint`.
    """

    def __init__(
        self,
        *args: Any,
        checkpoint_freq: int = 0,
        keep_checkpoints: int = 2,
        train_argv: list[str] | None = None,
        resume_from: Path | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.checkpoint_freq, self.keep_checkpoints = checkpoint_freq, keep_checkpoints
        self.train_argv = train_argv or []
        self.resume_from = resume_from
        if resume_from is not None:
            self.save_path = str(run_folder_of(resume_from))
            self.params_path = f"{self.save_path}/{self.env_name}"

    def _run_callbacks(self) -> list[BaseCallback]:
        return [
            c for c in self.callbacks if not isinstance(c, (ProgressBarCallback, ResumableCheckpointCallback))
        ]

    def create_callbacks(self) -> None:
        super().create_callbacks()
        if self.checkpoint_freq > 0:
            self.callbacks.append(
                ResumableCheckpointCallback(
                    save_freq=self.checkpoint_freq,
                    folder=Path(self.save_path, CHECKPOINTS_DIR),
                    keep=self.keep_checkpoints,
                    callbacks=self._run_callbacks(),
                    verbose=self.verbose,
                )
            )

    def setup_experiment(self) -> tuple[BaseAlgorithm, dict[str, Any]] | None:
        results = super().setup_experiment()
        if results is not None and self.resume_from is not None:
            model, _ = results
            manifest = restore_checkpoint(model, self.resume_from, self._run_callbacks(), validated=True)
            exact = (
                ""
                if manifest["env_restored_exactly"]
                else " (this env can't be snapshotted: it restarts its episode)"
            )
            print(
                f"Resumed from {self.resume_from} at step {model.num_timesteps} of {self.n_timesteps}{exact}"
            )
        return results

    def _save_config(self, saved_hyperparams: dict[str, Any]) -> None:
        if self.resume_from is not None:  # keep the files (and command) of the run's start
            return
        super()._save_config(saved_hyperparams)
        saved = {"argv": self.train_argv, "cwd": os.getcwd()}  # relative paths in argv are from cwd
        Path(self.save_path, TRAIN_ARGS).write_text(json.dumps(saved, indent=1))

    def learn(self, model: BaseAlgorithm) -> None:
        if self.resume_from is None:
            super().learn(model)
            return
        kwargs: dict[str, Any] = {"callback": self.callbacks}
        if self.log_interval > -1:
            kwargs["log_interval"] = self.log_interval
        elif self.log_interval < -1:
            kwargs["log_interval"] = None
        try:
            model.learn(max(self.n_timesteps - model.num_timesteps, 0), reset_num_timesteps=False, **kwargs)
        except KeyboardInterrupt:  # as rl-zoo3: the model is still saved
            pass
        finally:
            model.env.close()


def run_folder_of(checkpoint: Path) -> Path:
    """``<run>/checkpoints/step_N`` -> ``<run>``."""
    return Path(checkpoint).resolve().parent.parent
