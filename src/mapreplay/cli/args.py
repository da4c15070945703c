"""Flags into dataclasses with tyro, and bad flags as one line.

Each command is a dataclass: tyro makes its flags (the fields) and its help (their docstrings).
Before tyro parses, :func:`check` reads the same fields and checks the flags: an unknown flag, a
value that is missing, not a number or not one of the choices, or a required argument left out
is a :class:`UsageError`, one line. tyro then parses with its console output off, so it never
prints a framed error of its own (tyro's hook for catching one, ``tyro._errors``, is private and
may change in any release). Only ``--help`` is left to tyro's output.
"""

from __future__ import annotations

import dataclasses
import sys
import types
import typing
from collections.abc import Callable, Sequence
from typing import Annotated, Any, Literal, Union, get_args, get_origin

import tyro

HELP = ("-h", "--help")


class UsageError(Exception):
    """Bad arguments: reported as one line, ``mapreplay: error: ...``, exit code 2."""


@dataclasses.dataclass(frozen=True)
class _Arg:
    field: str
    flag: str  # "--seed"; a positional's field name ("path")
    nargs: int | None  # values it takes: 0 (a bool flag), 1, 2, ...; None: any number
    kind: str  # what each value is: "int", "float", "str" or "choice"
    choices: tuple[str, ...] = ()
    none_ok: bool = False  # "None" is a value (an optional field)
    required: bool = False
    setting: str = ""  # a nested dataclass's field it sets (OmitArgPrefixes); "": ``field`` itself

    @property
    def name(self) -> str:
        return self.setting or self.field

    def check(self, value: str, flag: str) -> None:
        if self.none_ok and value == "None":
            return
        if self.kind == "choice" and value not in self.choices:
            raise UsageError(
                f"invalid choice {value!r} for argument {flag!r} "
                f"(choose from {', '.join(map(repr, self.choices))})"
            )
        convert: Callable[[str], Any] | None = {"int": int, "float": float}.get(self.kind)
        if convert is not None:
            try:
                convert(value)
            except ValueError:
                raise UsageError(
                    f"Error parsing {flag}: argument {flag}: invalid {self.kind} value: {value!r}"
                ) from None

    def metavar(self) -> str:
        one = "{" + ",".join(self.choices) + "}" if self.kind == "choice" else self.kind.upper()
        return " ".join([one] * self.nargs) if self.nargs else f"[{one} ...]"


def _arg(f: dataclasses.Field[Any], hint: Any) -> list[tuple[str, _Arg]]:
    """The flags of one field (``--x`` and ``--no-x`` for a bool), as tyro makes them."""
    markers: tuple[Any, ...] = ()
    if get_origin(hint) is Annotated:
        hint, *rest = get_args(hint)
        markers = tuple(rest)
    if any(m is tyro.conf.Suppress for m in markers):
        return []
    none_ok = False
    if get_origin(hint) in (Union, types.UnionType) and type(None) in get_args(hint):
        others = [a for a in get_args(hint) if a is not type(None)]
        hint, none_ok = others[0] if len(others) == 1 else str, True
    required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    positional = any(m is tyro.conf.Positional for m in markers)
    flag = f.name if positional else "--" + f.name.replace("_", "-")
    nargs: int | None = 1
    if get_origin(hint) is tuple:
        items = get_args(hint)
        nargs = None if len(items) == 2 and items[1] is Ellipsis else len(items)
        hint = items[0]
    if hint is bool and not positional:
        arg = _Arg(f.name, flag, 0, "bool", required=required)
        pairs = not any(m is tyro.conf.FlagCreatePairsOff for m in markers)
        no = "--no-" + f.name.replace("_", "-")
        return [(flag, arg)] + ([(no, dataclasses.replace(arg, flag=no))] if pairs else [])
    if get_origin(hint) is Literal:
        kind, choices = "choice", tuple(str(c) for c in get_args(hint))
    else:
        kind, choices = {int: "int", float: "float"}.get(hint, "str"), ()
    return [(flag, _Arg(f.name, flag, nargs, kind, choices, none_ok, required))]


def _nested(hint: Any) -> type | None:
    """The dataclass of a field whose flags tyro makes without its name as prefix
    (``Annotated[GWRParams, tyro.conf.OmitArgPrefixes]``: ``--activation-threshold``)."""
    if get_origin(hint) is not Annotated:
        return None
    inner, *markers = get_args(hint)
    if dataclasses.is_dataclass(inner) and any(m is tyro.conf.OmitArgPrefixes for m in markers):
        return inner if isinstance(inner, type) else None
    return None


def _spec(cls: type) -> tuple[dict[str, _Arg], list[_Arg]]:
    """``cls``'s flags by name, and its positional arguments in order (a nested dataclass's
    flags, :func:`_nested`, under the field that holds it)."""
    hints = typing.get_type_hints(cls, include_extras=True)
    flags: dict[str, _Arg] = {}
    positional: list[_Arg] = []
    for f in dataclasses.fields(cls):
        nested = _nested(hints[f.name])
        if nested is not None:
            inner, _ = _spec(nested)
            flags |= {
                name: dataclasses.replace(arg, field=f.name, setting=arg.name) for name, arg in inner.items()
            }
            continue
        for name, arg in _arg(f, hints[f.name]):
            if name.startswith("--"):
                flags[name] = arg
            else:
                positional.append(arg)
    return flags, positional


def check(cls: type, args: Sequence[str], prog: str) -> dict[str, str]:
    """Check ``args`` against the fields of the dataclass ``cls`` as tyro will read them;
    :class:`UsageError` (one line) for the first thing wrong. Returns the fields given, each with
    the flag (or value, for a positional) that gave it."""
    try:
        return _check(cls, list(args))
    except UsageError as exc:
        raise UsageError(f"{exc} (see {prog} --help)") from None


def _check(cls: type, args: list[str]) -> dict[str, str]:
    flags, positional = _spec(cls)
    given: dict[str, str] = {}
    unknown: list[str] = []
    values: list[str] = []
    i = 0
    while i < len(args):
        token = args[i]
        i += 1
        if not token.startswith("--") or token == "--":
            (values if token != "--" else unknown).append(token)
            continue
        name, eq, inline = token[2:].partition("=")
        flag = "--" + name.replace("_", "-")
        arg = flags.get(flag)
        if arg is None:
            unknown.append(token)
            continue
        given.setdefault(arg.name, flag)
        if arg.nargs == 0:
            if eq:
                raise UsageError(f"{flag} takes no value; got {token!r}")
            continue
        if eq:
            taken = [inline]
            if arg.nargs not in (1, None) and not (arg.none_ok and inline == "None"):
                raise UsageError(f"{flag} needs {arg.nargs} values ({flag} {arg.metavar()}), not {token!r}")
        elif arg.nargs is None:
            taken = []
            while i < len(args) and not args[i].startswith("--"):
                taken.append(args[i])
                i += 1
        else:
            taken = args[i : i + arg.nargs]
            if len(taken) == 1 and arg.none_ok and taken[0] == "None":
                pass
            elif len(taken) < arg.nargs or any(t.startswith("--") for t in taken):
                values_ = "a value" if arg.nargs == 1 else f"{arg.nargs} values"
                raise UsageError(f"{flag} needs {values_} ({flag} {arg.metavar()})")
            i += len(taken)
        for value in taken:
            arg.check(value, flag)
    for arg, value in zip(positional, values):
        arg.check(value, arg.flag)
        given[arg.name] = value
    unknown += values[len(positional) :]
    if unknown:
        raise UsageError(f"Unrecognized options: {' '.join(unknown)}")
    missing = [a.flag for a in [*flags.values(), *positional] if a.required and a.name not in given]
    if missing:
        raise UsageError(f"the following arguments are required: {', '.join(dict.fromkeys(missing))}")
    return given


def run_tyro(target: Any, args: Sequence[str], prog: str, description: str | None = None) -> Any:
    """``tyro.cli(target)`` on ``args`` that :func:`check` passed. With ``-h``/``--help`` among
    them tyro prints the help and exits 0; otherwise it prints nothing, and should it reject what
    :func:`check` passed, that is one line too."""
    args = list(args)
    if any(a in HELP for a in args):
        return tyro.cli(target, args=args, prog=prog, description=description)
    try:
        return tyro.cli(target, args=args, prog=prog, description=description, console_outputs=False)
    except SystemExit as exc:
        if exc.code in (0, None):
            raise
        raise UsageError(f"invalid arguments {' '.join(args)!r} (see {prog} --help)") from None


def parse(cls: type, args: Sequence[str], prog: str) -> tuple[Any, dict[str, str]]:
    """An instance of the dataclass ``cls`` from ``args``, and the fields given (:func:`check`)."""
    given = {} if any(a in HELP for a in args) else check(cls, args, prog)
    return run_tyro(cls, args, prog), given


def error(msg: str) -> int:
    print(f"mapreplay: error: {msg}", file=sys.stderr)
    return 2
