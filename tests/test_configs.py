"""zoo_configs: every task's effective hyperparameters, as the built model sees them, are the paper's.

The expected values are written here once, from the paper's appendix D (table 6 for DMC, table 7 for
Atari 100k) and, where the agents use them instead, the released DMC code's A-LIX numbers; they are
not read from the configs. The configs state only the per-task overrides; the agents' constructor
defaults supply the rest. For every algorithm key, each distinct config entry is built into a real
model on a fixture env of the same kind of spaces and its attributes, modules and optimizers are read.
docs/algorithm.md lists the same values.
"""

from __future__ import annotations

import inspect
import math

import gymnasium as gym
import pytest
import torch as th
import yaml
from torch import nn

from sb3_alix.algorithms import ALGORITHMS
from sb3_alix.dqn_alix import NoisyLinear
from sb3_alix.envs import make_env
from sb3_alix.envs.atari import make_atari100k
from sb3_alix.envs.dmc import DMCPixelEnv
from sb3_alix.envs.registration import (
    ATARI100K_TASKS,
    EASY_TASKS,
    PAPER_HARD_TASKS,
    PAPER_MEDIUM_TASKS,
)
from sb3_alix.extractors import ALIXCnn
from sb3_alix.layers import ALIX, LIX, AdaptiveRandomShift, AdaptiveShift, RandomShift
from sb3_alix.runs.zoo import CONFIG_DIR
from sb3_alix.schedules import parse_schedule

DMC_KEYS = ("td3_alix", "td3_lix", "drqv2", "drqv2_adaptive", "td3_noaug")
ATARI_KEYS = ("dqn_alix", "der")

# --- expected values, SB3 units (agent steps; DMC: 1 step = 2 frames, Atari: 1 step = 4 frames) ------

# Table 6 (DMC), the medium tasks' column.
DMC_MEDIUM = {
    "n_timesteps": 1_500_000,  # 3M frames (section 5; the 3M-frame column of the results table)
    "buffer_size": 1_000_000,  # replay data buffer size
    "batch_size": 256,
    "learning_starts": 2000,  # random exploration steps 2000 = minimum data before training, 4000 frames
    "learning_rate": 1e-4,  # policy/critic learning rate, medium
    "adam_betas": (0.9, 0.999),  # policy/critic beta1 0.9 (beta2 is Adam's default)
    "train_freq": 2,  # critic and policy UTD ratio 0.5: one update ...
    "gradient_steps": 1,  # ... every 2 agent steps
    "gamma": 0.99,
    "tau": 0.01,  # Polyak coefficient rho 0.99: target <- rho * target + (1 - rho) * online
    "n_steps": 3,
    "hidden_dim": 1024,
    "features_dim": 50,  # feature dimensionality, medium
    "std_clip": 0.3,  # exploration stddev. clip
    "std_schedule": (1.0, 0.1, 500_000),  # linear: 1 -> 0.1 in 500000 steps, medium
    "obs_frame_stack": 3,  # DrQ-v2's 3 stacked frames
}
# Table 6's per-task values (in parentheses) and its hard column; the easy tasks are not in the paper
# and use DrQ-v2's easy settings (1M frames, std annealed over 100k steps).
DMC_TASK_OVERRIDES = {
    "dmc-quadruped-run": {"buffer_size": 100_000},
    "dmc-walker-run": {"batch_size": 512, "n_steps": 1},
}
DMC_HARD = {
    "n_timesteps": 15_000_000,  # 30M frames
    "learning_rate": 8e-5,
    "features_dim": 100,
    "std_schedule": (1.0, 0.1, 2_000_000),
}
DMC_EASY = {"n_timesteps": 500_000, "std_schedule": (1.0, 0.1, 100_000)}

# DrQ-v2's encoder: 4 convs, 32 channels, 3x3, strides 2-1-1-1 (table 7 bolds the same widths for Atari).
DMC_CONVS = ["conv32/3x3/s2", "conv32/3x3/s1", "conv32/3x3/s1", "conv32/3x3/s1"]
# A-LIX numbers of the released DMC code (S kept as S_n in [0, 1], radius 2.5 * S_n pixels): S_n 0.5
# (1.25 px), ND target 0.535, Adam lr 2e-3 on S_n (= 5e-3 on S in pixels, Adam being scale-free), betas
# (0.5, 0.999), maximum S_n 1 (2.5 px).
RELEASED_ALIX = {"S": 1.25, "nd_target": 0.535, "lr": 2.5 * 2e-3, "betas": (0.5, 0.999), "max_shift": 2.5}
# Table 6's own A-LIX numbers (the encoder's preset 'paper'): S 1.0, target 0.635, lr 0.003, beta1 0.5.
TABLE6_ALIX = {"S": 1.0, "nd_target": 0.635, "lr": 3e-3, "betas": (0.5, 0.999), "max_shift": 2.5}

# encoder layout (convs and regulariser layers in order) and the adaptive S of each DMC key
DMC_REGULARISERS = {
    "td3_alix": ([tok for conv in DMC_CONVS for tok in (conv, "alix")], RELEASED_ALIX),
    "td3_lix": ([tok for conv in DMC_CONVS for tok in (conv, "lix(1.25)")], None),  # released initial S
    "drqv2": (["shift(pad 4)", *DMC_CONVS], None),  # DrQ-v2's random shifts, pad 4
    "drqv2_adaptive": (["adaptive_shift", *DMC_CONVS], {**RELEASED_ALIX, "max_shift": 4.0}),
    "td3_noaug": (list(DMC_CONVS), None),  # augmentations OFF, no regulariser
}

# Table 7 (Atari 100k), one column for every game.
ATARI = {
    "n_timesteps": 100_000,  # the benchmark's 100k agent steps = 400k frames
    "buffer_size": 100_000,
    "train_freq": 1,  # replay period every 1 step
    "batch_size": 32,
    "learning_starts": 1600,  # minimum data before training and random exploration steps
    "learning_rate": 1e-4,
    "adam_betas": (0.9, 0.999),  # critic beta1 0.9
    "adam_eps": 1.5e-5,  # critic epsilon 0.000015 (see ATARI_DEVIATIONS)
    "max_grad_norm": 10.0,
    "gradient_steps": 2,  # critic UTD ratio 2
    "gamma": 0.99,
    "target_update_interval": 1,  # target update period 1
    "n_steps": 3,
    "hidden_dim": 256,
    "features_dim": 50,
    "sigma0": 0.1,  # exploration noisy nets parameter
    "obs_frame_stack": 4,  # frames stacked
}
# The one value the agents take from elsewhere, on purpose (docs/algorithm.md): DER's and Rainbow's Adam
# epsilon 1.5e-4; table 7 prints 0.000015.
ATARI_DEVIATIONS = {"adam_eps": 1.5e-4}
ATARI_CONVS = ["conv32/3x3/s2", "conv32/3x3/s1", "conv32/3x3/s1"]  # feature maps 32,32,32; 3x3; 2,1,1
TABLE7_ALIX = {"S": 1.0, "nd_target": 0.75, "lr": 1e-4, "betas": (0.5, 0.999), "max_shift": 2.5}
ATARI_REGULARISERS = {
    "dqn_alix": ([*ATARI_CONVS, "alix"], TABLE7_ALIX),  # A-LIX after the final ReLU only
    "der": (list(ATARI_CONVS), None),  # augmentations OFF, no regulariser
}
# Table 7's env rows: gray-scaling, down-sampling 84x84, frames stacked 4, action repetitions 4,
# reward clipping [-1, 1], max episode frames 108000 (training env defaults of make_atari100k).
ATARI_ENV = {
    "screen_size": 84,
    "frame_stack": 4,
    "frame_skip": 4,
    "clip_rewards": True,
    "max_episode_frames": 108_000,
}
# DMC env: 84x84 frames, 3 stacked, action repeat 2 (table 6 follows DrQ-v2's setup).
DMC_ENV = {"image_size": 84, "frame_stack": 3, "action_repeat": 2}


def expected(algo: str, env_id: str) -> dict:
    """The paper's values for ``algo`` on ``env_id`` (keys as :func:`observed` names them)."""
    if algo in ATARI_KEYS:
        values = {**ATARI, **ATARI_DEVIATIONS}
        layout, alix = ATARI_REGULARISERS[algo]
    else:
        values = dict(DMC_MEDIUM)
        if env_id in PAPER_HARD_TASKS:
            values |= DMC_HARD
        if env_id in EASY_TASKS:
            values |= DMC_EASY
        values |= DMC_TASK_OVERRIDES.get(env_id, {})
        layout, alix = DMC_REGULARISERS[algo]
    return values | {"encoder": layout, "alix": alix}


def tasks_of(algo: str) -> list[str]:
    return list(ATARI100K_TASKS) if algo in ATARI_KEYS else PAPER_MEDIUM_TASKS + PAPER_HARD_TASKS + EASY_TASKS


# --- reading a built model ----------------------------------------------------------------------------


def _token(module: nn.Module) -> str | None:
    if isinstance(module, nn.Conv2d):
        return (
            f"conv{module.out_channels}/{module.kernel_size[0]}x{module.kernel_size[1]}/s{module.stride[0]}"
        )
    if isinstance(module, ALIX):
        return "alix"
    if isinstance(module, LIX):
        return f"lix({module.fixed_radius:g})"
    if isinstance(module, RandomShift):
        return f"shift(pad {module.pad})"
    if isinstance(module, AdaptiveRandomShift):
        return "adaptive_shift"
    return None


def _optimizers(policy: nn.Module) -> list[th.optim.Optimizer]:
    found = {}
    for owner in [policy, *policy.modules()]:
        optimizer = owner.__dict__.get("optimizer")
        if isinstance(optimizer, th.optim.Optimizer):
            found[id(optimizer)] = optimizer
    return list(found.values())


def _linear(schedule) -> tuple[float, float, int]:
    """``(init, final, duration)`` of a linear schedule of the agent step, read back from its values."""
    init, final = schedule(0), schedule(10**9)
    duration = next(s for s in range(0, 10**8, 50_000) if schedule(s) == final)
    assert schedule(duration // 2) == pytest.approx((init + final) / 2), "not linear"
    return init, final, duration


def _same(a, b) -> bool:
    """Equal, floats to 1e-9 relative, recursing into dicts, tuples and lists."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)) and isinstance(b, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return (
            isinstance(a, (int, float)) and isinstance(b, (int, float)) and math.isclose(a, b, rel_tol=1e-9)
        )
    return a == b and isinstance(a, bool) == isinstance(b, bool)


def _one(values: set, what: str):
    assert len(values) == 1, f"{what} differs between the model's parts: {values}"
    return values.pop()


def observed(model) -> dict:
    """The hyperparameters a built model runs with, read from its attributes, modules and optimizers."""
    policy = model.policy
    groups = [g for opt in _optimizers(policy) for g in opt.param_groups]
    encoders = [m for m in policy.modules() if isinstance(m, ALIXCnn)]
    layouts = {tuple(t for t in map(_token, enc.convs) if t is not None) for enc in encoders}
    shifts = {id(m): m for m in policy.modules() if isinstance(m, AdaptiveShift)}
    for enc in encoders:  # every mixing layer of an encoder reads that encoder's one S
        assert {id(m.shift) for m in enc.convs if isinstance(m, (ALIX, AdaptiveRandomShift))} <= {
            id(enc.adaptive_shift)
        }
    alix = None
    if shifts:
        shift = next(iter(shifts.values()))
        alix = {
            "S": _one({float(s.S) for s in shifts.values()}, "S"),
            "nd_target": shift.nd_target,
            "lr": shift.lr,
            "betas": shift.betas,
            "max_shift": shift.max_shift,
        }
    std = parse_schedule(model.std_schedule) if hasattr(model, "std_schedule") else None
    out = {
        "buffer_size": model.replay_buffer.buffer_size,
        "batch_size": model.batch_size,
        "learning_starts": model.learning_starts,
        "learning_rate": _one({g["lr"] for g in groups}, "learning rate"),
        "adam_betas": _one({tuple(g["betas"]) for g in groups}, "Adam betas"),
        "train_freq": model.train_freq.frequency,
        "gradient_steps": model.gradient_steps,
        "gamma": model.gamma,
        "n_steps": model.replay_buffer.n_steps,
        "hidden_dim": policy.hidden_dim,
        "features_dim": _one(
            {m.normalized_shape[0] for m in policy.modules() if isinstance(m, nn.LayerNorm)}, "features_dim"
        ),
        "obs_frame_stack": model.replay_buffer.frame_stack,
        "encoder": list(_one(layouts, "encoder layout")),
        "alix": alix,
    }
    assert model.replay_buffer.gamma == model.gamma
    widths = [m.out_features for m in policy.modules() if hasattr(m, "out_features")]
    assert widths.count(policy.hidden_dim) >= 2, f"no {policy.hidden_dim}-wide hidden layers in {widths}"
    if std is not None:
        out["std_clip"] = model.std_clip
        out["tau"] = model.tau
        out["std_schedule"] = _linear(std)
    else:
        out["adam_eps"] = _one({g["eps"] for g in groups}, "Adam eps")
        out["max_grad_norm"] = model.max_grad_norm
        out["target_update_interval"] = model.target_update_interval
        out["sigma0"] = _one(
            {m.sigma0 for m in policy.modules() if isinstance(m, NoisyLinear)}, "noisy sigma0"
        )
    return out


def config_table(algo: str) -> dict:
    return yaml.safe_load((CONFIG_DIR / f"{algo}.yml").read_text())


def fixture_env(algo: str) -> gym.Env:
    """A fixture with the spaces of the algorithm's benchmark (Atari: 4 stacked grayscale frames)."""
    if algo in ATARI_KEYS:
        return make_env("pixel-reach-discrete", frame_stack=4, grayscale=True)
    return make_env("pixel-reach")


def build(algo: str, entry: dict):
    kwargs = {k: v for k, v in entry.items() if k != "n_timesteps"}
    return ALGORITHMS[algo](env=fixture_env(algo), device="cpu", seed=0, **kwargs)


# --- tests --------------------------------------------------------------------------------------------


def test_task_groups_are_the_papers():
    assert len(PAPER_MEDIUM_TASKS) == 12 and len(PAPER_HARD_TASKS) == 3 and len(EASY_TASKS) == 9
    assert len(ATARI100K_TASKS) == 26
    assert set(DMC_TASK_OVERRIDES) <= set(PAPER_MEDIUM_TASKS)
    assert set(ALGORITHMS) == set(DMC_KEYS + ATARI_KEYS)


def _defaults(fn) -> dict:
    return {k: p.default for k, p in inspect.signature(fn).parameters.items() if p.default is not p.empty}


def from_signatures(algo: str, entry: dict) -> dict:
    """Constructor defaults (algorithm and policy) merged with a config entry, in :func:`observed`'s keys;
    the frame stack the benchmark env's default."""
    cls = ALGORITHMS[algo]
    values = _defaults(cls.__init__) | {k: v for k, v in entry.items() if k != "policy_kwargs"}
    values |= _defaults(cls.policy_aliases[entry["policy"]].__init__) | entry.get("policy_kwargs", {})
    if "std_schedule" in values:
        values["std_schedule"] = _linear(parse_schedule(values["std_schedule"]))
    if values.get("obs_frame_stack") is None:  # the agents read it from the env
        values["obs_frame_stack"] = _defaults(make_atari100k if algo in ATARI_KEYS else DMCPixelEnv)[
            "frame_stack"
        ]
    return values


@pytest.mark.parametrize("algo", DMC_KEYS + ATARI_KEYS)
def test_every_task_entry_gives_the_papers_values(algo):
    """Constructor defaults + each task's entry = the paper's values, for every task of every key."""
    table = config_table(algo)
    assert set(table) - {"default"} == set(tasks_of(algo)), "one entry per task, nothing else"
    for env_id in tasks_of(algo):
        assert table[env_id]["policy"] == "CnnPolicy"
        values = from_signatures(algo, table[env_id])
        want = expected(algo, env_id)
        checked = set(want) & set(values)
        assert len(checked) >= len(want) - 3, sorted(set(want) - checked)  # betas, encoder, alix: built
        for key in checked:
            assert _same(values[key], want[key]), f"{algo} on {env_id}: {key} is {values[key]!r}"


BUILT = [("td3_alix", env_id) for env_id in ("dmc-cheetah-run", "dmc-quadruped-run", "dmc-walker-run")]
BUILT += [("td3_alix", "dmc-humanoid-run"), ("td3_alix", "dmc-cartpole-balance")]
BUILT += [(algo, "dmc-cheetah-run") for algo in DMC_KEYS[1:]]
BUILT += [(algo, "atari100k-pong") for algo in ATARI_KEYS]


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


@pytest.mark.parametrize(("algo", "env_id"), BUILT)
def test_built_model_runs_with_the_papers_values(algo, env_id):
    """The real model built from the entry: its attributes, modules and optimizers hold the paper's values
    (each distinct DMC entry once, every key's regulariser once)."""
    entry = config_table(algo)[env_id]
    model = build(algo, entry)
    seen = observed(model) | {"n_timesteps": entry["n_timesteps"]}
    model.env.close()
    want = expected(algo, env_id)
    assert seen.keys() == want.keys()
    for key, value in want.items():
        assert _same(seen[key], value), f"{algo} on {env_id}: {key} is {seen[key]!r}, the paper's {value!r}"
    signatures = from_signatures(algo, entry)
    assert {k: seen[k] for k in signatures if k in seen} == {
        k: signatures[k] for k in signatures if k in seen
    }


def test_configs_state_only_overrides():
    """No entry repeats a constructor default (the defaults are the paper's medium / table 7 settings)."""
    for algo in DMC_KEYS + ATARI_KEYS:
        cls = ALGORITHMS[algo]
        defaults = {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items()}
        for env_id, entry in config_table(algo).items():
            repeated = {k for k, v in entry.items() if k in defaults and defaults[k] == v and k != "policy"}
            assert not repeated, f"{algo}.yml {env_id} restates the defaults of {sorted(repeated)}"
            for key, value in entry.get("policy_kwargs", {}).items():
                assert key != "encoder_kwargs", f"{algo}.yml {env_id}: the regulariser is the key's own"
                assert value != inspect.signature(cls.policy_aliases["CnnPolicy"]).parameters[key].default


def test_presets_are_the_tables_a_lix_numbers():
    """``preset='paper'`` gives table 6's A-LIX numbers, the Atari default table 7's."""
    space = gym.spaces.Box(0, 255, (9, 84, 84), "uint8")

    def alix_of(**kwargs) -> dict:
        shift = ALIXCnn(space, **kwargs).adaptive_shift
        keys = ("nd_target", "lr", "betas", "max_shift")
        return {"S": float(shift.S), **{k: getattr(shift, k) for k in keys}}

    assert _same(alix_of(preset="paper"), TABLE6_ALIX)
    assert _same(alix_of(preset="released"), RELEASED_ALIX)
    assert _same(alix_of(arch="atari"), TABLE7_ALIX)


def test_env_defaults_are_the_tables():
    def defaults(fn) -> dict:
        return {k: p.default for k, p in inspect.signature(fn).parameters.items()}

    assert {k: defaults(DMCPixelEnv)[k] for k in DMC_ENV} == DMC_ENV
    assert {k: defaults(make_atari100k)[k] for k in ATARI_ENV} == ATARI_ENV
    env = gym.make("atari100k-pong")  # grayscale 84x84, 4 stacked: (4, 84, 84) uint8
    assert env.observation_space.shape == (4, 84, 84)
    env.close()
