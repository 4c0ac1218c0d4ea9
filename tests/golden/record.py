"""Seeded golden values of the agents and the diagnostics callback (CPU, one torch thread).

    python tests/golden/record.py          # rewrites this CPU's values in tests/golden/golden.json

Recorded from the code before a restructuring; ``tests/test_golden.py`` then checks the code after it
gives the same values bitwise. torch's CPU kernels differ by instruction set (an AVX-512 and an AVX2
machine give different last bits for the same convolution), so the values are kept per
``torch.backends.cpu.get_cpu_capability()``, each set recorded from the same code. Each case trains a small agent on a fixture task and stores the SHA-256
of every tensor of its policy ``state_dict`` (parameters, S and its Adam state) and of its optimizers,
plus the diagnostics callback's scalars for TD3ALIX.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import gymnasium as gym
import torch as th

import sb3_alix  # noqa: F401  (env ids)

GOLDEN = Path(__file__).with_name("golden.json")
TD3_SMALL = dict(buffer_size=2000, learning_starts=64, batch_size=16, policy_kwargs=dict(hidden_dim=64))
DQN_SMALL = dict(buffer_size=2000, learning_starts=64, batch_size=16, policy_kwargs=dict(hidden_dim=32))
STEPS = 200
# The recorded defaults of TD3ALIX where the `released` preset's defaults changed on purpose since:
# two separate Q-head stacks with DrQ-v2's gain-1 init, n-step windows also in an episode's tail
TD3_RECORDED_DEFAULTS = dict(
    policy_kwargs=dict(hidden_dim=64, q_heads="separate", q_head_init="linear"),
    replay_buffer_kwargs=dict(tail_windows=True),
)


def tensor_digest(t: th.Tensor) -> str:
    return hashlib.sha256(t.detach().cpu().contiguous().numpy().tobytes()).hexdigest()[:16]


def state_digests(model) -> dict[str, str]:
    out = {f"policy.{k}": tensor_digest(v) for k, v in model.policy.state_dict().items()}
    return dict(sorted(out.items()))


def td3_case(algo: str, **kwargs):
    from sb3_alix.td3_alix import TD3ALIX, TD3LIX, DrQV2, DrQV2Adaptive, TD3NoAug

    cls = {
        "td3_alix": TD3ALIX,
        "td3_lix": TD3LIX,
        "drqv2": DrQV2,
        "drqv2_adaptive": DrQV2Adaptive,
        "td3_noaug": TD3NoAug,
    }[algo]
    params = {**TD3_SMALL, **kwargs}
    return cls("CnnPolicy", gym.make("pixel-reach"), seed=0, **params)


def dqn_case(algo: str, **kwargs):
    from sb3_alix.dqn_alix import DER, DQNALIX

    cls = {"dqn_alix": DQNALIX, "der": DER}[algo]
    env = gym.make("pixel-reach-discrete", grayscale=True, frame_stack=4, random_goal=False)
    return cls("CnnPolicy", env, seed=0, **{**DQN_SMALL, **kwargs})


CASES = {
    "td3_alix": lambda: td3_case("td3_alix", **TD3_RECORDED_DEFAULTS),
    "td3_alix_paper": lambda: td3_case(
        "td3_alix", policy_kwargs=dict(hidden_dim=64, encoder_kwargs=dict(preset="paper"))
    ),
    "td3_lix": lambda: td3_case("td3_lix", **TD3_RECORDED_DEFAULTS),
    "drqv2": lambda: td3_case("drqv2", **TD3_RECORDED_DEFAULTS),
    "drqv2_adaptive": lambda: td3_case("drqv2_adaptive", **TD3_RECORDED_DEFAULTS),
    "td3_noaug": lambda: td3_case("td3_noaug", **TD3_RECORDED_DEFAULTS),
    "dqn_alix": lambda: dqn_case("dqn_alix"),
    "dqn_alix_no_per": lambda: dqn_case(
        "dqn_alix", prioritized_replay=False, distributional=False, noisy=False
    ),
    "der": lambda: dqn_case("der"),
}


def run_case(name: str) -> dict:
    th.manual_seed(0)
    model = CASES[name]()
    model.learn(STEPS)
    out = {"n_updates": int(model._n_updates), "digests": state_digests(model)}
    encoder = model.encoder
    if encoder.adaptive_shift is not None:
        out["S"] = float(encoder.adaptive_shift.S)
    return out


def diagnostics_case() -> dict:
    from sb3_alix.callbacks import ALIXDiagnosticsCallback

    th.manual_seed(0)
    model = td3_case("td3_alix", **TD3_RECORDED_DEFAULTS)
    callback = ALIXDiagnosticsCallback(freq=40, batch_size=16, jacobian_batch_size=8)
    values: list[dict] = []
    original = callback.measure

    def measure():
        scalars = original()
        if scalars is not None:
            values.append({k: v for k, v in scalars.items() if k != "seconds"})
        return scalars

    callback.measure = measure
    model.learn(STEPS, callback=callback)
    return {"measurements": values, "digests": state_digests(model)}


def capability() -> str:
    """The CPU kernel family the values depend on (``AVX512``, ``AVX2``, ...)."""
    return th.backends.cpu.get_cpu_capability()


def load() -> dict[str, dict]:
    """``{capability: {case: values}}``."""
    return json.loads(GOLDEN.read_text()) if GOLDEN.is_file() else {}


def record() -> dict:
    th.set_num_threads(1)
    out = {name: run_case(name) for name in CASES}
    out["diagnostics_td3_alix"] = diagnostics_case()
    return out


if __name__ == "__main__":
    results = record()
    GOLDEN.write_text(json.dumps({**load(), capability(): results}, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN} ({len(results)} cases, {capability()})", file=sys.stderr)
