"""The ``mapreplay`` command: ``train | compare | demo | bench | sweep | plot | inspect | show``.

One tyro subcommand per command, each a dataclass whose fields are its flags: ``train`` and
``compare`` in :mod:`mapreplay.cli.train`, ``demo``, ``bench``, ``inspect`` and ``show`` in
:mod:`mapreplay.cli.tools`, ``sweep`` and ``plot`` in :mod:`mapreplay.cli.experiments`. ``mapreplay
COMMAND --help`` lists every flag of a command. Bad arguments end with one line on stderr,
``mapreplay: error: ...``, and exit code 2 (:mod:`mapreplay.cli.args`)."""

from __future__ import annotations

import functools
import operator
import sys
from collections.abc import Sequence
from typing import Annotated, Any

import tyro

from mapreplay.cli import experiments, tools
from mapreplay.cli import train as train_commands
from mapreplay.cli.args import HELP, UsageError, check, error, run_tyro
from mapreplay.cli.train import EXIT_INTERRUPTED, parse_train_args, print_comparison

__all__ = ["COMMANDS", "UsageError", "main", "parse_train_args", "print_comparison", "run_command"]

EXIT_USAGE = 2
COMMANDS: dict[str, Any] = {**train_commands.COMMANDS, **tools.COMMANDS, **experiments.COMMANDS}
COMMANDS = {
    name: COMMANDS[name] for name in ("train", "compare", "demo", "bench", "sweep", "plot", "inspect", "show")
}
# ``mapreplay sweep`` and ``plot`` return their own exit status (0 all finished, 1 some failed or
# left out, 2 bad arguments), --help's 0 included (run_command)
PROGRAMS = ("sweep", "plot")

Command: Any = functools.reduce(
    operator.or_,
    [
        Annotated[cls, tyro.conf.subcommand(name, description=" ".join((cls.__doc__ or "").split()))]
        for name, cls in COMMANDS.items()
    ],
)
DESCRIPTION = """\
Map-based experience replay (GWR-R): train, compare, sweep, plot, inspect and draw.
  mapreplay train --env InvertedPendulum-v5 --memory gwr --activation-threshold 0.96
  mapreplay train --resume runs/InvertedPendulum-v5__gwr__0__1700000000
  mapreplay COMMAND --help     every flag of a command"""


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in (*HELP, "help"):
        try:
            run_tyro(Command, ["--help"], "mapreplay", DESCRIPTION)
        except SystemExit:
            pass
        return 0 if args else EXIT_USAGE
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        return error(f"unknown command {name!r}; choose one of {', '.join(COMMANDS)}")
    if name in PROGRAMS:
        return run_command(name, rest)
    try:
        return _run(name, rest)
    except UsageError as exc:
        return error(str(exc))
    except KeyboardInterrupt:  # before the loop's own handler was in place: nothing to save
        print("mapreplay: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def run_command(name: str, args: Sequence[str]) -> int:
    """``mapreplay NAME ARGS...`` as a program's ``main``: its exit status, never SystemExit
    (``--help`` returns 0)."""
    try:
        return _run(name, list(args))
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except UsageError as exc:
        return error(str(exc))
    except KeyboardInterrupt:
        print("mapreplay: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _run(name: str, args: list[str]) -> int:
    """Check the arguments against the command's fields, let tyro parse them as the subcommand
    ``name`` and run it. A command's ``prepare`` gives the arguments to parse and those it passes
    on (``bench``'s benchmark flags)."""
    cls = COMMANDS[name]
    prepare = getattr(cls, "prepare", None)
    own, rest = prepare(args) if prepare is not None else (args, [])
    given = {} if any(a in HELP for a in own) else check(cls, own, f"mapreplay {name}")
    cmd = run_tyro(Command, [name, *own], "mapreplay", DESCRIPTION)
    return int(cmd.run(given, rest) or 0)
