"""The wheels ``gpu_check.sh --bundle`` installs on an air-gapped CUDA machine, fetched beforehand here.

    python benchmarks/gpu_bundle.py --python-version 3.12 [--platform manylinux_2_28_x86_64]
                                    [--torch-version 2.13.0] --out DIR
    python benchmarks/gpu_bundle.py --unpack DIR --to FOLDER    # what gpu_check.sh --bundle DIR runs

On a connected machine: builds this checkout's wheel (``pip wheel --no-deps``), resolves it with its
``test`` extra (pytest and hypothesis, for ``tests/test_gpu.py``) for that Python and platform
(``pip install --dry-run --report``, wheels only), resolves ``torch`` alone the same way, and downloads
(``pip download --no-deps``) every pinned wheel outside torch's dependency closure: the machine's own
torch brought those (nvidia-*, triton, sympy, ...), and is never installed from the bundle. The wheels
are written as one tar split into parts of at most 60 MiB (``DIR/part-000``, ...) beside
``DIR/manifest.json``: each part's bytes and sha256, the wheels, the requirement to install and the
packages left to torch. ``--unpack`` checks every part against the manifest, extracts the wheels into
FOLDER and prints the requirement to install from there (``pip install --no-index --find-links``).

A ``manylinux_2_Y`` platform takes every older manylinux wheel too (pip's ``--platform`` takes one tag
only); torch's own CUDA wheels are ``manylinux_2_28``, the default. ``--torch-version`` is the machine's
torch (``2.13.0+cu128`` counts as ``2.13.0``); by default the newest one the project allows. Standard
library and pip only: it runs wherever pip does, before the project is installed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path
from typing import NoReturn

ROOT = Path(__file__).resolve().parent.parent
BUILD_INPUTS = ("sb3_alix", "setup.cfg", "pyproject.toml", "README.md")  # what building the wheel reads
EXTRA = "test"  # the extra gpu_check.sh needs: pytest and hypothesis (tests/test_gpu.py imports test_buffers)
PART_BYTES = 60 * 2**20
MANIFEST = "manifest.json"
PLATFORM = re.compile(r"manylinux_(\d+)_(\d+)_(\w+)")
LEGACY = {"manylinux2014": (2, 17), "manylinux2010": (2, 12), "manylinux1": (2, 5)}
PYTHON_VERSION = re.compile(r"3\.\d+")
TORCH_VERSION = re.compile(r"(\d+(\.\d+)*)(\+[\w.]+)?")


class OneLineParser(argparse.ArgumentParser):
    """Errors are one line, ``gpu_bundle.py: error: <message>``, and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def arguments(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, checked (``argv``: ``sys.argv[1:]`` if ``None``)."""
    parser = OneLineParser(prog="gpu_bundle.py", description=__doc__.splitlines()[0])
    parser.add_argument("--python-version", help="the air-gapped machine's Python, MAJOR.MINOR (3.12)")
    parser.add_argument("--platform", help="its manylinux_2_Y_ARCH tag (default manylinux_2_28_x86_64)")
    parser.add_argument("--torch-version", help="its torch (default: the newest the project allows)")
    parser.add_argument("--out", type=Path, help="a new or empty folder for the parts and the manifest")
    parser.add_argument("--unpack", type=Path, metavar="DIR", help="check and extract the bundle in DIR")
    parser.add_argument("--to", type=Path, metavar="FOLDER", help="where --unpack puts the wheels")
    args = parser.parse_args(argv)
    build_options = {
        "--python-version": args.python_version,
        "--platform": args.platform,
        "--torch-version": args.torch_version,
        "--out": args.out,
    }
    if args.unpack is not None:
        given = [flag for flag, value in build_options.items() if value is not None]
        if given:
            parser.error(f"--unpack takes only --to, got {' '.join(given)}")
        if args.to is None:
            parser.error("--unpack needs --to FOLDER (where the wheels go)")
        if not (args.unpack / MANIFEST).is_file():
            parser.error(f"--unpack {str(args.unpack)!r}: no {MANIFEST} there (give the folder --out wrote)")
        return args
    if args.to is not None:
        parser.error("--to goes with --unpack only")
    for flag in ("--python-version", "--out"):
        if build_options[flag] is None:
            parser.error(f"{flag} is required (or --unpack DIR --to FOLDER)")
    if not PYTHON_VERSION.fullmatch(args.python_version):
        parser.error(f"--python-version {args.python_version!r}: expected MAJOR.MINOR of Python 3, e.g. 3.12")
    args.platform = args.platform or "manylinux_2_28_x86_64"
    try:
        platforms(args.platform)
    except ValueError as error:
        parser.error(str(error))
    if args.torch_version is not None:
        if not (match := TORCH_VERSION.fullmatch(args.torch_version)):
            parser.error(f"--torch-version {args.torch_version!r}: expected a release such as 2.13.0")
        args.torch_version = match.group(1)
    if args.out.exists() and (not args.out.is_dir() or any(args.out.iterdir())):
        parser.error(f"--out {str(args.out)!r} exists and is not an empty folder: give a new one")
    return args


def platforms(tag: str) -> list[str]:
    """pip ``--platform`` tags of the wheels a machine with ``tag`` takes: its glibc and every older
    manylinux, newest first (``manylinux_2_17`` with its alias ``manylinux2014``, down to ``manylinux1``)."""
    match = PLATFORM.fullmatch(tag)
    if match is None or int(match.group(1)) != 2 or int(match.group(2)) < 5:
        raise ValueError(
            f"--platform {tag!r}: expected manylinux_2_Y_ARCH (Y >= 5), e.g. manylinux_2_28_x86_64"
        )
    minor, arch = int(match.group(2)), match.group(3)
    tags = []
    for y in range(minor, 4, -1):
        tags.append(f"manylinux_2_{y}_{arch}")
        tags += [f"{alias}_{arch}" for alias, version in LEGACY.items() if version == (2, y)]
    return tags


def pip(*args: str) -> str:
    """Run ``python -m pip ARGS``; its output. On failure its last lines go to stderr and a
    ``RuntimeError`` says which step failed."""
    command = [sys.executable, "-m", "pip", "--disable-pip-version-check", *args]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode:
        print("\n".join((result.stdout + result.stderr).strip().splitlines()[-15:]), file=sys.stderr)
        raise RuntimeError(f"pip {args[0]} failed (exit {result.returncode}; its last lines above)")
    return result.stdout


def normalized(name: str) -> str:
    """A project name as PEP 503 compares it."""
    return re.sub(r"[-_.]+", "-", name).lower()


def resolve(requirements: list[str], target: list[str], tmp: Path) -> dict[str, str]:
    """What pip would install for ``requirements`` on the target (``target``: pip's options), from no
    installed packages: normalized name -> version."""
    report = tmp / f"report-{len(list(tmp.glob('report-*')))}.json"
    pip(
        "install",
        "--dry-run",
        "--ignore-installed",
        "--quiet",
        "--report",
        str(report),
        *target,
        *requirements,
    )
    return {
        normalized(item["metadata"]["name"]): item["metadata"]["version"]
        for item in json.loads(report.read_text())["install"]
    }


def project_wheel(dest: Path, tmp: Path) -> Path:
    """This checkout's wheel, built from a copy of its build inputs (the build writes beside its source)."""
    source = tmp / "source"
    for name in BUILD_INPUTS:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(ROOT / name, source / name)
    pip("wheel", "--no-deps", "--quiet", "--wheel-dir", str(dest), str(source))
    (wheel,) = dest.glob("*.whl")
    return wheel


class _Parts:
    """A write-only stream cut into files ``part-000``, ... of at most ``part_bytes`` each."""

    def __init__(self, out: Path, part_bytes: int):
        self.out, self.part_bytes, self.parts = out, part_bytes, []
        self._file, self._hash, self._size = None, None, 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            if self._file is None or self._size == self.part_bytes:
                self._next()
            chunk = view[: self.part_bytes - self._size]
            self._file.write(chunk)
            self._hash.update(chunk)
            self._size += len(chunk)
            view = view[len(chunk) :]
        return len(data)

    def _next(self) -> None:
        self.close()
        self._file = open(self.out / f"part-{len(self.parts):03d}", "wb")
        self._hash, self._size = hashlib.sha256(), 0

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self.parts.append(
                {"name": Path(self._file.name).name, "bytes": self._size, "sha256": self._hash.hexdigest()}
            )
            self._file = None


def write_bundle(wheels: list[Path], out: Path, facts: dict, part_bytes: int = PART_BYTES) -> dict:
    """``wheels`` as one tar cut into parts of at most ``part_bytes`` in ``out``, and ``out/manifest.json``:
    ``facts`` (what the bundle is for), the wheels and each part's name, bytes and sha256. Returns it."""
    out.mkdir(parents=True, exist_ok=True)
    parts = _Parts(out, part_bytes)
    with tarfile.open(fileobj=parts, mode="w|") as tar:
        for wheel in sorted(wheels):
            tar.add(wheel, arcname=wheel.name)
    parts.close()
    manifest = {**facts, "wheels": sorted(w.name for w in wheels), "parts": parts.parts}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def read_bundle(bundle: Path, dest: Path) -> dict:
    """Check every part in ``bundle`` against its manifest (bytes, sha256: a one-line ``ValueError``
    naming the first that differs), extract the wheels into ``dest``; returns the manifest."""
    manifest = json.loads((bundle / MANIFEST).read_text())
    for part in manifest["parts"]:
        path = bundle / part["name"]
        if not path.is_file():
            raise ValueError(f"{path}: missing (the manifest lists {len(manifest['parts'])} parts)")
        size = path.stat().st_size
        if size != part["bytes"]:
            raise ValueError(f"{path}: {size} bytes, the manifest says {part['bytes']}")
        digest = hashlib.sha256()
        with open(path, "rb") as file:
            while chunk := file.read(2**20):
                digest.update(chunk)
        if digest.hexdigest() != part["sha256"]:
            raise ValueError(f"{path}: sha256 {digest.hexdigest()}, the manifest says {part['sha256']}")
    dest.mkdir(parents=True, exist_ok=True)
    tar_path = dest / "bundle.tar"
    with open(tar_path, "wb") as tar_file:
        for part in manifest["parts"]:
            with open(bundle / part["name"], "rb") as file:
                shutil.copyfileobj(file, tar_file)
    with tarfile.open(tar_path) as tar:
        tar.extractall(dest, filter="data")
    tar_path.unlink()
    missing = [name for name in manifest["wheels"] if not (dest / name).is_file()]
    if missing:
        raise ValueError(
            f"{bundle}: the parts hold no {missing[0]} ({len(missing)} of the manifest's wheels missing)"
        )
    return manifest


def build(args: argparse.Namespace) -> None:
    target = ["--python-version", args.python_version, "--only-binary=:all:"]
    target += [option for tag in platforms(args.platform) for option in ("--platform", tag)]
    where = f"Python {args.python_version}, {args.platform}"
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        wheels = tmp / "wheels"
        print(f"gpu_bundle.py: building the project's wheel from {ROOT}", flush=True)
        wheel = project_wheel(wheels, tmp)
        torch = [f"torch=={args.torch_version}"] if args.torch_version else []
        print(f"gpu_bundle.py: resolving its requirements for {where}", flush=True)
        pins = resolve([f"{wheel}[{EXTRA}]", *torch], target, tmp)
        project = normalized(wheel.name.split("-")[0])
        torch_closure = resolve([f"torch=={pins['torch']}"], target, tmp)
        fetch = {
            name: version for name, version in pins.items() if name not in torch_closure and name != project
        }
        print(
            f"gpu_bundle.py: downloading {len(fetch)} wheels (torch {pins['torch']} and the "
            f"{len(torch_closure) - 1} packages it brings are left to the machine's torch)",
            flush=True,
        )
        pip(
            "download",
            "--no-deps",
            "--quiet",
            "--dest",
            str(wheels),
            *target,
            *(f"{n}=={v}" for n, v in fetch.items()),
        )
        facts = {
            "python_version": args.python_version,
            "platform": args.platform,
            "torch": pins["torch"],
            "install": [f"{project}[{EXTRA}]=={pins[project]}"],
            "left_to_torch": sorted(torch_closure),
        }
        manifest = write_bundle(sorted(wheels.glob("*.whl")), args.out, facts)
    total = sum(part["bytes"] for part in manifest["parts"]) / 2**20
    print(
        f"gpu_bundle.py: wrote {len(manifest['wheels'])} wheels ({total:.1f} MiB) as {len(manifest['parts'])} "
        f"parts of at most {PART_BYTES // 2**20} MiB and {MANIFEST} to {args.out}"
    )


def main(argv: list[str] | None = None) -> int:
    args = arguments(argv)
    try:
        if args.unpack is not None:
            manifest = read_bundle(args.unpack, args.to)
            print(" ".join(manifest["install"]))
        else:
            build(args)
    except (ValueError, RuntimeError) as error:
        print(f"gpu_bundle.py: error: {error}", file=sys.stderr)
        return 2 if isinstance(error, ValueError) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
