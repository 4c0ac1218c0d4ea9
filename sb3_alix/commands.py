"""The style every sb3-alix command shares: options declared once, one-line errors, ``--help`` with defaults.

A command's options are a dataclass whose fields are :func:`option` s: the field's type and default are
the option's, its metadata the help text, bounds or choices, and flags where they differ from
``--field-name``. :func:`parser_for` builds the argparse parser from the dataclass (``--help`` shows
every default), :func:`parse_options` parses a command line into it, checking each value
(numbers against the option's ``at_least`` / ``at_most`` / ``above``) before the dataclass's own ``__post_init__`` runs, and
:func:`run_command` runs a command's ``main``: a bad input ends it with the one line
``<prog>: error: <message>`` and exit status 2.

Field types: ``bool`` (a flag; ``--x/--no-x`` when it defaults to True), ``int``, ``float``, ``str``,
``Path``, ``X | None`` (default None) and ``tuple[X, ...]`` (one or more values). A field without
:func:`option` metadata is not an option (the command or the dataclass sets it). ``--help`` ends each
option's help with ``(default: X)`` (a tuple's values space-separated) or ``(required)``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from sb3_alix.checks import check_bool, check_choice, check_int, check_number, require

Options = TypeVar("Options")


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are a one-line ``ValueError`` instead of usage text and exit 2."""

    def error(self, message: str) -> typing.NoReturn:  # type: ignore[override]
        raise ValueError(message)


@dataclasses.dataclass(frozen=True)
class OptionSpec:
    """How a dataclass field appears on the command line (see :func:`option`)."""

    help: str
    flags: tuple[str, ...] = ()
    at_least: float | None = None
    at_most: float | None = None
    above: float | None = None
    choices: tuple[str, ...] | None = None
    metavar: str | None = None
    convert: Callable[[str], Any] | None = None


def option(
    default: Any = dataclasses.MISSING,
    *,
    help: str,  # noqa: A002 (argparse's name)
    flags: Sequence[str] = (),
    at_least: float | None = None,
    at_most: float | None = None,
    above: float | None = None,
    choices: Sequence[str] | None = None,
    metavar: str | None = None,
    convert: Callable[[str], Any] | None = None,
) -> Any:
    """A dataclass field that is a command-line option. No ``default``: the option is required.
    ``flags``: its spellings (default ``--field-name``; one name without a dash: a required positional
    argument shown as that name); ``at_least`` / ``at_most`` / ``above`` / ``choices``: the numbers or
    strings allowed (checked for each value); ``convert``: text -> value where the type's own constructor does not read the text (e.g.
    frames written ``1e5``)."""
    spec = OptionSpec(
        help,
        tuple(flags),
        at_least,
        at_most,
        above,
        None if choices is None else tuple(choices),
        metavar,
        convert,
    )
    return dataclasses.field(default=default, metadata={"option": spec})


def _element_type(annotation: Any) -> tuple[Any, bool]:
    """(the type of one value, whether the option takes several) of a field annotation."""
    args = [arg for arg in typing.get_args(annotation) if arg is not type(None)]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and len(args) == 1:
        annotation = args[0]
    if typing.get_origin(annotation) is tuple:
        return typing.get_args(annotation)[0], True
    return annotation, False


def _reader(kind: Any, spec: OptionSpec) -> Callable[[str], Any]:
    if spec.convert is not None:
        return spec.convert
    if kind in (int, float):

        def read(text: str) -> Any:
            try:
                return kind(text)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"{text!r} is not {'an int' if kind is int else 'a number'}"
                ) from None

        read.__name__ = kind.__name__
        return read
    return Path if kind is Path else str


def flags_of(field: dataclasses.Field) -> tuple[str, ...]:
    spec: OptionSpec = field.metadata["option"]
    return spec.flags or (f"--{field.name.replace('_', '-')}",)


def _positional(field: dataclasses.Field) -> bool:
    return not flags_of(field)[0].startswith("-")


def _shown(default: Any) -> str:
    if isinstance(default, tuple | list):
        return " ".join(map(str, default))
    return str(default)


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """``--help`` with every option's default, ``(default: X)``, or ``(required)``."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "%(default)" in text:  # Python 3.10's BooleanOptionalAction adds it itself
            return text
        if not action.option_strings or action.default is argparse.SUPPRESS:
            return text  # a positional (required) or --help
        if action.required:
            return f"{text} (required)"
        return f"{text} (default: {_shown(action.default).replace('%', '%%')})"


def add_options(
    parser: argparse.ArgumentParser, options: type, title: str | None = None
) -> argparse.ArgumentParser:
    """Add the options of the dataclass ``options`` to ``parser`` (under the heading ``title`` if
    given), e.g. a second dataclass to a command's own :func:`parser_for`; returns ``parser``."""
    group = parser if title is None else parser.add_argument_group(title)
    hints = typing.get_type_hints(options)
    for field in dataclasses.fields(options):
        spec: OptionSpec | None = field.metadata.get("option")
        if spec is None:
            continue
        kind, several = _element_type(hints[field.name])
        kwargs: dict[str, Any] = {"help": spec.help.replace("%", "%%")}
        required = field.default is dataclasses.MISSING
        if not required:
            kwargs["default"] = field.default
        if kind is bool and not several:
            kwargs["action"] = argparse.BooleanOptionalAction if field.default is True else "store_true"
        else:
            kwargs["type"] = _reader(kind, spec)
            kwargs["metavar"] = spec.metavar
            if spec.choices is not None:
                kwargs["choices"] = spec.choices
            if several:
                kwargs["nargs"] = "+"
        if _positional(field):  # argparse names a positional by its dest
            group.add_argument(field.name, **kwargs | {"metavar": spec.metavar or flags_of(field)[0]})
        else:
            group.add_argument(*flags_of(field), dest=field.name, required=required, **kwargs)
    return parser


def parser_for(
    options: type, prog: str, description: str, epilog: str | None = None, add_help: bool = True
) -> OneLineParser:
    """The argparse parser of the options dataclass ``options``, defaults shown in ``--help``."""
    parser = OneLineParser(
        prog=prog,
        description=description,
        epilog=epilog,
        formatter_class=DefaultsHelpFormatter,
        add_help=add_help,
        allow_abbrev=False,
    )
    return add_options(parser, options)


def check_options(options: type, values: dict[str, Any]) -> None:
    """Each value against its field's type, bounds and choices; one ``ValueError`` line naming the flag."""
    hints = typing.get_type_hints(options)
    for field in dataclasses.fields(options):
        spec: OptionSpec | None = field.metadata.get("option")
        if spec is None or field.name not in values or values[field.name] is None:
            continue
        kind, several = _element_type(hints[field.name])
        if spec.convert is not None:
            continue  # its converter read and checked the text
        for value in values[field.name] if several else (values[field.name],):
            _check_value(flags_of(field)[-1], value, spec, kind)


def _check_value(flag: str, value: Any, spec: OptionSpec, kind: Any) -> None:
    """A number within the option's limits, a string among its choices."""
    if spec.choices is not None:
        check_choice(flag, value, spec.choices)
    elif kind is int:
        check_int(flag, value, spec.at_least, spec.at_most)
    elif kind is float:
        check_number(flag, value, spec.at_least, spec.at_most, spec.above)
    elif kind is bool:
        check_bool(flag, value)
    elif isinstance(kind, type):
        require(isinstance(value, kind), flag, value, f"a {kind.__name__}")


def parse_options(
    options: type[Options],
    argv: Sequence[str],
    parser: argparse.ArgumentParser,
    known: bool = False,
) -> Options | tuple[Options, list[str]]:
    """``argv`` parsed by ``parser`` (:func:`parser_for` of ``options``, or a parser ``options`` were
    added to with :func:`add_options`) into an ``options`` instance, every value checked first;
    ``known``: also return the arguments that ``parser`` does not know."""
    if known:
        namespace, rest = parser.parse_known_args(list(argv))
    else:
        namespace, rest = parser.parse_args(list(argv)), []
    hints = typing.get_type_hints(options)
    values = {f.name: vars(namespace)[f.name] for f in dataclasses.fields(options) if f.name in namespace}
    for name, value in values.items():
        if _element_type(hints[name])[1] and isinstance(value, list):
            values[name] = tuple(value)
    check_options(options, values)
    instance = options(**values)
    return (instance, rest) if known else instance


def run_command(prog: str, main: Callable[[list[str]], int | None], argv: Sequence[str] | None = None) -> int:
    """Run ``main(argv)`` as the command ``prog``; a ``ValueError`` (a bad input) ends it with one line
    ``<prog>: error: <message>`` on stderr and exit status 2. Returns the exit status."""
    try:
        status = main(list(sys.argv[1:] if argv is None else argv))
    except ValueError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    return status or 0
