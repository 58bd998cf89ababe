"""One index over many recordings' scene files, searched with the hierarchical scores of `query`.

    build_index(["a.s3d", "b.s3d"], "fleet.index")      # objects + segments with their metadata
    add_scenes("fleet.index", ["c.s3d"])                 # incremental; refuses another encoder's scenes
    FleetSearcher(FleetIndex.open("fleet.index"), encoder).search(["wooden chair"])

Storage: float16 tables on disk (searches read only the rows they score) + FAISS IVF-PQ once a table is large (store.py, ann.py).
"""

from search3d_rec.fleet.rows import recording_name
from search3d_rec.fleet.search import FleetHit, FleetResult, FleetSearcher
from search3d_rec.fleet.store import EXACT_BELOW, FleetIndex, add_scenes, build_index

__all__ = [
    "EXACT_BELOW",
    "FleetHit",
    "FleetIndex",
    "FleetResult",
    "FleetSearcher",
    "add_scenes",
    "build_index",
    "recording_name",
]
