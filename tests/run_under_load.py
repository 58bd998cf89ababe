"""Run pytest selections again and again, optionally beside CPU hogs, and count the passes.

    python tests/run_under_load.py --load 4 --repeat 10 tests/test_signals.py -m ""
    python tests/run_under_load.py --repeat 20 tests/test_fleet_concurrency.py -m ""

`--load N` starts N busy-loop processes (one Python loop each, at normal priority) for the whole run,
so timing-sensitive code meets a machine with more runnable work than cores; they are stopped at the end.
Each repetition is a fresh `pytest` process; its outcome line and duration are printed, then the tally.
Arguments after the options go to pytest unchanged (`-m ""` includes the tests marked slow).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from xml.etree import ElementTree

ROOT = Path(__file__).resolve().parents[1]
BUSY = "while True:\n    pass\n"


def _summary(report: Path) -> str:
    """"N tests: P passed, F failed, E errors, S skipped" from pytest's JUnit XML report."""
    try:
        suite = ElementTree.parse(report).getroot()
        suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
        n, f, e, s = (int(suite.get(key, 0)) for key in ("tests", "failures", "errors", "skipped"))
    except (OSError, ElementTree.ParseError, AttributeError):
        return "no report"
    return f"{n} tests: {n - f - e - s} passed, {f} failed, {e} errors, {s} skipped"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--load", type=int, default=0, help="busy-loop processes beside the tests")
    parser.add_argument("--repeat", type=int, default=1, help="pytest runs, one after another")
    opts, pytest_args = parser.parse_known_args(argv)
    if opts.load < 0 or opts.repeat < 1:
        parser.error("--load must be >= 0 and --repeat >= 1")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(opts.load)]
    passed = 0
    try:
        print(f"{opts.repeat} run(s) of pytest {' '.join(pytest_args)} beside {opts.load} busy process(es) "
              f"on {os.cpu_count()} CPU core(s)", flush=True)
        for k in range(opts.repeat):
            start = time.perf_counter()
            with tempfile.TemporaryDirectory() as tmp:
                report = Path(tmp) / "report.xml"
                run = subprocess.run(
                    [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", f"--junitxml={report}", *pytest_args],
                    cwd=ROOT,
                    env=env,
                    capture_output=True,
                    text=True,
                )
                summary = _summary(report)
            seconds = time.perf_counter() - start
            ok = run.returncode == 0
            passed += ok
            print(f"run {k + 1:>3}: {'pass' if ok else 'FAIL'}  {seconds:6.1f} s  {summary}", flush=True)
            if not ok:
                print(run.stdout[-3000:], run.stderr[-1000:], sep="\n", flush=True)
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    print(f"{passed} of {opts.repeat} run(s) passed")
    return 0 if passed == opts.repeat else 1


if __name__ == "__main__":
    sys.exit(main())
