"""What several test files share (imported as ``from helpers import ...``, as tests/managers.py and
tests/equality.py are; no test file imports another): the small agents on the fixture envs and their
hyperparameters, the tiny train.py budgets, the replay-buffer fixtures, and building this checkout's
wheel into a fresh venv (the ``installed`` fixture of tests/conftest.py)."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import site
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

import sb3_alix.envs  # noqa: F401  (env ids)
from sb3_alix.buffers import FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer
from sb3_alix.dqn_alix import DQNALIX
from sb3_alix.td3_alix import TD3ALIX

ROOT = Path(__file__).resolve().parent.parent

# ------------------------------------------------------------------ small agents on the fixture envs
# tests/test_td3_alix.py's agent: updates from step 64
TD3_SMALL = dict(buffer_size=2000, learning_starts=64, batch_size=16, policy_kwargs=dict(hidden_dim=64))
# tests/test_dqn_alix.py's agent: updates from step 50
DQN_SMALL = dict(buffer_size=1000, learning_starts=50, batch_size=8)
# a TD3ALIX-family agent updating from step 20, at the smallest widths (tests/test_fidelity.py,
# tests/test_dual_step.py)
TD3_QUICK = dict(buffer_size=600, learning_starts=20, batch_size=8, policy_kwargs=dict(hidden_dim=32))
# an agent saved (and loaded) after at most a few updates: tests/test_load.py, tests/test_enjoy.py
AGENT_TINY = dict(
    buffer_size=200, learning_starts=24, batch_size=8, policy_kwargs=dict(features_dim=16, hidden_dim=32)
)


def dqn_env() -> gym.Env:
    """The discrete fixture env as DQNALIX sees Atari: 4 stacked grayscale frames, the goal fixed."""
    return gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4, random_goal=False)


def small_td3(cls=TD3ALIX, seed=0, **kwargs):
    """A TD3ALIX-family agent (``cls``) on pixel-reach with :data:`TD3_SMALL` (``kwargs`` win)."""
    return cls("CnnPolicy", gym.make("pixel-reach"), seed=seed, **{**TD3_SMALL, **kwargs})


def small_dqn(cls=DQNALIX, seed=0, **kwargs):
    """A DQNALIX-family agent (``cls``) on :func:`dqn_env` with :data:`DQN_SMALL` (``kwargs`` win)."""
    return cls("CnnPolicy", dqn_env(), seed=seed, **{**DQN_SMALL, **kwargs})


# ------------------------------------------------------------------ train.py budgets
# tests/test_docs_snippets.py's tiny run (a checkpoint every 16 steps, so that a later --resume has one)
TRAIN_TINY = {"-n": "32", "--eval-freq": "32", "--eval-episodes": "1", "--checkpoint-freq": "16"}
PARAMS_TINY = {"learning_starts": "16", "batch_size": "8", "buffer_size": "200"}
# a short real run: 300 agent steps, updates from step 100, 2 evaluations of 1 episode
TRAIN_SHORT = ["-n", "300", "-params", "learning_starts:100", "batch_size:8", "buffer_size:1000"]
TRAIN_SHORT += ["policy_kwargs:dict(hidden_dim=32)", "--eval-freq", "150", "--eval-episodes", "1"]


# ------------------------------------------------------------------ replay buffers
ACTIONS = gym.spaces.Box(-1, 1, (2,), np.float32)
FIELDS = ("observations", "actions", "next_observations", "dones", "rewards")
BUFFER_CLASSES = [FrameStackNStepReplayBuffer, PrioritizedFrameStackNStepReplayBuffer]


@contextlib.contextmanager
def time_limit(seconds: int) -> Iterator[None]:
    """Raise ``TimeoutError`` inside the block once it has run ``seconds`` (a hang in a Python loop then
    fails the test instead of stalling the suite)."""

    def expire(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def image_space(k: int, c: int, hw: int = 3) -> gym.spaces.Box:
    return gym.spaces.Box(0, 255, (k * c, hw, hw), np.uint8)


class StackedEnvs:
    """``n_envs`` independent envs producing what SB3 passes to ``add``: repeat-padded frame stacks of random
    frames, random episode lengths, each episode ending terminated or truncated; with ``p_interrupt`` an
    episode is sometimes abandoned without ``done`` (as when ``learn()`` resets the env)."""

    def __init__(self, rng, n_envs, k, c, max_len, hw=3, p_interrupt=0.0):
        self.rng, self.n_envs, self.k, self.c = rng, n_envs, k, c
        self.max_len, self.hw, self.p_interrupt = max_len, hw, p_interrupt
        self.stacks = np.zeros((n_envs, k * c, hw, hw), np.uint8)
        self.t = np.zeros(n_envs, int)
        self.length = np.zeros(n_envs, int)
        self.truncates = np.zeros(n_envs, bool)
        for e in range(n_envs):
            self._new_episode(e)

    def _frames(self, n):
        return self.rng.integers(0, 256, (n, self.c, self.hw, self.hw), dtype=np.uint8)

    def _new_episode(self, e):
        self.stacks[e] = np.concatenate([self._frames(1)[0]] * self.k)
        self.t[e] = 0
        self.length[e] = self.rng.integers(1, self.max_len + 1)
        self.truncates[e] = self.rng.random() < 0.5

    def step(self):
        interrupted = (self.rng.random(self.n_envs) < self.p_interrupt) & (self.t > 0)
        for e in np.flatnonzero(interrupted):
            self._new_episode(e)
        obs = self.stacks.copy()
        next_obs = np.concatenate([obs[:, self.c :], self._frames(self.n_envs)], axis=1)
        action = self.rng.uniform(-1, 1, (self.n_envs, 2)).astype(np.float32)
        reward = self.rng.standard_normal(self.n_envs).astype(np.float32)
        self.t += 1
        done = self.t >= self.length
        infos = [{"TimeLimit.truncated": bool(d and tr)} for d, tr in zip(done, self.truncates, strict=True)]
        self.stacks = next_obs.copy()
        for e in np.flatnonzero(done):
            self._new_episode(e)
        return (obs, next_obs, action, reward, done, infos), interrupted


def assert_same_samples(a, b, fields):
    for field in fields:
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype and x.shape == y.shape, field
        assert th.equal(x, y), field


class FakeVecNormalize:
    """The two methods the buffers call on a ``VecNormalize``."""

    @staticmethod
    def normalize_obs(obs):
        return obs.astype(np.float32) / 255.0

    @staticmethod
    def normalize_reward(reward):
        return reward * 2.0


# ------------------------------------------------------------------ the wheel in a fresh venv
# what building the wheel reads (the package with its configs, and what setup.cfg names)
BUILD_FILES = ("setup.cfg", "pyproject.toml", "README.md")


def run_checked(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    """``cmd`` run to exit status 0 (else the assertion shows the ends of its output)."""
    result = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{cmd}:\n{result.stdout[-2000:]}\n{result.stderr[-2000:]}"
    return result


def install_env() -> dict[str, str]:
    """The environment the installed commands run in: no ``PYTHONPATH`` (the checkout stays unseen)."""
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OMP_NUM_THREADS": "1"}


def build_installed(tmp: Path) -> Path:
    """This checkout's wheel, built from a copy of its build inputs (the build writes beside its source),
    installed without dependencies into a fresh venv ``tmp/venv``, which it returns. The venv sees this
    venv's site-packages through a .pth file, but not the checkout's editable install (its finder is not
    run)."""
    source = tmp / "source"
    shutil.copytree(ROOT / "sb3_alix", source / "sb3_alix", ignore=shutil.ignore_patterns("__pycache__"))
    for name in BUILD_FILES:
        shutil.copy(ROOT / name, source / name)
    env = install_env()
    wheels = tmp / "wheels"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    run_checked(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(source)], tmp, env
    )
    venv = tmp / "venv"
    run_checked([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp, env)
    python = venv / "bin" / "python"
    purelib = run_checked(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], tmp, env
    )
    (Path(purelib.stdout.strip()) / "checkout_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    (wheel,) = wheels.glob("sb3_alix-*.whl")
    run_checked([*pip, "--python", str(python), "install", "--no-deps", "--no-index", str(wheel)], tmp, env)
    return venv
