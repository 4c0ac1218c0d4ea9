"""The GPU check on an air-gapped machine: gpu_bundle.py's options, its parts and manifest on small files,
gpu_check.sh's steps and its refusals; slow: a bundle built from PyPI for this Python, installed by
gpu_check.sh with the index disabled into a fresh venv that has only torch (about 5 min on 2 cores)."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch as th

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
CHECK = BENCH / "gpu_check.sh"
sys.path.insert(0, str(BENCH))
import gpu_bundle  # noqa: E402


def bundle_error(capsys, *argv: str) -> str:
    """gpu_bundle.py's one-line error for ``argv`` (exit status 2)."""
    with pytest.raises(SystemExit) as exited:
        gpu_bundle.arguments(list(argv))
    assert exited.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("gpu_bundle.py: error: "), line
    return line.removeprefix("gpu_bundle.py: error: ")


def test_bundle_options_are_checked_in_one_line(capsys, tmp_path):
    out = str(tmp_path / "new")
    assert bundle_error(capsys, "--out", out) == "--python-version is required (or --unpack DIR --to FOLDER)"
    assert (
        bundle_error(capsys, "--python-version", "3.12") == "--out is required (or --unpack DIR --to FOLDER)"
    )
    assert (
        bundle_error(capsys, "--python-version", "312", "--out", out)
        == "--python-version '312': expected MAJOR.MINOR of Python 3, e.g. 3.12"
    )
    assert bundle_error(capsys, "--python-version", "3.12", "--platform", "win_amd64", "--out", out) == (
        "--platform 'win_amd64': expected manylinux_2_Y_ARCH (Y >= 5), e.g. manylinux_2_28_x86_64"
    )
    assert (
        bundle_error(capsys, "--python-version", "3.12", "--torch-version", "latest", "--out", out)
        == "--torch-version 'latest': expected a release such as 2.13.0"
    )
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "part-000").write_bytes(b"old")
    full = str(tmp_path / "full")
    assert (
        bundle_error(capsys, "--python-version", "3.12", "--out", full)
        == f"--out {full!r} exists and is not an empty folder: give a new one"
    )
    assert bundle_error(capsys, "--unpack", full, "--to", out, "--python-version", "3.12") == (
        "--unpack takes only --to, got --python-version"
    )
    assert bundle_error(capsys, "--unpack", full) == "--unpack needs --to FOLDER (where the wheels go)"
    assert bundle_error(capsys, "--unpack", full, "--to", out) == (
        f"--unpack {full!r}: no manifest.json there (give the folder --out wrote)"
    )
    assert bundle_error(capsys, "--to", out) == "--to goes with --unpack only"
    # the machine's torch as torch prints it; the default platform is torch's own wheels'
    args = gpu_bundle.arguments(["--python-version", "3.12", "--torch-version", "2.13.0+cu128", "--out", out])
    assert (args.torch_version, args.platform) == ("2.13.0", "manylinux_2_28_x86_64")


def test_a_manylinux_platform_takes_every_older_manylinux():
    tags = gpu_bundle.platforms("manylinux_2_28_x86_64")
    assert tags[:2] == ["manylinux_2_28_x86_64", "manylinux_2_27_x86_64"]
    assert tags[-2:] == ["manylinux_2_5_x86_64", "manylinux1_x86_64"]
    assert tags.index("manylinux2014_x86_64") == tags.index("manylinux_2_17_x86_64") + 1
    assert tags.index("manylinux2010_x86_64") == tags.index("manylinux_2_12_x86_64") + 1
    assert len(tags) == 24 + 3  # 2_28 down to 2_5, and the three legacy names
    assert "manylinux_2_29_x86_64" not in tags


def dummy_wheels(folder: Path) -> list[Path]:
    """Three files of incompressible bytes, 10 to 70 kB."""
    folder.mkdir()
    paths = []
    for i, size in enumerate((70_000, 10_000, 33_333)):
        path = folder / f"pkg{i}-1.0-py3-none-any.whl"
        path.write_bytes(os.urandom(size))
        paths.append(path)
    return paths


def test_the_bundle_is_parts_of_at_most_the_part_size_that_unpack_to_the_same_files(tmp_path):
    wheels = dummy_wheels(tmp_path / "wheels")
    part_bytes = 32 * 1024
    manifest = gpu_bundle.write_bundle(wheels, tmp_path / "bundle", {"install": ["pkg0==1.0"]}, part_bytes)
    assert json.loads((tmp_path / "bundle" / "manifest.json").read_text()) == manifest
    parts = sorted((tmp_path / "bundle").glob("part-*"))
    assert [p.name for p in parts] == [f"part-{i:03d}" for i in range(len(parts))]
    assert [part["name"] for part in manifest["parts"]] == [p.name for p in parts]
    total = sum(p.stat().st_size for p in parts)
    assert total > sum(w.stat().st_size for w in wheels)  # the tar: the files and their headers
    assert len(parts) == -(-total // part_bytes)  # every part full but the last
    for path, part in zip(parts, manifest["parts"], strict=True):
        assert path.stat().st_size == part["bytes"] <= part_bytes
        assert hashlib.sha256(path.read_bytes()).hexdigest() == part["sha256"]
    assert manifest["wheels"] == sorted(w.name for w in wheels) and manifest["install"] == ["pkg0==1.0"]

    unpacked = tmp_path / "unpacked"
    assert gpu_bundle.read_bundle(tmp_path / "bundle", unpacked) == manifest
    assert sorted(p.name for p in unpacked.iterdir()) == manifest["wheels"]
    for wheel in wheels:
        assert (unpacked / wheel.name).read_bytes() == wheel.read_bytes()


def test_unpack_refuses_a_changed_short_or_missing_part(tmp_path):
    gpu_bundle.write_bundle(dummy_wheels(tmp_path / "wheels"), tmp_path / "bundle", {}, 32 * 1024)
    second = tmp_path / "bundle" / "part-001"
    data = bytearray(second.read_bytes())
    data[100] ^= 1
    second.write_bytes(bytes(data))
    with pytest.raises(
        ValueError, match=rf"^{re.escape(str(second))}: sha256 [0-9a-f]{{64}}, the manifest says"
    ):
        gpu_bundle.read_bundle(tmp_path / "bundle", tmp_path / "a")
    second.write_bytes(bytes(data[:-1]))
    with pytest.raises(
        ValueError, match=rf"^{re.escape(str(second))}: {len(data) - 1} bytes, the manifest says"
    ):
        gpu_bundle.read_bundle(tmp_path / "bundle", tmp_path / "b")
    second.unlink()
    with pytest.raises(ValueError, match=r"part-001: missing \(the manifest lists 4 parts\)"):
        gpu_bundle.read_bundle(tmp_path / "bundle", tmp_path / "c")


def check(*args: str, cwd: Path, **env: str) -> subprocess.CompletedProcess:
    """gpu_check.sh with ``args``, in ``cwd``, this environment updated with ``env``."""
    return subprocess.run(
        ["bash", str(CHECK), *args],
        cwd=cwd,
        env=os.environ | env,
        capture_output=True,
        text=True,
        timeout=600,
    )


def steps(listed: str) -> list[tuple[int, str, str]]:
    """gpu_check.sh --dry-run's lines: (limit in s, step name, command)."""
    return [
        (int(limit), name, command) for limit, name, command in (x.split("\t") for x in listed.splitlines())
    ]


def test_the_check_installs_first_and_runs_the_fixture_rows_before_the_dmc_rows(tmp_path):
    gpu_bundle.write_bundle(dummy_wheels(tmp_path / "wheels"), tmp_path / "bundle", {}, 32 * 1024)
    for device in ("cuda", "cpu"):
        listed = check("--dry-run", "--bundle", str(tmp_path / "bundle"), cwd=tmp_path, CHECK_DEVICE=device)
        assert listed.returncode == 0, listed.stderr
        names = [name for _, name, _ in steps(listed.stdout)]
        assert names[0] == "install from the bundle"
        fixture = [i for i, name in enumerate(names) if name.startswith("pixel-reach:")]
        dmc = [i for i, name in enumerate(names) if name.startswith("dmc-cheetah-run:")]
        assert len(fixture) == len(dmc) == 2 and max(fixture) < min(dmc), names
        assert sum(limit for limit, _, _ in steps(listed.stdout)) < 10 * 60  # the install included
        benches = [command for _, name, command in steps(listed.stdout) if "benchmarks/bench_" in command]
        assert all(f"--device {device}" in command for command in benches), benches
        gpu_only = {"machine: nvidia-smi", "tests/test_gpu.py"}
        assert gpu_only <= set(names) if device == "cuda" else not gpu_only & set(names), names


def test_the_check_refuses_bad_options_a_python_without_torch_and_a_changed_part(tmp_path):
    for args, env, message in [
        (["--bundle"], {}, "--bundle needs a value"),
        (["--rows", "eager"], {}, "unknown option '--rows' (allowed: --bundle DIR, --out FILE, --dry-run)"),
        ([], {"CHECK_DEVICE": "gpu"}, "CHECK_DEVICE='gpu': allowed cuda (default) or cpu"),
        (
            ["--bundle", str(tmp_path)],
            {},
            f"--bundle '{tmp_path}': no manifest.json there (the folder gpu_bundle.py --out wrote)",
        ),
    ]:
        refused = check(*args, cwd=tmp_path, **env)
        assert (refused.returncode, refused.stderr) == (2, f"gpu_check.sh: error: {message}\n")

    bundle = tmp_path / "bundle"
    gpu_bundle.write_bundle(dummy_wheels(tmp_path / "wheels"), bundle, {"install": ["pkg0==1.0"]}, 32 * 1024)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(tmp_path / "bare")], check=True)
    bare = str(tmp_path / "bare" / "bin" / "python")
    refused = check("--bundle", str(bundle), cwd=tmp_path, PYTHON=bare, CHECK_DEVICE="cpu")
    assert refused.returncode == 2
    assert refused.stderr.splitlines() == [
        f"gpu_check.sh: error: {bare} cannot import torch: --bundle installs into a Python that already has "
        "the machine's CUDA torch (PYTHON=...)"
    ]

    data = (bundle / "part-000").read_bytes()
    (bundle / "part-000").write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    results = tmp_path / "results.txt"
    refused = check(
        "--bundle",
        str(bundle),
        "--out",
        str(results),
        cwd=tmp_path,
        PYTHON=sys.executable,
        CHECK_DEVICE="cpu",
    )
    assert refused.returncode == 1, refused.stderr
    text = results.read_text()
    assert f"gpu_bundle.py: error: {bundle / 'part-000'}: sha256 " in text
    assert "-- install from the bundle: FAILED (exit 2)" in text and "== machine" not in text
    assert refused.stdout.splitlines()[-1] == f"gpu_check.sh: results in {results}"


def this_platform() -> str:
    """This machine's manylinux tag (``manylinux_2_36_x86_64`` for glibc 2.36 on x86-64)."""
    libc, version = platform.libc_ver()
    if libc != "glibc":
        pytest.skip(f"needs glibc for a manylinux bundle, this Python reports {libc or 'no libc'}")
    major, minor = version.split(".")[:2]
    return f"manylinux_{major}_{minor}_{platform.machine()}"


def run(*command: str | Path, cwd: Path, env: dict[str, str] | None = None) -> str:
    result = subprocess.run(
        [str(c) for c in command], cwd=cwd, env=env, capture_output=True, text=True, timeout=900
    )
    assert result.returncode == 0, f"{command}:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result.stdout


@pytest.mark.slow
def test_the_check_installs_a_bundle_with_no_index_into_a_fresh_venv_with_torch(tmp_path):
    torch_version = th.__version__.split("+")[0]
    venv = tmp_path / "venv"
    run(sys.executable, "-m", "venv", venv, cwd=tmp_path)
    python = venv / "bin" / "python"
    local = [
        python,
        "-m",
        "pip",
        "install",
        "--dry-run",
        "--no-index",
        "--no-deps",
        f"torch=={torch_version}",
    ]
    if subprocess.run([str(c) for c in local], capture_output=True).returncode:
        pytest.skip(
            f"torch {torch_version} is not a local file for pip here (find-links): it would be downloaded"
        )
    run(
        python, "-m", "pip", "install", "--quiet", f"torch=={torch_version}", cwd=tmp_path
    )  # as a cluster has it

    bundle = tmp_path / "bundle"
    python_version = f"{sys.version_info.major}.{sys.version_info.minor}"
    args = [
        "--python-version",
        python_version,
        "--platform",
        this_platform(),
        "--torch-version",
        torch_version,
    ]
    printed = run(sys.executable, BENCH / "gpu_bundle.py", *args, "--out", bundle, cwd=tmp_path)
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert re.search(
        rf"wrote {len(manifest['wheels'])} wheels \([\d.]+ MiB\) as {len(manifest['parts'])} parts", printed
    )
    assert sorted(p.name for p in bundle.iterdir()) == sorted(
        ["manifest.json", *(p["name"] for p in manifest["parts"])]
    )
    for part in manifest["parts"]:
        assert (bundle / part["name"]).stat().st_size == part["bytes"] <= 60 * 2**20
        assert hashlib.sha256((bundle / part["name"]).read_bytes()).hexdigest() == part["sha256"]
    projects = {gpu_bundle.normalized(wheel.split("-")[0]) for wheel in manifest["wheels"]}
    assert {
        "sb3-alix",
        "stable-baselines3",
        "sb3-contrib",
        "gymnasium",
        "mujoco",
        "dm-control",
        "pytest",
    } <= projects
    assert {"torch", "sympy", "networkx"} <= set(manifest["left_to_torch"])
    assert not projects & set(manifest["left_to_torch"])  # nothing torch already brought
    assert manifest["install"] == [f"sb3-alix[test]=={manifest['install'][0].split('==')[1]}"]

    # pip sees the bundle's folder alone: no index, no configured find-links
    offline = {k: v for k, v in os.environ.items() if not k.startswith("PIP_")}
    offline |= {
        "PIP_NO_INDEX": "1",
        "PIP_CONFIG_FILE": os.devnull,
        "CHECK_DEVICE": "cpu",
        "PYTHON": str(python),
    }
    offline |= {"OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    results = tmp_path / "results.txt"
    done = subprocess.run(
        ["bash", str(CHECK), "--bundle", str(bundle), "--out", str(results)],
        cwd=tmp_path,
        env=offline,
        capture_output=True,
        text=True,
        timeout=900,
    )
    text = results.read_text()
    assert done.returncode == 0, text[-5000:]
    assert done.stdout.splitlines()[-1] == f"gpu_check.sh: results in {results}"
    install = text[text.index("== install from the bundle") : text.index("-- install from the bundle: ok")]
    assert "Looking in indexes" not in install
    (links,) = re.findall(r"^Looking in links: (.+)$", install, re.M)
    assert "," not in links and not Path(links).exists()  # the check's own temporary folder, removed after
    assert "Successfully installed" in install and re.search(r"\bsb3-alix-\d", install)

    imported = run(
        python,
        "-c",
        "import sb3_alix, dm_control, stable_baselines3, sb3_contrib; print(sb3_alix.__file__)",
        cwd=tmp_path,
    )
    assert Path(imported.strip()).is_relative_to(venv)  # the bundle's wheel, not the checkout
    names = re.findall(r"^== (.+)$", text, re.M)
    fixture = [i for i, name in enumerate(names) if name.startswith("pixel-reach:")]
    dmc = [i for i, name in enumerate(names) if name.startswith("dmc-cheetah-run:")]
    assert (
        names[0] == "install from the bundle" and len(fixture) == len(dmc) == 2 and max(fixture) < min(dmc)
    ), names
    assert text.count(": ok (") == len(names) and text.rstrip().endswith("gpu_check.sh: done, every step ok")
