"""Our rl-zoo3 ``ExperimentManager``: rl-zoo3's ``train()`` builds it (the seam of :mod:`sb3_alix.runs.zoo`)
with every option it parsed; it checks the run (:func:`~sb3_alix.runs.options.prepare`) before anything
is built, claims its own run and TensorBoard folders, writes resumable checkpoints
(:mod:`sb3_alix.runs.checkpoints`), lets SIGINT / SIGTERM end in a checkpoint
(:mod:`sb3_alix.runs.interrupts`) and, for ``--resume``, loads the checkpoint's model into the same run
folder and continues to the same total of steps (``reset_num_timesteps=False``).
"""

from __future__ import annotations

from collections import OrderedDict
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from pprint import pprint
from typing import Any

from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecEnv

from sb3_alix import layout
from sb3_alix.checks import BadArgument
from sb3_alix.runs.checkpoints import ResumableCheckpointCallback, restore_checkpoint
from sb3_alix.runs.interrupts import Interrupts
from sb3_alix.runs.options import TrainOptions, prepare, total_steps
from sb3_alix.runs.validation import check_hyperparameters
from sb3_alix.runs.zoo import manager_arguments


@dataclass
class TrainRun:
    """What a training run is beside rl-zoo3's arguments."""

    options: TrainOptions
    argv: list[str]  # the command line recorded for --resume (train_args.json)
    resume_from: Path | None = None  # a checkpoint folder (checked), whose run folder is reused
    force: bool = False  # --force: a finished run is trained again from its checkpoint
    interrupts: Interrupts | None = None


class ResumableExperimentManager(ExperimentManager):
    """rl-zoo3's ExperimentManager for the run ``run``; the rest of the arguments are rl-zoo3's call."""

    def __init__(self, run: TrainRun, *args: Any, **kwargs: Any) -> None:
        arguments = manager_arguments(args, kwargs)
        self.plan = plan = prepare(arguments["args"], run.options)
        if run.resume_from is not None:
            folder = layout.run_folder_of(run.resume_from)
            final = layout.final_model(folder, plan.args.env)
            if final.is_file() and not run.force:
                raise BadArgument(
                    "--resume",
                    str(folder),
                    f"an unfinished run (its final model {final} exists); --force trains it again from its "
                    "newest checkpoint and rewrites the final model",
                )
        if run.options.demo:
            print(
                f"Demo run (reduced scale, not the paper's budget): {plan.demo}, evaluation every "
                f"{plan.args.eval_freq} steps over {plan.args.eval_episodes} episodes"
            )
        arguments.update(
            tensorboard_log="",  # this run's own folder, set in learn()
            hyperparams=None,  # the plan's, see read_hyperparameters()
            env_kwargs=plan.env_kwargs,
            eval_env_kwargs=plan.eval_env_kwargs,
            config=str(plan.config_file),
        )
        super().__init__(**arguments)
        self.uuid_str = arguments["uuid_str"]  # rl-zoo3 puts it in its run folder name only
        self.run = run
        self.resume_from = run.resume_from
        if self.resume_from is not None:
            folder = layout.run_folder_of(self.resume_from)
            self.save_path = str(folder)
            self.params_path = f"{self.save_path}/{self.env_name}"
            self.tensorboard_dir = layout.resumed_tensorboard_dir(folder, layout.read_train_args(folder))
        else:
            self.tensorboard_dir = None  # a new run's: claimed with its run folder

    @property
    def train_argv(self) -> list[str]:
        """The run's command line, with the seed rl-zoo3 drew when none was given."""
        argv = self.run.argv
        return argv if "--seed" in argv else [*argv, "--seed", str(self.seed)]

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
            trial = self.load_trial(self.storage, self.study_name, self.trial_id)
            sources = {key: "from the Optuna trial" for key in trial}
            hyperparams, _ = check_hyperparameters(
                self.plan.algo_cls,
                {**hyperparams, **trial},
                sources,
                total_steps(self.plan.args),
                self.device,
            )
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
                save_freq=self.run.options.checkpoint_freq,
                folder=layout.checkpoints_folder(self.save_path),
                keep=self.run.options.keep_checkpoints,
                callbacks=self._run_callbacks(),
                verbose=self.verbose,
                interrupts=self.run.interrupts,
            )
        )

    def setup_experiment(self) -> tuple[BaseAlgorithm, dict[str, Any]] | None:
        if self.resume_from is not None:
            self.continue_training = True  # rl-zoo3 then asks _load_pretrained_agent for the model
        return super().setup_experiment()

    def _load_pretrained_agent(self, hyperparams: dict[str, Any], env: VecEnv) -> BaseAlgorithm:
        """A resumed run's model: the checkpoint's, loaded through SB3's ``load`` with its replay buffer,
        RNG states and callback state (:func:`~sb3_alix.runs.checkpoints.restore_checkpoint`)."""
        if self.resume_from is None:
            return super()._load_pretrained_agent(hyperparams, env)
        model, manifest = restore_checkpoint(
            self.resume_from,
            self.plan.algo_cls,
            env,
            self._run_callbacks(),
            device=self.device,
            validated=True,
        )
        exact = (
            ""
            if manifest["env_restored_exactly"]
            else " (this env can't be snapshotted: it restarts its episode)"
        )
        print(f"Resumed from {self.resume_from} at step {model.num_timesteps} of {self.n_timesteps}{exact}")
        if self.tensorboard_dir is not None:
            print(f"TensorBoard continues in {self.tensorboard_dir}")
        return model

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
        interrupts = self.run.interrupts
        try:
            with interrupts.deferred() if interrupts is not None else nullcontext():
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

    def save_trained_model(self, model: BaseAlgorithm) -> None:
        super().save_trained_model(model)
        interrupts = self.run.interrupts
        if interrupts is not None and interrupts.pending is not None:
            print("the signal came after the last step: the run is complete and its final model is saved")
        self.print_summary()

    def print_summary(self) -> None:
        """Where the run's files are; only what it wrote (no evaluations.npz without evaluations, alix/S
        only for an algorithm that logs it)."""
        run = Path(self.save_path)
        files = [
            f"{path.relative_to(run)}"
            for path in (layout.final_model(run, self.env_name), Path(self.params_path, "config.yml"))
            if path.is_file()
        ]
        files += [layout.EVALUATIONS] if (run / layout.EVALUATIONS).is_file() else []
        print("\n" + "=" * 72)
        print(f"Run folder:      {run}  ({', '.join(files)})")
        tb = self.tensorboard_dir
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
