"""Option checks that run before any input is opened (parse → validate options and outputs → open → run).

Each check raises one-line `InputError`s naming the option and how to fix it, so that a typo costs
milliseconds, not a TSDF fusion. Checks that need the opened input (ground truth for `--objects gt`, the
mask file's vertex count against a given mesh) are in `check_against_input`.
"""

from __future__ import annotations

import argparse

from search3d_rec.errors import InputError
from search3d_rec.outputs import printable

MAX_QUERY_CHARS = 1000  # longer text is a paste accident: no text tower reads that far


def check_top(top: int) -> None:
    if top < 1:
        raise InputError(f"--top must be at least 1 (results per query), got {top}")


def check_queries(queries: list[str]) -> None:
    for q in queries:
        if not q.strip():
            raise InputError("--query must be non-empty text")
        if len(q) > MAX_QUERY_CHARS:
            raise InputError(
                f"--query {printable(q, 40)!r} is {len(q)} characters long; queries are at most "
                f"{MAX_QUERY_CHARS} characters (a short phrase works best)"
            )


def check_run_options(args: argparse.Namespace, config) -> list[str]:
    """Validate `run`'s options (`config`: the resolved PipelineConfig); returns the extra files it reads
    (mask file, SAM checkpoint), which no output may overwrite."""
    from search3d_rec.objects import check_backend
    from search3d_rec.segment_features.segments2d import check_segmenter_spec

    check_top(config.top)
    check_queries(args.query)
    if config.frame_step < 1:
        raise InputError("--frame-step must be at least 1")
    if config.max_frames is not None and config.max_frames < 1:
        raise InputError("--max-frames must be at least 1")
    from search3d_rec.segment_features.segment_depth import SegmentDepth

    SegmentDepth(None, config.segments2d_depth, config.segments2d_depth_stride)  # refuses bad values
    if (args.serve or args.spawn) and not 1 <= args.port <= 65535:
        raise InputError(f"--port must be between 1 and 65535, got {args.port}")
    check_backend(config.objects)
    read = [config.objects[len("masks:") :]] if config.objects.startswith("masks:") else []
    ckpt = check_segmenter_spec(config.segments2d)
    if ckpt is not None:
        read.append(str(ckpt))
    return read


def check_loader_options(uri: str, loader: str | None, options: dict) -> None:
    """Unknown or ill-typed `--opt` keys are refused before the input is read."""
    if options:
        from loaders import find_loader
        from loaders.registry import check_options

        check_options(find_loader(str(uri), loader), options)


def check_against_input(config, scan) -> None:
    """The checks that need the opened input, still before any heavy work."""
    from search3d_rec.objects import check_backend
    from search3d_rec.objects.masks import load_mask_file

    check_backend(config.objects, scan.gt, gt_known=True)
    if config.objects.startswith("masks:") and scan.mesh is not None:
        load_mask_file(config.objects[len("masks:") :], scan.mesh.num_vertices)
