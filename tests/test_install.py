"""A non-editable install trains: the wheel holds the configs and the training module, and
``python -m sb3_alix.runs.train`` and ``sb3-alix-train`` run from an empty folder outside the checkout
(about 20 s in all on a 2-core CPU)."""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

import pytest
from test_docs_snippets import PARAMS_TINY, TRAIN_TINY

from sb3_alix.algorithms import ALGORITHMS

ROOT = Path(__file__).resolve().parent.parent
# what building the wheel reads (the package with its configs, and what setup.cfg names)
BUILD_FILES = ("setup.cfg", "pyproject.toml", "README.md")


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    result = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, f"{cmd}:\n{result.stdout[-2000:]}\n{result.stderr[-2000:]}"
    return result


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """A fresh venv outside the checkout with the wheel installed (no dependencies); it sees this venv's
    site-packages through a .pth file, but not the checkout's editable install (its finder is not run)."""
    tmp = tmp_path_factory.mktemp("install")
    source = tmp / "source"
    shutil.copytree(ROOT / "sb3_alix", source / "sb3_alix", ignore=shutil.ignore_patterns("__pycache__"))
    for name in BUILD_FILES:
        shutil.copy(ROOT / name, source / name)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OMP_NUM_THREADS": "1"}
    wheels = tmp / "wheels"
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    _run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(source)], tmp, env)
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp, env)
    python = venv / "bin" / "python"
    purelib = _run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], tmp, env)
    (Path(purelib.stdout.strip()) / "checkout_deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    (wheel,) = wheels.glob("sb3_alix-*.whl")
    _run([*pip, "--python", str(python), "install", "--no-deps", "--no-index", str(wheel)], tmp, env)
    return venv, env


def test_the_wheel_holds_the_configs_and_is_the_one_imported(installed):
    venv, env = installed
    code = "import sb3_alix, sb3_alix.runs.zoo as z; print(sb3_alix.__file__); print(sorted(p.name for p in z.CONFIG_DIR.iterdir()))"
    out = _run([str(venv / "bin" / "python"), "-c", code], venv, env).stdout.splitlines()
    assert Path(out[0]).resolve().is_relative_to(venv.resolve()), out[0]
    assert out[1] == str(sorted(["dmc.yml", "atari100k.yml", *(f"{key}.yml" for key in ALGORITHMS)]))


def test_console_script_help(installed):
    venv, env = installed
    out = _run([str(venv / "bin" / "sb3-alix-train"), "--help"], venv, env).stdout
    assert "--algo" in out and "--resume" in out and "--checkpoint-freq" in out


def test_module_trains_from_an_empty_folder(installed, tmp_path):
    venv, env = installed
    budget = [item for pair in TRAIN_TINY.items() for item in pair]
    params = ["-params", *(f"{k}:{v}" for k, v in PARAMS_TINY.items()), "policy_kwargs:dict(hidden_dim=32)"]
    cmd = [
        str(venv / "bin" / "python"),
        "-m",
        "sb3_alix.runs.train",
        "--algo",
        "td3_alix",
        "--env",
        "pixel-reach",
    ]
    _run([*cmd, *budget, *params, "--seed", "0", "--no-progress"], tmp_path, env | {"MUJOCO_GL": "egl"})
    assert (tmp_path / "logs" / "td3_alix" / "pixel-reach_1" / "pixel-reach.zip").is_file()
    assert list((tmp_path / "logs" / "tensorboard" / "pixel-reach").rglob("events.out.tfevents*"))
