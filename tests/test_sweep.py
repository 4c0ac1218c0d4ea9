"""The Ray sweep: grid, skip and retry logic with a stand-in train script, and a real sweep + report."""

from __future__ import annotations

import importlib.util
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import TRAIN_SHORT

from sb3_alix.evaluation import report
from sb3_alix.runs import sweep

needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="needs the sweep extra (Ray)")

# Stand-in for train.py: writes rl-zoo3's run layout; ``--fail SEED:N`` fails the first N attempts of
# that seed (attempts are counted in files under ``--counter``, outside the wiped run folders).
FAKE_TRAIN = """
import argparse, sys
from pathlib import Path
import numpy as np
p = argparse.ArgumentParser()
for flag in ("--algo", "--env", "--seed", "-f", "--counter"):
    p.add_argument(flag)
p.add_argument("--fail", nargs="*", default=[])
a, _ = p.parse_known_args()
fails = dict(item.split(":") for item in a.fail)
counter = Path(a.counter) / f"{a.algo}_{a.env}_{a.seed}"
attempt = int(counter.read_text()) + 1 if counter.exists() else 1
counter.write_text(str(attempt))
if attempt <= int(fails.get(a.seed, 0)):
    sys.exit(f"boom: seed {a.seed} attempt {attempt}")
run = Path(a.f) / a.algo / f"{a.env}_1"
run.mkdir(parents=True)
(run / f"{a.env}.zip").write_bytes(b"model")
np.savez(run / "evaluations.npz", timesteps=[10, 20], results=[[1.0], [float(a.seed)]], ep_lengths=[[50], [50]])
"""

# the runs' budget: TRAIN_SHORT (tests/helpers.py), test_train.py's short real run


@pytest.fixture
def fake_train(tmp_path: Path) -> Path:
    script = tmp_path / "fake_train.py"
    script.write_text(FAKE_TRAIN)
    (tmp_path / "counter").mkdir()
    return script


def _sweep_args(out: Path, algos: list[str], env: str, seeds: list[int]) -> list[str]:
    return [
        "--algos",
        *algos,
        "--envs",
        env,
        "--seeds",
        *map(str, seeds),
        "--out",
        str(out),
        "--num-cpus",
        "2",
    ]


def test_grid_covers_every_algo_first_for_each_seed(tmp_path: Path) -> None:
    specs = sweep.grid(["a", "b"], ["e"], [0, 1])
    assert [(s.algo, s.seed) for s in specs] == [("a", 0), ("b", 0), ("a", 1), ("b", 1)]
    assert specs[3].folder(tmp_path) == tmp_path / "b" / "e" / "seed_1"
    assert str(specs[3]) == "b e seed 1"


@pytest.mark.parametrize(
    ("algos", "envs", "seeds", "extra", "match"),
    [
        (["td3_alx"], ["pixel-reach"], [0], [], "unknown algorithm 'td3_alx'.*td3_alix"),
        (["der"], ["pixel-reac"], [0], [], "closest valid ids: pixel-reach"),
        (["der"], ["pixel-reach"], [0, 0], [], r"--seeds = \(0, 0\): must be distinct values"),
        (["der"], ["pixel-reach"], [-1], [], r"--seeds = -1: must be an int in \[0, "),
        (
            ["der"],
            ["pixel-reach"],
            [0],
            ["--cpus-per-run", "0"],
            "--cpus-per-run = 0.0: must be a number > 0",
        ),
        (
            ["der"],
            ["pixel-reach"],
            [0],
            ["--gpus-per-run", "-1"],
            "--gpus-per-run = -1.0: must be a number >= 0",
        ),
        (["der"], ["pixel-reach"], [0], ["--max-retries", "-1"], "--max-retries = -1: must be an int >= 0"),
        (
            ["der"],
            ["pixel-reach"],
            [0],
            ["--max-retries", "1.5"],
            "argument --max-retries: '1.5' is not an int",
        ),
        (["der"], ["pixel-reach"], [0], ["--address", "auto"], "--num-cpus sizes the local Ray runtime"),
        (
            ["der"],
            ["pixel-reach"],
            [0],
            ["--", "-f", "x"],
            r"train.py arguments \['-f'\] after --: the sweep sets",
        ),
        (
            ["td3_alix"],
            ["pixel-reach"],
            [0],
            ["--", "-params", "batch_size:0"],
            r"batch_size = 0 \(from -params\)",
        ),
        (
            ["der"],
            ["pixel-reach-discrete"],
            [0],
            ["--", "-n", "100"],
            "learning_starts = 1600 .*must be < the run's 100 total steps",
        ),
    ],
)
def test_bad_arguments_fail_before_ray_starts(
    tmp_path: Path, capsys, algos, envs, seeds, extra, match
) -> None:
    argv = _sweep_args(tmp_path / "out", algos, envs[0], seeds) + extra
    assert sweep.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{sweep.PROG}: error: ") and err.count("\n") == 1 and re.search(match, err), err
    assert not (tmp_path / "out").exists()


def test_missing_ray_is_one_line(tmp_path: Path, capsys, monkeypatch, fake_train: Path) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    argv = _sweep_args(tmp_path / "out", ["td3_alix"], "pixel-reach", [0])
    assert sweep.main([*argv, "--train-script", str(fake_train)]) == 1
    assert capsys.readouterr().err == sweep.RAY_MISSING + "\n"
    assert 'pip install "sb3-alix[sweep]"' in sweep.RAY_MISSING


def test_run_attempt_marks_only_a_run_with_its_final_model(tmp_path: Path, fake_train: Path) -> None:
    out, spec = tmp_path / "out", sweep.RunSpec("td3_alix", "pixel-reach", 3)
    args = ["--counter", str(tmp_path / "counter"), "--fail", "3:1"]
    failed = sweep.run_attempt(spec, out, args, fake_train, 1)
    assert failed.error == "exit code 1" and failed.stderr_tail == "boom: seed 3 attempt 1"
    assert sweep.read_marker(spec, out) is None
    stale = spec.folder(out) / "stale.txt"
    stale.write_text("from attempt 1")
    done = sweep.run_attempt(spec, out, args, fake_train, 2)
    assert done.error == "" and done.final_eval == 3.0 and not stale.exists()  # a clean folder
    marker = sweep.read_marker(spec, out)
    assert marker["attempt"] == 2 and marker["train_args"] == args
    assert marker["model"] == "td3_alix/pixel-reach_1/pixel-reach.zip"
    (spec.folder(out) / marker["model"]).unlink()
    assert sweep.read_marker(spec, out) is None  # a marker without its model does not count


def test_an_attempt_that_left_checkpoints_is_resumed(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    out, spec = tmp_path / "out", sweep.RunSpec("td3_alix", "pixel-reach", 0)
    args = [*TRAIN_SHORT, "--checkpoint-freq", "100"]
    assert sweep.run_attempt(spec, out, args, None, 1).error == ""
    zoo_dir = spec.folder(out) / "td3_alix" / "pixel-reach_1"
    (zoo_dir / "pixel-reach.zip").unlink()  # as if it had crashed after its last checkpoint
    (spec.folder(out) / sweep.MARKER).unlink()
    assert sweep.resumable_run(spec, out, args) == zoo_dir
    assert sweep.resumable_run(spec, out, [*args, "--eval-episodes", "2"]) is None
    done = sweep.run_attempt(spec, out, args, None, 2)
    assert done.error == "", done.stderr_tail
    assert "at step 200 of 300" in (spec.folder(out) / "train.log").read_text()
    assert list(np.load(zoo_dir / "evaluations.npz")["timesteps"]) == [150, 300]
    # finished, but stopped before its marker: marked without training again (train.py refuses)
    (spec.folder(out) / sweep.MARKER).unlink()
    model = (zoo_dir / "pixel-reach.zip").read_bytes()
    again = sweep.run_attempt(spec, out, args, None, 3)
    assert again.error == "" and sweep.read_marker(spec, out)["attempt"] == 3
    assert (zoo_dir / "pixel-reach.zip").read_bytes() == model


@needs_ray
def test_retries_are_bounded_failures_listed_and_finished_runs_skipped(
    tmp_path: Path, capsys, fake_train: Path
) -> None:
    out = tmp_path / "out"
    argv = _sweep_args(out, ["td3_alix"], "pixel-reach", [0, 1]) + ["--train-script", str(fake_train)]
    train_args = ["--", "--counter", str(tmp_path / "counter"), "--fail", "0:1", "1:3"]
    # seed 0 fails once and succeeds on its retry; seed 1 fails all 1 + 2 attempts
    assert sweep.main(argv + ["--max-retries", "2"] + train_args) == 1
    text = capsys.readouterr().out
    assert "td3_alix pixel-reach seed 0: attempt 1/3 failed (exit code 1)" in text
    assert "td3_alix pixel-reach seed 0: done in" in text and "final eval 0.0" in text
    assert "seed 1: FAILED after 3 attempt(s) (exit code 1)" in text
    folder = out / "td3_alix" / "pixel-reach" / "seed_1"
    assert f"FAILED td3_alix pixel-reach seed 1 (exit code 1); full logs: {folder}/train.log" in text
    assert "    boom: seed 1 attempt 3" in text
    assert (tmp_path / "counter" / "td3_alix_pixel-reach_1").read_text() == "3"

    # re-launch: seed 0 is skipped, seed 1 (4th attempt) now succeeds
    assert sweep.main(argv + train_args) == 0
    text = capsys.readouterr().out
    assert "skip td3_alix pixel-reach seed 0: finished earlier, final eval 0.0" in text
    assert (
        "2 runs: 1 finished earlier, 1 to run" in text and "[1/1] td3_alix pixel-reach seed 1: done" in text
    )
    assert (tmp_path / "counter" / "td3_alix_pixel-reach_0").read_text() == "2"

    # finished runs made with other train.py arguments are refused, not mixed in
    assert sweep.main(argv + ["--", "-n", "5"]) == 2
    assert "used other train.py arguments" in capsys.readouterr().err


@needs_ray
def test_real_sweep_then_report_then_relaunch_skips_all(tmp_path: Path, capsys) -> None:
    out, algos, seeds = tmp_path / "sweep", ["td3_alix", "td3_noaug"], [0, 1]
    argv = _sweep_args(out, algos, "pixel-reach", seeds) + ["--", *TRAIN_SHORT]
    assert sweep.main(argv) == 0, capsys.readouterr()
    text = capsys.readouterr().out
    progress = [line.split(":")[0].split("] ") for line in text.splitlines() if line.startswith("[")]
    assert [counter for counter, _ in progress] == ["[1/4", "[2/4", "[3/4", "[4/4"]
    assert sorted(run for _, run in progress) == sorted(
        f"{a} pixel-reach seed {s}" for a in algos for s in seeds
    )
    for algo in algos:
        for seed in seeds:
            zoo = out / algo / "pixel-reach" / f"seed_{seed}" / algo / "pixel-reach_1"
            assert list(np.load(zoo / "evaluations.npz")["timesteps"]) == [150, 300]

    md = report.main(
        ["--log-folder", str(out), "--algos", *algos, "--envs", "pixel-reach", "--out", str(out / "report")]
        + ["--reps", "100"]
    ).read_text()
    assert "### Fixture tasks, 150 frames" in md and "### Fixture tasks, 300 frames" in md
    assert "| Task | random policy | scripted policy | td3_alix (ours) | td3_noaug (ours) |" in md
    assert "| td3_alix | pixel-reach | 2 | 2 | 2 |" in md and "| td3_noaug | pixel-reach | 2 | 2 | 2 |" in md
    assert "None: every run reaches every checkpoint." in md
    for png in ["aggregates_stage1.png", "performance_profile_stage2.png", "learning_curves.png"]:
        assert (out / "report" / png).stat().st_size > 0 and f"({png})" in md

    assert sweep.main(argv) == 0
    text = capsys.readouterr().out
    assert sum(line.startswith("skip ") for line in text.splitlines()) == 4
    assert "nothing to run: all 4 runs finished earlier" in text
    marker = json.loads((out / "td3_noaug" / "pixel-reach" / "seed_1" / sweep.MARKER).read_text())
    assert marker["attempt"] == 1 and marker["train_args"] == TRAIN_SHORT


@pytest.mark.slow
def test_docs_discrete_example_runs_as_written(tmp_path: Path, monkeypatch) -> None:
    """docs/sweeps.md's dqn_alix / der example on pixel-reach-discrete: its train.py arguments pass the
    sweep's checks and a run with them trains (budget cut from -n 5000 to 120 steps here)."""
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    docs = (Path(__file__).resolve().parent.parent / "docs" / "sweeps.md").read_text()
    command = re.search(r"python -m sb3_alix\.runs\.sweep --algos dqn_alix der .*?\n(.*?)\n", docs).group(0)
    train_args = command.replace("\\\n", " ").split(" -- ", 1)[1].split()
    assert train_args[:2] == ["-n", "5000"] and "--env-kwargs" in train_args
    sweep.parse(["--algos", "dqn_alix", "der", "--envs", "pixel-reach-discrete", "--seeds", "0",
                 "--out", str(tmp_path), "--", *train_args])  # fmt: skip
    tiny = ["-n", "120", *train_args[2:]]
    tiny.insert(tiny.index("batch_size:32") + 1, "learning_starts:60")
    tiny[tiny.index("--eval-freq") + 1], tiny[tiny.index("--eval-episodes") + 1] = "60", "1"
    attempt = sweep.run_attempt(sweep.RunSpec("der", "pixel-reach-discrete", 0), tmp_path, tiny, None, 1)
    assert attempt.error == "", attempt.stderr_tail


def test_runs_launch_the_installed_module_or_a_stand_in_script(
    tmp_path: Path, fake_train: Path, capsys
) -> None:
    assert sweep.train_command(None) == [sys.executable, "-m", "sb3_alix.runs.train"]
    assert sweep.train_command(fake_train) == [sys.executable, str(fake_train)]
    missing = tmp_path / "nope.py"
    argv = _sweep_args(tmp_path / "out", ["td3_alix"], "pixel-reach", [0])
    assert sweep.main([*argv, "--train-script", str(missing)]) == 2
    assert capsys.readouterr().err == f"{sweep.PROG}: error: --train-script {missing}: no such file\n"


def test_options_made_in_python_are_checked_as_a_command_line_is(tmp_path: Path) -> None:
    good = dict(algos=("td3_alix",), envs=("pixel-reach",), seeds=(0,), out=tmp_path)
    assert sweep.SweepOptions(**good).max_retries == 2
    with pytest.raises(ValueError) as refused:
        sweep.SweepOptions(**good | {"seeds": (-1,)})
    assert (refused.value.name, refused.value.value, refused.value.allowed) == (
        "--seeds",
        -1,
        "an int in [0, 4294967295]",
    )
    with pytest.raises(ValueError) as refused:
        sweep.SweepOptions(**good, cpus_per_run=0)
    assert (refused.value.name, refused.value.value, refused.value.allowed) == (
        "--cpus-per-run",
        0,
        "a number > 0",
    )
