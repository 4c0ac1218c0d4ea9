"""Reference numbers (DMC, Atari 100k), rliable aggregates against hand-computed values, and the report."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from sb3_alix.envs.fixtures import REFERENCE_RETURNS
from sb3_alix.envs.registration import ATARI100K_GAMES, FIXTURE_TASKS, PAPER_HARD_TASKS, PAPER_MEDIUM_TASKS
from sb3_alix.evaluation import aggregates, suites
from sb3_alix.evaluation.atari_scores import (
    PAPER_ATARI_SCORES,
    PAPER_HNS_MEAN_MEDIAN,
    RANDOM_HUMAN_SCORES,
    hns_mean_median,
    human_normalized,
)
from sb3_alix.evaluation.reference_dmc import ALGORITHMS, PAPER_DMC_RESULTS
from sb3_alix.evaluation.report import ReportOptions, Run, main
from sb3_alix.evaluation.suites import suite_of
from sb3_alix.layout import MARKER

# tab:dmc_perf's printed "Average score" rows: suite -> checkpoint (frames) -> algorithm -> average
PRINTED_DMC_AVERAGES = {
    "medium": {
        1_500_000: {"SAC": 52.28, "CURL": 291.73, "DrQ": 281.03, "DrQ-v2": 547.96, "A-LIX": 585.67},
        3_000_000: {"SAC": 63.80, "CURL": 326.45, "DrQ": 300.27, "DrQ-v2": 671.40, "A-LIX": 720.30},
    },
    "hard": {
        15_000_000: {"SAC": 5.64, "CURL": 5.74, "DrQ": 4.02, "DrQ-v2": 144.16, "A-LIX": 372.78},
        30_000_000: {"SAC": 4.30, "CURL": 4.89, "DrQ": 4.90, "DrQ-v2": 477.74, "A-LIX": 592.48},
    },
}
SUITES = {"medium": PAPER_MEDIUM_TASKS, "hard": PAPER_HARD_TASKS}


def test_reference_tables_are_complete() -> None:
    assert PAPER_DMC_RESULTS["A-LIX"]["dmc-cheetah-run"][3_000_000] == (864, 78)
    assert PAPER_DMC_RESULTS["DrQ-v2"]["dmc-humanoid-run"][15_000_000] == (22, 30)
    for algo in ALGORITHMS:
        assert list(PAPER_DMC_RESULTS[algo]) == PAPER_MEDIUM_TASKS + PAPER_HARD_TASKS
    assert list(RANDOM_HUMAN_SCORES) == list(ATARI100K_GAMES)
    for scores in PAPER_ATARI_SCORES.values():
        assert list(scores) == list(ATARI100K_GAMES)


@pytest.mark.parametrize(
    ("suite", "checkpoint", "algo"),
    [(s, c, a) for s, by_ckpt in PRINTED_DMC_AVERAGES.items() for c in by_ckpt for a in ALGORITHMS],
)
def test_paper_averages_reproduced_from_per_task_rows(suite: str, checkpoint: int, algo: str) -> None:
    # Per-task entries are printed rounded to integers, so the recomputed mean is within 0.5 of the print.
    means = [PAPER_DMC_RESULTS[algo][task][checkpoint][0] for task in SUITES[suite]]
    assert np.mean(means) == pytest.approx(PRINTED_DMC_AVERAGES[suite][checkpoint][algo], abs=0.5)


@pytest.mark.parametrize("algo", list(PAPER_ATARI_SCORES))
def test_paper_atari_hns_mean_and_median_reproduced(algo: str) -> None:
    mean, median = hns_mean_median(PAPER_ATARI_SCORES[algo])
    assert (round(mean, 3), round(median, 3)) == PAPER_HNS_MEAN_MEDIAN[algo]


def test_human_normalized_by_hand() -> None:
    assert human_normalized("atari100k-pong", 14.6) == pytest.approx(1.0)  # human
    assert human_normalized("Pong", -20.7) == pytest.approx(0.0)  # random
    assert human_normalized("ms-pacman", 307.3 + 0.5 * (6951.6 - 307.3)) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="unknown Atari 100k game 'pacman'"):
        human_normalized("pacman", 1.0)


def test_iqm_and_optimality_gap_by_hand() -> None:
    # One run of 8 tasks, scores 0..7 / 10: the IQM trims 25% each side, leaving 0.2..0.5 -> 0.35.
    res = aggregates.aggregate_intervals({"a": np.arange(8.0).reshape(1, 8) / 10}, reps=50)["a"]
    assert res["IQM"].point == pytest.approx(0.35)
    # Gaps below 1: 0.5, 0 (1.2 is clipped), 0.2, 1.0 -> mean 0.425.
    gap = aggregates.aggregate_intervals({"a": np.array([[0.5, 1.2], [0.8, 0.0]])}, reps=50)["a"]
    assert gap["Optimality Gap"].point == pytest.approx(0.425)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        aggregates.aggregate_intervals({"a": np.zeros(3)})


def test_probability_of_improvement_by_hand() -> None:
    x = np.array([[1.0, 3.0], [2.0, 0.0]])
    y = np.array([[0.0, 2.0], [2.0, 1.0]])
    # Task 0: X {1, 2} vs Y {0, 2}: 1>0, 1<2, 2>0, 2=2 (1/2) -> 2.5 / 4. Task 1: X {3, 0} vs Y {2, 1}: 2 / 4.
    poi = aggregates.probability_of_improvement(x, y, reps=200)
    assert poi.point == pytest.approx((0.625 + 0.5) / 2)
    assert 0.0 <= poi.low <= poi.point <= poi.high <= 1.0


def test_aggregate_intervals_and_profiles() -> None:
    scores = {"a": np.array([[0.2, 0.6], [0.9, 1.0]]), "b": np.full((3, 2), 0.4)}
    res = aggregates.aggregate_intervals(scores, reps=200)
    assert res["a"]["Mean"].point == pytest.approx(0.675)
    # rliable's median is over per-task means (0.55, 0.8).
    assert res["a"]["Median"].point == pytest.approx(0.675)
    gap = res["b"]["Optimality Gap"]
    assert (gap.point, gap.low, gap.high) == pytest.approx((0.6, 0.6, 0.6))
    profiles, cis = aggregates.performance_profiles(scores, [0.0, 0.5, 1.0], reps=100)
    np.testing.assert_allclose(profiles["a"], [1.0, 0.75, 0.0])
    np.testing.assert_allclose(profiles["b"], [1.0, 0.0, 0.0])
    assert cis["a"].shape == (2, 3)


def test_wilcoxon_by_hand() -> None:
    # Differences 1, 2, 3, -4, 5: W- = 4; 7 of the 32 sign patterns have W- <= 4 -> p = 2 * 7 / 32.
    stat, p = aggregates.wilcoxon_test(np.array([[1.0, 2.0, 3.0, -4.0, 5.0]]), np.zeros((1, 5)))
    assert stat == 4.0 and p == pytest.approx(14 / 32)
    with pytest.raises(ValueError, match="equal shapes"):
        aggregates.wilcoxon_test(np.zeros((2, 2)), np.zeros((1, 2)))


def test_bootstrap_intervals_are_seeded() -> None:
    """rliable resamples from numpy's global generator: equal seeds give equal CIs whatever its state,
    and the global state is left as it was."""
    rng = np.random.default_rng(3)
    scores = {"a": rng.random((3, 4)), "b": rng.random((3, 4))}

    def intervals(global_seed: int) -> tuple:
        np.random.seed(global_seed)
        before = np.random.get_state()[1].copy()
        res = aggregates.aggregate_intervals(scores, reps=50, seed=1)
        poi = aggregates.probability_of_improvement(scores["a"], scores["b"], reps=50, seed=1)
        _, cis = aggregates.performance_profiles(scores, [0.25, 0.5, 0.75], reps=50, seed=1)
        assert np.array_equal(np.random.get_state()[1], before)
        return res, poi, cis["a"].tolist()

    assert intervals(0) == intervals(1)


@pytest.mark.parametrize("env_id", FIXTURE_TASKS)
def test_fixture_reference_returns_are_measured(env_id: str) -> None:
    """The fixture module's REFERENCE_RETURNS (the report's reference columns) are what its protocol measures."""
    env = gym.make(env_id)
    env.action_space.seed(0)
    for policy, (mean, std) in REFERENCE_RETURNS[env_id].items():
        returns = []
        for seed in range(200):
            _, info = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                scripted = env.unwrapped.scripted_action(info["state"])
                _, reward, terminated, truncated, info = env.step(
                    scripted if policy == "scripted" else env.action_space.sample()
                )
                total, done = total + reward, terminated or truncated
            returns.append(total)
        assert (round(np.mean(returns), 1), round(np.std(returns), 1)) == (mean, std), policy


def test_suites_read_frames_per_step_from_the_envs() -> None:
    assert suite_of("dmc-cheetah-run").action_repeat() == gym.make("dmc-cheetah-run").unwrapped.action_repeat
    atari = gym.make("atari100k-pong")
    assert suite_of("atari100k-pong").action_repeat() == atari.get_wrapper_attr("frame_skip")
    ids = ("dmc-reach-duplo", "atari100k-ms-pacman", "pixel-reach")
    assert [suite_of(env) for env in ids] == [suites.DMC, suites.ATARI, suites.FIXTURES]


def test_run_value_at_checkpoint() -> None:
    run = Run("a", "dmc-x", 1, Path("."), np.array([0, 1000, 2000]), np.array([1.0, 2.0, 3.0]))
    assert run.value_at(1500) == 2.0 and run.value_at(2000) == 3.0 and run.value_at(2001) is None


def _write_run(folder: Path, steps: np.ndarray, level: float, rng: np.random.Generator) -> None:
    folder.mkdir(parents=True)
    returns = level * steps[:, None] / steps[-1] + rng.normal(0.0, 10.0, (steps.size, 3))
    np.savez(
        folder / "evaluations.npz", timesteps=steps, results=returns, ep_lengths=np.full_like(returns, 500)
    )


def test_report_over_synthetic_logs(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    logs = tmp_path / "logs"
    steps = np.arange(0, 50_001, 10_000)  # 100k frames at action repeat 2
    envs = ["dmc-cheetah-run", "dmc-walker-run"]
    for algo, level in [("td3_alix", 800.0), ("drqv2", 600.0)]:
        for env in envs:
            for seed in (1, 2):
                partial = algo == "drqv2" and env == "dmc-walker-run" and seed == 2
                _write_run(logs / algo / f"{env}_{seed}", steps[:4] if partial else steps, level, rng)
    out = tmp_path / "report"
    path = main(
        ["--log-folder", str(logs), "--algos", "td3_alix", "drqv2", "--envs", *envs, "--out", str(out)]
        + ["--checkpoints", "5e4", "1e5", "--reps", "100"]
    )
    text = path.read_text()
    assert "td3_alix (ours)" in text and "drqv2 (ours)" in text and "A-LIX (paper)" in text
    assert "| dmc-cheetah-run | 9 ± 78 | 507 ± 114 |" not in text  # paper values only at paper checkpoints
    missing = text.split("## Missing / partial runs")[1]
    assert "`drqv2` / `dmc-walker-run` run 2: last evaluation at 60k frames, before the 100k-frame" in missing
    table_marks = [line for line in text.splitlines() if line.startswith("| ") and "†" in line]
    assert len(table_marks) == 2 and table_marks[1].endswith(" † |")  # the cell and drqv2 average at 100k
    assert "(1/2 runs) †" in table_marks[0]
    for png in ["aggregates_stage1.png", "aggregates_stage2.png", "performance_profile_stage2.png"]:
        assert (out / png).stat().st_size > 0 and f"({png})" in text
    assert (out / "learning_curves.png").stat().st_size > 0


def test_report_paper_checkpoints(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    _write_run(
        logs / "td3_alix" / "dmc-cheetah-run_1",
        np.array([0, 375_000, 750_000]),  # agent steps: last evaluation at 1.5M frames
        700.0,
        np.random.default_rng(1),
    )
    text = main(["--log-folder", str(logs), "--algos", "td3_alix", "--envs", "dmc-cheetah-run",
                 "--out", str(tmp_path / "r"), "--reps", "50"]).read_text()  # fmt: skip
    assert "### Medium tasks, 1.5M frames" in text and "| dmc-cheetah-run | 9 ± 8 | 507 ± 114 |" in text
    assert "3M-frame checkpoint" in text.split("## Missing / partial runs")[1]
    # the paper's Wilcoxon p-value beside ours at its own stage (stage 2 has no complete run here)
    assert "(its 15 tasks x 5 seeds, paired by seed) at this stage: p = 0.0057." in text


def _write_sweep_run(
    out: Path, algo: str, seed: int, final: float, marker: bool = True, ep_length: int = 50
) -> None:
    """A sweep run folder on ``pixel-reach``: returns rise linearly to ``final`` over 300 agent steps."""
    folder = out / algo / "pixel-reach" / f"seed_{seed}"
    zoo = folder / algo / "pixel-reach_1"
    zoo.mkdir(parents=True)
    steps = np.arange(100, 301, 100)
    returns = np.repeat(final * steps[:, None] / steps[-1], 2, axis=1)
    np.savez(
        zoo / "evaluations.npz", timesteps=steps, results=returns, ep_lengths=np.full_like(returns, ep_length)
    )
    if marker:
        (folder / MARKER).write_text("{}")


def test_report_over_sweep_layout_on_fixture(tmp_path: Path) -> None:
    logs = tmp_path / "sweep"
    for seed in (0, 1):
        _write_sweep_run(logs, "td3_alix", seed, 40.0)
        _write_sweep_run(logs, "td3_noaug", seed, 20.0, marker=seed == 0)
    text = main(["--log-folder", str(logs), "--algos", "td3_alix", "td3_noaug", "--envs", "pixel-reach",
                 "--out", str(tmp_path / "r"), "--reps", "50"]).read_text()  # fmt: skip
    assert text.startswith("# Evaluation report") and "(paper)" not in text
    assert "frames = agent steps x 1 (action repeat)" in text
    # default fixture checkpoints: 50% and 100% of the longest run (300 frames)
    assert "### Fixture tasks, 150 frames" in text and "### Fixture tasks, 300 frames" in text
    assert "| Task | random policy | scripted policy | td3_alix (ours) | td3_noaug (ours) |" in text
    assert "| pixel-reach | 11 ± 8 | 48 ± 2 | 40 ± 0 | 20 ± 0 |" in text
    assert "Normalised score = return / 50" in text
    stage2 = text.split("### Stage 2 (300 frames on fixture tasks)")[1]
    assert (
        "| td3_alix | 2 | 0.800 [0.800, 0.800] | 0.800 [0.800, 0.800] | 0.800 [0.800, 0.800] | 0.200"
        in stage2
    )
    assert "| td3_noaug | 2 | 0.400 [0.400, 0.400]" in stage2
    missing = text.split("## Missing / partial runs")[1]
    assert "`td3_noaug` / `pixel-reach` seed 1: no sweep completion marker" in missing


def test_report_over_dmc_tasks_and_a_fixture(tmp_path: Path) -> None:
    """Two suites in one report: each its action repeat, block, reference columns and maximum return."""
    logs = tmp_path / "logs"
    _write_run(
        logs / "td3_alix" / "dmc-cheetah-run_1", np.array([0, 100, 150]), 500.0, np.random.default_rng(4)
    )
    fixture = logs / "td3_alix" / "pixel-reach_1"
    fixture.mkdir()
    np.savez(fixture / "evaluations.npz", timesteps=np.array([100, 300]), results=np.full((2, 1), 25.0),
             ep_lengths=np.full((2, 1), 50))  # fmt: skip
    text = main(["--log-folder", str(logs), "--algos", "td3_alix", "--envs", "dmc-cheetah-run", "pixel-reach",
                 "--out", str(tmp_path / "r"), "--reps", "20", "--checkpoints", "200", "300"]).read_text()  # fmt: skip
    assert text.startswith("# Evaluation report\n")
    assert "frames = agent steps x the action repeat (2 on DMC, 1 on the fixtures)." in text
    assert "paper cells are table `tab:dmc_perf` (10 seeds). Fixture tasks have no paper numbers" in text
    assert "### Custom tasks, 300 frames" in text and "### Fixture tasks, 300 frames" in text
    assert "| pixel-reach | 11 ± 8 | 48 ± 2 | 25 ± 0 |" in text
    assert (
        "Normalised score = return / maximum return (1000 on DMC, 50 on the fixtures) over all 2 tasks"
        in text
    )
    assert "### Stage 2 (300 frames on custom tasks, 300 frames on fixture tasks)" in text


def _refused(argv: list[str], capsys) -> str:
    """The report's command line on ``argv`` must exit 2 with one line on stderr; returns that line."""
    with pytest.raises(SystemExit) as exited:
        main(argv)
    lines = capsys.readouterr().err.splitlines()
    assert exited.value.code == 2 and len(lines) == 1, lines
    assert lines[0].startswith("python -m sb3_alix.evaluation.report: error: ")
    return lines[0].removeprefix("python -m sb3_alix.evaluation.report: error: ")


def _files(folder: Path) -> list[Path]:
    return sorted(folder.rglob("*"))


def test_report_refuses_unreadable_runs_before_writing(tmp_path: Path, capsys) -> None:
    args = ["--algos", "td3_alix", "--envs", "pixel-reach", "--out", str(tmp_path / "r"), "--reps", "20"]
    _write_sweep_run(tmp_path / "long", "td3_alix", 0, 10.0, ep_length=100)
    assert "assumes 50-step episodes" in _refused(["--log-folder", str(tmp_path / "long"), *args], capsys)
    mixed = tmp_path / "mixed"
    _write_sweep_run(mixed, "td3_alix", 0, 10.0)
    (mixed / "td3_alix" / "pixel-reach_1").mkdir()
    assert "both rl-zoo3 run folders" in _refused(["--log-folder", str(mixed), *args], capsys)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--log-folder", "{tmp}/lgos"], "--log-folder = {tmp}/lgos: no such folder; allowed: train.py's log"),
        (["--log-folder", "{tmp}/logs/td3_alix"], "--log-folder = {tmp}/logs/td3_alix: no evaluations of td3_alix on dmc-cheetah-run in it; allowed: train.py's log folder"),
        (["--envs", "dmc-walker-run"], "--log-folder = {tmp}/logs: no evaluations of td3_alix on dmc-walker-run in it"),
        (["--out", "{tmp}/logs/td3_alix/dmc-cheetah-run_1/evaluations.npz"], "--out = {tmp}/logs/td3_alix/dmc-cheetah-run_1/evaluations.npz: is a file; allowed: a folder"),
        (["--algos", "td3_alx"], "--algos: unknown algorithm 'td3_alx'; valid: td3_alix, td3_lix,"),
        (["--algos", "td3_alix", "td3_alix"], "--algos = td3_alix td3_alix: td3_alix given twice; each must be distinct"),
        (["--envs", "dmc-cheetah-rn"], "--envs: unknown environment id 'dmc-cheetah-rn'; closest valid ids: dmc-cheetah-run"),
        (["--envs", "CartPole-v1"], "--envs: the report normalises DMC returns"),
        (["--envs", "atari100k-pong", "dmc-cheetah-run"], "--envs: one report normalises one kind of score: Atari games ['atari100k-pong']"),
        (["--reps", "0"], "--reps = 0: must be an int >= 1"),
        (["--reps", "2.5"], "argument --reps: '2.5' is not an int"),
        (["--seed", "-1"], "--seed = -1: must be an int in [0, "),
        (["--action-repeat", "0"], "--action-repeat = 0: must be an int >= 1"),
        (["--checkpoints", "0"], "--checkpoints: frames = 0: must be an int > 0"),
        (["--checkpoints", "1e3", "1500.5"], "--checkpoints: frames = 1500.5: must be an int > 0"),
        (["--checkpoints", "2e3", "2000"], "--checkpoints = 2000 2000: 2000 given twice; each must be distinct"),
        (["--checkpoints", "3M"], "argument --checkpoints: '3M' is not a number of frames"),
    ],
)  # fmt: skip
def test_report_refuses_bad_inputs_with_one_line_and_writes_nothing(
    tmp_path: Path, capsys, args: list[str], expected: str
) -> None:
    _write_run(
        tmp_path / "logs" / "td3_alix" / "dmc-cheetah-run_1",
        np.array([0, 500, 1000]),
        1.0,
        np.random.default_rng(0),
    )
    before = _files(tmp_path)
    base = ["--log-folder", str(tmp_path / "logs"), "--algos", "td3_alix", "--envs", "dmc-cheetah-run"]
    argv = [*base, "--out", str(tmp_path / "report"), "--reps", "20", *(a.format(tmp=tmp_path) for a in args)]
    assert expected.format(tmp=tmp_path) in _refused(argv, capsys)
    assert _files(tmp_path) == before  # no --out folder, nothing else


def test_report_command_exits_2_on_a_mistyped_env(tmp_path: Path) -> None:
    """The real ``python -m`` entry: exit status 2, one line on stderr, no report."""
    (tmp_path / "logs").mkdir()
    argv = ["--log-folder", "logs", "--algos", "td3_alix", "--envs", "dmc-cheetah-rn", "--out", "report"]
    done = subprocess.run(
        [sys.executable, "-m", "sb3_alix.evaluation.report", *argv],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.splitlines() == [
        "python -m sb3_alix.evaluation.report: error: --envs: unknown environment id 'dmc-cheetah-rn'; "
        "closest valid ids: dmc-cheetah-run, dmc-humanoid-run, dmc-hopper-stand"
    ]
    assert _files(tmp_path) == [tmp_path / "logs"]


def test_report_options_refuse_bad_inputs_from_python(tmp_path: Path) -> None:
    """ReportOptions made in Python check what the command line checks, in the same words."""
    base = {
        "log_folder": tmp_path,
        "algos": ("td3_alix",),
        "envs": ("dmc-cheetah-run",),
        "out": tmp_path / "r",
    }
    with pytest.raises(ValueError, match=r"^--reps = 0: must be an int >= 1$"):
        ReportOptions(**base, reps=0)
    with pytest.raises(ValueError, match=r"^--algos = 'td3_alix': must be one or more names$"):
        ReportOptions(**base | {"algos": "td3_alix"})
    with pytest.raises(ValueError, match=r"^--checkpoints: frames = True: must be an int > 0$"):
        ReportOptions(**base, checkpoints=(True,))
    with pytest.raises(ValueError, match=r"^--log-folder = 'logs': must be a Path$"):
        ReportOptions(**base | {"log_folder": "logs"})
    assert not (tmp_path / "r").exists()


def test_report_help_shows_every_default(capsys) -> None:
    with pytest.raises(SystemExit) as exited:
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert exited.value.code == 0
    for shown in (
        "(required)",
        "(default: report)",
        "(default: 2000)",
        "(default: None)",
        "humanoid-run)",
    ):
        assert shown in text, shown


def _write_atari_run(folder: Path, score: float) -> None:
    """A run scoring ``score`` in every evaluation, up to 100k agent steps (400k frames)."""
    folder.mkdir(parents=True)
    steps = np.array([0, 50_000, 100_000])
    np.savez(folder / "evaluations.npz", timesteps=steps, results=np.full((3, 2), score))


def test_report_over_atari_runs(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    # HNS by hand: Pong random -20.7, human 14.6; Breakout random 1.7, human 30.5
    for run_id, pong in ((1, -20.7), (2, 14.6)):  # HNS 0 and 1
        _write_atari_run(logs / "dqn_alix" / f"atari100k-pong_{run_id}", pong)
        _write_atari_run(logs / "dqn_alix" / f"atari100k-breakout_{run_id}", 1.7 + 0.25 * 28.8)  # HNS 0.25
        _write_atari_run(logs / "der" / f"atari100k-pong_{run_id}", -20.7)
        _write_atari_run(logs / "der" / f"atari100k-breakout_{run_id}", 1.7)
    (logs / "drqv2" / "atari100k-pong_1").mkdir(parents=True)  # a run folder without evaluations
    envs = ["atari100k-pong", "atari100k-breakout"]
    text = main(["--log-folder", str(logs), "--algos", "dqn_alix", "der", "drqv2", "--envs", *envs,
                 "--out", str(tmp_path / "r"), "--reps", "50"]).read_text()  # fmt: skip
    assert text.startswith("# Atari 100k evaluation report") and "x 4 (action repeat)" in text
    assert "### Atari 100k games, 400k frames" in text  # the paper's only checkpoint: 100k agent steps
    assert "### Stage 1 (400k frames on Atari 100k games)" in text
    assert "| Game | Random | Human | DER (paper, 400k frames) | A-LIX (paper, 400k frames) |" in text
    assert "| atari100k-pong | -20.7 | 14.6 | -19.3 | 6.03 | -3.0 ± 17.6 | -20.7 ± 0.0 | missing |" in text
    # DER's Pong: (-19.3 + 20.7) / 35.3 = 0.040; A-LIX's: (6.03 + 20.7) / 35.3 = 0.757
    assert "| atari100k-pong | 0.040 | 0.757 | 0.500 ± 0.500 | 0.000 ± 0.000 | missing |" in text
    assert "| atari100k-breakout | 0.007 | 0.758 | 0.250 ± 0.000 | 0.000 ± 0.000 | missing |" in text
    der = (1.4 / 35.3 + 0.2 / 28.8) / 2  # mean = median over two games
    alix = ((6.03 + 20.7) / 35.3 + (23.52 - 1.7) / 28.8) / 2
    assert f"| **Mean** | {der:.3f} | {alix:.3f} | 0.375 | 0.000 | n/a |" in text
    assert "DER 0.285 / 0.161, A-LIX 0.753 / 0.411 over its 26 games" in text
    # a's runs: [0, 0.25] and [1, 0.25]: median of task means 0.375, IQM 0.25, mean 0.375, gap 0.625
    assert "| dqn_alix | 2 | 0.375 [" in text and "| 0.250 [" in text and "| 0.625 [" in text
    missing = text.split("## Missing / partial runs")[1]
    assert "`drqv2` / `atari100k-pong`: no `evaluations.npz` in 1 of its 1 run folders (run 1 (" in missing
    assert "`drqv2` / `atari100k-pong`: no runs under" not in missing
    assert "`drqv2` / `atari100k-breakout`: no runs under" in missing
    assert "Wilcoxon signed-rank test of A-LIX vs DrQ-v2" not in text


def test_report_easy_task_checkpoints(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    _write_run(
        logs / "drqv2" / "dmc-walker-walk_1", np.array([0, 250_000, 500_000]), 500.0, np.random.default_rng(2)
    )
    text = main(["--log-folder", str(logs), "--algos", "drqv2", "--envs", "dmc-walker-walk",
                 "--out", str(tmp_path / "r"), "--reps", "20"]).read_text()  # fmt: skip
    assert "### Easy tasks, 500k frames" in text and "### Easy tasks, 1M frames" in text  # DrQ-v2's 1M
    assert "None: every run reaches every checkpoint." in text
    assert "The paper's Wilcoxon" not in text  # the easy tasks are not the paper's
