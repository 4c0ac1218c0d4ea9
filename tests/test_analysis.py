"""The offline self-overfitting experiment (paper section 3.2, Table 2): data, SARSA, outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_alix.analysis.agents import AGENTS, AgentData, AgentSpec, OfflineAgent
from sb3_alix.analysis.dataset import (
    DataSettings,
    OfflineDataset,
    load_or_collect,
    nstep_rewards,
    nstep_windows,
)
from sb3_alix.analysis.measurements import CriticProbe
from sb3_alix.analysis.offline import OfflineCommand, OfflineConfig, main, parse_command, run_experiment
from sb3_alix.analysis.report import load_results, markdown_table
from sb3_alix.analysis.report import main as report_main

# 0.2 s episodes = 10 agent steps: 35 transitions are 3 completed episodes and a cut one
TINY = DataSettings(transitions=35, image_size=24, fast_render=True, episode_seconds=0.2, seed=3)
GAMMA = 0.9
SAVED = Path(__file__).resolve().parents[1] / "docs" / "analysis"  # the runs docs/analysis.md shows


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[OfflineDataset, Path]:
    cache = tmp_path_factory.mktemp("cache")
    data, _, cached = load_or_collect(TINY, cache)
    assert not cached
    return data, cache


def test_collected_data_has_pixels_states_and_the_envs_stacks(tiny):
    data, _ = tiny
    n = TINY.transitions
    assert data.observations(np.arange(n)).shape == (n, 9, 24, 24)
    assert data.observations(np.arange(n), next_obs=True).dtype == np.uint8
    assert data.states.shape == data.next_states.shape == (n, 17)  # cheetah: 8 positions + 9 velocities
    assert data.actions.shape == data.next_actions.shape == (n, 6)
    assert np.abs(data.actions).max() <= 1.0
    assert np.flatnonzero(data.truncated).tolist() == [9, 19, 29] and not data.terminated.any()
    inside = ~data.episode_ends[:-1]  # a' is the data's next action within an episode
    np.testing.assert_array_equal(data.next_actions[:-1][inside], data.actions[1:][inside])
    np.testing.assert_array_equal(data.states[1:][inside], data.next_states[:-1][inside])

    # replaying the actions gives exactly the stored pixel stacks and states
    env = TINY.make_env()
    obs, info = env.reset(seed=TINY.seed * 100_003)
    for t in range(12):  # across the first episode's end
        if t == 10:
            obs, info = env.reset(seed=TINY.seed * 100_003 + 1)
        np.testing.assert_array_equal(data.observations(np.array([t]))[0], obs)
        np.testing.assert_array_equal(data.states[t], info["state"])
        obs, reward, _, _, info = env.step(data.actions[t])
        np.testing.assert_array_equal(data.observations(np.array([t]), next_obs=True)[0], obs)
        assert data.rewards[t] == pytest.approx(reward)
    env.close()


def test_cache_skips_collection_and_is_keyed_by_the_settings(tiny):
    data, cache = tiny
    again, path, cached = load_or_collect(TINY, cache)
    assert cached and path.parent == cache
    np.testing.assert_array_equal(again.frames, data.frames)
    np.testing.assert_array_equal(again.next_actions, data.next_actions)
    assert DataSettings(transitions=35, image_size=32).key() != TINY.key()


def test_mc_returns_match_a_hand_computation(tiny):
    data, _ = tiny
    returns, valid = data.mc_returns(GAMMA)
    assert valid.tolist() == [True] * 30 + [False] * 5  # the cut last episode has none
    for t in range(30):
        end = (t // 10) * 10 + 9
        expected = sum(GAMMA ** (k - t) * float(data.rewards[k]) for k in range(t, end + 1))
        assert returns[t] == pytest.approx(expected, rel=1e-6, abs=1e-9)
    np.testing.assert_allclose(data.episode_returns(), [data.rewards[i : i + 10].sum() for i in (0, 10, 20)])


def test_nstep_windows_stop_at_episode_ends():
    ends = np.array([False, False, True, False, False, False])  # an episode of 3, then a cut one
    assert nstep_windows(ends, 1).tolist() == [0, 1, 2, 3, 4, 5]
    assert nstep_windows(ends, 2).tolist() == [1, 2, 2, 4, 5, 5]
    last = nstep_windows(ends, 10)
    assert last.tolist() == [2, 2, 2, 5, 5, 5]
    sums, discounts = nstep_rewards(np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), last, 0.5)
    np.testing.assert_allclose(sums, [1 + 1 + 0.75, 2 + 1.5, 3, 4 + 2.5 + 1.5, 5 + 3, 6])
    np.testing.assert_allclose(discounts, [0.125, 0.25, 0.5, 0.125, 0.25, 0.5])


def _hand_made_states_dataset() -> OfflineDataset:
    """Four transitions of 2-d states in one episode that ends by a time limit."""
    rng = np.random.default_rng(0)
    states = rng.normal(size=(5, 2)).astype(np.float32)
    actions = rng.uniform(-1, 1, size=(5, 1)).astype(np.float32)
    return OfflineDataset(
        frames=np.zeros((0, 3, 1, 1), np.uint8),
        obs_frames=np.zeros((4, 3), np.int64),
        next_obs_frames=np.zeros((4, 3), np.int64),
        states=states[:4],
        next_states=states[1:],
        actions=actions[:4],
        next_actions=actions[1:],  # the last one: the policy's draw at the final state
        rewards=np.array([0.0, 1.0, 0.0, 2.0], np.float32),
        terminated=np.zeros(4, bool),
        truncated=np.array([False, False, False, True]),
    )


def test_sarsa_target_bootstraps_with_the_data_next_action():
    data = _hand_made_states_dataset()
    spec = AgentSpec("states", inputs="state", n_step=2)
    agent_data = AgentData(data, spec, GAMMA, "cpu")
    th.manual_seed(0)
    agent = OfflineAgent(spec, (2,), 1, hidden_dim=16)
    th.nn.init.normal_(agent.critic_target.q1[-1].weight)  # Q' depends clearly on the action
    batch = agent_data.batch(np.arange(4))
    target = agent.td_target(batch).squeeze(1)

    last = [1, 2, 3, 3]  # 2-step windows; the last one stops at the episode's end
    for t, m in zip(range(4), (2, 2, 2, 1), strict=True):
        s_next = th.as_tensor(data.next_states[last[t]])[None]
        a_next = th.as_tensor(data.next_actions[last[t]])[None]
        q_next = th.min(*agent.critic_target(s_next, a_next)).item()
        reward = sum(GAMMA**i * data.rewards[t + i] for i in range(m))
        assert target[t].item() == pytest.approx(reward + GAMMA**m * q_next, rel=1e-5)
    # another next action gives another target: the target reads a' from the data
    data.next_actions[:] = -data.next_actions
    other = agent.td_target(AgentData(data, spec, GAMMA, "cpu").batch(np.arange(4))).squeeze(1)
    assert not th.allclose(other, target)


def test_pixel_agents_start_identical_and_frozen_encoders_stay_fixed(tiny):
    data, _ = tiny
    nets = {}
    for name in ("non_augmented", "alix", "frozen_random"):
        th.manual_seed(7)
        nets[name] = OfflineAgent(AGENTS[name], (9, 24, 24), 6, hidden_dim=32)
    for name in ("alix", "frozen_random"):
        for a, b in zip(nets["non_augmented"].parameters(), nets[name].parameters(), strict=True):
            assert th.equal(a, b)
    frozen, agent_data = nets["frozen_random"], AgentData(data, AGENTS["frozen_random"], GAMMA, "cpu")
    before = [p.clone() for p in frozen.encoder.parameters()]
    head = frozen.critic.q1[0].weight.clone()
    frozen.train(True)
    frozen.evaluation_step(agent_data.batch(np.arange(16)))
    assert all(th.equal(b, p) for b, p in zip(before, frozen.encoder.parameters(), strict=True))
    assert not th.equal(head, frozen.critic.q1[0].weight)

    th.manual_seed(8)
    pretrained = OfflineAgent(
        AGENTS["frozen_pretrained"], (9, 24, 24), 6, hidden_dim=32, pretrained_encoder=nets["alix"].encoder
    )
    copied = [m.weight for m in pretrained.encoder.convs if isinstance(m, th.nn.Conv2d)]
    source = [m.weight for m in nets["alix"].encoder.convs if isinstance(m, th.nn.Conv2d)]
    assert all(th.equal(a, b) for a, b in zip(copied, source, strict=True))


def test_offline_agent_is_the_critic_that_is_measured(tiny):
    """The agent implements the diagnostics' Critic itself; S and ND land under training's keys, and
    measuring leaves S where training put it."""
    data, _ = tiny
    agent_data = AgentData(data, AGENTS["alix"], GAMMA, "cpu")
    th.manual_seed(0)
    agent = OfflineAgent(AGENTS["alix"], (9, 24, 24), 6, hidden_dim=32)
    batch = agent_data.batch(np.arange(16))
    agent.train(True)
    agent.evaluation_step(batch)
    nd, shift = agent.encoder.nd_probe.last_nd.item(), agent.encoder.adaptive_shift.S.clone()
    assert shift.item() != 1.25  # the evaluation step moved S

    target = agent.td_target(batch)
    outputs = agent.outputs(agent.encode(batch.observations), batch.actions)
    assert agent.module is agent and agent.target_values(target) is target
    assert [tuple(q.shape) for q in agent.q_values(outputs)] == [(16, 1), (16, 1)]
    mse = sum(((q - target) ** 2).mean().item() for q in outputs)
    assert agent.td_loss(outputs, target).item() == pytest.approx(mse, rel=1e-6)

    row = CriticProbe(agent_data, np.arange(16)).measure(agent)
    assert row["alix/S"] == shift.item() and row["alix/nd"] == pytest.approx(nd)
    assert th.equal(agent.encoder.adaptive_shift.S, shift)


@pytest.mark.parametrize("name", sorted(str(p.relative_to(SAVED)) for p in SAVED.rglob("results.json")))
def test_saved_results_in_the_docs_carry_todays_keys(name):
    """The runs under docs/analysis/ are read as written: their tables redraw from their results.json."""
    path = SAVED / name
    results = load_results(path)
    for agent in results["agents"].values():
        for run in agent["seeds"].values():
            assert all({"alix/S", "alix/nd", "td_loss_zero_reward"} <= set(row) for row in run["evaluation"])
    assert markdown_table(results) == (path.parent / "table.md").read_text()


def test_scale_flags():
    assert parse_command([]) == (OfflineCommand(), OfflineConfig())
    assert parse_command(["--seeds", "0", "1"])[1].scale == "reduced"  # the defaults, given
    command, paper = parse_command(["--paper-scale", "--seeds", "5", "--device", "cpu", "--workers", "2"])
    assert command == OfflineCommand(paper_scale=True, workers=2)
    assert (paper.transitions, paper.batch_size, paper.image_size, paper.fast_render) == (
        15_000,
        256,
        84,
        False,
    )
    assert paper.seeds == (5,) and paper.device == "cpu" and paper.scale == "paper, modified"


def test_command_writes_table_2_beside_the_paper_and_the_plots(tmp_path):
    out = tmp_path / "out"
    argv = [
        "--transitions", "500", "--image-size", "24", "--eval-steps", "6", "--improve-steps", "4",
        "--batch-size", "8", "--seeds", "0", "--eval-episodes", "1", "--log-every", "3",
        "--fixed-batch", "16", "--agents", "augmented", "non_augmented", "alix", "frozen_pretrained",
        "proprioceptive", "--out", str(out), "--cache-dir", str(tmp_path / "cache"), "--threads", "2",
        "--heldout-transitions", "500",
    ]  # fmt: skip
    assert main(argv) == 0
    table = (out / "table.md").read_text()
    for paper in ("86.5 ± 11.3", "9.2 ± 12.1", "79.1 ± 7.7", "77.6 ± 18.5", "0.021", "-1.05", "15,000"):
        assert paper in table
    results = json.loads((out / "results.json").read_text())
    run = results["agents"]["augmented"]["seeds"]["0"]
    assert [row["step"] for row in run["evaluation"]] == [0, 3, 6]
    assert f"| Augmented | {run['final_td_loss']:.4f} | 0.021 |" in table
    assert results["data"]["transitions"] == 500 and results["config"]["scale"] == "reduced, modified"
    assert results["agents"]["proprioceptive"]["seeds"]["0"]["evaluation"][-1]["nd_instant_released"] is None
    assert run["evaluation"][-1]["jacobian_frobenius"] > 0
    # held-out episodes: other seeds' data, their own fixed batch, Q statistics only
    assert results["heldout_data"]["transitions"] == 500
    assert results["heldout_data"]["path"] != results["data"]["path"]
    last = run["evaluation"][-1]
    assert -1 <= last["heldout_pearson_q_mc"] <= 1 and "heldout_jacobian_frobenius" not in last
    assert "held-out: Pearson(Q, MC return)" in table and "500 transitions, 1 episodes" in table
    assert len(run["returns"]) == 1
    for png in ("fig2_td_loss.png", "fig3_q_pearson.png", "fig7_nd.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    assert (out / "curves.csv").read_text().count("\naugmented,0,evaluation,") == 3
    assert report_main([str(out / "results.json"), "--out", str(tmp_path / "redrawn")]) == 0  # saved curves
    assert (tmp_path / "redrawn" / "table.md").read_text() == table
    # the callback's measurement and keys (docs/diagnostics.md), and training's S and ND keys
    callback_keys = {
        "nd_instant_released", "nd_instant_paper", "nd_accumulated_released", "nd_accumulated_paper",
        "nd_features_released", "pearson_q_target", "pearson_q_mc", "td_loss_zero_reward",
        "td_loss_nonzero_reward", "q_mean", "q_std", "jacobian_frobenius",
    }  # fmt: skip
    assert callback_keys <= set(last) and {"alix/S", "alix/nd"} <= set(last)
    assert run["evaluation"][-1]["alix/S"] is None  # the augmented agent has no S
    alix = results["agents"]["alix"]["seeds"]["0"]["evaluation"]
    assert alix[0]["alix/S"] == 1.25 and alix[0]["alix/nd"] is None and alix[-1]["alix/nd"] > 0


@pytest.mark.slow
def test_seed_workers_give_the_sequential_results(tmp_path):
    config = OfflineConfig(
        transitions=500, image_size=24, eval_steps=4, improve_steps=2, batch_size=8, seeds=(0, 1),
        eval_episodes=1, log_every=2, fixed_batch=16, heldout_transitions=0,
        agents=("non_augmented", "proprioceptive"),
    )  # fmt: skip
    sequential = run_experiment(config, tmp_path)
    parallel = run_experiment(config, tmp_path, workers=2, worker_threads=1)
    assert parallel["workers"] == 2 and sequential["workers"] == 1
    for name in config.agents:
        for seed in ("0", "1"):
            a, b = sequential["agents"][name]["seeds"][seed], parallel["agents"][name]["seeds"][seed]
            assert b["final_td_loss"] == pytest.approx(a["final_td_loss"], rel=1e-4)
            assert b["evaluation"][-1]["q_mean"] == pytest.approx(a["evaluation"][-1]["q_mean"], rel=1e-4)
    seed_0, seed_1 = (sequential["agents"]["non_augmented"]["seeds"][s]["final_td_loss"] for s in "01")
    assert seed_0 != seed_1


ROOT = Path(__file__).resolve().parents[1]
LATE_KEYS = ("pearson_q_target", "pearson_q_mc", "heldout_pearson_q_target", "heldout_pearson_q_mc")


def late_averages(results: dict) -> dict[str, dict[str, float]]:
    """For each Pearson curve and agent: the mean over the second half of the logged points, then
    the mean over seeds."""

    def late(name: str, key: str) -> float:
        runs = results["agents"][name]["seeds"].values()
        halves = [r["evaluation"][len(r["evaluation"]) // 2 :] for r in runs]
        return float(np.mean([np.mean([row[key] for row in half]) for half in halves]))

    values = {key: {name: late(name, key) for name in results["agents"]} for key in LATE_KEYS}
    print(f"late-training averages: {values}")
    return values


@pytest.fixture(scope="module")
def reduced_late_pearsons() -> dict[str, dict[str, float]]:
    """The reduced default scale for augmented, non-augmented and A-LIX (2 seeds in 2 workers)."""
    config = OfflineConfig(agents=("augmented", "non_augmented", "alix"))
    return late_averages(run_experiment(config, ROOT / "logs" / "analysis_cache", workers=2))


@pytest.mark.science
def test_reduced_non_augmented_critic_fits_its_own_targets_most(reduced_late_pearsons):
    """Paper section 3.2, Figure 3 (right): without augmentation Pearson(Q, target) is highest."""
    target = reduced_late_pearsons["pearson_q_target"]
    assert target["non_augmented"] > max(target["augmented"], target["alix"])


# Fails at the reduced scale, and is left failing on purpose: the paper's direction is not
# reproduced on CPU-sized runs, on the training batch or on held-out episodes (docs/analysis.md,
# "Pearson(Q, MC return)"); the paper-scale test below, which needs a GPU, is the real check.
@pytest.mark.science
def test_reduced_non_augmented_critic_fits_the_returns_least(reduced_late_pearsons):
    """Paper section 3.2, Figure 3 (right): without augmentation Pearson(Q, MC return) is lowest."""
    mc = reduced_late_pearsons["pearson_q_mc"]
    assert mc["non_augmented"] < min(mc["augmented"], mc["alix"])


@pytest.mark.science
@pytest.mark.skipif(not th.cuda.is_available(), reason="the paper's scale needs a CUDA GPU")
def test_paper_scale_directions_on_the_training_batch(tmp_path):
    """The paper's own measurement at its scale (15k transitions, K=15k, batch 256, 4 seeds): on the
    training batch, the non-augmented critic's Pearson(Q, target) is the highest and its
    Pearson(Q, MC return) the lowest. Never run here (no GPU was lent to this project)."""
    argv = ["--paper-scale", "--agents", "augmented", "non_augmented", "alix", "--device", "cuda"]
    assert main([*argv, "--out", str(tmp_path), "--cache-dir", str(ROOT / "logs" / "analysis_cache")]) == 0
    late = late_averages(json.loads((tmp_path / "results.json").read_text()))
    target, mc = late["pearson_q_target"], late["pearson_q_mc"]
    assert target["non_augmented"] > max(target["augmented"], target["alix"])
    assert mc["non_augmented"] < min(mc["augmented"], mc["alix"])
