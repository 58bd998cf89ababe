"""Search3D: hierarchical open-vocabulary 3D segmentation (Takmaz et al., RA-L 2025).

The method only: posed RGB-D frames and scene geometry in (a `Scan`), a tree scene → objects → part
segments with vision-language features out, searchable with free text. The core never imports rerun,
recorders or loaders; `search3d_rec.cli` wires them together.

    from loaders import open_scan
    from search3d_rec import PipelineConfig, load_scene, run_pipeline, search

    result = run_pipeline(open_scan("synthetic"), PipelineConfig(encoder="demo"), scene_out="room.s3d")
    search(result, "seat of the chair")
    search(load_scene("room.s3d"), ["wooden", "door of the washing machine"], top=5)

The names below are imported on first use, so importing one submodule never loads the whole pipeline.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from search3d_rec.memory import defer_open3d_plotly

defer_open3d_plotly()  # before anything imports open3d (see search3d_rec.memory)

__version__ = "0.1.0"

# public name → module that defines it
_PUBLIC = {
    "run_pipeline": "search3d_rec.pipeline",
    "PipelineConfig": "search3d_rec.pipeline",
    "PipelineResult": "search3d_rec.pipeline",
    "answer_queries": "search3d_rec.pipeline",
    "search": "search3d_rec.api",
    "load_scene": "search3d_rec.scenefile",
    "save_scene": "search3d_rec.scenefile",
    "SceneFile": "search3d_rec.scenefile",
    "get_encoder": "search3d_rec.encoders",
    "Scan": "search3d_rec.scan",
    "Mesh": "search3d_rec.scan",
    "Frame": "search3d_rec.scan",
    "FrameInfo": "search3d_rec.scan",
    "Hierarchy": "search3d_rec.hierarchy",
    "QueryResult": "search3d_rec.retrieval",
    "Hit": "search3d_rec.retrieval",
    "Recorder": "search3d_rec.recorder",
    "NullRecorder": "search3d_rec.recorder",
    "InputError": "search3d_rec.errors",
}

__all__ = [
    "__version__",
    "run_pipeline",
    "PipelineConfig",
    "PipelineResult",
    "answer_queries",
    "search",
    "load_scene",
    "save_scene",
    "SceneFile",
    "get_encoder",
    "Scan",
    "Mesh",
    "Frame",
    "FrameInfo",
    "Hierarchy",
    "QueryResult",
    "Hit",
    "Recorder",
    "NullRecorder",
    "InputError",
]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time `__getattr__` imports lazily
    from search3d_rec.api import search
    from search3d_rec.encoders import get_encoder
    from search3d_rec.errors import InputError
    from search3d_rec.hierarchy import Hierarchy
    from search3d_rec.pipeline import PipelineConfig, PipelineResult, answer_queries, run_pipeline
    from search3d_rec.recorder import NullRecorder, Recorder
    from search3d_rec.retrieval import Hit, QueryResult
    from search3d_rec.scan import Frame, FrameInfo, Mesh, Scan
    from search3d_rec.scenefile import SceneFile, load_scene, save_scene


def __getattr__(name: str) -> Any:
    """Import a public name's module on first access (PEP 562) and cache the name here."""
    module = _PUBLIC.get(name)
    if module is None:
        raise AttributeError(f"module 'search3d_rec' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
