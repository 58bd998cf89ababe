"""Corpus cases of damaged capture files (.sens, .r3d): what can be read is used and counted in one warning,
or one line and exit 2."""

from __future__ import annotations

from corpus import inputs as inp
from corpus.setups import RUN_OUTPUTS, Case, a_file, cli_run, copy_of


def capture_cases() -> list[Case]:
    S, R = "capture.sens", "capture.r3d"
    g6, g8, g9 = "6 codec noise", "8 wrong cause", "9 other"
    cut_sens = copy_of("sens", then=lambda p: inp.truncate_file(p, 0.8))
    no_depth = copy_of("r3d", then=lambda p: inp.r3d_without(p, "rgbd/2.depth"))
    bad_depth = copy_of("r3d", then=lambda p: inp.r3d_without(p, "rgbd/3.depth", b"not lzfse at all"))
    return [
        Case("sens_truncated_run", g6, cli_run(S), 0, mentions=("skip", "header claims"), outputs=RUN_OUTPUTS,
             pipeline=True, setup=cut_sens),
        Case("sens_truncated_inspect", g6, ["inspect", S], 0, mentions=("skip", "missing"), setup=cut_sens),
        Case("sens_header_cut", g8, cli_run(S), 2, mentions=("damaged",),
             setup=copy_of("sens", then=lambda p: inp.truncate_file(p, 0.001))),
        Case("sens_renamed_inspect", g9, ["inspect", "capture.dat"], 0, lines=(0,),
             stdout_mentions=("ScanNet .sens",), setup=copy_of("sens", as_name="capture.dat")),
        Case("r3d_missing_depth_run", g6, cli_run(R), 0, mentions=("skip", "depth"), outputs=RUN_OUTPUTS,
             pipeline=True, setup=no_depth),
        Case("r3d_missing_depth_inspect", g6, ["inspect", R], 0, mentions=("missing depth",), setup=no_depth),
        Case("r3d_depth_not_lzfse_run", g6, cli_run(R), 0, mentions=("skip",), outputs=RUN_OUTPUTS,
             pipeline=True, setup=bad_depth),
        Case("r3d_metadata_missing", g8, cli_run(R), 2, mentions=("metadata",),
             setup=copy_of("r3d", then=lambda p: inp.r3d_without(p, "metadata", b"{broken"))),
        Case("r3d_truncated_zip", g8, cli_run(R), 2, mentions=("damaged",),
             setup=copy_of("r3d", then=lambda p: inp.truncate_file(p, 0.5))),
        Case("r3d_random_bytes", g9, cli_run(R), 2, mentions=("zip",),
             setup=a_file(R, bytes(range(256)) * 16)),
    ]
