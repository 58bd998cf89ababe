"""Text search for notebooks and scripts: one call from a built scene (a pipeline result, a loaded scene
file or a bare hierarchy) and query texts to ranked objects and segments."""

from __future__ import annotations

from collections.abc import Sequence

from search3d_rec.errors import InputError


def search(
    scene,
    queries: str | Sequence[str],
    *,
    encoder=None,
    level: str = "auto",
    mode: str = "avg",
    top: int = 10,
    device: str = "auto",
) -> list:
    """Answer text `queries` on `scene` with the paper's hierarchical score; one `QueryResult` per query.

    `scene`: a `PipelineResult` (from `run_pipeline`), a `SceneFile` (from `load_scene`) or a `Hierarchy`
    with features. `encoder`: an encoder object or spec; default the one the scene was built with (a bare
    hierarchy needs it given). `level`: auto | object | segment; `mode`: avg (paper) | max | segment.
    """
    from search3d_rec.encoders import get_encoder
    from search3d_rec.hierarchy import Hierarchy
    from search3d_rec.pipeline import answer_queries

    queries = [queries] if isinstance(queries, str) else list(queries)
    hierarchy = getattr(scene, "hierarchy", scene)
    if not isinstance(hierarchy, Hierarchy):
        raise InputError(
            f"search needs a pipeline result, a scene file or a hierarchy, got {type(scene).__name__}"
        )
    if encoder is None:
        encoder = getattr(scene, "encoder_name", None) or hierarchy.params.get("encoder_name")
        if encoder is None:
            raise InputError("this hierarchy does not name its encoder; pass encoder=... (e.g. 'demo')")
    if isinstance(encoder, str):
        encoder = get_encoder(encoder, device=device)
    return answer_queries(hierarchy, encoder, queries, level=level, mode=mode, top=top)
