"""`search3d-rec`: run the Search3D pipeline on a recording, query a saved scene, inspect inputs.

Exit codes: 0 done; 2 bad input or usage (one line on stderr, no traceback); 1 internal error (traceback
only with --debug).

Each command is one module of this package with `add_parser(subparsers)` and `run(args) -> int`; a new
command is that module plus its name in `COMMANDS`. This package is the only code of `search3d_rec` that
wires loaders, the method and recorders together.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")

# Command modules, in the order `--help` lists them.
COMMANDS = (
    "run", "query", "app", "inspect", "bench", "eval", "calibrate", "train", "batch", "index", "search", "view"
)


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors on one line with exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise InputError(f"{message} (see `{self.prog} --help`)")

    def format_help(self) -> str:
        """Help text; an epilog given as a function is computed only now (listing the loaders imports
        every loader module, which no command but `--help` needs)."""
        if callable(self.epilog):
            self.epilog = self.epilog()
        return super().format_help()


def _command(name: str):
    return importlib.import_module(f"search3d_rec.cli.{name}")


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command (each command module adds its own subparser)."""
    parser = _Parser(prog="search3d-rec", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    parser.add_argument("--quiet", action="store_true", help="no progress bars or summary")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        _command(name).add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse `argv`, run the command, turn every error into one line and an exit code.

    Global flags may follow the subcommand; SIGTERM cleans up like Ctrl-C (exit 143 / 130)."""
    from search3d_rec.cli.checks import Terminated, signals_raise
    from search3d_rec.cli.console import configure_logging, global_flags_first, held_warnings, one_line

    argv = global_flags_first(list(sys.argv[1:] if argv is None else argv))
    debug, quiet = "--debug" in argv, "--quiet" in argv
    configure_logging(debug, quiet)
    try:
        with signals_raise(), held_warnings(quiet and not debug):
            args = build_parser().parse_args(argv)
            return _command(args.command).run(args)
    except InputError as err:
        print(f"search3d-rec: error: {one_line(str(err))}", file=sys.stderr)
        return 2
    except Terminated:
        print("search3d-rec: terminated (SIGTERM); no output was replaced", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("search3d-rec: interrupted; no output was replaced", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001 - the last line of defence: no tracebacks for users
        if debug:
            raise
        print(
            f"search3d-rec: internal error: {type(err).__name__}: {one_line(str(err), 200)} "
            "(rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1
