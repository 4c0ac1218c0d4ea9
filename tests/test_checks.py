"""Every argument is checked, in plain code, by the class that consumes it (issue 28): a bad value is a
:class:`~sb3_alix.checks.BadArgument` naming the parameter (its whole path for nested kwargs), the value
and what is allowed, raised by the agent's constructor from Python before anything is built; train.py
refuses the same value with the same fields, plus where it was set, in one line with exit status 2.
The buffers, the envs and the Atari factory check their own arguments the same way, and their checks run
without building them. The tests assert on the fields, not on whole sentences."""

from __future__ import annotations

import importlib.util
import inspect
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from refusals import refusal_of

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix.buffers import FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer
from sb3_alix.checks import MAX_SEED, BadArgument, check_kwargs, is_bool, is_int, is_number, nested, require
from sb3_alix.dqn_alix import DER, DQNALIX
from sb3_alix.envs.atari import check_atari100k_options, make_atari100k
from sb3_alix.envs.dmc import DMCPixelEnv
from sb3_alix.envs.fixtures import PixelReachEnv
from sb3_alix.runs.validation import check_env_kwargs
from sb3_alix.td3_alix import TD3ALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("train_cli", ROOT / "train.py")
train_cli = importlib.util.module_from_spec(spec)
spec.loader.exec_module(train_cli)

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

SMALL = dict(buffer_size=100, learning_starts=10, batch_size=8)
AGENTS = {
    "td3_alix": (TD3ALIX, lambda: gym.make("pixel-reach"), ["--env", "pixel-reach"]),
    "dqn_alix": (
        DQNALIX,
        lambda: gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4),
        ["--env", "pixel-reach-discrete", "--env-kwargs", "grayscale:True", "frame_stack:4"],
    ),
}
# (argument, bad value, the name refused, the value refused, a fragment of what is allowed)
BOTH = [
    ("batch_size", 0, "batch_size", 0, "[1, buffer_size = 100]"),
    ("batch_size", -1, "batch_size", -1, "[1, buffer_size = 100]"),
    ("batch_size", 2.5, "batch_size", 2.5, "an int"),
    ("batch_size", 200, "batch_size", 200, "[1, buffer_size = 100]"),
    ("buffer_size", 0, "buffer_size", 0, ">= 1"),
    ("buffer_size", 1.5, "buffer_size", 1.5, "an int"),
    ("learning_starts", -5, "learning_starts", -5, ">= 0"),
    ("learning_rate", 0.0, "learning_rate", 0.0, "> 0"),
    ("learning_rate", "fast", "learning_rate", "fast", "a schedule"),
    ("train_freq", 0, "train_freq", 0, ">= 1"),
    ("train_freq", (2, "epoch"), "train_freq", (2, "epoch"), "'episode'"),
    ("gradient_steps", -2, "gradient_steps", -2, "-1"),
    ("gradient_steps", 0, "gradient_steps", 0, ">= 1"),
    ("n_steps", 0, "n_steps", 0, ">= 1"),
    ("gamma", 1.5, "gamma", 1.5, "[0, 1]"),
    ("obs_frame_stack", 0, "obs_frame_stack", 0, ">= 1"),
    ("stats_window_size", 0, "stats_window_size", 0, ">= 1"),
    ("verbose", 3, "verbose", 3, "[0, 2]"),
    ("seed", -1, "seed", -1, f"[0, {MAX_SEED}]"),
    ("seed", MAX_SEED + 1, "seed", MAX_SEED + 1, f"[0, {MAX_SEED}]"),
    ("precision", "fp16", "precision", "fp16", "'bf16'"),
    ("regularizer", "alx", "regularizer", "alx", "'alix'"),
    ("lix_in_target", 1, "lix_in_target", 1, "a bool"),
    ("channels_last", "yes", "channels_last", "yes", "a bool"),
    ("compile", None, "compile", None, "a bool"),
    ("policy", "MlpPolicy", "policy", "MlpPolicy", "'CnnPolicy'"),
    ("policy_kwargs", [1], "policy_kwargs", [1], "a dict"),
    ("policy_kwargs", {"hidden_dim": 0}, "policy_kwargs.hidden_dim", 0, ">= 1"),
    ("policy_kwargs", {"features_dim": 0}, "policy_kwargs.features_dim", 0, ">= 1"),
    ("policy_kwargs", {"hiden_dim": 32}, "policy_kwargs.hiden_dim", 32, "did you mean hidden_dim"),
    (
        "policy_kwargs",
        {"encoder_kwargs": {"features_dim": 0}},
        "policy_kwargs.encoder_kwargs.features_dim",
        0,
        "left out",
    ),
    (
        "policy_kwargs",
        {"encoder_kwargs": {"preset": "atrai"}},
        "policy_kwargs.encoder_kwargs.preset",
        "atrai",
        "'atari'",
    ),
    (
        "policy_kwargs",
        {"encoder_kwargs": {"lix_shift": -1.0}},
        "policy_kwargs.encoder_kwargs.lix_shift",
        -1.0,
        ">= 0",
    ),
    (
        "policy_kwargs",
        {"encoder_kwargs": {"alix_kwargs": {"nd_target": -0.5}}},
        "policy_kwargs.encoder_kwargs.alix_kwargs.nd_target",
        -0.5,
        ">= 0",
    ),
    (
        "policy_kwargs",
        {"encoder_kwargs": {"alix_kwargs": {"min_shift": 3.0, "max_shift": 2.0}}},
        "policy_kwargs.encoder_kwargs.alix_kwargs.min_shift",
        3.0,
        "max_shift = 2.0",
    ),
    ("replay_buffer_class", dict, "replay_buffer_class", dict, "a ReplayBuffer subclass"),
    ("replay_buffer_kwargs", {"min_episode_length": 0}, "replay_buffer_kwargs.min_episode_length", 0, ">= 1"),
    ("replay_buffer_kwargs", {"tail_windows": 3}, "replay_buffer_kwargs.tail_windows", 3, "a bool"),
    ("replay_buffer_kwargs", {"n_step": 3}, "replay_buffer_kwargs.n_step", 3, "did you mean n_steps"),
    ("replay_buffer_kwargs", {"buffer_size": 5}, "replay_buffer_kwargs.buffer_size", 5, "left out"),
]
BAD = {
    "td3_alix": [
        *BOTH,
        ("tau", 2.0, "tau", 2.0, "(0, 1]"),
        ("tau", 0, "tau", 0, "(0, 1]"),
        ("std_schedule", "bogus", "std_schedule", "bogus", "a schedule string"),
        ("std_clip", 0.0, "std_clip", 0.0, "> 0"),
        ("nd_log_every", 0, "nd_log_every", 0, ">= 1"),
        ("policy_kwargs", {"q_heads": "x"}, "policy_kwargs.q_heads", "x", "'ensemble'"),
        ("policy_kwargs", {"q_head_init": "tanh"}, "policy_kwargs.q_head_init", "tanh", "'relu'"),
    ],
    "dqn_alix": [
        *BOTH,
        ("per_beta0", 2, "per_beta0", 2, "[0, 1]"),
        ("per_alpha", -1.0, "per_alpha", -1.0, "[0, 1]"),
        ("target_update_interval", 0, "target_update_interval", 0, ">= 1"),
        ("exploration_final_eps", 1.5, "exploration_final_eps", 1.5, "[0, 1]"),
        ("max_grad_norm", 0.0, "max_grad_norm", 0.0, "> 0"),
        ("adam_eps", 0.0, "adam_eps", 0.0, "> 0"),
        ("noisy", "no", "noisy", "no", "a bool"),
        ("replay_buffer_kwargs", {"alpha": -1}, "replay_buffer_kwargs.alpha", -1, ">= 0"),
        ("replay_buffer_kwargs", {"beta": 2.0}, "replay_buffer_kwargs.beta", 2.0, "[0, 1]"),
        ("policy_kwargs", {"v_min": 5.0, "v_max": 1.0}, "policy_kwargs.v_max", 1.0, "v_min (5.0)"),
        ("policy_kwargs", {"n_atoms": 1}, "policy_kwargs.n_atoms", 1, ">= 2"),
    ],
}
CASES = [
    pytest.param(algo, *bad, id=f"{algo}-{bad[0]}={bad[1]!r}") for algo, cases in BAD.items() for bad in cases
]


def python_error(algo: str, argument: str, value: Any) -> BadArgument:
    cls, make_env, _ = AGENTS[algo]
    with pytest.raises(BadArgument) as refused:
        cls(**{"policy": "CnnPolicy", "env": make_env(), **SMALL, argument: value})
    return refused.value


def text(value: Any) -> str:
    """``value`` as a -params pair's Python expression (a builtin class by its name)."""
    return value.__name__ if isinstance(value, type) else repr(value)


# arguments rl-zoo3 passes the constructor from its own options: train.py refuses them in -params
ZOO_OPTIONS = {"seed": "--seed", "verbose": "--verbose"}
# strings train.py reads as rl-zoo3 does: what it allows there instead (a fragment)
ZOO_FORMS = [("learning_rate", "fast", "rl-zoo3's 'lin_<initial value>'")]


@pytest.mark.parametrize("algo,argument,value,name,refused,allowed", CASES)
def test_bad_value_is_refused_alike_by_the_constructor_and_train_py(
    algo, argument, value, name, refused, allowed, tmp_path, capsys
):
    error = python_error(algo, argument, value)
    assert (error.name, error.value, error.where) == (name, refused, "")
    assert allowed in error.allowed, error.allowed
    assert "\n" not in str(error)
    argv = [*AGENTS[algo][2], "--algo", algo, "-f", str(tmp_path / "logs"), "-params"]
    argv += [f"{key}:{text(given)}" for key, given in {**SMALL, argument: value}.items()]
    status = train_cli.main(argv)
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1, err
    line = refusal_of(err)
    assert (line.name, line.where) == (error.name, "from -params")
    if argument in ZOO_OPTIONS:
        assert line.value == value and "left out" in line.allowed and ZOO_OPTIONS[argument] in line.allowed
        return
    assert line.value in (error.value, repr(error.value))  # a class is shown as its repr
    zoo_form = next((form for a, v, form in ZOO_FORMS if (a, v) == (argument, value)), None)
    assert line.allowed == error.allowed if zoo_form is None else zoo_form in line.allowed, line.allowed
    assert not (tmp_path / "logs").exists()


def test_an_unknown_argument_is_a_type_error_of_the_signature():
    """No ``**options``: a misspelt argument is Python's own TypeError, as for any SB3 algorithm."""
    with pytest.raises(TypeError, match="batchsize"):
        TD3ALIX("CnnPolicy", None, batchsize=8)
    with pytest.raises(TypeError, match="taus"):
        DQNALIX("CnnPolicy", None, taus=0.5)


SIGNATURE_NAMES = (
    "seed",
    "device",
    "verbose",
    "tensorboard_log",
    "precision",
    "compile",
    "regularizer",
    "lix_in_target",
    "replay_buffer_class",
    "replay_buffer_kwargs",
)


@pytest.mark.parametrize("cls", [TD3ALIX, DQNALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug, DER])
def test_every_argument_is_in_the_signature(cls):
    """help(), inspect.signature and an IDE show every argument with its default (issue 28)."""
    parameters = inspect.signature(cls.__init__).parameters
    assert all(name in parameters for name in SIGNATURE_NAMES), set(SIGNATURE_NAMES) - set(parameters)
    kinds = {p.kind for p in parameters.values()}
    assert inspect.Parameter.VAR_KEYWORD not in kinds and inspect.Parameter.VAR_POSITIONAL not in kinds
    defaults = {name: p.default for name, p in parameters.items() if name not in ("self", "env")}
    assert all(default is not inspect.Parameter.empty for default in defaults.values()), defaults
    assert (defaults["seed"], defaults["device"], defaults["verbose"]) == (None, "auto", 0)
    assert (defaults["precision"], defaults["compile"], defaults["lix_in_target"]) == ("float32", False, True)


@pytest.mark.parametrize(
    "cls,env_id", [(TD3ALIX, "Pendulum-v1"), (DrQV2, "Pendulum-v1"), (DQNALIX, "CartPole-v1")]
)
def test_a_state_observation_is_refused_first_as_not_an_image(cls, env_id):
    """TD3ALIX on Pendulum says that it needs images, and what it got (not a frame-stack message)."""
    env = gym.make(env_id)
    with pytest.raises(BadArgument) as refused:
        cls("CnnPolicy", env)
    error = refused.value
    assert (error.name, error.value) == ("env.observation_space", env.observation_space)
    assert "image" in error.allowed and "pixels" in error.allowed, error.allowed
    assert repr(env.observation_space) in str(error)


@pytest.mark.parametrize("algo", AGENTS)
def test_numpy_numbers_are_accepted(algo):
    cls, make_env, _ = AGENTS[algo]
    model = cls(
        "CnnPolicy",
        make_env(),
        buffer_size=np.int64(100),
        learning_starts=np.int64(10),
        batch_size=np.int32(8),
        gamma=np.float64(0.9),
        n_steps=np.int64(2),
        policy_kwargs={"hidden_dim": np.int64(16), "encoder_kwargs": {"lix_shift": np.float32(0.5)}},
        replay_buffer_kwargs={"min_episode_length": np.int64(10)},
    )
    assert (model.batch_size, model.buffer_size, model.n_steps) == (8, 100, 2)


@pytest.mark.parametrize("algo", AGENTS)
def test_a_numpy_seed_is_accepted(algo):
    cls, make_env, _ = AGENTS[algo]
    model = cls("CnnPolicy", make_env(), seed=np.int64(3), **SMALL)
    assert model.seed == 3


def test_numpy_bools_are_accepted():
    assert is_bool(np.bool_(True)) and is_bool(np.bool_(False))
    TD3ALIX(env=None, _init_setup_model=False, lix_in_target=np.bool_(False), channels_last=np.bool_(False))


def test_the_env_less_constructor_checks_and_builds_nothing():
    """What train.py runs as its check of the hyperparameters: the constructor with no env."""
    model = TD3ALIX(env=None, _init_setup_model=False, batch_size=8, policy_kwargs={"hidden_dim": 16})
    assert model.learning_starts == 2000 and not hasattr(model, "policy")
    with pytest.raises(BadArgument) as refused:
        DQNALIX(env=None, _init_setup_model=False, replay_buffer_kwargs={"alpha": -1})
    assert (refused.value.name, refused.value.value) == ("replay_buffer_kwargs.alpha", -1)


# ---------------------------------------------------------------- the buffers
SPACE = gym.spaces.Box(0, 255, (9, 4, 4), np.uint8)
ACTIONS = gym.spaces.Box(-1, 1, (2,), np.float32)
FRAMES, PRIORITIZED = FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer


@pytest.mark.parametrize(
    "cls,kwargs,name,value,allowed",
    [
        (FRAMES, dict(frame_stack=0), "frame_stack", 0, ">= 1"),
        (FRAMES, dict(frame_stack=1.5), "frame_stack", 1.5, "an int"),
        (FRAMES, dict(frame_stack=2), "frame_stack", 2, "a divisor of the observation's 9 channels"),
        (FRAMES, dict(n_steps=0), "n_steps", 0, ">= 1"),
        (FRAMES, dict(gamma=1.5), "gamma", 1.5, "[0, 1]"),
        (FRAMES, dict(n_envs=0), "n_envs", 0, ">= 1"),
        (FRAMES, dict(min_episode_length=0), "min_episode_length", 0, ">= 1"),
        (FRAMES, dict(tail_windows=1), "tail_windows", 1, "a bool"),
        (FRAMES, dict(handle_timeout_termination="yes"), "handle_timeout_termination", "yes", "a bool"),
        (FRAMES, dict(optimize_memory_usage=True), "optimize_memory_usage", True, "False"),
        (FRAMES, dict(buffer_size=6, n_envs=2), "buffer_size", 6, ">= 8"),
        (FRAMES, dict(buffer_size=0), "buffer_size", 0, ">= 1"),
        (PRIORITIZED, dict(alpha=-1.0), "alpha", -1.0, ">= 0"),
        (PRIORITIZED, dict(beta=2), "beta", 2, "[0, 1]"),
        (PRIORITIZED, dict(priority_eps=0), "priority_eps", 0, "> 0"),
        (PRIORITIZED, dict(n_steps=0), "n_steps", 0, ">= 1"),
    ],
)
def test_buffers_check_their_arguments(cls, kwargs, name, value, allowed):
    arguments = {"buffer_size": 100, "observation_space": SPACE, "action_space": ACTIONS, "device": "cpu"}
    with pytest.raises(BadArgument) as refused:
        cls(**{**arguments, **kwargs})
    error = refused.value
    assert (error.name, error.value) == (name, value)
    assert allowed in error.allowed, error.allowed


def test_a_buffer_refuses_an_observation_that_is_no_frame_stack():
    with pytest.raises(BadArgument) as refused:
        FRAMES(100, gym.spaces.Box(-1, 1, (3,), np.float32), ACTIONS, "cpu")
    assert refused.value.name == "observation_space" and "uint8" in refused.value.allowed


def test_buffer_kwargs_are_checked_without_a_buffer():
    """What an agent checks its ``replay_buffer_kwargs`` with (SB3 passes buffer_size itself)."""
    fixed = {"buffer_size": 100, "n_envs": 1, "optimize_memory_usage": False}
    check_kwargs({"alpha": 0.6, "n_steps": np.int64(3)}, PRIORITIZED, PRIORITIZED.check_options, "r", fixed)
    for kwargs, name, value, allowed in [
        ({"n_step": 3}, "replay_buffer_kwargs.n_step", 3, "did you mean n_steps"),
        ({"beta": -0.1}, "replay_buffer_kwargs.beta", -0.1, "[0, 1]"),  # the subclass's own check
        ({"gamma": 2.0}, "replay_buffer_kwargs.gamma", 2.0, "[0, 1]"),  # the base's, through **options
        ({"frame_stack": 200}, "replay_buffer_kwargs.buffer_size", 100, ">= 201"),  # with the fixed size
        ({"n_envs": 2}, "replay_buffer_kwargs.n_envs", 2, "a parameter of"),  # fixed: not the kwargs'
    ]:
        with pytest.raises(BadArgument) as refused:
            check_kwargs(kwargs, PRIORITIZED, PRIORITIZED.check_options, "replay_buffer_kwargs", fixed)
        error = refused.value
        assert (error.name, error.value) == (name, value), error
        assert allowed in error.allowed, error.allowed
    buffer = FRAMES(np.int64(100), SPACE, ACTIONS, "cpu", frame_stack=np.int64(3))
    assert buffer.buffer_size == 100


def test_memory_needed_is_what_the_frames_take():
    """train.py refuses a replay whose frames do not fit by this count, before building it."""
    buffer = FRAMES(100, SPACE, ACTIONS, "cpu", frame_stack=3, n_envs=2, min_episode_length=10)
    assert FRAMES.memory_needed(100, (3, 4, 4), n_envs=2, min_episode_length=10) == buffer.frames.nbytes
    assert FRAMES.memory_needed(100, (3, 4, 4), n_envs=2, min_episode_length=10) < buffer.nbytes


# ---------------------------------------------------------------- the envs
@pytest.mark.parametrize(
    "make,name,value,allowed",
    [
        (lambda: PixelReachEnv(image_size=4), "image_size", 4, ">= 8"),
        (lambda: PixelReachEnv(frame_stack=2.5), "frame_stack", 2.5, "an int"),
        (lambda: PixelReachEnv(episode_length=0), "episode_length", 0, ">= 1"),
        (lambda: PixelReachEnv(grayscale="yes"), "grayscale", "yes", "a bool"),
        (lambda: PixelReachEnv(render_mode="human"), "render_mode", "human", "'rgb_array'"),
        (lambda: DMCPixelEnv("cheetah", "run", action_repeat=0), "action_repeat", 0, ">= 1"),
        (lambda: DMCPixelEnv("cheetah", "run", image_size=8.5), "image_size", 8.5, "an int"),
        (lambda: DMCPixelEnv("cheetah", "run", time_limit=0.0), "time_limit", 0.0, "> 0"),
        (lambda: DMCPixelEnv("cheetah", "run", fast_render=1), "fast_render", 1, "a bool"),
        (lambda: make_atari100k("Pong", noop_max=-1), "noop_max", -1, ">= 0"),
        (lambda: make_atari100k("Pong", screen_size=2.5), "screen_size", 2.5, "an int"),
        (lambda: make_atari100k("Pong", repeat_action_probability=1.5), "repeat_action_probability", 1.5, "[0, 1]"),
        (lambda: make_atari100k("Pongg"), "game", "Pongg", "Pong"),
    ],
)  # fmt: skip
def test_envs_check_their_arguments(make, name, value, allowed):
    with pytest.raises(BadArgument) as refused:
        make()
    error = refused.value
    assert (error.name, error.value) == (name, value)
    assert allowed in error.allowed, error.allowed


@pytest.mark.parametrize(
    "check,kwargs,name,value,allowed",
    [
        (PixelReachEnv.check_options, {"image_size": 4}, "image_size", 4, ">= 8"),
        (PixelReachEnv.check_options, {"random_goal": None}, "random_goal", None, "a bool"),
        (DMCPixelEnv.check_options, {"frame_stack": 0}, "frame_stack", 0, ">= 1"),
        (DMCPixelEnv.check_options, {"camera_id": 1.5}, "camera_id", 1.5, "a camera index or name"),
        (check_atari100k_options, {"frame_skip": 0}, "frame_skip", 0, ">= 1"),
        (check_atari100k_options, {"clip_rewards": "no"}, "clip_rewards", "no", "a bool"),
        (check_atari100k_options, {"render_mode": "video"}, "render_mode", "video", "'human'"),
    ],
)
def test_an_envs_check_options_run_alone(check, kwargs, name, value, allowed):
    """Each env's ``check_options`` is its constructor's checks, callable on given values (the defaults
    filled in by :func:`check_kwargs`, as a front end does) without building anything."""
    owner = {
        PixelReachEnv.check_options: PixelReachEnv,
        DMCPixelEnv.check_options: DMCPixelEnv,
        check_atari100k_options: make_atari100k,
    }[check]
    check_kwargs({}, owner, check, "env_kwargs")  # the defaults pass
    with pytest.raises(BadArgument) as refused:
        check_kwargs(kwargs, owner, check, "env_kwargs")
    error = refused.value
    assert (error.name, error.value) == (f"env_kwargs.{name}", value)
    assert allowed in error.allowed, error.allowed
    assert make_atari100k.check_options is check_atari100k_options


def test_env_kwargs_are_checked_by_the_env_without_building_it(monkeypatch):
    """train.py's --env-kwargs go to the env's own checks (names against the id there); nothing is built."""
    made = []
    monkeypatch.setattr(gym, "make", lambda *args, **kwargs: made.append(args))
    check_env_kwargs("pixel-reach", {"image_size": np.int64(16), "max_episode_steps": 20})
    check_env_kwargs("dmc-cheetah-run", {"image_size": 64, "fast_render": True})
    check_env_kwargs("atari100k-pong", {"repeat_action_probability": 0.25})
    for args, name, value, allowed, where in [
        (("pixel-reach", {"image_size": 4}, "from y"), "env_kwargs.image_size", 4, ">= 8", "from y"),
        (("pixel-reach", {"max_episode_steps": 0}), "env_kwargs.max_episode_steps", 0, ">= 1", ""),
        (("pixel-reach", {"disable_env_checker": 1}), "env_kwargs.disable_env_checker", 1, "a bool", ""),
        (("pixel-reach", {"discrete": True}), "env_kwargs.discrete", True, "set by the env id pixel-reach", ""),
        (("pixel-reach", {"foo": 1}), "env_kwargs.foo", 1, "image_size", ""),
        (("pixel-reach", {"imagesize": 16}), "env_kwargs.imagesize", 16, "did you mean image_size", ""),
        (("pixel-reach", [1]), "env_kwargs", [1], "a dict", ""),
        (("atari100k-pong", {"noop_max": -1}, "", "eval_env_kwargs"), "eval_env_kwargs.noop_max", -1, ">= 0", ""),
        (("atari100k-pong", {"game": "Breakout"}), "env_kwargs.game", "Breakout", "set by the env id", ""),
        (("dmc-cheetah-run", {"image_size": "84"}), "env_kwargs.image_size", "84", "an int", ""),
    ]:  # fmt: skip
        with pytest.raises(BadArgument) as refused:
            check_env_kwargs(*args)
        error = refused.value
        assert (error.name, error.value, error.where) == (name, value, where), error
        assert allowed in error.allowed, error.allowed
    assert made == []


# ---------------------------------------------------------------- the checks themselves
def test_a_refusal_has_its_fields_and_one_line():
    error = BadArgument("batch_size", 0, "an int >= 1")
    assert isinstance(error, ValueError)
    assert (error.name, error.value, error.allowed, error.where) == ("batch_size", 0, "an int >= 1", "")
    assert str(error) == "batch_size = 0: must be an int >= 1"
    placed = BadArgument("preset", "atrai", "one of 'paper'", "from -params")
    assert str(placed) == "preset = 'atrai' (from -params): must be one of 'paper'"
    assert refusal_of(str(placed), None) == refusal_of(f"train.py: error: {placed}")
    assert refusal_of(str(placed), None).value == "atrai"


def test_require_refuses_unless_ok():
    require(True, "x", 0, "anything")
    with pytest.raises(BadArgument) as refused:
        require(False, "x", [1, 2], "a tuple")
    assert (refused.value.name, refused.value.value, refused.value.allowed) == ("x", [1, 2], "a tuple")


def test_within_and_set_in_make_new_refusals():
    error = BadArgument("preset", "atrai", "one of 'paper'")
    inner = error.within("encoder_kwargs").within("policy_kwargs")
    assert (inner.name, inner.value, inner.allowed) == (
        "policy_kwargs.encoder_kwargs.preset",
        "atrai",
        "one of 'paper'",
    )
    assert error.name == "preset"  # unchanged
    placed = inner.set_in("from -params")
    assert (placed.name, placed.where) == (inner.name, "from -params") and inner.where == ""
    assert placed.set_in("from the config").where == "from -params"  # the first where is kept
    assert placed.within("a").where == "from -params"


def test_nested_prefixes_the_refusals_raised_inside():
    with pytest.raises(BadArgument) as refused, nested("policy_kwargs"), nested("encoder_kwargs"):
        require(False, "arch", "x", "one of 'drqv2'")
    assert refused.value.name == "policy_kwargs.encoder_kwargs.arch"
    assert refused.value.__cause__ is None and refused.value.__suppress_context__
    with pytest.raises(KeyError), nested("p"):  # other errors pass through as they are
        raise KeyError("k")
    with nested("p"):
        pass


def test_the_predicates_take_numpys_numbers_and_no_bools_for_numbers():
    assert is_int(3) and is_int(np.int64(3)) and is_int(np.uint8(3))
    assert not is_int(True) and not is_int(np.bool_(True)) and not is_int(3.0) and not is_int("3")
    assert is_number(3) and is_number(2.5) and is_number(np.float32(2.5)) and is_number(np.int64(2))
    assert (
        not is_number(True)
        and not is_number(np.bool_(False))
        and not is_number("2.5")
        and not is_number(None)
    )
    assert is_bool(True) and is_bool(False) and not is_bool(1) and not is_bool("True") and not is_bool(None)
    assert MAX_SEED == 2**32 - 1


class Settings:
    """A class with written-out checks, as the package's are."""

    def __init__(
        self, observation_space=None, size: int = 1, mode: str = "a", fixed_rate: float = 0.5
    ) -> None:
        self.check_options(size, mode, fixed_rate)

    @staticmethod
    def check_options(size: int, mode: str, fixed_rate: float) -> None:
        require(is_int(size) and size >= 1, "size", size, "an int >= 1")
        require(mode in ("a", "b"), "mode", mode, "'a' or 'b'")
        require(fixed_rate < size, "fixed_rate", fixed_rate, f"< size = {size}")


class Extended(Settings):
    """A subclass whose check adds its own and passes the rest on to the base's (``**options``), as the
    prioritised replay buffer's does; its constructor lists every argument."""

    def __init__(
        self, observation_space=None, level: int = 0, size: int = 1, mode: str = "a", fixed_rate: float = 0.5
    ) -> None:
        self.check_options(level, size=size, mode=mode, fixed_rate=fixed_rate)

    @classmethod
    def check_options(cls, level: int, **options) -> None:
        require(is_int(level) and level >= 0, "level", level, "an int >= 0")
        Settings.check_options(**options)


def test_check_kwargs_refuses_unknown_names_and_suggests_close_ones():
    check_kwargs({"size": 2, "mode": "b"}, Settings, Settings.check_options, "settings")
    with pytest.raises(BadArgument) as refused:
        check_kwargs({"sise": 3}, Settings, Settings.check_options, "settings")
    error = refused.value
    assert (error.name, error.value) == ("settings.sise", 3)
    assert "did you mean size" in error.allowed and "Settings" in error.allowed
    with pytest.raises(BadArgument) as refused:  # nothing close: every name is listed
        check_kwargs({"zzz": 3}, Settings, None, "settings")
    assert all(name in refused.value.allowed for name in ("size", "mode", "fixed_rate"))
    with pytest.raises(BadArgument) as refused:  # a builder's argument is not the kwargs'
        check_kwargs({"observation_space": None}, Settings, None, "settings")
    assert refused.value.name == "settings.observation_space"
    with pytest.raises(BadArgument) as refused:
        check_kwargs("size=2", Settings, None, "settings")
    assert (refused.value.name, refused.value.value, refused.value.allowed) == (
        "settings",
        "size=2",
        "a dict of keyword arguments",
    )


def test_check_kwargs_checks_values_with_the_defaults_and_the_fixed_names():
    check_kwargs({}, Settings, Settings.check_options, "s")  # the defaults are checked, and pass
    with pytest.raises(BadArgument) as refused:
        check_kwargs({"mode": "c"}, Settings, Settings.check_options, "s")
    assert (refused.value.name, refused.value.value) == ("s.mode", "c")
    # fixed: set by the caller, checked with its value, not given in the kwargs
    with pytest.raises(BadArgument) as refused:
        check_kwargs({"size": 1}, Settings, Settings.check_options, "s", fixed={"fixed_rate": 3.0})
    assert (refused.value.name, refused.value.value, refused.value.allowed) == (
        "s.fixed_rate",
        3.0,
        "< size = 1",
    )
    check_kwargs({"size": 4}, Settings, Settings.check_options, "s", fixed={"fixed_rate": 3.0})
    with pytest.raises(BadArgument) as refused:
        check_kwargs({"fixed_rate": 0.1}, Settings, Settings.check_options, "s", fixed={"fixed_rate": 0.2})
    assert refused.value.name == "s.fixed_rate" and "a parameter of Settings" in refused.value.allowed
    # names only: values are not looked at
    check_kwargs({"size": "many"}, Settings, None, "s")


def test_check_kwargs_passes_every_value_to_a_check_that_takes_the_rest():
    check_kwargs({"level": 1, "size": 2}, Extended, Extended.check_options, "e")
    for kwargs, name in [({"level": -1}, "e.level"), ({"size": 0}, "e.size"), ({"mode": "z"}, "e.mode")]:
        with pytest.raises(BadArgument) as refused:
            check_kwargs(kwargs, Extended, Extended.check_options, "e")
        assert refused.value.name == name
    with pytest.raises(BadArgument) as refused:  # the names are the constructor's own
        check_kwargs({"sizes": 2}, Extended, Extended.check_options, "e")
    assert refused.value.name == "e.sizes"
