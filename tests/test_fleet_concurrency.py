"""Concurrent writers of one fleet index: `index add`s run one at a time under the index's lock, a search
running meanwhile sees a whole index, and every row of the final index equals its scene's row.

`python tests/run_under_load.py --repeat 20 tests/test_fleet_concurrency.py -m ""` repeats them."""

from __future__ import annotations

import pytest
from corpus import reliability as rel
from corpus.inputs import build_scene
from corpus.setups import Case

ROOM = "synthetic:small?seed=1&frames=6&width=64&height=48&objects=2"


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("fleet_scene") / "scene.s3d"
    build_scene(ROOM, out)
    return out


def _case(name: str, argv: list[str], expect: int, **kw) -> Case:
    from corpus.cases_reliability import INDEX_FILES

    return Case(name, "10 concurrent writers", argv, expect, outputs=INDEX_FILES, **kw)


@pytest.mark.parametrize("writers", [2, pytest.param(4, marks=pytest.mark.slow)])
def test_concurrent_adds_keep_every_recording_whole(tmp_path, scene, writers):
    from corpus.harness import problems

    rel.index_with_scenes(2 * writers)(tmp_path, {"scene": scene})
    case = _case(f"adds_{writers}", ["index", "add"], 0, lines=(0,))
    outcome = rel.concurrent_adds(writers)(case, tmp_path)
    assert not problems(case, outcome), (problems(case, outcome), outcome.stderr[-2000:])


def test_second_writer_gives_up_naming_the_first(tmp_path, scene):
    from corpus.harness import problems

    rel.index_with_scenes(2)(tmp_path, {"scene": scene})
    argv = ["--quiet", "index", "add", "fleet.index", "new_1.s3d", "--lock-wait", "0"]
    case = _case("locked", argv, 2, mentions=("being updated by process",))
    outcome = rel.lock_held(case, tmp_path)
    assert not problems(case, outcome), (problems(case, outcome), outcome.stderr)
