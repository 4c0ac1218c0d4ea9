"""The benchmarks: their hand-written parts against naive references, and each script's main path at
a tiny size (the scripts whose tiny run still takes over 20 s on two shared cores are marked slow)."""

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import configure

import sb3_alix.envs  # noqa: F401
from sb3_alix.td3_alix import TD3ALIX, TD3NoAug

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
sys.path.insert(0, str(BENCH))  # the scripts import each other (timing, bench_td3) by module name
import bench_e2e  # noqa: E402
import bench_td3  # noqa: E402
import profile_update  # noqa: E402
from timing import print_targets  # noqa: E402

SMALL = dict(buffer_size=300, learning_starts=0, batch_size=8, seed=0, policy_kwargs=dict(hidden_dim=32))


def run_script(name: str, *args: str) -> str:
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    result = subprocess.run(
        [sys.executable, str(BENCH / name), *args], cwd=ROOT, env=env, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout


def row_names(output: str) -> list[str]:
    """The first column of every table row: the text before the first run of 2+ spaces and a number."""
    return [m.group(1) for m in re.finditer(r"^(\S.*?)\s{2,}-?\d", output, flags=re.MULTILINE)]


# ------------------------------------------------------------------------------------------------
# bench_td3's hand-written DrQ-v2 update
# ------------------------------------------------------------------------------------------------
def test_plain_drqv2_has_the_networks_of_td3_noaug():
    env = gym.make("pixel-reach")
    model = TD3NoAug("CnnPolicy", env, **{**SMALL, "policy_kwargs": dict(hidden_dim=32, q_heads="ensemble")})
    plain = bench_td3.PlainDrQV2(env.observation_space.shape, env.action_space.shape[0], hidden=32)
    for ours, theirs in [
        (model.encoder, plain.encoder),
        (model.actor, plain.actor),
        (model.critic, plain.critic),
        (model.critic_target, plain.critic_target),
    ]:
        assert sorted(tuple(p.shape) for p in ours.parameters()) == sorted(
            tuple(p.shape) for p in theirs.parameters()
        )


def test_plain_update_steps_critic_actor_and_the_polyak_target():
    th.manual_seed(0)
    env = gym.make("pixel-reach")
    shape, action_dim = env.observation_space.shape, env.action_space.shape[0]
    agent = bench_td3.PlainDrQV2(shape, action_dim, hidden=32)
    replay = bench_td3.EpisodeReplay(2, shape, action_dim, np.random.default_rng(0))
    before = {name: p.detach().clone() for name, p in agent.named_parameters()}
    target_before = [p.detach().clone() for p in agent.critic_target.parameters()]
    bench_td3.plain_update(agent, replay, batch=8, device="cpu")
    for name, p in agent.named_parameters():
        assert not th.equal(p, before[name]), f"{name} did not change"
    for old, new, target in zip(
        target_before, agent.critic.parameters(), agent.critic_target.parameters(), strict=True
    ):
        th.testing.assert_close(target, old + 0.01 * (new - old), rtol=0, atol=1e-7)


def test_episode_replay_stacks_frames_and_sums_n_step_rewards():
    shape, n, batch = (9, 4, 4), 3, 16
    replay = bench_td3.EpisodeReplay(3, shape, 2, np.random.default_rng(1), n=n)
    replay.rng = np.random.default_rng(7)
    obs, action, reward, discount, next_obs = replay.sample(batch, "cpu")
    rng = np.random.default_rng(7)  # the same draws, in sample's order
    episode, step = rng.integers(0, 3, batch), rng.integers(0, bench_td3.EPISODE - n + 1, batch)
    for b, (e, t) in enumerate(zip(episode, step, strict=True)):
        for got, last in ((obs[b], t), (next_obs[b], t + n)):  # frames last-2..last, none before 0
            expected = np.concatenate([replay.frames[e, max(last - k, 0)] for k in (2, 1, 0)])
            np.testing.assert_array_equal(got.numpy(), expected)
        np.testing.assert_array_equal(action[b].numpy(), replay.actions[e, t])
        expected = sum(0.99**k * float(replay.rewards[e, t + k]) for k in range(n))
        assert reward[b, 0].item() == pytest.approx(expected, rel=1e-6)
        assert discount[b, 0].item() == pytest.approx(0.99**n, rel=1e-6)


def test_print_targets_says_whether_each_is_met(capsys):
    print_targets(
        [("fast / slow", 0.6, "<=", 0.65), ("a / b", 1.2, "<=", 1.15), ("frames/s", 1.6, ">=", 1.5)]
    )
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "targets"
    assert lines[1].endswith("target <= 0.65  met")
    assert lines[2].endswith("target <= 1.15  NOT met")
    assert lines[3].endswith("target >= 1.50  met")


# ------------------------------------------------------------------------------------------------
# profile_update's attribution
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fast", [{}, dict(precision="bf16", channels_last=True)], ids=["float32", "fast"])
def test_profile_gives_every_microsecond_of_an_update_to_one_part(fast):
    model = TD3ALIX("CnnPolicy", gym.make("pixel-reach"), **SMALL, **fast)
    bench_td3.fill(model, 200, np.random.default_rng(0))
    model.set_logger(configure(None, [""]))
    model.train(gradient_steps=1, batch_size=8)
    events = profile_update.profiled_updates(model, batch=8, updates=2)
    parts = profile_update.attribute(events, updates=2)
    assert list(parts) == list(profile_update.PARTS)
    total_ms = sum(e.cpu_time_total for e in events if e.name == profile_update.UPDATE) / 1000 / 2
    assert sum(parts.values()) == pytest.approx(total_ms, rel=1e-9)
    # each part ran ops of its own: the conv backward, the mixing's adjoint, ND in backward, Adam...
    assert all(ms > 0 for ms in parts.values()), parts
    # the hooks and the sampler wrapper are gone afterwards
    assert not any(m._forward_pre_hooks for m in model.policy.modules())
    assert "sample" not in vars(model.replay_buffer)


def test_profile_update_prints_each_part():
    out = run_script(
        "profile_update.py", "--batch", "8", "--updates", "1", "--hidden-dim", "32", "--env-steps", "2"
    )
    rows = row_names(out)
    for part in (*profile_update.PARTS, "update (profiled)", "update (unprofiled)"):
        assert part in rows, out
    for part in ("env step + render", "acting (predict)", "update"):
        assert part in rows, out
    assert "retain_freed_memory() on" in out


# ------------------------------------------------------------------------------------------------
# The command lines
# ------------------------------------------------------------------------------------------------
def test_bench_e2e_refuses_updates_that_do_not_split_into_the_repeats(capsys):
    with pytest.raises(SystemExit):
        bench_e2e.arguments(["--updates", "3", "--repeats", "2"])
    assert "--updates (3) must be a multiple of --repeats (2)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench_td3.arguments(["--batch", "0"])
    assert "--batch must be >= 1, got 0" in capsys.readouterr().err


def test_gpu_check_parses_bounds_its_time_and_passes_valid_flags():
    script = BENCH / "gpu_check.sh"
    subprocess.run(["bash", "-n", str(script)], check=True)
    text = script.read_text()
    assert "set -euo pipefail" in text
    steps = [line.split() for line in text.splitlines() if "benchmarks/" in line and '"$PY"' in line]
    assert [step[3] for step in steps] == ["benchmarks/bench_td3.py", "benchmarks/bench_e2e.py"]
    for step in steps:
        assert step[0] == "timeout", step
    assert sum(int(step[1]) for step in steps) < 8 * 60
    # the flags each step passes are the script's own
    bench_td3.arguments(shlex.split(" ".join(steps[0][4:])))
    bench_e2e.arguments(shlex.split(" ".join(steps[1][4:])))


def test_bench_layers_critic_part_runs():
    out = run_script("bench_layers.py", "--part", "critic", "--batch", "8", "--repeats", "1")
    assert {"separate Q heads", "ensemble Q heads"} <= set(row_names(out)), out


# ------------------------------------------------------------------------------------------------
# The other scripts at a tiny size: 30-60 s each on two shared cores
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_bench_td3_prints_every_row_and_the_targets():
    out = run_script("bench_td3.py", "--batch", "8", "--repeats", "1", "--hidden-dim", "32")
    rows = row_names(out)
    for name in (
        "td3_alix float32",
        "td3_alix bf16 + channels_last",
        "td3_alix bf16",
        "td3_alix channels_last",
        "td3_noaug float32",
        "td3_noaug bf16 + channels_last",
        "SB3 TD3('CnnPolicy')",
        "plain PyTorch DrQ-v2",
    ):
        assert name in rows, out
    for row, over, bound in bench_td3.TARGETS:
        assert re.search(rf"^{re.escape(f'{row} / {over}')}\s+\d+\.\d\d  target <= {bound:.2f}", out, re.M), (
            out
        )


@pytest.mark.slow
def test_bench_e2e_prints_frames_per_second_of_each_agent_and_the_target():
    out = run_script(
        "bench_e2e.py",
        *(
            "--updates",
            "2",
            "--repeats",
            "1",
            "--learning-starts",
            "10",
            "--batch",
            "8",
            "--hidden-dim",
            "32",
        ),
    )
    assert "8 frames per agent" in out  # 2 updates x 2 agent steps x action repeat 2
    assert set(bench_e2e.AGENTS) <= set(row_names(out)), out
    assert re.search(r"frames/s / float32\s+\d+\.\d\d  target >= 1.50", out), out


@pytest.mark.slow
def test_bench_dqn_prints_each_agent():
    out = run_script("bench_dqn.py", "--steps", "4", "--repeats", "1", "--learning-starts", "40")
    assert {"dqn_alix", "dqn_alix fast", "der", "sb3_dqn"} <= set(row_names(out)), out
