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
from timing import dispatches, print_targets  # noqa: E402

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
# The dispatch counter, on examples counted by hand
# ------------------------------------------------------------------------------------------------
@th.library.custom_op("test_benchmarks::twice_plus_one", mutates_args=())
def twice_plus_one(x: th.Tensor) -> th.Tensor:
    return x * 2 + 1  # two aten ops inside a custom one


@twice_plus_one.register_fake
def _(x: th.Tensor) -> th.Tensor:
    return th.empty_like(x)


def three_ops(x: th.Tensor) -> th.Tensor:
    return ((x + 1) * 2).relu()  # add (its scalar wrapped by an inner aten::to), mul, relu


def mm_then_pointwise(x: th.Tensor) -> th.Tensor:
    return (th.mm(x, x) + 1).relu().sum()


def test_dispatches_counts_top_level_aten_ops_and_the_kernels_compiled_graphs_launch():
    x = th.randn(16, 16)
    assert dispatches(lambda: three_ops(x)) == 3
    assert dispatches(lambda: twice_plus_one(x).relu()) == 3  # mul and add inside the custom op, relu
    assert dispatches(lambda: mm_then_pointwise(x)) == 4
    fused, with_mm, custom = (th.compile(f) for f in (three_ops, mm_then_pointwise, twice_plus_one))
    for compiled in (fused, with_mm, custom):
        compiled(x)  # compiles
    assert dispatches(lambda: fused(x)) == 1  # one fused C++ kernel
    assert dispatches(lambda: with_mm(x)) == 2  # aten::mm (an extern kernel), then one fused kernel
    assert dispatches(lambda: custom(x)) == 2  # the graph calls the custom op as it is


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


@pytest.mark.parametrize("script", [bench_td3, bench_e2e], ids=["bench_td3", "bench_e2e"])
def test_the_benchmarks_take_rows_and_an_env_and_refuse_others_in_one_line(script, capsys):
    args = script.arguments(["--env", "pixel-reach", "--rows", "compiled-fast,eager"])
    assert (args.env, args.rows) == ("pixel-reach", ("compiled-fast", "eager"))
    assert script.arguments([]).rows == ("eager", "fast", "compiled", "compiled-fast")
    for flag, value, message in [
        ("--rows", "eager,jit", "must be a comma list of distinct eager, fast, compiled, compiled-fast"),
        ("--rows", "fast,fast", "must be a comma list of distinct"),
        ("--env", "dmc-cheetah-walk", "must be a registered env id"),
    ]:
        with pytest.raises(SystemExit):
            script.arguments([flag, value])
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"argument {flag}: {message}" in err and repr(value) in err, err


def test_bench_td3_targets_are_the_ratios_of_the_rows_that_ran():
    ms = {"td3_alix float32": 2.5, "td3_noaug float32": 2.0, "td3_alix compiled float32": 1.5}
    counts = {"td3_alix float32": 1000, "td3_noaug float32": 500, "td3_alix compiled float32": 200}
    found = bench_td3.targets({"ms": ms, "dispatches": counts})
    assert found == [
        ("td3_alix float32 / td3_noaug float32", 1.25, "<=", 1.15),
        ("td3_alix compiled float32 / td3_alix float32", 0.6, "<=", 0.80),
        ("dispatches: td3_alix compiled float32 / td3_alix float32", 0.2, "<=", 0.25),
        ("dispatches: td3_alix float32 / td3_noaug float32", 2.0, "<=", 1.30),
    ]


def test_bench_e2e_names_the_fastest_switch_set_of_td3_alix():
    rate = {"td3_alix float32": 2.0, "td3_alix compiled float32": 6.0, "td3_noaug float32": 9.0}
    assert bench_e2e.targets(rate) == [
        ("fastest switch set (td3_alix compiled float32) frames/s / float32", 3.0, ">=", 2.6)
    ]
    rate["td3_alix bf16 + channels_last"] = 1.0
    assert bench_e2e.targets({**rate, "td3_alix compiled float32": 1.5}) == [
        ("td3_alix bf16 + channels_last frames/s / float32", 0.5, ">=", 1.5),
        ("fastest switch set (td3_alix float32) frames/s / float32", 1.0, ">=", 2.6),
    ]


def test_gpu_check_bounds_its_time_and_passes_the_benchmarks_valid_flags():
    listed = subprocess.run(
        ["bash", str(BENCH / "gpu_check.sh"), "--dry-run"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    steps = [line.split("\t") for line in listed.splitlines()]  # limit, name, command
    assert sum(int(limit) for limit, *_ in steps) < 10 * 60
    scripts = {"bench_td3.py": bench_td3, "bench_e2e.py": bench_e2e}
    benches = [shlex.split(command)[1:] for *_, command in steps if "benchmarks/bench_" in command]
    assert {Path(bench[0]).name for bench in benches} == set(scripts), listed
    for bench in benches:  # the flags each step passes are the script's own
        scripts[Path(bench[0]).name].arguments(bench[1:])


def test_bench_layers_critic_part_runs():
    out = run_script("bench_layers.py", "--part", "critic", "--batch", "8", "--repeats", "1")
    assert {"separate Q heads", "ensemble Q heads"} <= set(row_names(out)), out


# ------------------------------------------------------------------------------------------------
# The scripts at a tiny size on the fixture env (compiling rows, and DMC's, marked slow)
# ------------------------------------------------------------------------------------------------
TINY = ("--env", "pixel-reach", "--batch", "8", "--hidden-dim", "32")


def assert_td3_targets(out: str, expected: list[tuple[str, str, str]]) -> None:
    """Exactly the ``expected`` :data:`bench_td3.TARGETS` lines ``(what, row, over)`` are printed."""
    printed = re.findall(r"^(.+?)\s+\d+\.\d\d  target <= (\d\.\d\d)  (?:met|NOT met)$", out, re.M)
    bounds = {bench_td3.target_name(w, r, o): f"{b:.2f}" for w, r, o, b in bench_td3.TARGETS}
    assert printed == [(bench_td3.target_name(*t), bounds[bench_td3.target_name(*t)]) for t in expected], out


def table_rows(out: str) -> dict[str, list[str]]:
    """The rows of the ms table: the name, then the numbers (ms, ratio, dispatches)."""
    table = out.split("\nagent", 1)[1].split("\n\n", 1)[0].splitlines()[1:]
    return {
        name: numbers.split() for name, numbers in (re.match(r"(.+?)\s{2,}(\d.*)", r).groups() for r in table)
    }


def test_bench_td3_on_the_fixture_env_prints_ms_dispatches_and_targets_of_eager_and_fast_rows():
    out = run_script("bench_td3.py", *TINY, "--repeats", "1", "--rows", "eager,fast")
    assert "pixel-reach's spaces, batch 8" in out
    assert "SB3 TD3('CnnPolicy') skipped: its NatureCNN needs images of >= 36 px" in out
    rows = table_rows(out)
    assert list(rows) == [
        "td3_alix float32",
        "td3_alix bf16 + channels_last",
        "td3_noaug float32",
        "td3_noaug bf16 + channels_last",
        "plain PyTorch DrQ-v2",
    ], out
    counts = {name: int(numbers[2]) for name, numbers in rows.items()}  # whole dispatches per update
    assert counts["td3_alix float32"] > counts["td3_noaug float32"] > 100, out
    assert "compile time" not in out
    assert_td3_targets(
        out,
        [
            ("ms", "td3_alix bf16 + channels_last", "td3_alix float32"),
            ("ms", "td3_alix float32", "td3_noaug float32"),
            ("ms", "td3_noaug float32", "plain PyTorch DrQ-v2"),
            ("dispatches", "td3_alix float32", "td3_noaug float32"),
        ],
    )


@pytest.mark.slow
def test_bench_td3_prints_the_compiled_rows_their_compile_time_and_target():
    out = run_script("bench_td3.py", *TINY, "--repeats", "1", "--rows", "compiled")
    rows = table_rows(out)
    assert list(rows) == ["td3_alix compiled float32", "td3_noaug compiled float32"], out
    assert all(int(numbers[2]) > 0 for numbers in rows.values()), out
    compile_times = out.split("compile time: first call (2 updates, compiling included), s\n", 1)[1]
    for name in rows:
        assert re.search(rf"^{re.escape(name)}\s+\d+\.\d$", compile_times, re.M), out
    assert_td3_targets(out, [("ms", "td3_alix compiled float32", "td3_noaug compiled float32")])


@pytest.mark.slow
def test_bench_td3_prints_the_sb3_row_on_dmc():
    out = run_script(
        "bench_td3.py", "--batch", "8", "--repeats", "1", "--hidden-dim", "32", "--rows", "eager"
    )
    assert "SB3 TD3('CnnPolicy')" in table_rows(out), out


E2E_TINY = (*TINY, "--updates", "2", "--repeats", "1", "--learning-starts", "10")


def test_bench_e2e_on_the_fixture_env_prints_frames_per_second_and_the_targets():
    out = run_script("bench_e2e.py", *E2E_TINY, "--rows", "eager,fast")
    assert "4 frames per agent" in out  # 2 updates x 2 agent steps x pixel-reach's action repeat 1
    assert list(table_rows(out)) == list(bench_e2e.agents(("eager", "fast"))), out
    assert re.search(
        r"^td3_alix bf16 \+ channels_last frames/s / float32\s+\d+\.\d\d  target >= 1.50", out, re.M
    )
    assert re.search(
        r"^fastest switch set \(td3_alix .+\) frames/s / float32\s+\d+\.\d\d  target >= 2.60", out, re.M
    )


@pytest.mark.slow
def test_bench_e2e_runs_the_compiled_rows():
    out = run_script("bench_e2e.py", *E2E_TINY, "--rows", "eager,compiled")
    assert list(table_rows(out)) == list(bench_e2e.agents(("eager", "compiled"))), out
    assert re.search(
        r"^fastest switch set \(td3_alix .+\) frames/s / float32\s+\d+\.\d\d  target >= 2.60", out, re.M
    )


@pytest.mark.slow
def test_bench_e2e_prints_frames_per_second_on_dmc():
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
        *("--rows", "eager"),
    )
    assert "8 frames per agent" in out  # 2 updates x 2 agent steps x action repeat 2
    assert re.search(
        r"fastest switch set \(td3_alix float32\) frames/s / float32\s+1\.00  target >= 2.60", out
    ), out


@pytest.mark.slow
def test_bench_dqn_prints_each_agent():
    out = run_script("bench_dqn.py", "--steps", "4", "--repeats", "1", "--learning-starts", "40")
    assert {"dqn_alix", "dqn_alix fast", "der", "sb3_dqn"} <= set(row_names(out)), out
