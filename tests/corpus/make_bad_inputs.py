"""Generate the bad-input corpus: one folder per case, each with the files it needs and the command to run.

    python tests/corpus/make_bad_inputs.py OUT_DIR     # writes OUT_DIR/<case>/ and OUT_DIR/cases.json

Every case names the command line (run from inside its folder), the exit code a user should get, how many
stderr lines `--quiet` may print, words the line must contain, and which files the command may create or
remove. The groups follow the reliability reviews: 1 data loss, 2 late validation, 3 wrong exit code,
4 leftovers, 5 damaged first MCAP message, 6 codec noise and silent damage, 7 nonsense accepted,
8 wrong cause named, 9 other hostile inputs; then 10 concurrent index writers, 11 output targets that
are no files or aliases of an input, 12 signals at the commit, 13 clean-up of only this tool's files,
14 exit codes of unusable inputs, 15 a failing environment, 16 library noise, offline models and `view`,
17 batch signals. Nothing binary is stored: every file is generated.
"""

from __future__ import annotations

import json
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the `corpus` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from corpus import inputs as inp  # noqa: E402
from corpus.cases_captures import capture_cases  # noqa: E402
from corpus.cases_inputs import input_cases  # noqa: E402
from corpus.cases_outputs import output_cases  # noqa: E402
from corpus.cases_reliability import reliability_cases  # noqa: E402
from corpus.setups import Case, dead_pid  # noqa: E402


def cases(dead_pid: int) -> list[Case]:
    """Every case of the corpus (files are made by `make_corpus`)."""
    from search3d_rec.outputs import partial_name

    stale = partial_name(Path("run.rrd"), dead_pid).name  # a partial this tool wrote for a killed run
    return output_cases(stale) + input_cases() + capture_cases() + reliability_cases()


def make_corpus(root: Path) -> list[Case]:
    """Write the base inputs and every case folder under `root`; return the cases."""
    root = Path(root)
    base = inp.build_base(root / "_base")
    out = cases(dead_pid())
    for case in out:
        d = root / case.name
        if d.exists():  # a folder of an earlier run under the same root: made afresh
            from corpus.harness import restore_permissions

            restore_permissions(d)
            shutil.rmtree(d)
        d.mkdir(parents=True)
        if case.setup is not None:
            case.setup(d, base)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: make_bad_inputs.py OUT_DIR", file=sys.stderr)
        return 2
    root = Path(argv[0])
    made = make_corpus(root)
    manifest = [{k: v for k, v in asdict(case).items() if k != "setup"} for case in made]
    (root / "cases.json").write_text(json.dumps(manifest, indent=1))
    print(f"{len(made)} cases in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
