"""DeepMind Control tasks from pixels, with the DrQ-v2 / A-LIX conventions, as a gymnasium env.

Written directly on dm_control (no shimmy). This module imports dm_control, so it is loaded by
``gym.make`` only; ``sb3_alix`` sets ``MUJOCO_GL=egl`` as a default before that happens. A ``MUJOCO_GL``
renderer that cannot be loaded (on import) or cannot create its OpenGL context (on the first reset) ends
in one line naming ``MUJOCO_GL`` and the fix (:func:`gl_failure`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
from collections import deque
from collections.abc import Iterator
from typing import Any

import dm_env
import gymnasium as gym
import numpy as np
from absl import logging as absl_logging

from sb3_alix.checks import check_bool, check_choice, check_int, check_number, is_int, require
from sb3_alix.envs.registration import (
    DMC_ACTION_REPEAT,
    DMC_FRAME_STACK,
    DMC_IMAGE_SIZE,
    REACH_DUPLO,
    SelfTruncatingMixin,
)
from sb3_alix.envs.snapshots import readable

# What to do when MuJoCo's renderer fails, per MUJOCO_GL value (others: GL_FIX_DEFAULT).
GL_FIXES: dict[str, str] = {
    "egl": "EGL needs libEGL with a GPU driver or Mesa (Debian packages libegl1, libgl1-mesa-dri); "
    "or use MUJOCO_GL=osmesa (Debian package libosmesa6)",
    "osmesa": "use MUJOCO_GL=egl (headless) or install OSMesa (Debian package libosmesa6)",
    "glfw": "GLFW renders through a window: it needs the GLFW library and a display (DISPLAY); "
    "headless, use MUJOCO_GL=egl",
}
GL_FIX_DEFAULT = "use MUJOCO_GL=egl (headless)"


def gl_failure(failed: str, error: BaseException) -> str:
    """One line: MuJoCo ``failed`` with this ``MUJOCO_GL`` because of ``error``, and the fix."""
    backend = os.environ.get("MUJOCO_GL", "")
    cause = error.__cause__ or error  # dm_control re-raises some import errors bare, from their cause
    reason = " ".join(str(cause).split())
    fix = GL_FIXES.get(backend, GL_FIX_DEFAULT)
    return f"MuJoCo could not {failed} with MUJOCO_GL={backend!r} ({type(cause).__name__}: {reason}); {fix}"


try:  # dm_control loads MUJOCO_GL's renderer on import: a missing library fails here
    from dm_control import _render  # noqa: F401
except ImportError as error:
    raise ImportError(gl_failure("load its renderer", error)) from None
from dm_control import suite  # noqa: E402
from dm_control.mujoco import engine  # noqa: E402
from dm_control.rl import control  # noqa: E402

# Shadows and reflections off: ~4-5x faster software (EGL on CPU) rendering of 84x84 frames; on
# cheetah the pixels differ by < 1/255 on average (reach_duplo's shadows are larger: ~12/255).
FAST_RENDER_FLAGS: dict[str, bool] = {"shadow": False, "reflection": False}
# Cameras of the DrQ-v2 / A-LIX setup; every other domain uses camera 0.
DEFAULT_CAMERAS: dict[str, int | str] = {"quadruped": 2, REACH_DUPLO[0]: "front_close"}
# dm_control.manipulation.load's time limit (seconds).
REACH_DUPLO_TIME_LIMIT = 10.0
SNAPSHOT_ATTRIBUTES: dict[type, tuple[str, ...]] = {
    control.Environment: ("_physics", "_step_count", "_reset_next_step"),
}
"""What :meth:`DMCPixelEnv.snapshot` reads of dm_control (the suite task's env)."""


# MuJoCo's compiler warns, through dm_control's absl logger, on cheetah.xml's ``<compiler settotalmass>``
# (deprecated, still applied); it is dm_control's file, nothing a user can act on.
SETTOTALMASS_WARNING = "compiler attribute 'settotalmass' is deprecated"


def _not_settotalmass_warning(record: logging.LogRecord) -> bool:
    return SETTOTALMASS_WARNING not in record.getMessage()


@contextlib.contextmanager
def _settotalmass_warning_dropped() -> Iterator[None]:
    """Inside this block absl's logger drops :data:`SETTOTALMASS_WARNING` (only that message)."""
    logger = absl_logging.get_absl_logger()
    logger.addFilter(_not_settotalmass_warning)
    try:
        yield
    finally:
        logger.removeFilter(_not_settotalmass_warning)


def _load_reach_duplo(time_limit: float) -> dm_env.Environment:
    """``manipulation.load('reach_duplo_vision')`` with the built-in camera observable off.

    We render the same ``front_close`` camera once per agent step ourselves (identical pixels);
    the observable would render it again on every control step.
    """
    from dm_control import composer
    from dm_control.manipulation import reach

    task = reach.reach_duplo_vision()
    task.observables["front_close"].enabled = False
    return composer.Environment(task, time_limit=time_limit)


def _release_gl_contexts(error: BaseException) -> None:
    """Release the OpenGL contexts a failed camera creation left in ``error``'s frames. Left alone, each
    frees itself at exit on its render thread (OSMesa's is a thread pool, shut down by then), printing
    dm_control's traceback after our message. One whose backend fails to free it (its creation failed:
    nothing to free) just gives its render thread back."""
    from dm_control._render.base import ContextBase

    contexts, frame = {}, error.__traceback__
    while frame is not None:
        contexts.update((id(v), v) for v in frame.tb_frame.f_locals.values() if isinstance(v, ContextBase))
        frame = frame.tb_next
    for context in contexts.values():
        try:
            context._free_unconditionally()
        except Exception:  # noqa: BLE001  (the backend's own failure, already reported)
            context._render_executor.terminate()


class DMCPixelEnv(SelfTruncatingMixin, gym.Env[np.ndarray, np.ndarray]):
    """A dm_control task observed through stacked RGB frames.

    * observation: ``Box(0, 255, (3 * frame_stack, image_size, image_size), uint8)``, channel-first,
      newest frame last (channels ``[-3:]``). On ``reset`` the stack is filled by repeating the first
      frame (replay buffers rely on this rule). Frames come from ``physics.render`` of ``camera_id``.
    * action: ``Box(-1, 1, float32)``, clipped and rescaled linearly to the dm_control action bounds;
      each action is repeated ``action_repeat`` times with the rewards summed (stopping early if the
      dm_env episode ends).
    * episode end: dm_control's time limit (``last()`` with discount 1) gives ``truncated=True``;
      ``last()`` with discount 0 gives ``terminated=True``. ``max_episode_steps`` (also in
      ``spec``) is that limit in agent steps: 1000 / ``action_repeat`` = 500 for every suite task
      but the lqr ones (no limit, ``None``); 125 for reach_duplo.
    * info: ``"state"``, the flat float32 proprioceptive observation of dm_control (its keys in
      ``observation_spec()`` order, see ``state_keys``), and on ``step`` the ``"discount"``.
    * seeding: ``reset(seed=s)`` re-seeds the task's random state in place (as
      ``task_kwargs={'random': s}`` would), so equal seeds give equal episodes; ``reset()`` keeps
      drawing from the current random state.

    :param domain: dm_control suite domain, or ``"manipulation"`` for ``task="reach_duplo"``.
    :param task: the suite task name.
    :param image_size: height and width of each frame.
    :param action_repeat: physics control steps per agent step.
    :param frame_stack: frames per observation.
    :param camera_id: camera index or name; ``None``: 2 for quadruped, ``front_close`` for
        reach_duplo, else 0.
    :param fast_render: render without shadows and reflections (:data:`FAST_RENDER_FLAGS`).
    :param time_limit: episode length in seconds of simulated time; ``None``: dm_control's default.
    :param render_mode: ``"rgb_array"`` (``render()`` returns the newest frame, HWC) or ``None``;
        ``gym.make(..., render_mode="human")`` shows those frames in a window at ``render_fps``
        (gymnasium's ``HumanRendering``, which ``make`` adds).
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        domain: str,
        task: str,
        image_size: int = DMC_IMAGE_SIZE,
        action_repeat: int = DMC_ACTION_REPEAT,
        frame_stack: int = DMC_FRAME_STACK,
        camera_id: int | str | None = None,
        fast_render: bool = False,
        time_limit: float | None = None,
        render_mode: str | None = "rgb_array",
    ) -> None:
        self.check_options(
            image_size, action_repeat, frame_stack, camera_id, fast_render, time_limit, render_mode
        )
        if (domain, task) == REACH_DUPLO:
            time_limit = REACH_DUPLO_TIME_LIMIT if time_limit is None else time_limit
            self._env = _load_reach_duplo(time_limit)
            self._random = self._env.random_state
            control_steps = time_limit / self._env.control_timestep()
        else:
            task_kwargs = {} if time_limit is None else {"time_limit": time_limit}
            with _settotalmass_warning_dropped():
                self._env = suite.load(domain, task, task_kwargs=task_kwargs)
            self._random = self._env.task.random
            # the suite keeps its time limit, in control steps, only here (inf for lqr)
            control_steps = self._env._step_limit
        self.max_episode_steps = (
            None if math.isinf(control_steps) else math.ceil(round(control_steps, 6) / action_repeat)
        )

        spec = self._env.action_spec()
        self._action_low = spec.minimum.astype(np.float64)
        self._action_scale = (spec.maximum - spec.minimum).astype(np.float64) / 2.0
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=spec.shape, dtype=np.float32)
        self.observation_space = gym.spaces.Box(0, 255, (3 * frame_stack, image_size, image_size), np.uint8)
        self.state_keys: tuple[str, ...] = tuple(self._env.observation_spec())

        self.domain, self.task = domain, task
        self.image_size, self.action_repeat, self.frame_stack = image_size, action_repeat, frame_stack
        self.camera_id = DEFAULT_CAMERAS.get(domain, 0) if camera_id is None else camera_id
        self.fast_render = fast_render
        self._render_flags = FAST_RENDER_FLAGS if fast_render else None
        self.render_mode = render_mode
        self.metadata = {
            **self.metadata,
            "render_fps": round(1.0 / (self._env.control_timestep() * action_repeat)),
        }

        self._camera: engine.Camera | None = None
        self._frames: deque[np.ndarray] = deque(maxlen=frame_stack)
        self._needs_reset = True
        self._closed = False

    @classmethod
    def check_options(
        cls,
        image_size: int,
        action_repeat: int,
        frame_stack: int,
        camera_id: int | str | None,
        fast_render: bool,
        time_limit: float | None,
        render_mode: str | None,
    ) -> None:
        """The constructor's checks (before dm_control loads anything)."""
        check_int("image_size", image_size, 1)
        check_int("action_repeat", action_repeat, 1)
        check_int("frame_stack", frame_stack, 1)
        camera = camera_id is None or is_int(camera_id) or isinstance(camera_id, str)
        require(camera, "camera_id", camera_id, "a camera index or name, or None")
        check_bool("fast_render", fast_render)
        if time_limit is not None:
            check_number("time_limit", time_limit, above=0)
        check_choice("render_mode", render_mode, cls.metadata["render_modes"], none=True)

    @property
    def dm_env(self) -> dm_env.Environment:
        """The wrapped dm_control environment."""
        return self._env

    def _new_camera(self) -> engine.Camera:
        """The camera (its first use creates MuJoCo's OpenGL context: a missing backend fails here)."""
        try:
            return engine.Camera(self._env.physics, self.image_size, self.image_size, self.camera_id)
        except Exception as error:  # dm_control raises OpenGL/EGL/ctypes errors of several kinds
            _release_gl_contexts(error)
            raise RuntimeError(gl_failure("create an OpenGL context", error)) from None

    def _render_frame(self) -> np.ndarray:
        image = self._camera.render(render_flag_overrides=self._render_flags)
        return np.ascontiguousarray(image.transpose(2, 0, 1))  # the camera reuses its buffer: copy

    def _state(self, observation: dict[str, Any]) -> np.ndarray:
        return np.concatenate([np.asarray(observation[k], np.float32).ravel() for k in self.state_keys])

    def _observation(self) -> np.ndarray:
        return np.concatenate(self._frames, axis=0)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._random.seed(seed)
        time_step = self._env.reset()
        # reach_duplo recompiles its physics on every reset: the camera must follow it
        self._camera = self._new_camera()
        frame = self._render_frame()
        self._frames.extend([frame] * self.frame_stack)
        self._needs_reset = False
        return self._observation(), {"state": self._state(time_step.observation)}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("the episode has ended (or never started): call reset() first")
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        dm_action = self._action_low + (action + 1.0) * self._action_scale
        reward, discount = 0.0, 1.0
        for _ in range(self.action_repeat):
            time_step = self._env.step(dm_action)
            reward += time_step.reward
            discount *= time_step.discount
            if time_step.last():
                break
        self._frames.append(self._render_frame())
        terminated = time_step.last() and time_step.discount == 0.0
        truncated = time_step.last() and not terminated
        self._needs_reset = time_step.last()
        info = {"state": self._state(time_step.observation), "discount": float(discount)}
        return self._observation(), float(reward), terminated, truncated, info

    def snapshot(self) -> dict[str, Any] | None:
        """The episode in progress (:mod:`sb3_alix.envs.snapshots`): a copy of the physics (model and data,
        so per-episode model changes such as target positions are kept), the dm_env step counter, the
        frame stack and the task's random state. ``None`` for reach_duplo (a composer env)."""
        if not isinstance(self._env, control.Environment) or not readable(
            self._env, SNAPSHOT_ATTRIBUTES[control.Environment]
        ):
            return None
        return {
            "physics": None if self._needs_reset else self._env.physics.copy(share_model=False),
            "step_count": self._env._step_count,
            "reset_next_step": self._env._reset_next_step,
            "frames": [frame.copy() for frame in self._frames],
            "needs_reset": self._needs_reset,
            "random": self._random.get_state(),
            "np_random": self.np_random.bit_generator.state,
        }

    def restore(self, snapshot: dict[str, Any]) -> None:
        if snapshot["physics"] is not None:
            self._env._physics.free()
            self._env._physics = snapshot["physics"].copy(share_model=False)
            self._camera = self._new_camera()
        self._env._step_count = snapshot["step_count"]
        self._env._reset_next_step = snapshot["reset_next_step"]
        self._frames.clear()
        self._frames.extend(frame.copy() for frame in snapshot["frames"])
        self._needs_reset = snapshot["needs_reset"]
        self._random.set_state(snapshot["random"])
        self.np_random.bit_generator.state = snapshot["np_random"]

    def render(self) -> np.ndarray | None:
        """The newest frame as ``(image_size, image_size, 3)`` uint8, or ``None`` without render_mode."""
        if self.render_mode is None or not self._frames:
            return None
        return self._frames[-1].transpose(1, 2, 0).copy()

    def close(self) -> None:
        """Free the MuJoCo data and rendering context (the env is unusable afterwards)."""
        if self._closed:
            return
        self._camera = None
        if isinstance(self._env, control.Environment):
            self._env.physics.free()  # the suite's close() is a no-op
        else:
            self._env.close()
        self._closed = True
