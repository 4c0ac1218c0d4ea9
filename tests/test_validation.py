"""train.py's inputs are checked before any env, network or run folder is built, in the one pass through
rl-zoo3's ``train()`` (our manager's preparation raises first); each refusal is one line naming the
parameter, the bad value and what is allowed, and the tests assert on those fields."""

from __future__ import annotations

import functools
import importlib.util
import time
from pathlib import Path

import gymnasium as gym
import gymnasium.envs.registration as registration
import pytest
import rl_zoo3.exp_manager
import rl_zoo3.train
import torch as th
from refusals import refusal_of
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecEnv

from sb3_alix.checks import MAX_SEED
from sb3_alix.dqn_alix import DER
from sb3_alix.envs.registration import FIXTURE_TASKS, action_space_type
from sb3_alix.runs.experiment import ResumableExperimentManager
from sb3_alix.runs.train import plan_of
from sb3_alix.runs.validation import check_hyperparameters
from sb3_alix.td3_alix import TD3ALIX

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("train_cli", ROOT / "train.py")
train_cli = importlib.util.module_from_spec(spec)
spec.loader.exec_module(train_cli)

TINY = ["--env", "pixel-reach", "-params", "learning_starts:10", "buffer_size:100", "batch_size:8"]


@pytest.fixture
def built(monkeypatch) -> list[str]:
    """What was built while the test ran: env ids given to gymnasium's make, vectorised envs, policies,
    features extractors and replay buffers (by class), and rl-zoo3's ExperimentManager (what our manager
    sets up after its checks). The agent's constructor run with no env, train.py's check of the
    hyperparameters, builds none of them."""
    made: list[str] = []
    real_make = registration.make

    def make(env_id, *args, **kwargs):
        made.append(str(getattr(env_id, "id", env_id)))
        return real_make(env_id, *args, **kwargs)

    def recorded(cls: type) -> None:
        real_init = cls.__init__

        @functools.wraps(real_init)  # its signature kept: our manager binds rl-zoo3's call to it
        def init(self, *args, **kwargs):
            made.append(f"{type(self).__name__} ({cls.__name__})")
            real_init(self, *args, **kwargs)

        monkeypatch.setattr(cls, "__init__", init)

    monkeypatch.setattr(registration, "make", make)
    monkeypatch.setattr(gym, "make", make)
    for cls in (VecEnv, BasePolicy, BaseFeaturesExtractor, BaseBuffer, rl_zoo3.exp_manager.ExperimentManager):
        recorded(cls)
    return made


# (extra argv, the parameter refused, its value, a fragment of what is allowed, where it was set)
REFUSED = [
    # a non-positive budget
    (["-n", "0"], "--n-timesteps", 0, ">= 1", ""),
    (["-n", "-5"], "--n-timesteps", -5, "-1 (the config's)", ""),
    (["-params", "batch_size:0"], "batch_size", 0, "an int in [1, buffer_size = ", "from -params"),
    # types
    (["-params", "batch_size:-1"], "batch_size", -1, "an int in [1, ", "from -params"),
    (["-params", "batch_size:2.5"], "batch_size", 2.5, "an int", "from -params"),
    (["-params", "batch_size:'32'"], "batch_size", "32", "an int", "from -params"),
    (["-params", "train_freq:0"], "train_freq", 0, "an int >= 1", "from -params"),
    (["-params", "train_freq:(2,'epoch')"], "train_freq", (2, "epoch"), "one of 'step', 'episode'", "from -params"),
    (["-params", "lix_in_target:1"], "lix_in_target", 1, "a bool", "from -params"),
    (["-params", "regularizer:'alx'"], "regularizer", "alx", "'alix', 'lix'", "from -params"),
    (["-params", "precision:'fp16'"], "precision", "fp16", "'float32', 'bf16'", "from -params"),
    (["-params", "channels_last:'yes'"], "channels_last", "yes", "a bool", "from -params"),
    (["-params", "learning_rate:'fast'"], "learning_rate", "fast", "rl-zoo3's 'lin_<initial value>'", "from -params"),
    (["-params", "learning_rate:'lin_x'"], "learning_rate", "lin_x", "a number > 0", "from -params"),
    (["-params", "std_schedule:'linear(1,2)'"], "std_schedule", "linear(1,2)", "schedule 'linear(1,2)'", "from -params"),
    (["-params", "policy_kwargs:dict(hidden_dim=0)"], "policy_kwargs.hidden_dim", 0, ">= 1", "from -params"),
    (["-params", "policy_kwargs:'dict(hidden_dim=0)'"], "policy_kwargs.hidden_dim", 0, ">= 1", "from -params"),
    (["-params", "policy_kwargs:dict(encoder_kwargs=dict(preset='atrai'))"],
     "policy_kwargs.encoder_kwargs.preset", "atrai", "'paper'", "from -params"),
    (["-params", "policy_kwargs:dict(hiden_dim=32)"],
     "policy_kwargs.hiden_dim", 32, "a parameter of TD3ALIXPolicy (did you mean hidden_dim?)", "from -params"),
    (["-params", "policy:'MlpPolicy'"], "policy", "MlpPolicy", "'CnnPolicy'", "from -params"),
    (["-params", "replay_buffer_class:'x.Y'"], "replay_buffer_class", "x.Y", "a Python expression", "from -params"),
    # ranges and cross-checks
    (["-params", "tau:2"], "tau", 2, "(0, 1]", "from -params"),
    (["-params", "tau:0"], "tau", 0, "(0, 1]", "from -params"),
    (["-params", "gamma:1.5"], "gamma", 1.5, "[0, 1]", "from -params"),
    (["-params", "gradient_steps:0"], "gradient_steps", 0, "-1 (as many", "from -params"),
    (["-params", "buffer_size:10", "batch_size:32"], "batch_size", 32, "buffer_size = 10", "from -params"),
    (["-n", "300", "-params", "learning_starts:500"], "learning_starts", 500, "< the run's 300", "from -params"),
    (["-n", "300", "-params", "batch_size:8"], "learning_starts", 2000, "< the run's 300", "TD3ALIX's default"),
    (["--algo", "der", "--env", "pixel-reach-discrete", "-params", "policy_kwargs:dict(v_min=5.0, v_max=1.0)"],
     "policy_kwargs.v_max", 1.0, "> v_min (5.0)", "from -params"),
    (["--algo", "der", "--env", "pixel-reach-discrete", "-params", "tau:0.5"],
     "tau", 0.5, "a hyperparameter of DER", "from -params"),
    (["--algo", "der", "--env", "pixel-reach-discrete", "-params", "target_update_interval:0"],
     "target_update_interval", 0, ">= 1", "from -params"),
    # rl-zoo3's own keys
    (["-params", "n_timesteps:0"], "n_timesteps", 0, ">= 1", "from -params"),
    (["-params", "n_envs:0"], "n_envs", 0, ">= 1", "from -params"),
    (["-params", "frame_stack:0"], "frame_stack", 0, ">= 1", "from -params"),
    (["-params", "env_kwargs:5"], "env_kwargs", 5, "a dict", "from -params"),
    (["-params", "normalize:3"], "normalize", 3, "a bool", "from -params"),
    # rl-zoo3's options that it takes whatever their value
    (["--eval-episodes", "0"], "--eval-episodes", 0, ">= 1", ""),
    (["--eval-freq", "0"], "--eval-freq", 0, "-1 (none)", ""),
    (["--save-freq", "0"], "--save-freq", 0, "-1 (none)", ""),
    (["--n-eval-envs", "0"], "--n-eval-envs", 0, ">= 1", ""),
    (["--log-interval", "0"], "--log-interval", 0, "-2 (none)", ""),
    (["--num-threads", "0"], "--num-threads", 0, "-1 (torch's default)", ""),
    (["--verbose", "3"], "--verbose", 3, "0, 1 or 2", ""),
    # ours
    (["--checkpoint-freq", "-5"], "--checkpoint-freq", -5, ">= 0", ""),
    (["--keep-checkpoints", "0"], "--keep-checkpoints", 0, ">= 1", ""),
    # env kwargs, checked by the env's own checks, without building it
    (["--env-kwargs", "foo:1"], "env_kwargs.foo", 1, "a parameter of PixelReachEnv: image_size, frame_stack", "from --env-kwargs"),
    (["--env-kwargs", "frame_stack:'three'"], "env_kwargs.frame_stack", "three", "an int", "from --env-kwargs"),
    (["--env-kwargs", "frame_stack:0"], "env_kwargs.frame_stack", 0, ">= 1", "from --env-kwargs"),
    (["--env-kwargs", "discrete:True"], "env_kwargs.discrete", True, "set by the env id pixel-reach", "from --env-kwargs"),
    (["--algo", "dqn_alix", "--env", "atari100k-pong", "--env-kwargs", "grayscale:False"],
     "env_kwargs.grayscale", False, "a parameter of make_atari100k: frame_skip, screen_size", "from --env-kwargs"),
    (["--algo", "dqn_alix", "--env", "atari100k-pong", "--eval-env-kwargs", "repeat_action_probability:1.5"],
     "eval_env_kwargs.repeat_action_probability", 1.5, "[0, 1]", "from --eval-env-kwargs"),
    (["--env", "dmc-cheetah-run", "--env-kwargs", "image_size:'84'"], "env_kwargs.image_size", "84", "an int", "from --env-kwargs"),
    # nested kwargs, checked by the policy's, the encoder's and the buffer's own checks
    (["-params", "policy_kwargs:dict(q_heads='x')"], "policy_kwargs.q_heads", "x", "'ensemble', 'separate'", "from -params"),
    (["-params", "policy_kwargs:dict(q_head_init='tanh')"], "policy_kwargs.q_head_init", "tanh", "'relu'", "from -params"),
    (["-params", "replay_buffer_kwargs:dict(tail_windows=3)"], "replay_buffer_kwargs.tail_windows", 3, "a bool", "from -params"),
    (["-params", "replay_buffer_kwargs:dict(n_step=3)"],
     "replay_buffer_kwargs.n_step", 3, "a parameter of FrameStackNStepReplayBuffer (did you mean n_steps?)", "from -params"),
    (["-params", "replay_buffer_kwargs:dict(buffer_size=5)"], "replay_buffer_kwargs.buffer_size", 5, "left out", "from -params"),
    (["--algo", "dqn_alix", "--env", "pixel-reach-discrete", "-params", "replay_buffer_kwargs:dict(alpha=-1)"],
     "replay_buffer_kwargs.alpha", -1, ">= 0", "from -params"),
    # a replay whose frames alone do not fit in memory (was a MemoryError traceback after the envs)
    (["-params", "buffer_size:10**9"], "buffer_size", 10**9, "the replay needs at least", "from -params"),
    # a device that is not there
    (["--device", "cdua"], "--device", "cdua", "auto, cpu, cuda or cuda:N", ""),
    # an unknown hyperparameter, an action space the algorithm does not handle
    (["-params", "batchsize:64"], "batchsize", 64, "a hyperparameter of TD3ALIX or rl-zoo3's (did you mean batch_size?)", "from -params"),
    (["--env", "pixel-reach-discrete"], "--env", "pixel-reach-discrete", "a Box action space for TD3ALIX (it has a Discrete", ""),
    (["--algo", "der", "--env", "pixel-reach"], "--env", "pixel-reach", "a Discrete action space for DER (it has a Box", ""),
    (["--env", "dmc-cheetah-run", "--algo", "dqn_alix"], "--env", "dmc-cheetah-run", "a Discrete action space", ""),
]  # fmt: skip
if not th.cuda.is_available():
    REFUSED.append((["--device", "cuda"], "--device", "cuda", "CUDA is not available here", ""))

# refusals that are not of one value (argparse's, rl-zoo3's and the command line's own): a fragment
OTHER = [
    (["-params", "batch_size:abc"], "-params batch_size:abc: 'abc' is not a Python value (NameError"),
    (["--seed", "x"], "argument --seed: invalid int value: 'x'"),
    (["--env-kwargs", "grayscale"], "--env-kwargs grayscale: not key:value"),
    (["--algo", "td3_alx"], "argument --algo: invalid choice: 'td3_alx'"),
    (["--algo", "ppo"], "unknown algorithm 'ppo'"),
    (["--env", "dmc-cheetah-runn"], "dmc-cheetah-runn not found in gym registry, you maybe meant dmc-cheetah-run?"),
    (["-conf", "missing.yml"], "config file missing.yml does not exist"),
    (["--resume", "x", "--algo", "der"], "--resume continues a run with its own arguments; drop --env -params -f --algo"),
]  # fmt: skip


def refused_line(argv: list[str], tmp_path: Path, capsys) -> str:
    """train.py's stderr on ``argv`` (after :data:`TINY`): one line, exit status 2, in under 5 s."""
    start = time.perf_counter()
    status = train_cli.main([*TINY, "-f", str(tmp_path / "logs"), *argv])
    seconds = time.perf_counter() - start
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("train.py: error: "), err
    assert seconds < 5, f"the error took {seconds:.1f} s"
    return err


@pytest.mark.parametrize(
    "argv,name,value,allowed,where", REFUSED, ids=[" ".join(case[0]) for case in REFUSED]
)
def test_a_bad_value_is_one_line_naming_it_before_anything_is_built(
    argv, name, value, allowed, where, built, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    refusal = refusal_of(refused_line(argv, tmp_path, capsys))
    assert (refusal.name, refusal.value, refusal.where) == (name, value, where), refusal
    assert allowed in refusal.allowed, refusal.allowed
    assert built == [], f"built {built} before the error"
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize("argv,message", OTHER, ids=[" ".join(case[0]) for case in OTHER])
def test_a_bad_input_is_one_line_before_anything_is_built(
    argv, message, built, tmp_path, capsys, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    assert message in refused_line(argv, tmp_path, capsys)
    assert built == [], f"built {built} before the error"
    assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize("seed", [MAX_SEED + 1, -5])
def test_a_seed_out_of_range_is_refused_naming_it(seed, built, tmp_path, capsys, monkeypatch):
    """Alike by train.py and by the sweep's check of a run (plan_of), before rl-zoo3 seeds anything or
    draws a seed for a negative one (numpy's "Seed must be between 0 and 2**32 - 1" named no option)."""
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError) as refused:
        plan_of([*TINY, "--seed", str(seed)])
    planned = refusal_of(str(refused.value), None)  # what the sweep's check of a run says
    assert (planned.name, planned.value) == ("--seed", seed) and f"[0, {MAX_SEED}]" in planned.allowed

    def accepted(self):
        raise AssertionError(f"--seed {seed} accepted: the run was set up")

    monkeypatch.setattr(ResumableExperimentManager, "setup_experiment", accepted)
    refusal = refusal_of(refused_line(["--seed", str(seed)], tmp_path, capsys))
    assert (refusal.name, refusal.value, refusal.allowed) == (planned.name, planned.value, planned.allowed)
    assert built == [] and not (tmp_path / "logs").exists()


@pytest.mark.parametrize(
    "key,flag",
    [
        ("seed:3", "--seed"),
        ("verbose:0", "--verbose"),
        ("device:'cpu'", "--device"),
        ("tensorboard_log:'x'", "--tensorboard-log"),
    ],
)
def test_a_hyperparameter_rl_zoo3_sets_itself_is_refused(key, flag, built, tmp_path, capsys, monkeypatch):
    """rl-zoo3 passes these to the constructor from its own options: in -params they were a TypeError
    ("got multiple values") once the envs and the run folder were built."""
    monkeypatch.chdir(tmp_path)
    refusal = refusal_of(refused_line(["-n", "40", "--eval-freq", "-1", *TINY[2:], key], tmp_path, capsys))
    name, _, value = key.partition(":")
    assert (refusal.name, refusal.value, refusal.where) == (name, eval(value), "from -params")  # noqa: S307
    assert "left out" in refusal.allowed and flag in refusal.allowed, refusal.allowed
    assert built == [] and not (tmp_path / "logs").exists()


def test_a_bad_config_value_says_which_file_set_it(built, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = tmp_path / "c.yml"
    config.write_text("default:\n  n_timesteps: 5000\n  batch_size: 0\n  env_kwargs:\n    image_size: 4\n")
    refusal = refusal_of(
        refused_line(["-conf", str(config), "-params", "learning_starts:10"], tmp_path, capsys)
    )
    assert (refusal.name, refusal.value, refusal.where) == ("batch_size", 0, f"from {config}")
    config.write_text("default:\n  n_timesteps: 5000\n  env_kwargs:\n    image_size: 4\n")
    refusal = refusal_of(
        refused_line(["-conf", str(config), "-params", "learning_starts:10"], tmp_path, capsys)
    )
    assert (refusal.name, refusal.value, refusal.where) == ("env_kwargs.image_size", 4, f"from {config}")
    assert ">= 8" in refusal.allowed
    assert built == []


def count_calls(monkeypatch, owner, name: str) -> list[int]:
    """Count the calls of ``owner.name`` (one entry per call) from now on."""
    calls: list[int] = []
    real = getattr(owner, name)

    @functools.wraps(real)
    def counted(*args, **kwargs):
        calls.append(len(calls) + 1)
        return real(*args, **kwargs)

    monkeypatch.setattr(owner, name, counted)
    return calls


def test_a_training_run_is_one_pass_through_rl_zoo3s_train(tmp_path, monkeypatch, one_torch_thread):
    """One rl-zoo3 ``train()`` call per run (no check pass): its parser, its seeding, our manager."""
    trains = count_calls(monkeypatch, rl_zoo3.train, "train")
    seeds = count_calls(monkeypatch, rl_zoo3.train, "set_random_seed")
    managers = count_calls(monkeypatch, ResumableExperimentManager, "__init__")
    monkeypatch.chdir(tmp_path)
    argv = ["--env", "pixel-reach", "-n", "40", "-params", "learning_starts:20", "buffer_size:100", "batch_size:8",
            "policy_kwargs:dict(hidden_dim=16)", "--eval-freq", "-1", "--no-progress", "-f", str(tmp_path / "logs")]  # fmt: skip
    assert train_cli.main(argv) == 0
    assert (len(trains), len(seeds), len(managers)) == (1, 1, 1)
    assert (tmp_path / "logs" / "td3_alix" / "pixel-reach_1" / "pixel-reach.zip").is_file()


def test_a_bad_value_ends_the_one_pass_before_our_manager_builds_anything(
    built, tmp_path, capsys, monkeypatch
):
    trains = count_calls(monkeypatch, rl_zoo3.train, "train")
    managers = count_calls(monkeypatch, ResumableExperimentManager, "__init__")
    monkeypatch.chdir(tmp_path)
    refusal = refusal_of(refused_line(["-params", "batch_size:0"], tmp_path, capsys))
    assert (refusal.name, refusal.value, refusal.where) == ("batch_size", 0, "from -params")
    assert (len(trains), len(managers)) == (1, 1)  # rl-zoo3 built our manager, whose checks refused
    assert built == [], f"built {built} before the error"  # rl-zoo3's ExperimentManager.__init__ included
    assert not (tmp_path / "logs").exists()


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


def test_the_hyperparameters_are_checked_by_the_env_less_constructor(built):
    """check_hyperparameters evaluates what rl-zoo3 evaluates, then runs the constructor with no env: its
    settings, defaults included, and nothing built."""
    checked, unbuilt = check_hyperparameters(
        TD3ALIX,
        {
            "batch_size": 8,
            "policy_kwargs": "dict(hidden_dim=16)",
            "train_freq": [1, "step"],
            "n_timesteps": 5e3,
        },
        {},
        None,
    )
    assert checked["policy_kwargs"] == {"hidden_dim": 16} and checked["train_freq"] == (1, "step")
    assert type(unbuilt) is TD3ALIX and (unbuilt.batch_size, unbuilt.learning_starts) == (8, 2000)
    assert unbuilt.env is None and not hasattr(unbuilt, "policy")
    _, der = check_hyperparameters(DER, {}, {}, 5000)
    assert der.target_update_interval == DER(env=None, _init_setup_model=False).target_update_interval
    assert built == []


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
