"""Count how the CLI answers randomly damaged MCAP logs and scan folders (numbers for a reliability note).

    python tests/corpus/fuzz_tally.py [N] [--run]     # N damaged logs and N damaged folders (seeded)

Each input gets byte flips, an optional cut and optional junk (the same damage model as the property
test); the command is `inspect` (or `run` with `--run`). Printed: how many answered exit 0, 2, 1 or other,
with more than one stderr line, a traceback, or a file left behind.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make the `corpus` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corpus.harness import OWN_PREFIXES, call_cli, snapshot  # noqa: E402
from corpus.inputs import FOLDER_FILES, build_base  # noqa: E402


def damage(data: bytes, rng: np.random.Generator) -> bytes:
    out = bytearray(data)
    for _ in range(int(rng.integers(0, 9))):
        if out:
            out[int(rng.integers(0, len(out)))] = int(rng.integers(0, 256))
    if rng.random() < 0.5:
        out = out[: int(rng.random() * len(out))]
    return bytes(out) + rng.bytes(int(rng.integers(0, 65)))


def judge(argv: list[str], work: Path, tally: Counter) -> None:
    before = snapshot(work)
    code, _, err = call_cli(["--quiet", *argv], work, seconds=300)
    lines = [line for line in err.splitlines() if line.strip()]
    tally["tried"] += 1
    tally[f"exit {code}" if code in (0, 1, 2) else "exit other"] += 1
    tally["more than one line"] += len(lines) > 1
    tally["raw library output"] += any(not line.startswith(OWN_PREFIXES) for line in lines)
    tally["tracebacks"] += "Traceback" in err
    after = snapshot(work)
    tally["files changed"] += any(after.get(rel) != digest for rel, digest in before.items())
    new = set(after) - set(before) - ({"run.rrd", "scene.s3d"} if code == 0 else set())
    tally["leftovers"] += bool(new)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    run = "--run" in argv
    numbers = [a for a in argv if a.isdigit()]
    n = int(numbers[0]) if numbers else 30
    rng = np.random.default_rng(2026)
    root = Path(tempfile.mkdtemp(prefix="s3d-fuzz-tally-"))
    try:
        base = build_base(root / "base")
        command = (
            ["run", "--encoder", "demo", "--out", "run.rrd", "--scene-out", "scene.s3d"]
            if run
            else ["inspect"]
        )
        for kind in ("mcap", "folder"):
            tally: Counter = Counter()
            for i in range(n):
                work = root / f"{kind}{i}"
                work.mkdir()
                if kind == "mcap":
                    (work / "log.mcap").write_bytes(damage(base["mcap"].read_bytes(), rng))
                    target = "log.mcap"
                else:
                    folder = shutil.copytree(base["folder"], work / "folder")
                    for k in rng.choice(len(FOLDER_FILES), size=int(rng.integers(1, 4)), replace=False):
                        path = folder / FOLDER_FILES[int(k)]
                        path.write_bytes(damage(path.read_bytes(), rng))
                    target = "folder"
                judge([command[0], target, *command[1:]], work, tally)
                shutil.rmtree(work, ignore_errors=True)
            keys = [
                "tried",
                "exit 0",
                "exit 2",
                "exit 1",
                "exit other",
                "more than one line",
                "raw library output",
                "tracebacks",
                "leftovers",
                "files changed",
            ]
            print(f"{kind} ({command[0]}): " + ", ".join(f"{k} {tally[k]}" for k in keys))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
