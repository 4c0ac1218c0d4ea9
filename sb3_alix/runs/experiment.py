"""rl-zoo3's training steps for a checked train.py run (:class:`~sb3_alix.runs.options.RunPlan`), with
resumable checkpoints (:mod:`sb3_alix.runs.checkpoints`) and interrupt handling (:mod:`sb3_alix.runs.interrupts`).

:func:`run` does what ``rl_zoo3.train.train()`` does after parsing (seed, threads, W&B, the
ExperimentManager's ``setup_experiment`` / ``learn`` / ``save_trained_model``, or the Optuna search),
with :class:`ResumableExperimentManager`, which takes the already checked hyperparameters instead of
reading the YAML again. New runs write ``train_args.json`` in the run folder and checkpoints under
``<run>/checkpoints``; a resumed run builds the same experiment in the same run folder, loads the
checkpoint into it and continues to the same total number of steps (``reset_num_timesteps=False``).
"""

from __future__ import annotations

import sys
import time
import uuid
from collections import OrderedDict
from contextlib import nullcontext
from pathlib import Path
from pprint import pprint
from typing import Any

import numpy as np
import stable_baselines3 as sb3
import torch as th
from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import set_random_seed

from sb3_alix import layout
from sb3_alix.fast_path import retain_freed_memory
from sb3_alix.runs.checkpoints import ResumableCheckpointCallback, restore_checkpoint
from sb3_alix.runs.interrupts import Interrupts
from sb3_alix.runs.options import RunPlan
from sb3_alix.runs.validation import check_hyperparameters
from sb3_alix.runs.zoo import register_with_rl_zoo


class ResumableExperimentManager(ExperimentManager):
    """rl-zoo3's ExperimentManager for ``plan``.

    :param checkpoint_freq: agent steps between checkpoints (0: only at an interrupt).
    :param keep_checkpoints: how many of the newest checkpoints to keep.
    :param train_argv: the train.py arguments, saved for ``--resume``.
    :param resume_from: a checkpoint folder to continue from (its run folder is reused), already
        checked by :func:`~sb3_alix.runs.checkpoints.find_checkpoint`.
    :param interrupts: the process's SIGINT / SIGTERM handlers (a checkpoint is written at a signal).
    """

    def __init__(
        self,
        plan: RunPlan,
        checkpoint_freq: int = 0,
        keep_checkpoints: int = 2,
        train_argv: list[str] | None = None,
        resume_from: Path | None = None,
        interrupts: Interrupts | None = None,
    ) -> None:
        args = plan.args
        self.uuid_str = f"_{uuid.uuid4()}" if args.uuid else ""
        super().__init__(
            args,
            args.algo,
            args.env,
            args.log_folder,
            "",  # TensorBoard: this run's own folder, set in learn()
            plan.n_timesteps,
            plan.eval_freq,
            plan.eval_episodes,
            args.save_freq,
            None,  # hyperparameters: plan.hyperparams, see read_hyperparameters()
            plan.env_kwargs,
            plan.eval_env_kwargs,
            args.trained_agent,
            args.optimize_hyperparameters,
            args.storage,
            args.study_name,
            args.n_trials,
            args.max_total_trials,
            args.n_jobs,
            args.sampler,
            args.pruner,
            args.optimization_log_path,
            n_startup_trials=args.n_startup_trials,
            n_evaluations=args.n_evaluations,
            truncate_last_trajectory=args.truncate_last_trajectory,
            uuid_str=self.uuid_str,
            seed=args.seed,
            log_interval=plan.log_interval,
            save_replay_buffer=args.save_replay_buffer,
            verbose=args.verbose,
            vec_env_type=args.vec_env,
            n_eval_envs=args.n_eval_envs,
            no_optim_plots=args.no_optim_plots,
            device=args.device,
            config=str(plan.config_file),
            show_progress=not args.no_progress,
            trial_id=args.trial_id,
        )
        self.plan = plan
        self.checkpoint_freq, self.keep_checkpoints = checkpoint_freq, keep_checkpoints
        self.train_argv = train_argv or []
        self.resume_from = resume_from
        self.interrupts = interrupts
        if resume_from is not None:
            run = layout.run_folder_of(resume_from)
            self.save_path = str(run)
            self.params_path = f"{self.save_path}/{self.env_name}"
            self.tensorboard_dir = layout.resumed_tensorboard_dir(run, layout.read_train_args(run))
        else:
            self.tensorboard_dir = None  # a new run's: claimed with its run folder

    def create_log_folder(self) -> None:
        """A new run claims its run folder and TensorBoard folder (``mkdir``), so runs started at once into
        one log folder never share either (rl-zoo3 only picks the next free number)."""
        if self.resume_from is None:
            run = layout.claim_run_folder(self.log_folder, self.algo, self.env_name, self.uuid_str)
            self.save_path = str(run)
            self.params_path = f"{self.save_path}/{self.env_name}"
            if self.plan.tensorboard_root is not None and not self.optimize_hyperparameters:
                self.tensorboard_dir = layout.claim_tensorboard_dir(
                    self.plan.tensorboard_root, self.env_name, self.plan.algo_cls.__name__
                )
        super().create_log_folder()

    def read_hyperparameters(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """rl-zoo3's, on the plan's checked hyperparameters (the YAML was read once, by the plan)."""
        print(f"Hyperparameters from {self.config} and the command line:")
        hyperparams = dict(self.plan.hyperparams)
        if self.storage and self.study_name and self.trial_id:
            print("Loading from Optuna study...")
            hyperparams.update(self.load_trial(self.storage, self.study_name, self.trial_id))
            hyperparams = check_hyperparameters(self.plan.algo_cls, hyperparams, self.plan.args.n_timesteps)
        saved_hyperparams = OrderedDict((key, hyperparams[key]) for key in sorted(hyperparams))
        pprint(saved_hyperparams)
        return hyperparams, saved_hyperparams

    def _run_callbacks(self) -> list[BaseCallback]:
        return [
            c for c in self.callbacks if not isinstance(c, (ProgressBarCallback, ResumableCheckpointCallback))
        ]

    def create_callbacks(self) -> None:
        super().create_callbacks()
        self.callbacks.append(
            ResumableCheckpointCallback(
                save_freq=self.checkpoint_freq,
                folder=layout.checkpoints_folder(self.save_path),
                keep=self.keep_checkpoints,
                callbacks=self._run_callbacks(),
                verbose=self.verbose,
                interrupts=self.interrupts,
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
            if self.tensorboard_dir is not None:
                print(f"TensorBoard continues in {self.tensorboard_dir}")
        return results

    def _save_config(self, saved_hyperparams: dict[str, Any]) -> None:
        if self.resume_from is not None:  # keep the files (and command) of the run's start
            return
        super()._save_config(saved_hyperparams)
        layout.write_train_args(self.save_path, self.train_argv, self.tensorboard_dir)

    def learn(self, model: BaseAlgorithm) -> None:
        """rl-zoo3's ``learn`` in this run's TensorBoard folder; a resumed run continues to the total.
        Unlike rl-zoo3's it lets interrupts through: the final model is saved only when training ends."""
        kwargs: dict[str, Any] = {"callback": self.callbacks}
        if self.log_interval > -1:
            kwargs["log_interval"] = self.log_interval
        elif self.log_interval < -1:
            kwargs["log_interval"] = None
        if self.tensorboard_dir is not None:
            formats = ["stdout", "tensorboard"] if self.verbose >= 1 else ["tensorboard"]
            model.set_logger(configure(str(self.tensorboard_dir), formats))
        try:
            if self.resume_from is None:
                model.learn(self.n_timesteps, **kwargs)
            else:
                remaining = max(self.n_timesteps - model.num_timesteps, 0)
                model.learn(remaining, reset_num_timesteps=False, **kwargs)
        except BaseException:
            for callback in self.callbacks:  # leave the terminal clean
                if isinstance(callback, ProgressBarCallback) and hasattr(callback, "pbar"):
                    callback.pbar.close()
            raise
        finally:
            model.env.close()
            model.logger.close()


def run(
    plan: RunPlan,
    train_argv: list[str],
    resume_from: Path | None = None,
    interrupts: Interrupts | None = None,
) -> tuple[ResumableExperimentManager, BaseAlgorithm | None]:
    """Train (or search hyperparameters, with ``-optimize``) as ``rl_zoo3.train.train()`` does.

    ``train_argv``: train.py's arguments, saved for ``--resume`` (with the seed when it was drawn).
    Returns the manager and the trained model (None after a hyperparameter search)."""
    args = plan.args
    register_with_rl_zoo()
    if args.seed is None:
        args.seed = np.random.randint(2**32 - 1, dtype="int64").item()  # as rl-zoo3: random, printed
        train_argv = [*train_argv, "--seed", str(args.seed)]
    set_random_seed(args.seed)
    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)
    retain_freed_memory()  # freed activations reused, not page-faulted afresh: same results, faster
    print("=" * 10, args.env, "=" * 10)
    print(f"Seed: {args.seed}")
    tracking = _start_wandb(plan) if args.track else None
    manager = ResumableExperimentManager(
        plan,
        checkpoint_freq=args.checkpoint_freq,
        keep_checkpoints=args.keep_checkpoints,
        train_argv=train_argv,
        resume_from=resume_from,
        interrupts=interrupts,
    )
    results = manager.setup_experiment()
    if results is None:
        manager.hyperparameters_optimization()
        return manager, None
    model, saved_hyperparams = results
    if tracking is not None:
        args.saved_hyperparams = saved_hyperparams
        tracking.config.setdefaults(vars(args))
    with interrupts.deferred() if interrupts is not None else nullcontext():
        manager.learn(model)
        manager.save_trained_model(model)
    if interrupts is not None and interrupts.pending is not None:
        print("the signal came after the last step: the run is complete and its final model saved")
    return manager, model


def _start_wandb(plan: RunPlan):
    """rl-zoo3's ``--track``: a Weights & Biases run that syncs TensorBoard (its root: runs/<name>)."""
    import wandb

    args = plan.args
    args.command = " ".join(sys.orig_argv)
    run_name = f"{args.env}__{args.algo}__{args.seed}__{int(time.time())}"
    tags = [*args.wandb_tags, f"v{sb3.__version__}"]
    tracking = wandb.init(
        name=run_name,
        project=args.wandb_project_name,
        entity=args.wandb_entity,
        group=args.wandb_group,
        tags=tags,
        config=vars(args),
        sync_tensorboard=True,
        monitor_gym=True,
        save_code=True,
    )
    plan.tensorboard_root = Path("runs", run_name)
    return tracking
