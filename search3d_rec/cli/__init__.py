"""`search3d-rec`: run the Search3D pipeline on a recording, query a saved scene, inspect inputs.

Exit codes: 0 done; 2 bad input or usage (one line on stderr, no traceback: unreadable or impossible inputs,
unusable options or outputs, an index another process is updating); 3 the environment failed while the
command ran (disk full, file too large, read-only or failing disk, standard output closed or unwritable),
nothing replaced; 1 internal error (traceback only with --debug); 130 / 143 stopped by Ctrl-C / SIGTERM
before the outputs were committed (nothing replaced). A signal after the commit has begun ends the command
normally, with one line saying that it finished.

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

    Global flags may follow the subcommand; SIGTERM cleans up like Ctrl-C (exit 143 / 130). Called as the
    program (`argv` None), stop signals stay only noted after the command, so that nothing raises inside
    the interpreter's exit; called with `argv` (tests, scripts), the previous handlers come back."""
    import gc

    from search3d_rec import interrupts
    from search3d_rec.cli.console import configure_logging, global_flags_first, guarded_stdout

    as_program = argv is None
    argv = global_flags_first(list(sys.argv[1:] if argv is None else argv))
    debug, quiet = "--debug" in argv, "--quiet" in argv
    configure_logging(debug, quiet)
    previous = interrupts.install()
    try:
        with guarded_stdout():
            try:
                code = _run(argv, quiet, debug)
            except BaseException as err:  # noqa: BLE001 - every error becomes one line (see _report)
                interrupts.note_only()
                code = _report(err, debug)
            late = interrupts.late_signal()
            if late is not None and code == 0:
                print(
                    f"search3d-rec: {interrupts.name(late)} arrived after the outputs were written; finished",
                    file=sys.stderr,
                )
        return code
    finally:
        interrupts.note_only()
        gc.collect()  # finalisers of this command's objects (Rerun's streams) run while signals are noted
        if not as_program:
            interrupts.restore(previous)


def _run(argv: list[str], quiet: bool, debug: bool) -> int:
    from search3d_rec.cli.console import flush_stdout, held_warnings

    with held_warnings(quiet and not debug):
        args = build_parser().parse_args(argv)
        code = _command(args.command).run(args)
        flush_stdout()
    return code


def _report(err: BaseException, debug: bool) -> int:
    """The one line and the exit code of a command that raised `err`."""
    from search3d_rec import interrupts
    from search3d_rec.cli.console import StdoutFailed, one_line, os_error_line

    done = "the outputs were already written" if interrupts.finishing() else "no output was replaced"
    if isinstance(err, InputError):
        print(f"search3d-rec: error: {one_line(str(err))}", file=sys.stderr)
        return 2
    if isinstance(err, StdoutFailed):
        print(f"search3d-rec: error: {one_line(str(err))}; {done}", file=sys.stderr)
        return 3
    if isinstance(err, interrupts.Terminated):
        print("search3d-rec: terminated (SIGTERM); no output was replaced", file=sys.stderr)
        return 143
    if isinstance(err, KeyboardInterrupt):
        print("search3d-rec: interrupted; no output was replaced", file=sys.stderr)
        return 130
    if isinstance(err, SystemExit):
        return err.code if isinstance(err.code, int) else 1
    if isinstance(err, OSError):
        known = os_error_line(err, done)
        if known is not None:
            code, line = known
            print(f"search3d-rec: error: {one_line(line)}", file=sys.stderr)
            return code
    if not isinstance(err, Exception) or debug:
        raise err
    print(
        f"search3d-rec: internal error: {type(err).__name__}: {one_line(str(err), 200)} "
        "(rerun with --debug for the traceback)",
        file=sys.stderr,
    )
    return 1
