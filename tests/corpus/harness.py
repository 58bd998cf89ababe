"""Run corpus cases through the CLI in-process and judge what a user would see.

    python tests/corpus/harness.py [OUT_DIR]     # generate the corpus, run every case, print the table

A case is judged on: the exit code, the number of stderr lines (library output written straight to file
descriptor 2 included), the words the line names, no traceback, no control characters or kilobytes of
echoed text, no pre-existing file changed, no file left behind (temporary or partial outputs, or anything
at all after a failure). The in-process run is bounded in time by SIGALRM.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the `corpus` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corpus.make_bad_inputs import Case, make_corpus  # noqa: E402

MAX_LINE = 300  # characters: an error line never echoes kilobytes
CASE_SECONDS = 300
OWN_PREFIXES = ("search3d-rec:", "WARNING:", "INFO:", "ERROR:")  # anything else is a library talking


@dataclass
class Outcome:
    name: str
    code: int
    stderr: str
    stdout: str
    seconds: float
    new_files: list[str] = field(default_factory=list)
    changed_files: list[str] = field(default_factory=list)
    remaining: set[str] = field(default_factory=set)

    @property
    def lines(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.strip()]

    @property
    def traceback(self) -> bool:
        return "Traceback (most recent call last)" in self.stderr


def snapshot(folder: Path) -> dict[str, str]:
    """Content hash of every file below `folder` (hidden ones included; symlinks by target name)."""
    out: dict[str, str] = {}
    for dirpath, _, files in os.walk(folder):
        for name in files:
            path = Path(dirpath) / name
            rel = str(path.relative_to(folder))
            if path.is_symlink():
                out[rel] = "link:" + os.readlink(path)
                continue
            try:
                out[rel] = hashlib.sha1(path.read_bytes()).hexdigest()
            except OSError:
                out[rel] = "unreadable"
    return out


class _Timeout(Exception):
    pass


@contextlib.contextmanager
def _fd_capture(fd: int):
    """Redirect a file descriptor to a temporary file; yields a callable that returns what was written."""
    saved = os.dup(fd)
    tmp = tempfile.TemporaryFile()
    os.dup2(tmp.fileno(), fd)
    result: list[str] = []
    try:
        yield result
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        tmp.seek(0)
        result.append(tmp.read().decode("utf-8", "replace"))
        tmp.close()


def call_cli(argv: list[str], cwd: Path, seconds: int = CASE_SECONDS) -> tuple[int, str, str]:
    """`search3d_rec.cli.main(argv)` run in `cwd`, with stdout/stderr captured at both levels."""
    from search3d_rec.cli import main

    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
    out, err = io.StringIO(), io.StringIO()

    def on_alarm(signum, frame):
        raise _Timeout(f"no answer within {seconds} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    here = os.getcwd()
    os.chdir(cwd)
    signal.alarm(seconds)
    try:
        with _fd_capture(2) as fd_err, _fd_capture(1) as fd_out:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = main(list(argv))
                except SystemExit as exc:  # a command must return, but count it if it exits
                    code = exc.code if isinstance(exc.code, int) else 1
                except _Timeout as exc:
                    print(f"TIMEOUT: {exc}", file=sys.stderr)
                    code = 124
                sys.stdout.flush()
                sys.stderr.flush()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        os.chdir(here)
        for handler in list(root.handlers):
            root.removeHandler(handler)
    return code, out.getvalue() + fd_out[0], err.getvalue() + fd_err[0]


def run_case(case: Case, folder: Path) -> Outcome:
    before = snapshot(folder)
    argv = (["--quiet"] if case.quiet_first else []) + case.argv
    start = time.perf_counter()
    code, stdout, stderr = call_cli(argv, folder)
    seconds = time.perf_counter() - start
    after = snapshot(folder)
    allowed_new = set(case.outputs) if code == 0 else set()
    new = sorted(set(after) - set(before) - allowed_new)
    changed = sorted(
        rel
        for rel, digest in before.items()
        if rel not in case.removes and after.get(rel) != digest and not (code == 0 and rel in case.outputs)
    )
    return Outcome(case.name, code, stderr, stdout, seconds, new, changed, set(after))


def problems(case: Case, outcome: Outcome) -> list[str]:
    """What is wrong with an outcome (empty when the case behaves as a user should see it)."""
    found = []
    if outcome.code != case.expect:
        found.append(f"exit {outcome.code}, expected {case.expect}")
    if outcome.traceback:
        found.append("traceback")
    if len(outcome.lines) not in case.lines:
        found.append(f"{len(outcome.lines)} stderr lines, expected {case.lines}")
    text = " ".join(outcome.lines).lower()
    missing = [w for w in case.mentions if w.lower() not in text]
    if missing and len(outcome.lines) in case.lines:
        found.append(f"stderr does not name {missing}")
    if any(w not in outcome.stdout for w in case.stdout_mentions):
        found.append(f"stdout lacks {list(case.stdout_mentions)}")
    raw = [line for line in outcome.lines if not line.startswith(OWN_PREFIXES)]
    if raw:
        found.append(f"raw library output on stderr: {raw[0][:60]!r}")
    if any(len(line) > MAX_LINE for line in outcome.lines):
        found.append(f"a stderr line longer than {MAX_LINE} characters")
    if any(ord(ch) < 32 and ch != "\t" for ch in "".join(outcome.lines)):
        found.append("control characters on stderr")
    if outcome.new_files:
        found.append(f"left behind {outcome.new_files[:3]}")
    if outcome.changed_files:
        found.append(f"changed {outcome.changed_files[:3]}")
    if any(r in outcome.remaining for r in case.removes):
        found.append(f"did not remove {list(case.removes)}")
    return found


def tally(results: list[tuple[Case, Outcome, list[str]]]) -> dict[str, int]:
    """The numbers of the reliability note."""
    return {
        "cases tried": len(results),
        "as expected": sum(not p for _, _, p in results),
        "clean one-liners": sum(
            o.code == 2 and len(o.lines) == 1 and not o.traceback and len(o.lines[0]) <= MAX_LINE
            for _, o, _ in results
        ),
        "counted skips": sum(
            o.code == 0 and any("skip" in line.lower() for line in o.lines) for _, o, _ in results
        ),
        "exit 1 (internal error)": sum(o.code == 1 for _, o, _ in results),
        "tracebacks": sum(o.traceback for _, o, _ in results),
        "leftovers": sum(bool(o.new_files) for _, o, _ in results),
        "files changed": sum(bool(o.changed_files) for _, o, _ in results),
    }


def run_corpus(root: Path, only: set[str] | None = None) -> list[tuple[Case, Outcome, list[str]]]:
    results = []
    for case in make_corpus(root):
        if only and case.name not in only:
            continue
        outcome = run_case(case, root / case.name)
        results.append((case, outcome, problems(case, outcome)))
    return results


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0]) if argv else Path(tempfile.mkdtemp(prefix="s3d-corpus-"))
    results = run_corpus(root, set(argv[1:]) or None)
    for case, outcome, found in results:
        mark = "ok  " if not found else "FAIL"
        first = outcome.lines[0][:140] if outcome.lines else ""
        print(
            f"{mark} {case.group:<24} {case.name:<40} exit {outcome.code:<3} {outcome.seconds:5.1f}s  "
            f"{'; '.join(found)}  | {first}"
        )
    print()
    for key, value in tally(results).items():
        print(f"{key:<26} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
