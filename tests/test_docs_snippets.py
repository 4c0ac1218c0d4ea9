"""Every fenced block of README.md and docs/*.md that is a command runs, at a tiny budget.

* Fences: ``bash``, ``sh`` and ``console`` blocks are shell (``console``: the lines starting with ``$ ``),
  ``python`` blocks are Python; ``text`` (trees, outputs) is not run and ``yaml`` is parsed. Any other
  fence, or none, fails :func:`test_every_fence_names_a_known_language`.
* Where: the shell blocks of one page run in page order in one scratch folder (a later block may continue
  an earlier one: ``--resume``, the report over the runs), which holds links to the checkout's ``.venv``,
  ``train.py``, ``zoo_configs``, ``benchmarks``, ``tests`` and build files, with ``.venv/bin`` first on ``PATH``;
  each Python block runs in a scratch folder of its own.
* Budgets, rewritten explicitly (:func:`shell_command` and :class:`TinyBudget`, each rule with its
  reason): train.py runs get ``-n 32``, one 1-episode evaluation, ``-params`` with a tiny replay and
  batch (replacing the block's values for those keys); sweeps pass the same to their runs; the offline
  experiment gets tiny sizes; ``record_video``/``enjoy`` 8 steps; in Python, ``learn(...)`` 32 steps,
  algorithm constructors a 64-transition buffer, 16 seed steps and batch 8, evaluations one episode.
  Commands that cannot run inside this suite are checked without running: ``make`` targets with
  ``make -n`` (``make test`` is this suite), ``pytest`` with ``--collect-only``, ``pip install`` with
  ``--dry-run``, TensorBoard with ``--inspect`` (it would serve forever). Benchmark scripts get tiny sizes
  (:data:`BENCHMARKS_TINY`). Without CUDA, ``--device cuda`` becomes ``cpu``, ``--gpus-per-run`` is dropped
  and ``benchmarks/gpu_check.sh`` is checked with ``bash -n``.
* Slow (``@pytest.mark.slow``): a shell block that trains (train.py, sweeps, the offline experiment,
  benchmarks), or follows one on its page; a Python block that trains or evaluates (``.learn(``,
  ``evaluate_policy(``). Even at these budgets each takes 20 s to minutes on a 2-core CPU.

The last test prints how many blocks were found, run and skipped as slow.
"""

from __future__ import annotations

import ast
import os
import re
import shlex
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
import yaml
from helpers import PARAMS_TINY, TRAIN_TINY

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
SHELL, PYTHON, NOT_RUN = {"bash", "sh", "console"}, {"python"}, {"text", "yaml"}
LINKED = [
    ".venv",
    "train.py",
    "zoo_configs",
    "benchmarks",
    "tests",
    "Makefile",
    "setup.cfg",
    "pyproject.toml",
    "README.md",
]
# train.py, the module it shims and its console script
TRAIN_COMMAND = re.compile(r"(^|/)train\.py$|^sb3_alix\.runs\.train$|(^|/)sb3-alix-train$")
SLOW_COMMANDS = re.compile(
    r"train\.py|sb3_alix\.runs\.(train|sweep)\b|sb3-alix-(train|sweep)|sb3_alix\.analysis\.offline|benchmarks/"
)
SLOW_PYTHON = re.compile(r"\.learn\(|evaluate_policy\(")
TIMEOUT = 1800
FENCE = re.compile(r"^( *)(`{3,})\s*([\w+-]*)")


@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    lang: str
    text: str

    @property
    def id(self) -> str:
        return f"{self.page.relative_to(REPO)}:{self.line}"


def blocks_of(page: Path) -> list[Block]:
    lines, found, i = page.read_text().splitlines(), [], 0
    while i < len(lines):
        if match := FENCE.match(lines[i]):
            indent, fence, lang = match.groups()
            end = next(
                (j for j in range(i + 1, len(lines)) if re.fullmatch(rf" *{fence}`*\s*", lines[j])),
                len(lines),
            )
            found.append(Block(page, i + 1, lang, "\n".join(x[len(indent) :] for x in lines[i + 1 : end])))
            i = end + 1
        else:
            i += 1
    return found


BLOCKS = [block for page in PAGES for block in blocks_of(page)]


# ------------------------------------------------------------------------------------------ shell
# TRAIN_TINY, PARAMS_TINY (tests/helpers.py): train.py's tiny budget
# one 500-step episode each of training and held-out data: the fixed batch needs completed episodes
OFFLINE_TINY = (
    "--agents alix --seeds 0 --transitions 500 --heldout-transitions 500 --fixed-batch 16 --eval-steps 4"
    " --improve-steps 4 --batch-size 8 --image-size 32 --eval-episodes 1 --workers 1"
)
OPERATORS = {"&", ";", "&&", "||", "|"}


def _set_option(tokens: list[str], flag: str, value: str) -> list[str]:
    if flag in tokens:
        tokens = list(tokens)
        tokens[tokens.index(flag) + 1] = value
        return tokens
    return [*tokens, flag, value]


def _tiny_train_args(tokens: list[str]) -> list[str]:
    """train.py's arguments with the tiny budget (TRAIN_TINY: a checkpoint every 16 steps, so that a later
    ``--resume`` has one; PARAMS_TINY); ``--resume`` keeps the resumed run's own arguments, and a
    checkpoint it names (``step_0000300000``) becomes the tiny run's first (``step_0000000016``)."""
    if "--resume" in tokens:
        first = f"step_{int(TRAIN_TINY['--checkpoint-freq']):010d}"
        return [re.sub(r"step_\d{10}", first, t) for t in tokens]
    return _tiny_budget(tokens)


def _killed_first(tokens: list[str]) -> list[str]:
    """The docs' ``--resume`` continues a run that was killed; the page's tiny run finished instead, so its
    final model is removed first (train.py refuses to resume a finished run)."""
    path = Path(tokens[tokens.index("--resume") + 1].strip("'\""))
    run = path.parent.parent if re.fullmatch(r"step_\d{10}", path.name) else path
    env = run.name.rsplit("_", 1)[0]
    return ["rm", "-f", shlex.quote(str(run / f"{env}.zip")), "&&"]


def _tiny_budget(tokens: list[str]) -> list[str]:
    for flag, value in TRAIN_TINY.items():
        tokens = _set_option(tokens, flag, value)
    if "-params" not in tokens:
        return [*tokens, "-params", *(f"{k}:{v}" for k, v in PARAMS_TINY.items())]
    start = tokens.index("-params") + 1
    end = next((j for j in range(start, len(tokens)) if tokens[j].startswith("-")), len(tokens))
    kept = [t for t in tokens[start:end] if t.strip("'\"").split(":")[0] not in PARAMS_TINY]
    return [*tokens[:start], *kept, *(f"{k}:{v}" for k, v in PARAMS_TINY.items()), *tokens[end:]]


# the benchmarks' own flags for a run of seconds (later flags win over a block's own)
BENCHMARKS_TINY = {
    "bench_layers": "--batch 8 --repeats 1",
    "bench_td3": "--batch 8 --repeats 1 --hidden-dim 32",
    "bench_e2e": "--updates 2 --repeats 1 --learning-starts 16 --batch 8 --hidden-dim 32",
    "profile_update": "--batch 8 --updates 1 --hidden-dim 32 --env-steps 2",
    "bench_dqn": "--steps 4 --repeats 1 --learning-starts 8",
    "bench_envs": "--steps 4 --rounds 1",
    "bench_replay": "--size 500 --batch 8 --repeats 1",
    "bench_checkpoint": "--capacity 2000 --steps 10 100 --after 5 --image-size 16 --hidden-dim 32",
}


def shell_command(line: str) -> str:
    """One logical shell line (continuations joined) with the budget rewrites of the module docstring."""
    if not line.strip() or line.lstrip().startswith("#"):
        return line
    tokens = shlex.split(line, comments=True, posix=False)
    tail = []
    while tokens and tokens[-1] in OPERATORS:  # e.g. a trailing '&': the rewrites go before it
        tail.insert(0, tokens.pop())
    text = " ".join(tokens)
    if re.match(r"make\s", text):
        tokens = ["make", "-n", *tokens[1:]]  # `make test` is this suite; `make train` is train.py --demo
    elif "pytest" in text:
        tokens = [*tokens, "--collect-only", "-q"]  # the suite would run inside itself
    elif re.match(r"pip install", text):
        tokens = ["pip", "install", "--dry-run", "--no-deps", "--no-build-isolation", *tokens[2:]]
    elif "tensorboard" in text:
        tokens = [*tokens, "--inspect"]  # reads the logs and exits instead of serving
    elif any(TRAIN_COMMAND.search(t) for t in tokens):
        at = next(i for i, t in enumerate(tokens) if TRAIN_COMMAND.search(t)) + 1
        tokens = tokens[:at] + _tiny_train_args(tokens[at:])
        if "--resume" in tokens and "--force" not in tokens:
            tokens = [*_killed_first(tokens), *tokens]
    elif "sb3_alix.runs.sweep" in text:
        if "--" in tokens:
            at = tokens.index("--") + 1
            tokens = tokens[:at] + _tiny_train_args(tokens[at:])
        else:
            tokens = [*tokens, "--", *_tiny_train_args([])]
    elif "sb3_alix.analysis.offline" in text:
        tokens = [*tokens, *OFFLINE_TINY.split()]
    elif re.search(r"sb3_alix\.runs\.(record_video|enjoy)|sb3-alix-(record-video|enjoy)", text):
        tokens = _set_option(tokens, "-n", "8")
    elif "gpu_check.sh" in text and not torch.cuda.is_available():
        tokens = ["bash", "-n", *tokens[1:]]  # it needs a GPU: its syntax only
    elif "gpu_bundle.py" in text:
        tokens = [*tokens, "--help"]  # a real bundle downloads ~360 MiB: tests/test_gpu_check.py builds one
    elif match := re.search(r"benchmarks/(\w+)\.py", text):
        tokens = [*tokens, *BENCHMARKS_TINY[match.group(1)].split()]
    if not torch.cuda.is_available():
        tokens = ["cpu" if t == "cuda" and tokens[i - 1] == "--device" else t for i, t in enumerate(tokens)]
        if "--gpus-per-run" in tokens:
            at = tokens.index("--gpus-per-run")
            tokens = tokens[:at] + tokens[at + 2 :]
    return " ".join([*tokens, *tail])


def shell_script(block: Block) -> str:
    text = block.text
    if block.lang == "console":
        text = "\n".join(x[2:] for x in text.splitlines() if x.startswith("$ "))
    logical = re.sub(r"\\\n\s*", " ", text).splitlines()
    return "set -euo pipefail\n" + "\n".join(shell_command(x) for x in logical) + "\n"


def scratch_folder(path: Path) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "docs").mkdir(exist_ok=True)  # outputs such as --out docs/example_report land here
    for name in LINKED:
        if not (path / name).exists():
            (path / name).symlink_to(REPO / name)
    return path


def run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{REPO / '.venv' / 'bin'}{os.pathsep}{os.environ['PATH']}"}
    env.setdefault("MUJOCO_GL", "egl")
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT)


def assert_ran(result: subprocess.CompletedProcess, block: Block, script: str) -> None:
    assert result.returncode == 0, (
        f"{block.id} failed (exit {result.returncode}); as run:\n{script}\n--- stderr (end):\n{result.stderr[-3000:]}"
        f"\n--- stdout (end):\n{result.stdout[-1500:]}"
    )


SHELL_BLOCKS = [b for b in BLOCKS if b.lang in SHELL]


def _is_slow(block: Block) -> bool:
    on_page = [b for b in SHELL_BLOCKS if b.page == block.page and b.line <= block.line]
    return any(SLOW_COMMANDS.search(b.text) for b in on_page)


class Page:
    """The shell blocks of one page, run in order in one scratch folder (each at most once)."""

    def __init__(self, folder: Path) -> None:
        self.folder, self.results = scratch_folder(folder), {}

    def run_through(self, block: Block) -> None:
        for earlier in [b for b in SHELL_BLOCKS if b.page == block.page and b.line <= block.line]:
            if earlier.line not in self.results:
                script = shell_script(earlier)
                self.results[earlier.line] = (run(["bash", "-c", script], self.folder), script)
            result, script = self.results[earlier.line]
            if earlier is not block and result.returncode != 0:
                pytest.fail(f"{earlier.id}, an earlier block of the page, failed")
        assert_ran(*self.results[block.line][:1], block, self.results[block.line][1])


@pytest.fixture(scope="module")
def pages(tmp_path_factory) -> dict[Path, Page]:
    root = tmp_path_factory.mktemp("docs_snippets")
    return {page: Page(root / page.stem) for page in PAGES}


@pytest.mark.parametrize(
    "block",
    [pytest.param(b, id=b.id, marks=[pytest.mark.slow] if _is_slow(b) else []) for b in SHELL_BLOCKS],
)
def test_shell_block_runs(block, pages):
    pages[block.page].run_through(block)
    RAN[block.lang] += 1


# ----------------------------------------------------------------------------------------- python
class TinyBudget(ast.NodeTransformer):
    """``x.learn(N, ...)`` -> 32 steps; algorithm constructors (a ``"CnnPolicy"``/``"MlpPolicy"`` first
    argument) get ``KEYWORDS_TINY``'s replay and batch; any call's ``n_eval_episodes`` -> 1 and its
    callback frequencies (``FREQUENCIES``) -> 16 steps."""

    KEYWORDS_TINY = {"buffer_size": 64, "learning_starts": 16, "batch_size": 8}
    FREQUENCIES = {"freq", "eval_freq", "save_freq"}

    def visit_Call(self, node: ast.Call) -> ast.Call:
        self.generic_visit(node)
        if isinstance(node.func, ast.Attribute) and node.func.attr == "learn":
            if node.args:
                node.args[0] = ast.Constant(32)
            node.keywords = [k for k in node.keywords if k.arg != "total_timesteps"]
            if not node.args:
                node.keywords.append(ast.keyword("total_timesteps", ast.Constant(32)))
        first = node.args[0] if node.args else None
        if isinstance(first, ast.Constant) and first.value in ("CnnPolicy", "MlpPolicy"):
            node.keywords = [k for k in node.keywords if k.arg not in self.KEYWORDS_TINY]
            node.keywords += [ast.keyword(k, ast.Constant(v)) for k, v in self.KEYWORDS_TINY.items()]
        for keyword in node.keywords:
            if keyword.arg == "n_eval_episodes":
                keyword.value = ast.Constant(1)
            elif keyword.arg in self.FREQUENCIES:
                keyword.value = ast.Constant(16)
        return node


def python_script(block: Block) -> str:
    return ast.unparse(ast.fix_missing_locations(TinyBudget().visit(ast.parse(block.text))))


@pytest.mark.parametrize(
    "block",
    [
        pytest.param(b, id=b.id, marks=[pytest.mark.slow] if SLOW_PYTHON.search(b.text) else [])
        for b in BLOCKS
        if b.lang in PYTHON
    ],
)
def test_python_block_runs(block, tmp_path):
    script = python_script(block)
    result = run([sys.executable, "-c", script], scratch_folder(tmp_path))
    assert_ran(result, block, script)
    RAN["python"] += 1


@pytest.mark.parametrize("block", [pytest.param(b, id=b.id) for b in BLOCKS if b.lang == "yaml"])
def test_yaml_block_parses(block):
    assert isinstance(yaml.safe_load(block.text), dict)
    RAN["yaml"] += 1


# -------------------------------------------------------------------------------------- the rules
RAN: Counter[str] = Counter()


def test_every_fence_names_a_known_language():
    unknown = [
        f"{b.id} ({b.lang or 'no language'})" for b in BLOCKS if b.lang not in SHELL | PYTHON | NOT_RUN
    ]
    assert not unknown, f"fence these as text (not a command) or as bash/python: {', '.join(unknown)}"


def test_budget_rewrites():
    assert shell_command(
        "python train.py --algo td3_alix --env pixel-reach -params batch_size:512 tau:0.02 &"
    ) == (
        "python train.py --algo td3_alix --env pixel-reach -params tau:0.02 learning_starts:16 batch_size:8 "
        "buffer_size:200 -n 32 --eval-freq 32 --eval-episodes 1 --checkpoint-freq 16 &"
    )
    assert (
        shell_command("python train.py --resume logs/x_1")
        == "rm -f logs/x_1/x.zip && python train.py --resume logs/x_1"
    )
    assert (
        shell_command("python train.py --resume logs/a/x_1/checkpoints/step_0000300000")
        == "rm -f logs/a/x_1/x.zip && python train.py --resume logs/a/x_1/checkpoints/step_0000000016"
    )
    for entry in ("python -m sb3_alix.runs.train", "sb3-alix-train"):
        assert shell_command(f"{entry} --algo td3_alix").startswith(f"{entry} --algo td3_alix -n 32 ")
    assert shell_command("make test  # the suite") == "make -n test"
    tiny = python_script(
        Block(REPO, 0, "python", "m = SAC('CnnPolicy', env, buffer_size=10**6)\nm.learn(100_000)")
    )
    assert tiny == "m = SAC('CnnPolicy', env, buffer_size=64, learning_starts=16, batch_size=8)\nm.learn(32)"


def test_zz_report_how_many_blocks_ran(capsys):
    """Runs last (file order): prints what this module found and ran (shown even without ``-s``)."""
    found = Counter(b.lang or "none" for b in BLOCKS)
    slow = sum(_is_slow(b) for b in SHELL_BLOCKS) + sum(
        bool(SLOW_PYTHON.search(b.text)) for b in BLOCKS if b.lang in PYTHON
    )
    with capsys.disabled():
        print(
            f"\ndocs snippets: {len(BLOCKS)} fenced blocks in {len(PAGES)} pages ({dict(found)}); ran "
            f"{sum(RAN.values())} in this session ({dict(RAN)}); {slow} blocks are marked slow"
        )
    assert BLOCKS
