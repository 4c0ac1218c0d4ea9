"""The package root: sb3-contrib-style exports, a cheap import, the MUJOCO_GL default."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

import sb3_alix

PACKAGE = Path(sb3_alix.__file__).resolve().parent


def _python(code: str, **env: str | None) -> str:
    """Run ``code`` in a fresh interpreter with ``env`` changes (``None`` removes a variable)."""
    environ = {k: v for k, v in os.environ.items() if k not in env}
    environ |= {k: v for k, v in env.items() if v is not None}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=environ, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip()


def test_root_exports_the_algorithms_encoder_and_callback():
    from sb3_alix import (
        DER,
        DQNALIX,
        TD3ALIX,
        TD3LIX,
        ALIXCnn,
        ALIXDiagnosticsCallback,
        ALIXLoggingCallback,
        DrQV2,
        DrQV2Adaptive,
        TD3NoAug,
    )
    from sb3_alix.callbacks import ALIXDiagnosticsCallback as callback
    from sb3_alix.callbacks import ALIXLoggingCallback as logging_callback
    from sb3_alix.dqn_alix import DER as der
    from sb3_alix.dqn_alix import DQNALIX as dqn
    from sb3_alix.extractors import ALIXCnn as cnn
    from sb3_alix.td3_alix import TD3ALIX as td3
    from sb3_alix.td3_alix import TD3LIX as lix
    from sb3_alix.td3_alix import DrQV2 as drq
    from sb3_alix.td3_alix import DrQV2Adaptive as drq_adaptive
    from sb3_alix.td3_alix import TD3NoAug as noaug

    exported = (
        TD3ALIX,
        TD3LIX,
        DrQV2,
        DrQV2Adaptive,
        TD3NoAug,
        DQNALIX,
        DER,
        ALIXCnn,
        ALIXDiagnosticsCallback,
        ALIXLoggingCallback,
    )
    defined = (td3, lix, drq, drq_adaptive, noaug, dqn, der, cnn, callback, logging_callback)
    assert all(a is b for a, b in zip(exported, defined, strict=True))
    assert sorted(sb3_alix.__all__) == sorted(set(sb3_alix.__all__))
    for name in sb3_alix.__all__:
        assert getattr(sb3_alix, name) is not None, name


def test_no_module_imports_from_the_package_root():
    """Inside the package, names come from their defining modules (the root imports them all: a cycle)."""
    modules = {p.stem for p in PACKAGE.iterdir() if p.suffix == ".py" or (p / "__init__.py").is_file()}
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module == "sb3_alix" and node.level == 0:
                names = [alias.name for alias in node.names if alias.name not in modules]
                if names:
                    offenders.append(f"{path.relative_to(PACKAGE)}: from sb3_alix import {', '.join(names)}")
    assert not offenders


@pytest.mark.parametrize(("value", "expected"), [(None, "egl"), ("", "egl"), ("osmesa", "osmesa")])
def test_mujoco_gl_default(value, expected):
    environ = {} if value is None else {"MUJOCO_GL": value}
    sb3_alix._default_renderer(environ)
    assert environ == {"MUJOCO_GL": expected}


def test_cheap_import_and_empty_mujoco_gl_renders_a_dmc_task():
    """A fresh ``import sb3_alix`` loads no simulator, emulator, rl-zoo3 or plotting stack (they come
    with the first env / report); then, with ``MUJOCO_GL=""`` (which used to reach MuJoCo as a backend
    name and fail with a gladLoadGL error), a DMC task renders."""
    heavy = ["dm_control", "mujoco", "ale_py", "rl_zoo3", "matplotlib", "rliable", "optuna", "ray"]
    code = (
        "import sys, sb3_alix, gymnasium as gym\n"
        f"print([m for m in {heavy!r} if m in sys.modules])\n"
        "env = gym.make('dmc-cartpole-balance', image_size=16, fast_render=True)\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(obs.shape, int(obs.max()) > 0)\n"
        "env.close()"
    )
    assert _python(code, MUJOCO_GL="").splitlines() == ["[]", "(9, 16, 16) True"]


def test_root_namespace_holds_only_the_api_and_subpackages():
    """``dir(sb3_alix)``: the public names, the package's own modules, private helpers; no leaked imports."""
    import types

    leaked = [
        name
        for name in dir(sb3_alix)
        if not name.startswith("_")
        and name not in sb3_alix.__all__
        and not (
            isinstance(getattr(sb3_alix, name), types.ModuleType)
            and getattr(sb3_alix, name).__name__.startswith("sb3_alix")
        )
    ]
    assert leaked == []
