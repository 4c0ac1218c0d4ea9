"""The sb3_alix pixel environments: ids, DMC conventions (stack, repeat, seeding, truncation), fixtures."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sb3_alix.envs as envs
from sb3_alix.envs import (
    DMC_TASKS,
    EASY_TASKS,
    FIXTURE_TASKS,
    PAPER_HARD_TASKS,
    PAPER_MEDIUM_TASKS,
    check_env_id,
    make_env,
)

SMALL = {"image_size": 32, "fast_render": True}  # cheap frames where the pixels themselves don't matter


@pytest.fixture
def make():
    """``make(env_id, **kwargs)``: :func:`make_env`, every env closed after the test (its renderer freed:
    a process that leaves many DMC renderers open can run out of EGL contexts)."""
    made = []

    def _make(env_id: str, **kwargs):
        made.append(make_env(env_id, **kwargs))
        return made[-1]

    yield _make
    for env in made:
        env.close()


@pytest.fixture
def raw_suite_env():
    """``raw_suite_env(domain, task, seed)``: a plain dm_control suite env, its physics freed after the test."""
    from dm_control import suite

    made = []

    def _load(domain: str, task: str, seed: int):
        made.append(suite.load(domain, task, task_kwargs={"random": seed}))
        return made[-1]

    yield _load
    for env in made:
        env.physics.free()


def wrappers(env: gym.Env) -> list[str]:
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    return names


# --- ids ---------------------------------------------------------------------------------------


def test_paper_groupings_are_registered_dmc_ids():
    assert len(PAPER_MEDIUM_TASKS) == 12 and len(PAPER_HARD_TASKS) == 3 and len(EASY_TASKS) == 9
    for env_id in PAPER_MEDIUM_TASKS + PAPER_HARD_TASKS + EASY_TASKS:
        assert env_id in DMC_TASKS and env_id in gym.registry, env_id
    for env_id in (
        "dmc-cheetah-run",
        "dmc-finger-turn-easy",
        "dmc-cartpole-swingup-sparse",
        "dmc-walker-run",
    ):
        assert env_id in PAPER_MEDIUM_TASKS
    assert "dmc-ball-in-cup-catch" in EASY_TASKS and "dmc-humanoid-run" in PAPER_HARD_TASKS


def test_every_suite_task_is_registered():
    from dm_control import suite

    assert envs.DMC_SUITE_TASKS == tuple(suite.ALL_TASKS)
    expected = [f"dmc-{d}-{t}".replace("_", "-") for d, t in suite.ALL_TASKS] + ["dmc-reach-duplo"]
    assert DMC_TASKS == expected and len(set(DMC_TASKS)) == len(DMC_TASKS)
    for env_id in DMC_TASKS + FIXTURE_TASKS:
        assert env_id in gym.registry, env_id
        assert gym.spec(env_id).max_episode_steps is None  # no TimeLimit wrapper: the env truncates


def test_registration_is_idempotent():
    # that registering imports no simulator: tests/test_package.py (a fresh ``import sb3_alix``)
    before = {env_id: gym.spec(env_id) for env_id in DMC_TASKS + FIXTURE_TASKS}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        envs.register_envs()
    assert {env_id: gym.spec(env_id) for env_id in before} == before


def test_unknown_id_lists_close_matches():
    assert check_env_id("dmc-cheetah-run") == "dmc-cheetah-run"
    with pytest.raises(ValueError, match="dmc-cheetah-run") as excinfo:
        check_env_id("dmc-cheetah-runn")
    assert "dmc-cheetah-runn" in str(excinfo.value)
    with pytest.raises(ValueError, match="dmc-finger-turn-easy"):
        make_env("dmc-finger-turn_easy")
    with pytest.raises(ValueError, match="DMC ids look like.*Atari 100k ids like .atari100k-pong."):
        make_env("no-such-thing-at-all-xyz")


# --- DMC ---------------------------------------------------------------------------------------


def test_cheetah_stack_repeat_and_state_match_raw_dm_control(make, raw_suite_env):
    env = make("dmc-cheetah-run")
    assert wrappers(env) == ["OrderEnforcing", "PassiveEnvChecker"]
    assert env.observation_space == gym.spaces.Box(0, 255, (9, 84, 84), np.uint8)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
    raw = raw_suite_env("cheetah", "run", seed=3)
    raw_step = raw.reset()

    obs, info = env.reset(seed=3)
    assert obs.dtype == np.uint8 and obs.shape == (9, 84, 84)
    assert np.array_equal(obs[0:3], obs[3:6]) and np.array_equal(obs[3:6], obs[6:9])  # first frame repeated
    raw_frame = raw.physics.render(84, 84, camera_id=0).transpose(2, 0, 1)
    assert np.array_equal(obs[-3:], raw_frame)
    state = np.concatenate([raw_step.observation["position"], raw_step.observation["velocity"]])
    np.testing.assert_allclose(info["state"], state.astype(np.float32))
    assert info["state"].dtype == np.float32

    actions = np.random.default_rng(0).uniform(-1, 1, (10, 6)).astype(np.float32)
    total, raw_total = 0.0, 0.0
    for action in actions:
        previous = obs
        obs, reward, terminated, truncated, info = env.step(action)
        raw_rewards = [raw.step(action).reward for _ in range(2)]
        assert reward == pytest.approx(sum(raw_rewards), abs=1e-12)
        total, raw_total = total + reward, raw_total + sum(raw_rewards)
        assert not terminated and not truncated and info["discount"] == 1.0
        assert np.array_equal(obs[:6], previous[3:])  # the stack shifts: newest frame last
    assert total == pytest.approx(raw_total)
    assert np.array_equal(obs[-3:], raw.physics.render(84, 84, camera_id=0).transpose(2, 0, 1))
    assert np.array_equal(env.render(), obs[-3:].transpose(1, 2, 0))
    env.close()
    env.close()


def test_actions_rescaled_to_dm_control_bounds(make):
    env = make("dmc-quadruped-run", **SMALL)
    spec = env.unwrapped.dm_env.action_spec()
    assert spec.maximum.max() > 1.0  # quadruped's bounds are not [-1, 1]
    env.reset(seed=0)
    action = np.linspace(-1, 1, spec.shape[0]).astype(np.float32)
    env.step(action)
    expected = spec.minimum + (action.astype(np.float64) + 1) / 2 * (spec.maximum - spec.minimum)
    np.testing.assert_allclose(env.unwrapped.dm_env.physics.data.ctrl, expected, rtol=1e-6)
    env.step(np.full(spec.shape, 5.0, np.float32))  # out-of-range actions are clipped
    np.testing.assert_allclose(env.unwrapped.dm_env.physics.data.ctrl, spec.maximum)


def test_truncation_comes_from_dm_control_time_limit(make):
    env = make("dmc-cheetah-run", image_size=16, fast_render=True)
    assert env.unwrapped.max_episode_steps == env.spec.max_episode_steps == 500
    assert "TimeLimit" not in wrappers(env)
    env.reset(seed=0)
    action = np.zeros(6, np.float32)
    for t in range(1, 501):
        _, _, terminated, truncated, info = env.step(action)
        assert not terminated and truncated == (t == 500), t
    assert info["discount"] == 1.0
    with pytest.raises(RuntimeError, match="reset"):
        env.step(action)
    env.reset()
    assert not any(env.step(action)[2:4])

    short = make("dmc-walker-run", time_limit=0.25, action_repeat=4, **SMALL)
    assert short.spec.max_episode_steps == 3  # 10 control steps of 0.025 s, 4 per agent step
    short.reset(seed=0)
    ends = [short.step(np.zeros(6, np.float32))[3] for _ in range(3)]
    assert ends == [False, False, True]
    assert make("dmc-lqr-lqr-2-1", **SMALL).spec.max_episode_steps is None


def test_seeding_gives_identical_episodes(make):
    env_a, env_b = make("dmc-cartpole-swingup", **SMALL), make("dmc-cartpole-swingup", **SMALL)
    obs_a, info_a = env_a.reset(seed=7)
    obs_b, info_b = env_b.reset(seed=7)
    assert np.array_equal(obs_a, obs_b) and np.array_equal(info_a["state"], info_b["state"])
    step_a = env_a.step(np.ones(1, np.float32))
    step_b = env_b.step(np.ones(1, np.float32))
    assert np.array_equal(step_a[0], step_b[0]) and step_a[1] == step_b[1]
    again, info_again = env_a.reset(seed=7)  # re-seeding a used env restarts the same episode
    assert np.array_equal(again, obs_a) and np.array_equal(info_again["state"], info_a["state"])
    _, info_next = env_a.reset()  # no seed: the task's RNG keeps going
    _, info_other = env_b.reset(seed=8)
    assert not np.array_equal(info_next["state"], info_a["state"])
    assert not np.array_equal(info_other["state"], info_a["state"])


def test_quadruped_uses_camera_2(make, raw_suite_env):
    env = make("dmc-quadruped-run")
    assert env.unwrapped.camera_id == 2
    obs, _ = env.reset(seed=1)
    raw = raw_suite_env("quadruped", "run", seed=1)
    raw.reset()
    assert np.array_equal(obs[-3:], raw.physics.render(84, 84, camera_id=2).transpose(2, 0, 1))
    assert not np.array_equal(obs[-3:], raw.physics.render(84, 84, camera_id=0).transpose(2, 0, 1))
    assert make("dmc-cheetah-run", **SMALL).unwrapped.camera_id == 0


def test_fast_render_is_close_to_normal_render(make):
    normal, fast = make("dmc-cheetah-run"), make("dmc-cheetah-run", fast_render=True)
    obs_n, _ = normal.reset(seed=0)
    obs_f, _ = fast.reset(seed=0)
    action = np.full(6, 0.5, np.float32)
    for _ in range(5):
        obs_n, obs_f = normal.step(action)[0], fast.step(action)[0]
    diff = np.abs(obs_n.astype(np.int16) - obs_f.astype(np.int16))
    assert 0 < diff.mean() < 3.0  # the flags change the image (no shadows), but barely


def test_reach_duplo_matches_manipulation_load_and_truncates(make, request):
    from dm_control import manipulation

    env = make("dmc-reach-duplo")
    assert env.spec.max_episode_steps == 125 and env.unwrapped.camera_id == "front_close"
    assert env.observation_space.shape == (9, 84, 84) and env.action_space.shape == (9,)
    assert "front_close" not in env.unwrapped.state_keys  # we render that camera ourselves, once
    reference = manipulation.load("reach_duplo_vision", seed=4)
    request.addfinalizer(reference.physics.free)
    time_step = reference.reset()
    obs, info = env.reset(seed=4)
    assert np.array_equal(obs[-3:], time_step.observation["front_close"][0].transpose(2, 0, 1))
    assert np.array_equal(obs[:3], obs[-3:]) and info["state"].dtype == np.float32
    spec = reference.action_spec()
    for action in np.random.default_rng(0).uniform(-1, 1, (2, 9)).astype(np.float32):
        obs, reward, *_ = env.step(action)
        dm_action = spec.minimum + (action.astype(np.float64) + 1) / 2 * (spec.maximum - spec.minimum)
        time_steps = [reference.step(dm_action) for _ in range(2)]
        assert reward == pytest.approx(sum(t.reward for t in time_steps), rel=1e-9, abs=1e-300)
        assert np.array_equal(obs[-3:], time_steps[-1].observation["front_close"][0].transpose(2, 0, 1))
    env.close()

    fast = make("dmc-reach-duplo", fast_render=True)
    first, _ = fast.reset(seed=0)
    for t in range(1, 126):
        _, reward, terminated, truncated, _ = fast.step(fast.action_space.sample())
        assert 0.0 <= reward <= 2.0 and not terminated and truncated == (t == 125)  # 2 rewards in [0, 1]
    assert np.array_equal(fast.reset(seed=0)[0], first)  # reseeding rebuilds the same scene


def test_dmc_env_passes_gymnasium_checker(make):
    env = make("dmc-cheetah-run", **SMALL)
    check_env(env.unwrapped, skip_render_check=False)
    no_render = make("dmc-cheetah-run", render_mode=None, **SMALL)
    no_render.reset(seed=0)
    assert no_render.render() is None


# --- fixtures ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("env_id", "kwargs", "shape"),
    [
        ("pixel-reach", {}, (9, 32, 32)),
        ("pixel-reach", {"image_size": 84}, (9, 84, 84)),
        ("pixel-reach-discrete", {"grayscale": True, "frame_stack": 4}, (4, 32, 32)),
    ],
)
def test_fixture_conventions(env_id, kwargs, shape):
    env = make_env(env_id, **kwargs)
    assert env.observation_space == gym.spaces.Box(0, 255, shape, np.uint8)
    assert env.spec.max_episode_steps == 50 and "TimeLimit" not in wrappers(env)
    channels = 1 if kwargs.get("grayscale") else 3
    obs, info = env.reset(seed=0)
    assert obs.shape == shape and obs.dtype == np.uint8
    assert all(np.array_equal(obs[:channels], obs[i : i + channels]) for i in range(0, shape[0], channels))
    assert not np.array_equal(obs, env.reset(seed=1)[0])
    assert np.array_equal(obs, env.reset(seed=0)[0])
    env.action_space.seed(0)
    for t in range(1, 51):
        previous = obs
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert 0.0 < reward <= 1.0 and not terminated and truncated == (t == 50)
        assert np.array_equal(obs[:-channels], previous[channels:])
    assert info["state"].shape == (4,) and env.render().shape == (shape[1], shape[2], 3)
    check_env(env.unwrapped)


def test_fixture_draws_agent_red_and_goal_green():
    env = make_env("pixel-reach")
    _, info = env.reset(seed=3)
    frame = env.render()
    agent, goal = info["state"][:2], info["state"][2:]

    def pixel(point):  # world (x, y) in [-1, 1] -> (row, col)
        return int((1 - point[1]) / 2 * 32), int((point[0] + 1) / 2 * 32)

    assert frame[pixel(agent)][0] == 255 and frame[pixel(goal)][1] == 255
    assert frame[..., 2].max() == 0


@pytest.mark.parametrize("env_id", FIXTURE_TASKS)
def test_fixture_scripted_policy_beats_random(env_id):
    env = make_env(env_id)
    env.action_space.seed(0)

    def mean_return(scripted: bool) -> float:
        returns = []
        for seed in range(20):
            _, info = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                action = (
                    env.unwrapped.scripted_action(info["state"]) if scripted else env.action_space.sample()
                )
                _, reward, terminated, truncated, info = env.step(action)
                total, done = total + reward, terminated or truncated
            returns.append(total)
        return float(np.mean(returns))

    random_return, scripted_return = mean_return(False), mean_return(True)
    assert random_return < 20.0 and scripted_return > 35.0


def test_fixture_passes_sb3_checker():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="The minimal resolution")  # NatureCNN's; ours is fine
        for env_id in FIXTURE_TASKS:
            sb3_check_env(gym.make(env_id).unwrapped, warn=True)


def _reset_cheetah_with(renderer_env: dict[str, str]) -> subprocess.CompletedProcess:
    """``gym.make('dmc-cheetah-run').reset()`` in a fresh process with ``renderer_env`` set."""
    code = "import gymnasium as gym, sb3_alix; gym.make('dmc-cheetah-run').reset(seed=0)"
    # dm_control sets PYOPENGL_PLATFORM in this process once it has rendered: the child picks its own
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"} | renderer_env
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is not None, reason="OSMesa is installed here")
def test_missing_osmesa_ends_with_our_message():
    """With MUJOCO_GL=osmesa and no OSMesa library the context fails on dm_control's render thread; the
    last line is our message naming the backend and the fix, not dm_control's exit-time 'cannot schedule
    new futures after shutdown' traceback of the half-built context."""
    result = _reset_cheetah_with({"MUJOCO_GL": "osmesa"})
    assert result.returncode != 0
    last = result.stderr.splitlines()[-1]
    assert last.startswith(
        "RuntimeError: MuJoCo could not create an OpenGL context with MUJOCO_GL='osmesa' (NullFunctionError: "
    )
    assert "OSMesaCreateContextExt" in last
    assert last.endswith("); use MUJOCO_GL=egl (headless) or install OSMesa (Debian package libosmesa6)")
    assert "Exception ignored" not in result.stderr


def test_missing_glfw_library_ends_with_our_message():
    """A GLFW library that cannot be loaded (PYGLFW_LIBRARY, pyGLFW's choice of library, names no file)
    fails on import, where dm_control re-raises it as a bare ``ImportError``."""
    result = _reset_cheetah_with({"MUJOCO_GL": "glfw", "PYGLFW_LIBRARY": "/nonexistent/libglfw.so.3"})
    assert result.returncode != 0
    assert result.stderr.splitlines()[-1] == (
        "ImportError: MuJoCo could not load its renderer with MUJOCO_GL='glfw' (ImportError: Failed to load "
        "GLFW3 shared library.); GLFW renders through a window: it needs the GLFW library and a display "
        "(DISPLAY); headless, use MUJOCO_GL=egl"
    )


def test_glfw_without_display_ends_with_our_message():
    result = _reset_cheetah_with({"MUJOCO_GL": "glfw", "DISPLAY": "", "WAYLAND_DISPLAY": ""})
    assert result.returncode != 0
    last = result.stderr.splitlines()[-1]
    assert last.startswith("RuntimeError: MuJoCo could not create an OpenGL context with MUJOCO_GL='glfw' (")
    assert last.endswith("it needs the GLFW library and a display (DISPLAY); headless, use MUJOCO_GL=egl")
