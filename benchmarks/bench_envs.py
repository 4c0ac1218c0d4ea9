"""Agent steps per second of ``dmc-cheetah-run`` (our env) against a bare dm_control loop.

The raw loop does what the env must do per agent step: ``action_repeat`` dm_control steps and one
84x84 render of the same camera, with the same render flags, once through ``physics.render`` (a new
camera per call) and once through a persistent ``Camera`` (what the env uses). The env adds action
rescaling, frame copies and stacking, the flat state and gymnasium's checker wrappers. Variants run
interleaved for ``--rounds`` rounds; the median is reported.

    MUJOCO_GL=egl python benchmarks/bench_envs.py [--steps 200] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import sb3_alix.envs  # noqa: F401  (registers the ids; sets MUJOCO_GL=egl by default)
from sb3_alix.envs.dmc import FAST_RENDER_FLAGS

DOMAIN, TASK, ENV_ID = "cheetah", "run", "dmc-cheetah-run"
SIZE, CAMERA, REPEAT = 84, 0, 2


def raw_runner(flags: dict[str, bool] | None, persistent_camera: bool) -> Callable[[np.ndarray], float]:
    """A timed bare dm_control loop: ``REPEAT`` steps and one render per action."""
    from dm_control import suite
    from dm_control.mujoco import engine

    env = suite.load(DOMAIN, TASK, task_kwargs={"random": 0})

    def run(actions: np.ndarray) -> float:
        env.reset()
        camera = engine.Camera(env.physics, SIZE, SIZE, CAMERA) if persistent_camera else None
        start = time.perf_counter()
        for action in actions:
            for _ in range(REPEAT):
                time_step = env.step(action)
            if camera is None:
                env.physics.render(SIZE, SIZE, camera_id=CAMERA, render_flag_overrides=flags)
            else:
                camera.render(render_flag_overrides=flags)
            if time_step.last():
                env.reset()
        return len(actions) / (time.perf_counter() - start)

    return run


def env_runner(fast_render: bool) -> Callable[[np.ndarray], float]:
    """A timed loop over our gymnasium env, as ``gym.make`` returns it."""
    env = gym.make(ENV_ID, fast_render=fast_render)

    def run(actions: np.ndarray) -> float:
        env.reset(seed=0)
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return len(actions) / (time.perf_counter() - start)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=200, help="agent steps per measurement")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved repetitions")
    args = parser.parse_args()

    actions = np.random.default_rng(0).uniform(-1, 1, (args.steps, 6)).astype(np.float32)
    variants = {}
    for render, flags in (("default", None), ("fast", FAST_RENDER_FLAGS)):
        variants[render, "raw dm_control, physics.render"] = raw_runner(flags, persistent_camera=False)
        variants[render, "raw dm_control, one Camera"] = raw_runner(flags, persistent_camera=True)
        variants[render, f"{ENV_ID} (ours)"] = env_runner(fast_render=flags is not None)
    rates: dict[tuple[str, str], list[float]] = {key: [] for key in variants}
    for run in variants.values():  # warm-up: GL contexts, caches
        run(actions[:10])
    for _ in range(args.rounds):
        for key, run in variants.items():
            rates[key].append(run(actions))

    median = {key: statistics.median(values) for key, values in rates.items()}
    print(
        f"{ENV_ID}: {SIZE}x{SIZE}, camera {CAMERA}, action repeat {REPEAT}; {args.steps} agent steps x "
        f"{args.rounds} rounds (median)"
    )
    header = f"{'render':<8} {'variant':<32} {'steps/s':>8} {'ms/step':>8} {'vs physics.render':>18} {'vs one Camera':>14}"
    print(header)
    print("-" * len(header))
    for (render, name), rate in median.items():
        naive = median[render, "raw dm_control, physics.render"]
        same_path = median[render, "raw dm_control, one Camera"]
        print(
            f"{render:<8} {name:<32} {rate:>8.1f} {1000 / rate:>8.2f} {naive / rate - 1:>+18.1%} "
            f"{same_path / rate - 1:>+14.1%}"
        )
    print("overhead = raw steps/s / our steps/s - 1 (time per step above the raw loop; negative: faster)")


if __name__ == "__main__":
    main()
