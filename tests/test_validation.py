"""train.py's inputs are checked before any env or model is built; each error is one line naming the
parameter, the bad value and what is allowed."""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import gymnasium as gym
import gymnasium.envs.registration as registration
import pytest
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.arguments import annotations_of, describe, matches
from sb3_alix.envs.registration import FIXTURE_TASKS, action_space_type
from sb3_alix.runs.train import plan_of
from sb3_alix.td3_alix import TD3ALIX

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("train_cli", ROOT / "train.py")
train_cli = importlib.util.module_from_spec(spec)
spec.loader.exec_module(train_cli)

TINY = ["--env", "pixel-reach", "-params", "learning_starts:10", "buffer_size:100", "batch_size:8"]


@pytest.fixture
def built(monkeypatch) -> list[str]:
    """What was built while the test ran: env ids given to gymnasium's make, algorithm classes."""
    made: list[str] = []
    real_make, real_init = registration.make, BaseAlgorithm.__init__

    def make(env_id, *args, **kwargs):
        made.append(str(getattr(env_id, "id", env_id)))
        return real_make(env_id, *args, **kwargs)

    def init(self, *args, **kwargs):
        made.append(type(self).__name__)
        real_init(self, *args, **kwargs)

    monkeypatch.setattr(registration, "make", make)
    monkeypatch.setattr(gym, "make", make)
    monkeypatch.setattr(BaseAlgorithm, "__init__", init)
    return made


CASES = [
    # issue case 1: a non-positive budget
    (["-n", "0"], "--n-timesteps = 0: must be >= 1, or -1 (the config's) (an int)"),
    (["-n", "-5"], "--n-timesteps = -5: must be >= 1, or -1 (the config's) (an int)"),
    # case 5
    (["-params", "batch_size:0"], "batch_size = 0 (from -params): must be >= 1 (an int)"),
    # case 7: types
    (["-params", "batch_size:abc"], "-params batch_size:abc: 'abc' is not a Python value (NameError"),
    (["-params", "batch_size:-1"], "batch_size = -1 (from -params): must be >= 1 (an int)"),
    (["-params", "batch_size:2.5"], "batch_size = 2.5 (from -params): must be an int >= 1"),
    (["-params", "batch_size:'32'"], "batch_size = '32' (from -params): must be an int >= 1"),
    (["-params", "train_freq:0"], "train_freq = 0 (from -params): must be >= 1 (an int or a tuple (int, str))"),
    (["-params", "train_freq:(2,'epoch')"], "train_freq = (2, 'epoch') (from -params): must be an int >= 1 or"),
    (["-params", "lix_in_target:1"], "lix_in_target = 1 (from -params): must be a bool (True/False)"),
    (["-params", "regularizer:'alx'"], "regularizer = 'alx' (from -params): must be one of 'alix', 'lix'"),
    (["-params", "precision:'fp16'"], "precision = 'fp16' (from -params): must be one of 'float32', 'bf16'"),
    (["-params", "channels_last:'yes'"], "channels_last = 'yes' (from -params): must be a bool (True/False)"),
    (["-params", "learning_rate:'fast'"], "learning_rate = 'fast' (from -params): must be a number > 0 or a schedule (callable), or rl-zoo3's"),
    (["-params", "std_schedule:'linear(1,2)'"], "schedule 'linear(1,2)'"),
    (["-params", "policy_kwargs:dict(hidden_dim=0)"], "policy_kwargs.hidden_dim = 0 (from -params): must be >= 1"),
    (
        ["-params", "policy_kwargs:dict(encoder_kwargs=dict(preset='atrai'))"],
        "policy_kwargs.encoder_kwargs.preset = 'atrai' (from -params): must be one of",
    ),
    (["-params", "policy_kwargs:dict(hiden_dim=32)"], "unknown policy_kwargs.'hiden_dim' for TD3ALIXPolicy"),
    (["-params", "policy:'MlpPolicy'"], "policy = 'MlpPolicy' (from -params): must be one of 'CnnPolicy'"),
    # case 7: ranges and cross-checks
    (["-params", "tau:2"], "tau = 2 (from -params): must be in (0, 1] (a number)"),
    (["-params", "tau:0"], "tau = 0 (from -params): must be in (0, 1] (a number)"),
    (["-params", "gamma:1.5"], "gamma = 1.5 (from -params): must be in [0, 1] (a number)"),
    (["-params", "gradient_steps:0"], "gradient_steps = 0 (from -params): must be >= 1, or -1 (as many"),
    (["-params", "buffer_size:10", "batch_size:32"], "batch_size = 32 (from -params) is larger than buffer_size = 10"),
    (["-n", "300", "-params", "learning_starts:500"], "learning_starts = 500 (from -params) is not below the run's 300"),
    (["-n", "300", "-params", "batch_size:8"], "learning_starts = 2000 (TD3ALIX's default) is not below the run's 300"),
    (["--algo", "der", "--env", "pixel-reach-discrete", "-params", "policy_kwargs:dict(v_min=5.0, v_max=1.0)"],
     "policy_kwargs.v_min = 5.0 and policy_kwargs.v_max = 1.0 (from -params): need v_min < v_max"),
    (["--algo", "der", "--env", "pixel-reach-discrete", "-params", "tau:0.5"], "unknown hyperparameter 'tau' for DER"),
    (["--algo", "der", "--env", "pixel-reach-discrete", "-params", "target_update_interval:0"],
     "target_update_interval = 0 (from -params): must be >= 1 (an int)"),
    (["--eval-episodes", "0"], "--eval-episodes = 0: must be >= 1 (an int)"),
    (["--eval-freq", "0"], "--eval-freq = 0: must be >= 1, or -1 (none) (an int)"),
    (["--save-freq", "0"], "--save-freq = 0: must be >= 1, or -1 (none) (an int)"),
    (["--checkpoint-freq", "-5"], "--checkpoint-freq = -5: must be >= 0 (an int)"),
    (["--keep-checkpoints", "0"], "--keep-checkpoints = 0: must be >= 1 (an int)"),
    (["--seed", str(2**32)], "Seed must be between 0 and 2**32 - 1"),
    (["--seed", "x"], "argument --seed: invalid int value: 'x'"),
    (["--env-kwargs", "grayscale"], "--env-kwargs grayscale: not key:value"),
    # env kwargs, checked against the env's constructor (before, gym.make's traceback after the run folder)
    (["--env-kwargs", "foo:1"], "unknown env_kwargs.'foo' for pixel-reach (from --env-kwargs); valid: image_size, frame_stack"),
    (["--env-kwargs", "frame_stack:'three'"], "env_kwargs.frame_stack = 'three' (from --env-kwargs): must be an int >= 1"),
    (["--env-kwargs", "frame_stack:0"], "env_kwargs.frame_stack = 0 (from --env-kwargs): must be >= 1 (an int)"),
    (["--env-kwargs", "discrete:True"], "env_kwargs.discrete = True (from --env-kwargs): set by the env id pixel-reach"),
    (["--algo", "dqn_alix", "--env", "atari100k-pong", "--env-kwargs", "grayscale:False"],
     "unknown env_kwargs.'grayscale' for atari100k-pong (from --env-kwargs); valid: frame_skip, screen_size"),
    (["--algo", "dqn_alix", "--env", "atari100k-pong", "--eval-env-kwargs", "repeat_action_probability:1.5"],
     "eval_env_kwargs.repeat_action_probability = 1.5 (from --eval-env-kwargs): must be in [0, 1]"),
    (["--env", "dmc-cheetah-run", "--env-kwargs", "image_size:'84'"], "env_kwargs.image_size = '84' (from --env-kwargs): must be an int"),
    # nested kwargs that were checked only once the envs were built
    (["-params", "policy_kwargs:dict(q_heads='x')"], "policy_kwargs.q_heads = 'x' (from -params): must be one of 'ensemble', 'separate'"),
    (["-params", "policy_kwargs:dict(q_head_init='tanh')"], "policy_kwargs.q_head_init = 'tanh' (from -params): must be one of"),
    (["-params", "replay_buffer_kwargs:dict(tail_windows=3)"], "replay_buffer_kwargs.tail_windows = 3 (from -params): must be a bool"),
    (["-params", "replay_buffer_kwargs:dict(n_step=3)"],
     "unknown replay_buffer_kwargs.'n_step' for FrameStackNStepReplayBuffer (from -params); did you mean n_steps"),
    (["--algo", "dqn_alix", "--env", "pixel-reach-discrete", "-params", "replay_buffer_kwargs:dict(alpha=-1)"],
     "replay_buffer_kwargs.alpha = -1 (from -params): must be >= 0"),
    # a replay whose frames alone do not fit in memory (was a MemoryError traceback after the envs)
    (["-params", "buffer_size:10**9"], "buffer_size = 1000000000 (from -params): the replay needs at least 3072.0 GB"),
    # a device that is not there
    (["--device", "cdua"], "--device 'cdua': not a torch device; allowed: auto, cpu, cuda, cuda:N"),
    # kept from before: names, ids, files, action spaces
    (["--algo", "td3_alx"], "argument --algo: invalid choice: 'td3_alx'"),
    (["--algo", "ppo"], "unknown algorithm 'ppo'"),
    (["--env", "dmc-cheetah-runn"], "dmc-cheetah-runn not found in gym registry, you maybe meant dmc-cheetah-run?"),
    (["-params", "batchsize:64"], "unknown hyperparameter 'batchsize' for TD3ALIX (from -params); did you mean batch_size"),
    (["-conf", "missing.yml"], "config file missing.yml does not exist"),
    (["--env", "pixel-reach-discrete"], "TD3ALIX needs a Box action space but pixel-reach-discrete has a Discrete"),
    (["--algo", "der", "--env", "pixel-reach"], "DER needs a Discrete action space but pixel-reach has a Box one"),
    (["--env", "dmc-cheetah-run", "--algo", "dqn_alix"], "DQNALIX needs a Discrete action space"),
    (["--resume", "x", "--algo", "der"], "--resume continues a run with its own arguments; drop --env -params -f --algo"),
]  # fmt: skip


if not th.cuda.is_available():
    CASES.append((["--device", "cuda"], "--device 'cuda': CUDA is not available here"))


@pytest.mark.parametrize("argv,message", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_one_line_before_anything_is_built(argv, message, built, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    start = time.perf_counter()
    status = train_cli.main([*TINY, "-f", str(tmp_path / "logs"), *argv])
    seconds = time.perf_counter() - start
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("train.py: error: "), err
    assert message in err, err
    assert built == [], f"built {built} before the error"
    assert not (tmp_path / "logs").exists()
    assert seconds < 5, f"the error took {seconds:.1f} s"


def test_good_input_is_accepted_with_real_values(tmp_path):
    plan = plan_of([*TINY, "policy_kwargs:dict(hidden_dim=32)", "train_freq:[1,'step']"])
    hp = plan.hyperparams
    assert hp["policy_kwargs"] == {"hidden_dim": 32} and hp["train_freq"] == (1, "step")
    assert (hp["batch_size"], hp["learning_starts"]) == (8, 10)
    assert (plan.args.eval_freq, plan.args.eval_episodes, plan.args.n_timesteps) == (5000, 10, -1)
    assert plan.tensorboard_root == Path("logs", "tensorboard")
    # a config's policy_kwargs string is evaluated once, as rl-zoo3 would
    config = tmp_path / "c.yml"
    config.write_text(
        'default:\n  n_timesteps: 5000\n  policy_kwargs: "dict(hidden_dim=32, features_dim=2 * 8)"\n'
    )
    plan = plan_of(["--env", "pixel-reach", "-conf", str(config)])
    assert plan.hyperparams["policy_kwargs"] == {"hidden_dim": 32, "features_dim": 16}


def test_types_come_from_the_constructor_annotations():
    hints = annotations_of(TD3ALIX)
    assert hints["batch_size"] is int and hints["lix_in_target"] is bool
    assert describe(hints["train_freq"]) == "an int or a tuple (int, str)"
    assert "tau" not in annotations_of(ALGORITHMS["der"])
    assert matches(True, int) is False and matches(3, float) is True


@pytest.mark.parametrize("env_id", [*FIXTURE_TASKS, "atari100k-pong"])
def test_action_space_family_is_known_without_building(env_id, built):
    family = action_space_type(env_id)
    assert built == []
    env = gym.make(env_id)
    assert type(env.action_space) is family
    env.close()


@pytest.mark.parametrize(
    "algo,env,fast_render", [("td3_alix", "dmc-cheetah-run", True), ("dqn_alix", "atari100k-pong", False)]
)
def test_demo_passes_fast_render_only_to_dmc(algo, env, fast_render, built):
    plan = plan_of(["--algo", algo, "--env", env, "--demo"])
    assert ("fast_render" in plan.hyperparams.get("env_kwargs", {})) is fast_render
    assert (plan.hyperparams["n_timesteps"], plan.args.eval_freq, plan.args.eval_episodes) == (2000, 1000, 2)
    assert built == []
    if not fast_render:  # the Atari env takes the demo's env kwargs
        gym.make(env, **plan.hyperparams.get("env_kwargs", {})).close()


def test_help_shows_our_options_with_defaults_then_rl_zoo3s(capsys):
    assert train_cli.main(["--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for flag in ("--demo", "--no-progress", "--checkpoint-freq N", "--keep-checkpoints K", "--resume PATH"):
        assert flag in text
    assert "(default: 100000)" in text and "(default: 2)" in text
    assert "sb3-alix's defaults of rl-zoo3 options: --algo td3_alix, --env dmc-cheetah-run" in text
    ours, zoo = text.split("rl-zoo3's train options (its own help):")
    assert "--eval-freq" not in ours.split("sb3-alix's defaults")[0]  # declared by rl-zoo3 only
    for flag in ("--eval-freq EVAL_FREQ", "-params HYPERPARAMS", "--env-kwargs ENV_KWARGS", "-optimize"):
        assert flag in zoo


def test_atari_evaluation_env_keeps_the_training_protocol(built):
    """Sticky actions (and every other kwarg) of the training env reach the evaluation env, which adds
    the paper's scoring protocol (whole games, raw scores); --eval-env-kwargs wins key by key."""
    sticky = [
        "--algo",
        "dqn_alix",
        "--env",
        "atari100k-pong",
        "--env-kwargs",
        "repeat_action_probability:0.25",
    ]
    plan = plan_of(sticky)
    assert plan.env_kwargs == {"repeat_action_probability": 0.25}
    assert plan.eval_env_kwargs == {
        "repeat_action_probability": 0.25,
        "clip_rewards": False,
        "terminal_on_life_loss": False,
    }
    plan = plan_of([*sticky, "--eval-env-kwargs", "repeat_action_probability:0.0"])
    assert plan.eval_env_kwargs["repeat_action_probability"] == 0.0
    assert built == []


def test_printed_config_shows_each_envs_kwargs(tmp_path, monkeypatch, capsys, one_torch_thread):
    """The config a sticky Atari run prints names what each env got: the training env's kwargs, and the
    evaluation env's, which inherit them and add the paper's scoring protocol."""
    from managers import manager_of

    monkeypatch.chdir(tmp_path)
    argv = ["--algo", "dqn_alix", "--env", "atari100k-pong", "--env-kwargs", "repeat_action_probability:0.25",
            "-params", "buffer_size:100", "learning_starts:10", "batch_size:8"]  # fmt: skip
    model, _ = manager_of(argv).setup_experiment()
    model.env.close()
    lines = capsys.readouterr().out.splitlines()
    assert "env_kwargs={'repeat_action_probability': 0.25}" in lines
    assert (
        "eval_env_kwargs={'repeat_action_probability': 0.25, 'clip_rewards': False, 'terminal_on_life_loss': False}"
        in lines
    )


def test_demo_logs_every_episode():
    plan = plan_of(["--env", "dmc-cheetah-run", "--demo"])
    assert plan.args.log_interval == 1 and plan.demo["log_interval"] == 1
    plan = plan_of(["--env", "dmc-cheetah-run", "--demo", "--log-interval", "4"])
    assert plan.args.log_interval == 4 and "log_interval" not in plan.demo


def test_sticky_training_gives_a_sticky_evaluation_env(tmp_path, monkeypatch):
    """The evaluation env rl-zoo3's manager builds for a sticky-action Atari run is sticky (it was not)."""
    from managers import manager_of

    monkeypatch.chdir(tmp_path)
    argv = ["--algo", "dqn_alix", "--env", "atari100k-pong", "--env-kwargs", "repeat_action_probability:0.25"]
    manager = manager_of(argv)
    for eval_env in (False, True):
        env = manager.create_envs(1, eval_env=eval_env, no_log=True)
        ale = env.envs[0].unwrapped.ale
        assert ale.getFloat("repeat_action_probability") == pytest.approx(0.25), f"eval_env={eval_env}"
        env.close()
