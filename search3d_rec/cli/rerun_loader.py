"""`rerun-loader-search3d`: the Rerun viewer's data-loader plugin for scene files (`rerun scene.s3d`).

The viewer runs every `rerun-loader-*` executable on PATH with the file's path and its recommended
settings (`--application-id`, `--recording-id`, `--entity-path-prefix`, `--static`, `--time_*`; unknown
flags are ignored, as newer viewers may add some). A file that is not a search3d-rec scene file exits 66
(the protocol's "not mine"); a scene file is written to standard output as a recording — its mesh,
objects, segments and feature layers, with the blueprint of a run. The recording uses the viewer's
recording id (so it joins what else was loaded with the file) and keeps its own entity paths: the
blueprint's views are rooted at them, so `--entity-path-prefix` and the time flags are not applied.
A scene file that cannot be read is one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import re
import sys
import zipfile
from pathlib import Path

INCOMPATIBLE = 66  # rerun's EXTERNAL_DATA_LOADER_INCOMPATIBLE_EXIT_CODE


def is_scene_file(path: str) -> bool:
    """A zip archive whose first entry is a search3d-rec scene header (by content, not by name)."""
    import json

    from search3d_rec.scenefile import FORMAT_NAME, HEADER

    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            if not names or names[0] != HEADER:
                return False
            return json.loads(zf.read(HEADER)).get("format") == FORMAT_NAME
    except (OSError, zipfile.BadZipFile, ValueError, KeyError):
        return False


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="rerun-loader-search3d", description=__doc__.splitlines()[0])
    p.add_argument("filepath")
    p.add_argument("--application-id", default=None)
    p.add_argument("--opened-application-id", default=None)
    p.add_argument("--recording-id", default=None)
    p.add_argument("--opened-recording-id", default=None)
    p.add_argument("--entity-path-prefix", default=None)
    p.add_argument("--static", action="store_true")
    p.add_argument("--timeless", action="store_true")
    for flag in ("--time_sequence", "--time_duration_nanos", "--time_timestamp_nanos", "--time", "--sequence"):
        p.add_argument(flag, action="append", default=[])
    args, _ = p.parse_known_args(argv)
    return args


def main(argv: list[str] | None = None) -> int:
    try:
        args = parse(argv)
    except SystemExit:
        return INCOMPATIBLE
    path = args.filepath
    if not is_scene_file(path):
        if not path.lower().endswith(".s3d"):
            return INCOMPATIBLE
    from search3d_rec.errors import InputError
    from search3d_rec.scenefile import load_scene

    try:
        scene = load_scene(path)
    except InputError as err:
        print(f"rerun-loader-search3d: {err}", file=sys.stderr)
        return 2
    from recorders.rerun import RerunRecorder

    application_id = re.sub(r"[^A-Za-z0-9_\- \[\]:]", "-", args.application_id or "search3d-rec")[:180]
    recorder = RerunRecorder(None, stdout=True, application_id=application_id, recording_id=args.recording_id)
    with recorder:
        recorder.rec.send_recording_name(Path(path).stem)
        recorder.record_scene(
            scene.mesh,
            scene.hierarchy,
            "scene file",
            {"scene file": Path(path).name, "encoder": scene.encoder_name,
             "objects": scene.hierarchy.num_objects, "segments": scene.hierarchy.num_segments},
        )
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
