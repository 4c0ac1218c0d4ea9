"""The rl-zoo3 we run on has what we read of it: the options of its ``train`` command in
:data:`sb3_alix.runs.zoo.TRAIN_OPTIONS`, with the same option strings, and the parameters of its
``ExperimentManager.__init__`` in :data:`~sb3_alix.runs.zoo.MANAGER_PARAMETERS`. A release that drops or
renames one fails here, by name, before it breaks a run (one that adds an option or a parameter does not:
our manager passes every parameter on by keyword); the second test shows the check failing against an
altered copy of rl-zoo3."""

from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import rl_zoo3

from sb3_alix.runs.zoo import MANAGER_PARAMETERS, TRAIN_OPTIONS

# run in a fresh interpreter, so that an altered rl-zoo3 on PYTHONPATH is the one imported
DRIFT_CHECK = textwrap.dedent(
    """
    import argparse, inspect, sys
    import rl_zoo3.train
    from rl_zoo3.exp_manager import ExperimentManager
    from sb3_alix.runs.zoo import MANAGER_PARAMETERS, TRAIN_OPTIONS

    seen = {}
    parse_args = argparse.ArgumentParser.parse_args

    def record(parser, *args, **kwargs):  # rl-zoo3 builds its parser inside train(): read it there
        seen.update({a.dest: tuple(a.option_strings) for a in parser._actions if a.dest != "help"})
        raise SystemExit(0)

    argparse.ArgumentParser.parse_args = record
    try:
        rl_zoo3.train.train()
    except SystemExit:
        pass
    problems = []
    for dest in sorted(TRAIN_OPTIONS):
        if seen.get(dest) != TRAIN_OPTIONS[dest]:
            problems.append(f"train option {dest}: installed {seen.get(dest)}, expected {TRAIN_OPTIONS[dest]}")
    installed = tuple(inspect.signature(ExperimentManager.__init__).parameters)[1:]
    gone = [p for p in MANAGER_PARAMETERS if p not in installed]
    if gone:
        problems.append(f"ExperimentManager.__init__: gone {gone}")
    print(f"rl-zoo3 {rl_zoo3.__version__} at {rl_zoo3.__file__}")
    print("\\n".join(problems) or "no drift")
    sys.exit(1 if problems else 0)
    """
)


def drift(pythonpath: str | None = None) -> subprocess.CompletedProcess:
    env = None if pythonpath is None else {**__import__("os").environ, "PYTHONPATH": pythonpath}
    return subprocess.run(
        [sys.executable, "-c", DRIFT_CHECK], capture_output=True, text=True, timeout=300, env=env
    )


def test_installed_rl_zoo3_has_the_options_and_parameters_we_rely_on():
    result = drift()
    assert result.returncode == 0, result.stdout + result.stderr
    assert len(TRAIN_OPTIONS) >= 20 and len(MANAGER_PARAMETERS) >= 5


def test_the_drift_check_fails_on_an_altered_rl_zoo3(tmp_path):
    """A copy of rl-zoo3 whose train grows an option and renames one we read, and whose manager drops a
    parameter we set: the renamed option and the dropped parameter are named, the new option is not."""
    copy = tmp_path / "rl_zoo3"
    shutil.copytree(Path(rl_zoo3.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__"))
    train = (copy / "train.py").read_text()
    train = train.replace('"--n-eval-envs"', '"--num-eval-envs"')
    train = train.replace(
        "    args = parser.parse_args()",
        '    parser.add_argument("--new-option", type=int)\n    args = parser.parse_args()',
    )
    (copy / "train.py").write_text(train)
    manager = (copy / "exp_manager.py").read_text()
    (copy / "exp_manager.py").write_text(manager.replace('        uuid_str: str = "",\n', "", 1))
    root = Path(__file__).resolve().parent.parent
    result = drift(f"{tmp_path}:{root}")
    assert result.returncode == 1, result.stdout + result.stderr
    assert str(copy) in result.stdout
    assert "new_option" not in result.stdout
    assert "train option n_eval_envs: installed None, expected ('--n-eval-envs',)" in result.stdout
    assert "ExperimentManager.__init__: gone ['uuid_str']" in result.stdout
