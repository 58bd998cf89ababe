"""The bad-input corpus: every hostile input ends in one clean line (or a counted skip), never destroys a
file and leaves nothing behind. Cases that run the whole method on purpose are marked slow."""

from __future__ import annotations

import pytest
from corpus.harness import problems, run_case
from corpus.make_bad_inputs import cases, make_corpus

_CASES = cases(dead_pid=0)


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad_inputs")
    return root, {case.name: case for case in make_corpus(root)}


# Of the cases that start child processes (seconds each), these run by default; the rest with -m slow
# (tests/test_signals.py and tests/test_fleet_concurrency.py cover signals and writers by default).
DEFAULT_CHILD_CASES = {"query_stdout_closed", "unreadable_input_folder"}


def _in_children(case) -> bool:
    return bool(case.process or case.runner or case.unprivileged or case.stdout != "pipe")


def _params():
    for case in _CASES:
        slow = case.pipeline or (_in_children(case) and case.name not in DEFAULT_CHILD_CASES)
        yield pytest.param(case.name, marks=[pytest.mark.slow] if slow else [], id=case.name)


def test_corpus_is_large_and_covers_every_group():
    groups = {case.group.split()[0] for case in _CASES}
    assert len(_CASES) >= 130
    assert groups >= {str(g) for g in range(1, 18)}
    assert len({case.name for case in _CASES}) == len(_CASES)


def test_base_inputs_are_clean(corpus, tmp_path):
    """The corpus starts from inputs that work: the damage, not the base, makes a case fail."""
    from corpus.harness import call_cli

    base = corpus[0] / "_base"
    for name in ("folder", "folder_jpg", "folder_mesh", "log.mcap", "log_jpeg.mcap", "capture.sens", "capture.r3d"):
        code, _, err = call_cli(["--quiet", "inspect", str(base / name)], tmp_path)
        assert code == 0 and not err.strip(), (name, err)
    assert (base / "scene.s3d").stat().st_size > 0


@pytest.mark.parametrize("name", _params())
def test_bad_input(corpus, name):
    root, by_name = corpus
    case = by_name[name]
    outcome = run_case(case, root / name)
    if outcome.skipped:
        pytest.skip(outcome.skipped)
    found = problems(case, outcome)
    assert not found, f"{name}: {'; '.join(found)}\nstderr: {outcome.stderr[:2000]}"
