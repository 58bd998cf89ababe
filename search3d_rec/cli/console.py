"""What the CLI says on stderr: one printable line per error, warnings said once, global flags anywhere.

With `--quiet` the warnings of a command are held back and printed (each distinct one once) only when
the command succeeds; when it fails, its single error line says what went wrong and the warnings that led
there are not repeated. Without `--quiet` warnings appear as they happen.
"""

from __future__ import annotations

import logging
import re
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from search3d_rec.outputs import printable

GLOBAL_FLAGS = ("--quiet", "--debug")
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def global_flags_first(argv: list[str]) -> list[str]:
    """`--quiet`/`--debug` are accepted after the subcommand too (moved in front of it for argparse)."""
    end = argv.index("--") if "--" in argv else len(argv)
    flags = [a for a in argv[:end] if a in GLOBAL_FLAGS]
    return flags + [a for a in argv[:end] if a not in GLOBAL_FLAGS] + argv[end:]


def one_line(text: str, limit: int = 270) -> str:
    """One printable line: ANSI colour codes dropped, control characters escaped, long text shortened."""
    return printable(" ".join(_ANSI.sub("", str(text)).split()), limit)


def configure_logging(debug: bool, quiet: bool) -> None:
    """INFO for the tool (WARNING with --quiet); Python warnings (numpy, torch) only with --debug."""
    logging.basicConfig(level=logging.INFO if debug else logging.WARNING, format="%(levelname)s: %(message)s")
    logging.getLogger("search3d_rec").setLevel(logging.WARNING if quiet else logging.INFO)
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.INFO if debug else logging.CRITICAL)


class _Held(logging.Handler):
    """Collects warning lines instead of printing them."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        line = f"{record.levelname}: {one_line(record.getMessage())}"
        if line not in self.lines:
            self.lines.append(line)


@contextmanager
def held_warnings(enabled: bool) -> Iterator[None]:
    """With `enabled`, warnings are printed after the block only if it completes (see the module doc)."""
    if not enabled:
        yield
        return
    root = logging.getLogger()
    held = _Held()
    saved = list(root.handlers)
    for handler in saved:
        root.removeHandler(handler)
    root.addHandler(held)
    try:
        yield
    except BaseException:
        held.lines.clear()
        raise
    finally:
        root.removeHandler(held)
        for handler in saved:
            root.addHandler(handler)
        for line in held.lines:
            print(line, file=sys.stderr)
