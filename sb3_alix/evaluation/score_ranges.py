"""Per-env normalisation of returns for the report, by suite (:mod:`sb3_alix.evaluation.suites`).

* ``dmc-*``: score = return / 1000, the maximum return of every DMC task (1000 steps, rewards in
  [0, 1]); 1 is the optimum.
* fixtures (``pixel-reach``, ``pixel-reach-discrete``, :mod:`sb3_alix.envs.fixtures`): score =
  return / ``episode_length`` (50 by default). Rewards are in (0, 1] per step and episodes always last
  ``episode_length`` steps (never terminated), so as for DMC the score is the mean per-step reward and
  1 is the optimum; the optimality gap's threshold 1 keeps its meaning. The runs' ``ep_lengths`` must
  be the default (the report checks it), else the range would be wrong.
* ``atari100k-*``: the human-normalised score ``(score - random) / (human - random)``
  (:mod:`sb3_alix.evaluation.atari_scores`); 1 is the human level, which scores may exceed.

The fixtures do not use a random-to-scripted range (like Atari's human-normalised score): the
scripted greedy policy is not optimal (the discrete agent can only get within 0.11 of the goal), so
scores above 1 would be possible, and the random return depends on ``env_kwargs`` such as
``random_goal``. The measured random and scripted returns are reference columns instead
(:data:`sb3_alix.envs.fixtures.REFERENCE_RETURNS`).

One report covers one kind of score: Atari games are not mixed with DMC tasks or the fixtures.
"""

from __future__ import annotations

import numpy as np

from sb3_alix.envs.fixtures import EPISODE_LENGTH
from sb3_alix.envs.registration import ATARI100K_TASKS, DMC_TASKS, FIXTURE_TASKS
from sb3_alix.evaluation.atari_scores import human_normalized

DMC_MAX_RETURN = 1000.0
FIXTURE_EPISODE_LENGTH = EPISODE_LENGTH


def is_fixture(env: str) -> bool:
    return env in FIXTURE_TASKS


def is_atari(env: str) -> bool:
    return env in ATARI100K_TASKS


def check_supported(envs: list[str]) -> None:
    """Raise ValueError naming the envs the report cannot normalise, or a mix of Atari and other envs."""
    bad = [env for env in envs if not (env in DMC_TASKS or is_fixture(env) or is_atari(env))]
    if bad:
        raise ValueError(
            f"the report normalises DMC returns (return / {DMC_MAX_RETURN:g}), the fixtures "
            f"{', '.join(FIXTURE_TASKS)} (return / {FIXTURE_EPISODE_LENGTH}) and atari100k-<game> scores "
            f"(human-normalised) only; got {bad}"
        )
    atari = [env for env in envs if is_atari(env)]
    if atari and len(atari) < len(envs):
        others = [env for env in envs if not is_atari(env)]
        raise ValueError(
            f"one report normalises one kind of score: Atari games {atari} (human-normalised) cannot be "
            f"aggregated with {others} (return / maximum return); report them separately"
        )


def normalise(env: str, returns: np.ndarray | float) -> np.ndarray:
    """Normalised score of ``env``'s returns (module docstring)."""
    check_supported([env])
    returns = np.asarray(returns, dtype=np.float64)
    if is_atari(env):
        return np.asarray(human_normalized(env, returns), dtype=np.float64)
    return returns / (float(FIXTURE_EPISODE_LENGTH) if is_fixture(env) else DMC_MAX_RETURN)
