"""Per-env normalisation of returns for the report: score = return / maximum return, in [0, 1].

* ``dmc-*``: the maximum return of every DMC task is 1000 (1000 steps, rewards in [0, 1]).
* fixtures (``pixel-reach``, ``pixel-reach-discrete``, :mod:`sb3_alix.envs.fixtures`): rewards are
  in (0, 1] per step and episodes always last ``episode_length`` steps (default 50, never
  terminated), so the maximum return is 50. As for DMC, the score is the mean per-step reward and 1
  is the optimum; the optimality gap's threshold 1 keeps its meaning. The runs' ``ep_lengths``
  must be 50 (the report checks it), else the range would be wrong.

A random-to-scripted range (like Atari's human-normalised score) was not used: the scripted greedy
policy is not optimal (the discrete agent can only get within 0.11 of the goal), so scores above 1
would be possible, and the random return depends on ``env_kwargs`` such as ``random_goal``. The
measured random and scripted returns are kept as reference columns instead
(:data:`FIXTURE_REFERENCES`, from :class:`sb3_alix.envs.fixtures.PixelReachEnv`'s docstring).
"""

from __future__ import annotations

import numpy as np

from sb3_alix.envs.registration import FIXTURE_TASKS

DMC_MAX_RETURN = 1000.0
FIXTURE_EPISODE_LENGTH = 50

# env -> {policy: (mean, std)} of returns over 200 episodes (seeds 0-199), default env kwargs.
FIXTURE_REFERENCES: dict[str, dict[str, tuple[float, float]]] = {
    "pixel-reach": {"random": (11.3, 8.0), "scripted": (47.6, 1.7)},
    "pixel-reach-discrete": {"random": (10.5, 7.5), "scripted": (41.6, 2.8)},
}
REFERENCE_POLICIES: tuple[str, ...] = ("random", "scripted")


def is_fixture(env: str) -> bool:
    return env in FIXTURE_TASKS


def check_supported(envs: list[str]) -> None:
    """Raise ValueError naming the envs the report cannot normalise (neither ``dmc-*`` nor a fixture)."""
    bad = [env for env in envs if not (env.startswith("dmc-") or is_fixture(env))]
    if bad:
        raise ValueError(
            f"the report normalises DMC returns (return / {DMC_MAX_RETURN:g}) and the fixtures "
            f"{', '.join(FIXTURE_TASKS)} (return / {FIXTURE_EPISODE_LENGTH}) only; got {bad}"
        )


def max_return(env: str) -> float:
    """The return that maps to normalised score 1."""
    check_supported([env])
    return float(FIXTURE_EPISODE_LENGTH) if is_fixture(env) else DMC_MAX_RETURN


def normalise(env: str, returns: np.ndarray | float) -> np.ndarray:
    """Normalised score of ``env``'s returns: return / :func:`max_return`."""
    return np.asarray(returns, dtype=np.float64) / max_return(env)
