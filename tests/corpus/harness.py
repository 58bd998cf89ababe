"""Run corpus cases through the CLI and judge what a user would see.

    python tests/corpus/harness.py [OUT_DIR [CASE ...]]   # generate the corpus, run the cases, print the table
    python tests/corpus/harness.py --markdown [OUT_DIR]   # the same, the table as the README shows it

A case is judged on: the exit code, the number of stderr lines (library output written straight to file
descriptor 2 included), the words the line names, no traceback, no control characters or kilobytes of
echoed text, no pre-existing file changed, no file left behind (temporary or partial outputs, or anything
at all after a failure), no viewer process left running, no network connection attempted where the case
says offline, and the case's own check. Most cases call the CLI in this process (bounded in time by
SIGALRM); cases about signals, closed or full standard output, file permissions and concurrent writers run
it as child processes (`Case.process` or `Case.runner`). A case whose machine requirement is missing (a
device node needs CAP_MKNOD, a full disk a tmpfs mount, `view` a headless viewer) is reported as skipped.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import os
import shutil
import signal
import stat
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the `corpus` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corpus.setups import Case  # noqa: E402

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
    extra: list[str] = field(default_factory=list)  # problems found by the case's runner or check
    skipped: str = ""  # why the case could not run on this machine

    @property
    def lines(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.strip()]

    @property
    def traceback(self) -> bool:
        return "Traceback (most recent call last)" in self.stderr


def snapshot(folder: Path) -> dict[str, str]:
    """Content hash of every file below `folder` (hidden ones included; symlinks by target name; devices,
    FIFOs and sockets by kind and numbers, never opened)."""
    out: dict[str, str] = {}
    for dirpath, dirs, files in os.walk(folder):
        for name in files + [d for d in dirs if os.path.islink(os.path.join(dirpath, d))]:
            path = Path(dirpath) / name
            rel = str(path.relative_to(folder))
            try:
                st = os.lstat(path)
            except OSError:
                out[rel] = "unreadable"
                continue
            if stat.S_ISLNK(st.st_mode):
                out[rel] = "link:" + os.readlink(path)
            elif not stat.S_ISREG(st.st_mode):
                out[rel] = f"special:{stat.S_IFMT(st.st_mode):o}:{st.st_rdev}"
            else:
                try:
                    out[rel] = hashlib.sha1(path.read_bytes()).hexdigest()
                except OSError:
                    out[rel] = "unreadable"
    return out


def restore_permissions(folder: Path) -> None:
    """Make everything below `folder` readable again (cases that take permissions away)."""
    for dirpath, dirs, files in os.walk(folder, topdown=True, onerror=lambda e: None):
        for name in dirs + files:
            path = os.path.join(dirpath, name)
            with contextlib.suppress(OSError):
                if not os.path.islink(path):
                    os.chmod(path, os.stat(path).st_mode | (0o700 if name in dirs else 0o600))
        with contextlib.suppress(OSError):
            os.chmod(dirpath, os.stat(dirpath).st_mode | 0o700)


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


# ---------------------------------------------------------------------------------------------- runs


def package_root() -> Path:
    """Where the `search3d_rec` under test is imported from (the child processes get the same one)."""
    import search3d_rec

    return Path(search3d_rec.__file__).resolve().parents[1]


def child_env(extra: dict | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(package_root()), os.environ.get("PYTHONPATH", "")]))
    return {**env, **(extra or {})}


def cli_argv(argv: list[str]) -> list[str]:
    return [sys.executable, "-m", "search3d_rec.cli", *argv]


def unprivileged_prefix() -> list[str] | None:
    """A command prefix that runs a child without the rights that override file permissions (root only:
    CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH dropped); [] when not root; None when impossible."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    return [setpriv, "--bounding-set=-dac_override,-dac_read_search"] if setpriv else None


def call_child(
    argv: list[str], cwd: Path, *, stdout: str = "pipe", env: dict | None = None, prefix=(), seconds=CASE_SECONDS
) -> tuple[int, str, str]:
    """The CLI as a child process in `cwd`: (exit code, stdout, stderr)."""
    own_fd = None
    if stdout == "closed":  # a reader that went away before the first line (`| head` after it quit)
        read_end, own_fd = os.pipe()
        os.close(read_end)
    elif stdout == "full":
        own_fd = os.open("/dev/full", os.O_WRONLY)
    out_file = own_fd if own_fd is not None else subprocess.PIPE
    try:
        proc = subprocess.run(
            [*prefix, *cli_argv(argv)],
            cwd=cwd,
            env=child_env(env),
            stdout=out_file,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            timeout=seconds,
        )
    except subprocess.TimeoutExpired as exc:
        return 124, "", f"TIMEOUT: no answer within {seconds} s\n{(exc.stderr or b'').decode(errors='replace')}"
    finally:
        if own_fd is not None:
            os.close(own_fd)
    out_text = proc.stdout.decode(errors="replace") if proc.stdout else ""
    return proc.returncode, out_text, proc.stderr.decode(errors="replace")


_NET: dict = {"armed": False, "seen": []}


def _audit(event: str, args) -> None:
    if _NET["armed"] and event in ("socket.connect", "socket.getaddrinfo"):
        _NET["seen"].append(f"{event} {args[1] if len(args) > 1 else ''}")


@contextlib.contextmanager
def network_watch() -> list[str]:
    """Network connections attempted in this process while active (an audit hook, installed once)."""
    if not _NET.get("hooked"):
        sys.addaudithook(_audit)
        _NET["hooked"] = True
    _NET["seen"] = []
    _NET["armed"] = True
    try:
        yield _NET["seen"]
    finally:
        _NET["armed"] = False


CASE_ENV = "SEARCH3D_CORPUS_CASE"  # set while a case runs: its processes inherit it, others do not


def viewer_pids(token: str) -> set[int]:
    """Rerun viewer processes started by the running case (they carry its token in their environment)."""
    import psutil

    out = set()
    for proc in psutil.process_iter(["name", "cmdline"]):
        try:
            cmd = " ".join(proc.info["cmdline"] or [])
            if "rerun" not in (proc.info["name"] or "") + cmd or proc.pid == os.getpid():
                continue
            if proc.environ().get(CASE_ENV) == token:
                out.add(proc.pid)
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
    return out


def missing_requirement(case: Case) -> str:
    """Why this machine cannot run the case ("" when it can)."""
    if case.needs == "mknod" and os.geteuid() != 0:
        return "device nodes need root (CAP_MKNOD)"
    if case.needs == "mount" and os.geteuid() != 0 and not shutil.which("unshare"):
        return "a full disk needs a tmpfs mount (root or unshare)"
    if case.unprivileged and unprivileged_prefix() is None:
        return "dropping root's file-permission override needs setpriv"
    if case.needs == "viewer" and not shutil.which("rerun") and not Path(sys.executable).with_name("rerun").exists():
        return "no rerun viewer installed"
    return ""


def judge_files(case: Case, folder: Path, before: dict[str, str], code: int) -> tuple[list[str], list[str], set[str]]:
    """(new files not allowed, pre-existing files changed, files there now) after a case's command."""
    after = snapshot(folder)
    allowed_new = set(case.outputs) if code == 0 else set(case.keeps)
    new = sorted(set(after) - set(before) - allowed_new)
    changed = sorted(
        rel
        for rel, digest in before.items()
        if rel not in case.removes and after.get(rel) != digest and not (code == 0 and rel in case.outputs)
    )
    return new, changed, set(after)


def run_case(case: Case, folder: Path) -> Outcome:
    why = missing_requirement(case)
    if why:
        return Outcome(case.name, case.expect, "", "", 0.0, skipped=why)
    token = f"{case.name}:{os.getpid()}:{time.time_ns()}"
    os.environ[CASE_ENV] = token
    try:
        outcome = _run_case(case, folder)
    finally:
        os.environ.pop(CASE_ENV, None)
    left = viewer_pids(token)
    if left:
        outcome.extra.append(f"left {len(left)} viewer process(es) running")
        for pid in left:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
    if case.check is not None:
        outcome.extra.extend(case.check(folder, outcome))
    return outcome


def _run_case(case: Case, folder: Path) -> Outcome:
    if case.runner is not None:
        outcome = case.runner(case, folder)
    else:
        before = snapshot(folder)
        argv = (["--quiet"] if case.quiet_first else []) + case.argv
        start = time.perf_counter()
        network: list[str] = []
        if case.process or case.unprivileged or case.stdout != "pipe":
            prefix = unprivileged_prefix() if case.unprivileged else []
            code, stdout, stderr = call_child(argv, folder, stdout=case.stdout, env=case.env, prefix=prefix)
        else:
            with network_watch() as network:
                code, stdout, stderr = call_cli(argv, folder)
            network = list(network)
        seconds = time.perf_counter() - start
        restore_permissions(folder)
        new, changed, after = judge_files(case, folder, before, code)
        outcome = Outcome(case.name, code, stderr, stdout, seconds, new, changed, after)
        if case.offline and network:
            outcome.extra.append(f"network access attempted: {network[0][:80]}")
    return outcome


def problems(case: Case, outcome: Outcome) -> list[str]:
    """What is wrong with an outcome (empty when the case behaves as a user should see it)."""
    if outcome.skipped:
        return []
    found = list(outcome.extra)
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
    ran = [(c, o, p) for c, o, p in results if not o.skipped]
    skipped = len(results) - len(ran)
    results = ran
    return {
        "cases tried": len(results),
        "skipped (machine lacks a requirement)": skipped,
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
    from corpus.make_bad_inputs import make_corpus

    results = []
    for case in make_corpus(root):
        if only and case.name not in only:
            continue
        outcome = run_case(case, root / case.name)
        results.append((case, outcome, problems(case, outcome)))
    return results


def group_table(results: list[tuple[Case, Outcome, list[str]]]) -> str:
    """Per group: cases, as expected, failing, skipped — as a markdown table (the README's)."""
    rows: dict[str, list[int]] = {}
    for case, outcome, found in results:
        row = rows.setdefault(case.group, [0, 0, 0, 0])
        row[0] += 1
        if outcome.skipped:
            row[3] += 1
        elif found:
            row[2] += 1
        else:
            row[1] += 1
    total = [sum(r[k] for r in rows.values()) for k in range(4)]
    lines = ["| group | cases | as expected | not | skipped |", "|---|---|---|---|---|"]
    for group, (n, ok, bad, skip) in sorted(rows.items(), key=lambda kv: int(kv[0].split()[0])):
        lines.append(f"| {group} | {n} | {ok} | {bad} | {skip} |")
    lines.append(f"| **all** | {total[0]} | {total[1]} | {total[2]} | {total[3]} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    markdown = "--markdown" in argv
    argv = [a for a in argv if a != "--markdown"]
    root = Path(argv[0]) if argv else Path(tempfile.mkdtemp(prefix="s3d-corpus-"))
    results = run_corpus(root, set(argv[1:]) or None)
    for case, outcome, found in results:
        mark = "skip" if outcome.skipped else "ok  " if not found else "FAIL"
        first = outcome.skipped or (outcome.lines[0][:140] if outcome.lines else "")
        print(
            f"{mark} {case.group:<24} {case.name:<40} exit {outcome.code:<3} {outcome.seconds:5.1f}s  "
            f"{'; '.join(found)}  | {first}"
        )
    print()
    for key, value in tally(results).items():
        print(f"{key:<38} {value}")
    if markdown:
        print()
        print(group_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
