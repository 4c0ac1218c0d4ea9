"""SIGINT / SIGTERM on a real train.py run: exit 130 / 143 with a checkpoint at the current step and no
final model; ``--resume`` (in place, or on a copied run folder) ends bitwise equal to an uninterrupted
run, and a resumed copy writes TensorBoard into itself."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from equality import assert_equal
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_alix.layout import checkpoint_step, list_checkpoints
from sb3_alix.runs.checkpoints import validate

ROOT = Path(__file__).resolve().parent.parent
TOTAL = 240
TRAIN = [
    sys.executable, str(ROOT / "train.py"),
    "--algo", "td3_alix", "--env", "pixel-reach", "-n", str(TOTAL), "--seed", "0",
    "-params", "learning_starts:60", "batch_size:8", "buffer_size:300", "policy_kwargs:dict(hidden_dim=32)",
    "--eval-freq", "80", "--eval-episodes", "1", "--no-progress", "--checkpoint-freq", "100", "-f", "logs",
]  # fmt: skip
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}  # one thread: deterministic and faster on a loaded CPU
RUN = Path("logs", "td3_alix", "pixel-reach_1")
TB = Path("logs", "tensorboard", "pixel-reach", "TD3ALIX_1")


def train(folder: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([*args], cwd=folder, env=ENV, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("uninterrupted")
    result = train(folder, *TRAIN)
    assert result.returncode == 0, result.stderr[-2000:]
    return folder / RUN


def files(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_size for p in folder.rglob("*") if p.is_file()}


def assert_same_final_policy(run: Path, reference: Path) -> None:
    """The final models' parameters (S included) and optimizer states, bit for bit, and the evaluations."""
    data, params, _ = load_from_zip_file(run / "pixel-reach.zip")
    ref_data, ref_params, _ = load_from_zip_file(reference / "pixel-reach.zip")
    assert data["num_timesteps"] == ref_data["num_timesteps"] == TOTAL
    assert_equal(params, ref_params, "")
    with np.load(run / "evaluations.npz") as got, np.load(reference / "evaluations.npz") as want:
        assert np.array_equal(got["timesteps"], want["timesteps"])
        assert np.array_equal(got["results"], want["results"])


@pytest.mark.parametrize(
    "signum,code",
    [(signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)],
    ids=["SIGINT", "SIGTERM-copied-run-folder"],
)
def test_signal_checkpoints_and_resume_ends_bitwise_equal(signum, code, uninterrupted, tmp_path):
    out, err = tmp_path / "out.txt", tmp_path / "err.txt"
    with open(out, "w") as stdout, open(err, "w") as stderr:
        process = subprocess.Popen(TRAIN, cwd=tmp_path, env=ENV, stdout=stdout, stderr=stderr)
        deadline = time.time() + 300
        while not (tmp_path / RUN / "evaluations.npz").exists():  # the first evaluation: step 80
            assert process.poll() is None, err.read_text()[-2000:]
            assert time.time() < deadline, "no evaluation after 300 s"
            time.sleep(0.05)
        process.send_signal(signum)
        process.wait(timeout=300)
    assert process.returncode == code, err.read_text()[-2000:]
    run = tmp_path / RUN
    assert not (run / "pixel-reach.zip").exists(), "the final-model path was written"
    checkpoint = list_checkpoints(run / "checkpoints")[-1]
    step = checkpoint_step(checkpoint)
    validate(checkpoint)
    assert 80 <= step < TOTAL and step % 100, step  # after the first evaluation, not a periodic one
    text = err.read_text()
    name = signal.Signals(signum).name
    assert f"{name} received: writing a checkpoint" in text
    assert f"train.py: stopped by {name} at step {step}: checkpoint {checkpoint.resolve()}" in text
    assert f"Continue with: python train.py --resume {run.resolve()}" in text

    if signum == signal.SIGTERM:  # resume a copy of the run folder: it writes TensorBoard into itself
        original_tb = files(tmp_path / TB)
        run = tmp_path / "copy" / "pixel-reach_1"
        shutil.copytree(tmp_path / RUN, run)
    resumed = train(tmp_path, sys.executable, str(ROOT / "train.py"), "--resume", str(run), "--no-progress")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"at step {step} of {TOTAL}" in resumed.stdout
    assert_same_final_policy(run, uninterrupted)
    if signum == signal.SIGTERM:
        assert files(tmp_path / TB) == original_tb, "the original run's TensorBoard folder was written"
        assert list((run / "tensorboard" / "TD3ALIX_1").glob("events.out.tfevents*"))
        assert not (tmp_path / RUN / "pixel-reach.zip").exists()
    else:  # in place: the same TensorBoard folder continues, no second one
        assert len(list((tmp_path / TB).glob("events.out.tfevents*"))) == 2
        assert not (tmp_path / TB.with_name("TD3ALIX_2")).exists()
