"""Every hyperparameter is checked by the class that defines it (issue 21): a bad value is refused by the
agent's constructor from Python, in one line naming the parameter, before anything is built; train.py
refuses the same value with the same line (plus where it was set) and exit 2. The buffers, the envs and
the Atari factory check their own arguments the same way."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix.arguments import AT_LEAST_1, Bounds, CheckedArguments, allowed, checks_arguments
from sb3_alix.buffers import FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer
from sb3_alix.dqn_alix import DQNALIX
from sb3_alix.envs.atari import make_atari100k
from sb3_alix.envs.dmc import DMCPixelEnv
from sb3_alix.envs.fixtures import PixelReachEnv
from sb3_alix.runs.validation import check_env_kwargs
from sb3_alix.td3_alix import TD3ALIX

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
# (argument, bad value, the parameter the message names)
BOTH = [
    ("batch_size", 0, "batch_size = 0"),
    ("batch_size", -1, "batch_size = -1"),
    ("batch_size", 2.5, "batch_size = 2.5"),
    ("batch_size", 200, "batch_size = 200"),  # > buffer_size 100
    ("buffer_size", 0, "buffer_size = 0"),
    ("learning_starts", -5, "learning_starts = -5"),
    ("learning_rate", 0.0, "learning_rate = 0.0"),
    ("train_freq", 0, "train_freq = 0"),
    ("train_freq", (2, "epoch"), "train_freq = (2, 'epoch')"),
    ("gradient_steps", -2, "gradient_steps = -2"),
    ("gradient_steps", 0, "gradient_steps = 0"),
    ("n_steps", 0, "n_steps = 0"),
    ("gamma", 1.5, "gamma = 1.5"),
    ("stats_window_size", 0, "stats_window_size = 0"),
    ("precision", "fp16", "precision = 'fp16'"),
    ("policy_kwargs", {"hidden_dim": 0}, "policy_kwargs.hidden_dim = 0"),
    (
        "policy_kwargs",
        {"encoder_kwargs": {"features_dim": 0}},
        "policy_kwargs.encoder_kwargs.features_dim = 0",
    ),
    (
        "policy_kwargs",
        {"encoder_kwargs": {"preset": "atrai"}},
        "policy_kwargs.encoder_kwargs.preset = 'atrai'",
    ),
    ("replay_buffer_kwargs", {"min_episode_length": 0}, "replay_buffer_kwargs.min_episode_length = 0"),
    ("replay_buffer_kwargs", {"tail_windows": 3}, "replay_buffer_kwargs.tail_windows = 3"),
]
BAD = {
    "td3_alix": [
        *BOTH,
        ("tau", 2.0, "tau = 2.0"),
        ("tau", 0, "tau = 0"),
        ("std_schedule", "bogus", "std_schedule = 'bogus'"),
        ("std_clip", 0.0, "std_clip = 0.0"),
        ("nd_log_every", 0, "nd_log_every = 0"),
        ("policy_kwargs", {"q_heads": "x"}, "policy_kwargs.q_heads = 'x'"),
    ],
    "dqn_alix": [
        *BOTH,
        ("per_beta0", 2, "per_beta0 = 2"),
        ("per_alpha", -1.0, "per_alpha = -1.0"),
        ("target_update_interval", 0, "target_update_interval = 0"),
        ("exploration_final_eps", 1.5, "exploration_final_eps = 1.5"),
        ("max_grad_norm", 0.0, "max_grad_norm = 0.0"),
        ("adam_eps", 0.0, "adam_eps = 0.0"),
        ("replay_buffer_kwargs", {"alpha": -1}, "replay_buffer_kwargs.alpha = -1"),
        ("policy_kwargs", {"v_min": 5.0, "v_max": 1.0}, "policy_kwargs.v_min = 5.0"),
    ],
}
CASES = [(algo, name, value, named) for algo, cases in BAD.items() for name, value, named in cases]


def python_error(algo: str, name: str, value: Any) -> str:
    cls, make_env, _ = AGENTS[algo]
    with pytest.raises(ValueError) as error:
        cls("CnnPolicy", make_env(), **{**SMALL, name: value})
    return str(error.value)


@pytest.mark.parametrize("algo,name,value,named", CASES, ids=[f"{a}-{n}={v!r}" for a, n, v, _ in CASES])
def test_bad_value_is_refused_alike_by_the_constructor_and_train_py(
    algo, name, value, named, tmp_path, capsys
):
    message = python_error(algo, name, value)
    assert "\n" not in message and message.startswith(named), message
    argv = [*AGENTS[algo][2], "--algo", algo, "-f", str(tmp_path / "logs"), "-params"]
    argv += [f"{key}:{given!r}" for key, given in {**SMALL, name: value}.items()]
    status = train_cli.main(argv)
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("train.py: error: "), err
    assert err.removeprefix("train.py: error: ").strip().replace(" (from -params)", "") == message
    assert " (from -params)" in err
    assert not (tmp_path / "logs").exists()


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
        policy_kwargs={"hidden_dim": np.int64(16)},
    )
    assert (model.batch_size, model.buffer_size) == (8, 100)


# ---------------------------------------------------------------- the buffers
SPACE = gym.spaces.Box(0, 255, (9, 4, 4), np.uint8)
ACTIONS = gym.spaces.Box(-1, 1, (2,), np.float32)


@pytest.mark.parametrize(
    "cls,kwargs,message",
    [
        (FrameStackNStepReplayBuffer, dict(frame_stack=0), "frame_stack = 0: must be >= 1 (an int)"),
        (FrameStackNStepReplayBuffer, dict(frame_stack=1.5), "frame_stack = 1.5: must be an int >= 1"),
        (FrameStackNStepReplayBuffer, dict(n_steps=0), "n_steps = 0: must be >= 1 (an int)"),
        (FrameStackNStepReplayBuffer, dict(gamma=1.5), "gamma = 1.5: must be in [0, 1] (a number)"),
        (FrameStackNStepReplayBuffer, dict(n_envs=0), "n_envs = 0: must be >= 1 (an int)"),
        (FrameStackNStepReplayBuffer, dict(min_episode_length=0), "min_episode_length = 0: must be >= 1"),
        (FrameStackNStepReplayBuffer, dict(tail_windows=1), "tail_windows = 1: must be a bool (True/False)"),
        (
            FrameStackNStepReplayBuffer,
            dict(optimize_memory_usage=True),
            "optimize_memory_usage = True: must be False",
        ),
        (
            FrameStackNStepReplayBuffer,
            dict(buffer_size=6, n_envs=2),
            "buffer_size = 6: gives 3 slots per env for n_envs = 2; must be >= 8",
        ),
        (PrioritizedFrameStackNStepReplayBuffer, dict(alpha=-1.0), "alpha = -1.0: must be >= 0 (a number)"),
        (PrioritizedFrameStackNStepReplayBuffer, dict(beta=2), "beta = 2: must be in [0, 1] (a number)"),
        (PrioritizedFrameStackNStepReplayBuffer, dict(priority_eps=0), "priority_eps = 0: must be > 0"),
        (PrioritizedFrameStackNStepReplayBuffer, dict(n_steps=0), "n_steps = 0: must be >= 1 (an int)"),
    ],
)
def test_buffers_check_their_arguments(cls, kwargs, message):
    arguments = {"buffer_size": 100, "observation_space": SPACE, "action_space": ACTIONS, "device": "cpu"}
    with pytest.raises(ValueError) as error:
        cls(**{**arguments, **kwargs})
    assert str(error.value).startswith(message), error.value


def test_buffer_kwargs_are_checked_without_a_buffer():
    """What an agent checks its ``replay_buffer_kwargs`` with (SB3 passes buffer_size itself)."""
    PrioritizedFrameStackNStepReplayBuffer.check_arguments({"alpha": 0.6, "n_steps": np.int64(3)})
    with pytest.raises(
        ValueError, match=r"^unknown replay_buffer_kwargs.'n_step' for Prior.* \(x\); did you"
    ):
        PrioritizedFrameStackNStepReplayBuffer.check_arguments({"n_step": 3}, " (x)", "replay_buffer_kwargs.")
    buffer = FrameStackNStepReplayBuffer(np.int64(100), SPACE, ACTIONS, "cpu", frame_stack=np.int64(3))
    assert buffer.buffer_size == 100


# ---------------------------------------------------------------- the envs
@pytest.mark.parametrize(
    "make,message",
    [
        (lambda: PixelReachEnv(image_size=4), "image_size = 4: must be >= 8 (an int)"),
        (lambda: PixelReachEnv(frame_stack=2.5), "frame_stack = 2.5: must be an int >= 1"),
        (lambda: PixelReachEnv(episode_length=0), "episode_length = 0: must be >= 1 (an int)"),
        (
            lambda: PixelReachEnv(render_mode="human"),
            "render_mode = 'human': must be one of 'rgb_array' or None",
        ),
        (lambda: DMCPixelEnv("cheetah", "run", action_repeat=0), "action_repeat = 0: must be >= 1 (an int)"),
        (lambda: DMCPixelEnv("cheetah", "run", time_limit=0.0), "time_limit = 0.0: must be > 0"),
        (lambda: make_atari100k("Pong", noop_max=-1), "noop_max = -1: must be >= 0 (an int)"),
        (lambda: make_atari100k("Pong", screen_size=2.5), "screen_size = 2.5: must be an int >= 1"),
        (lambda: make_atari100k("Pong", repeat_action_probability=1.5), "repeat_action_probability = 1.5"),
    ],
)
def test_envs_check_their_arguments(make, message):
    with pytest.raises(ValueError) as error:
        make()
    assert str(error.value).startswith(message), error.value


def test_env_kwargs_are_checked_by_the_env_without_building_it():
    """train.py's --env-kwargs go to the env's own checks (names against the id there)."""
    check_env_kwargs("pixel-reach", {"image_size": np.int64(16), "max_episode_steps": 20})
    with pytest.raises(ValueError, match=r"^env_kwargs.image_size = 4 \(y\): must be >= 8"):
        check_env_kwargs("pixel-reach", {"image_size": 4}, " (y)")
    with pytest.raises(ValueError, match=r"^env_kwargs.max_episode_steps = 0: must be >= 1"):
        check_env_kwargs("pixel-reach", {"max_episode_steps": 0})
    with pytest.raises(ValueError, match=r"^eval_env_kwargs.noop_max = -1: must be >= 0"):
        check_env_kwargs("atari100k-pong", {"noop_max": -1}, option="eval_env_kwargs")


# ---------------------------------------------------------------- the checks themselves
class Settings(CheckedArguments):
    argument_ranges = {"size": AT_LEAST_1, "every": Bounds(1, also=(-1,), note="none")}
    argument_choices = {"unit": ("step", "episode"), "mode": ("a", "b")}

    def __init__(self, size: int = 1, every: int | tuple[int, str] = 1, mode: str | None = None) -> None:
        self.check_arguments(self.given(locals()))


def test_where_is_one_text_or_one_per_argument():
    with pytest.raises(ValueError, match=r"^size = 0 \(from the config\): must be >= 1 \(an int\)$"):
        Settings.check_arguments({"size": 0}, " (from the config)")
    where = {"size": " (from -params)", "mode": " (from the config)"}
    with pytest.raises(
        ValueError, match=r"^mode = 'c' \(from the config\): must be one of 'a', 'b' or None$"
    ):
        Settings.check_arguments({"size": 2, "mode": "c"}, where)
    with pytest.raises(ValueError, match=r"^unknown argument 'sise' for Settings; did you mean size\?$"):
        Settings.check_arguments({"sise": 3})


def test_a_tuple_argument_has_its_number_and_its_string_checked():
    class Frequency(Settings):
        argument_choices = {"every": ("step", "episode")}

    Frequency(every=(2, "episode"))
    Frequency(every=-1)
    with pytest.raises(
        ValueError, match=r"^every = \(2, 'epoch'\): must be an int >= 1, or -1 \(none\) or a tuple"
    ):
        Frequency(every=(2, "epoch"))
    with pytest.raises(ValueError, match=r"^every = \(0, 'step'\): must be >= 1, or -1 \(none\)"):
        Frequency(every=(0, "step"))
    text = allowed(int | tuple[int, str], AT_LEAST_1, ("step", "episode"))
    assert text == "an int >= 1 or a tuple (an int >= 1, one of 'step', 'episode')"


def test_a_checked_function_checks_before_it_runs():
    calls = []

    @checks_arguments(ranges={"n": AT_LEAST_1}, choices={"kind": ("x", "y")})
    def build(n: int, kind: str = "x") -> int:
        calls.append(n)
        return n

    assert build(np.int64(2)) == 2 and build.__name__ == "build"
    with pytest.raises(ValueError, match=r"^n = 0: must be >= 1 \(an int\)$"):
        build(0)
    with pytest.raises(ValueError, match=r"^f.kind = 'z' \(w\): must be one of 'x', 'y'$"):
        build.check_arguments({"kind": "z"}, " (w)", "f.")
    assert calls == [2]
