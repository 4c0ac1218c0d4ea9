"""The command style (sb3_alix.commands): options declared once as a dataclass, one-line errors with exit
status 2, ``--help`` with every default; and the commands that use it show one style."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_alix.checks import MAX_SEED, BadArgument
from sb3_alix.commands import add_options, option, parse_options, parser_for, run_command


@dataclasses.dataclass(frozen=True, kw_only=True)
class Demo:
    """Every kind of field the style supports, and one that is not an option."""

    name: str = option(help="a name", choices=("a", "b"))
    data: Path = option(help="input file", flags=("DATA",))
    seeds: tuple[int, ...] = option((0, 1), help="seeds", at_least=0, at_most=MAX_SEED, metavar="SEED")
    steps: int = option(10, help="steps, 100% of them", flags=("-n", "--steps"), at_least=1)
    rate: float = option(0.5, help="a rate", above=0)
    threads: int | None = option(None, help="threads; None: all", at_least=1)
    out: Path = option(Path("logs/demo"), help="output folder")
    fast: bool = option(True, help="the fast path")
    verbose: bool = option(False, help="say more")
    frames: int = option(1000, help="frames, 1e5 allowed", convert=lambda text: int(float(text)))
    note: str = "not an option"

    def __post_init__(self) -> None:
        if self.verbose and not self.fast:
            raise ValueError("--verbose with --no-fast: the slow path says nothing; pass one of them")


@dataclasses.dataclass(frozen=True)
class Extra:
    level: int = option(3, help="a level")


PROG = "demo"


def parse(argv: list[str]) -> Demo:
    return parse_options(Demo, argv, parser_for(Demo, PROG, "A demo command."))


def test_parsing_fills_every_kind_of_field():
    demo = parse(["--name", "b", "in.json", "--seeds", "3", "4", "5", "-n", "7", "--rate", "2e-3"])
    assert demo == Demo(name="b", data=Path("in.json"), seeds=(3, 4, 5), steps=7, rate=0.002)
    assert type(demo.seeds) is tuple and demo.out == Path("logs/demo") and demo.note == "not an option"
    demo = parse(["--name", "a", "x", "--steps", "2", "--threads", "4", "--out", "o", "--frames", "1e5"])
    assert (demo.steps, demo.threads, demo.out, demo.frames) == (2, 4, Path("o"), 100_000)


def test_bool_fields_are_flags():
    assert (parse(["--name", "a", "x"]).fast, parse(["--name", "a", "x"]).verbose) == (True, False)
    assert parse(["--name", "a", "x", "--no-fast"]).fast is False  # default True: --x / --no-x
    assert parse(["--name", "a", "x", "--verbose"]).verbose is True  # default False: --x
    with pytest.raises(ValueError, match="argument --verbose: ignored explicit argument 'yes'"):
        parse(["--name", "a", "x", "--verbose=yes"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["x"], "the following arguments are required: --name"),
        (["--name", "a"], "the following arguments are required: DATA"),
        (["--name", "c", "x"], "argument --name: invalid choice: 'c' (choose from 'a', 'b')"),
        (["--name", "a", "x", "--seeds"], "argument --seeds: expected at least one argument"),
        (["--name", "a", "x", "--steps", "2.5"], "argument -n/--steps: '2.5' is not an int"),
        (["--name", "a", "x", "--rate", "fast"], "argument --rate: 'fast' is not a number"),
        (["--name", "a", "x", "--ste", "2"], "unrecognized arguments: --ste 2"),  # no abbreviations
        (["--name", "a", "x", "--verbose", "--no-fast"], "--verbose with --no-fast: the slow path"),
    ],
)
def test_a_bad_input_is_one_line_and_exit_status_2(capsys, argv, message):
    """argparse's own refusals (and the dataclass's), as one line."""
    assert run_command(PROG, parse, argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.startswith(f"{PROG}: error: {message}")
    assert captured.err.count("\n") == 1 and captured.err.endswith("\n")


@pytest.mark.parametrize(
    ("argv", "flag", "value", "allowed"),
    [
        (["-n", "0"], "--steps", 0, [">= 1"]),
        (["--seeds", "1", "-1"], "--seeds", -1, [f"[0, {MAX_SEED}]"]),  # each value is checked
        (["--seeds", str(MAX_SEED + 1)], "--seeds", MAX_SEED + 1, [f"[0, {MAX_SEED}]"]),
        (["--threads", "0"], "--threads", 0, [">= 1"]),
        (["--rate", "0"], "--rate", 0.0, ["> 0"]),
        (["--rate=-1e-3"], "--rate", -0.001, ["> 0"]),
    ],
)
def test_a_value_out_of_bounds_names_the_flag_the_value_and_the_bound(capsys, argv, flag, value, allowed):
    with pytest.raises(BadArgument) as refused:
        parse(["--name", "a", "x", *argv])
    error = refused.value
    assert (error.name, error.value) == (flag, value)
    assert all(bound in error.allowed for bound in allowed), error.allowed
    assert run_command(PROG, parse, ["--name", "a", "x", *argv]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == f"{PROG}: error: {error}\n"


def test_values_within_bounds_are_accepted():
    demo = parse(
        ["--name", "a", "x", "--seeds", "0", str(MAX_SEED), "-n", "1", "--threads", "1", "--rate", "1e-9"]
    )
    assert demo.seeds == (0, MAX_SEED) and (demo.steps, demo.threads, demo.rate) == (1, 1, 1e-9)


def test_run_command_returns_mains_status():
    assert run_command(PROG, lambda argv: None, []) == 0
    assert run_command(PROG, lambda argv: len(argv), ["a", "b"]) == 2
    with pytest.raises(KeyError):  # only a ValueError is a bad input
        run_command(PROG, lambda argv: {}["x"], [])


def test_help_shows_every_default_or_required(capsys):
    with pytest.raises(SystemExit) as exited:
        parse(["--help"])
    assert exited.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # unwrapped
    for line in [
        "--name {a,b} a name (required)",
        "DATA input file",
        "--seeds SEED [SEED ...] seeds (default: 0 1)",
        "-n STEPS, --steps STEPS steps, 100% of them (default: 10)",
        "--rate RATE a rate (default: 0.5)",
        "--threads THREADS threads; None: all (default: None)",
        "--out OUT output folder (default: logs/demo)",
        "--fast, --no-fast the fast path (default: True)",
        "--verbose say more (default: False)",
    ]:
        assert line in text, line
    assert "--note" not in text and "DATA input file (" not in text


def test_known_arguments_and_a_second_dataclass_under_a_heading(capsys):
    parser = add_options(parser_for(Demo, PROG, "A demo command."), Extra, "extra settings")
    demo, rest = parse_options(Demo, ["--name", "a", "x", "--level", "5", "--other"], parser, known=True)
    assert demo.name == "a" and rest == ["--other"]
    assert parse_options(Extra, ["--name", "a", "x", "--level", "5"], parser) == Extra(level=5)
    with pytest.raises(SystemExit):
        parser.parse_args(["--help"])
    assert re.search(r"extra settings:\n\s+--level LEVEL\s+a level \(default: 3\)", capsys.readouterr().out)


# the commands that use the style: every option of their --help ends in "(default: ...)" or "(required)"
COMMANDS = [
    "sb3_alix.runs.sweep",
    "sb3_alix.analysis.offline",
    "sb3_alix.analysis.report",
    "sb3_alix.evaluation.report",
]


@pytest.mark.parametrize("module", COMMANDS)
def test_every_commands_help_shows_its_defaults_in_one_style(module):
    result = subprocess.run(
        [sys.executable, "-m", module, "--help"], capture_output=True, text=True, check=True, timeout=300
    )
    assert result.stdout.startswith(f"usage: python -m {module} ")
    entries = []  # one per option, unwrapped, from the sections under a heading ("options:", ...)
    for section in result.stdout.split("\n\n")[1:]:
        heading, _, body = section.partition("\n")
        if heading.endswith(":"):
            entries += [" ".join(e.split()) for e in re.split(r"\n(?=  \S)", "\n" + body)[1:]]
    options = [e for e in entries if e.startswith("-") and not e.startswith("-h, --help")]  # not positionals
    assert options and all(re.search(r"\((default: .*|required)\)$", option) for option in options), options
