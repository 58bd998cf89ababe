"""Generate the bad-input corpus: one folder per case, each with the files it needs and the command to run.

    python tests/corpus/make_bad_inputs.py OUT_DIR     # writes OUT_DIR/<case>/ and OUT_DIR/cases.json

Every case names the command line (run from inside its folder), the exit code a user should get, how many
stderr lines `--quiet` may print, words the line must contain, and which files the command may create or
remove. The groups follow the reliability review: 1 data loss, 2 late validation, 3 wrong exit code,
4 leftovers, 5 damaged first MCAP message, 6 codec noise and silent damage, 7 nonsense accepted,
8 wrong cause named, 9 other hostile inputs.
"""

from __future__ import annotations

import json
import os
import pickle
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import inputs as inp  # type: ignore[no-redef]
else:
    from corpus import inputs as inp

RUN_OUTPUTS = ("run.rrd", "scene.s3d")


@dataclass
class Case:
    name: str
    group: str
    argv: list[str]
    expect: int
    lines: tuple[int, ...] = (1,)  # allowed number of stderr lines with --quiet
    mentions: tuple[str, ...] = ()  # words (any case) the stderr line must contain
    outputs: tuple[str, ...] = ()  # files the command may create
    removes: tuple[str, ...] = ()  # pre-existing files the command may remove
    stdout_mentions: tuple[str, ...] = ()
    quiet_first: bool = True  # prepend the global --quiet
    pipeline: bool = False  # runs the whole method (seconds, not milliseconds)
    setup: Callable[[Path, dict], None] | None = field(default=None, repr=False)


def _run(inp_name: str, *extra: str) -> list[str]:
    return ["run", inp_name, "--encoder", "demo", "--out", "run.rrd", "--scene-out", "scene.s3d", *extra]


def _copy(key: str, as_name: str | None = None, then: Callable[[Path], None] | None = None):
    def setup(d: Path, base: dict) -> None:
        target = inp.copy_input(base[key], d / (as_name or base[key].name))
        if then is not None:
            then(target)

    return setup


def _both(*setups):
    def setup(d: Path, base: dict) -> None:
        for s in setups:
            s(d, base)

    return setup


def _file(name: str, data: bytes | str):
    def setup(d: Path, base: dict) -> None:
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_bytes(data.encode() if isinstance(data, str) else data)

    return setup


def _mkdir(name: str):
    return lambda d, base: (d / name).mkdir(parents=True, exist_ok=True)


def _old_scene():
    """A pre-existing scene.s3d that a failing run must leave untouched."""
    return _copy("scene")


def _masks(name: str, writer: Callable[[Path], None]):
    def setup(d: Path, base: dict) -> None:
        writer(d / name)

    return setup


def _log(edit, compressed: bool = False, name: str = "log.mcap"):
    return lambda d, base: inp.damaged_log(d / name, edit, compressed=compressed)


def _dead_pid() -> int:
    for pid in range(32000, 2, -1):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            continue
    raise RuntimeError("no free process id found")


def _frame(sub: str, index: int, fn: Callable[[Path], None], ext: str = "png"):
    return lambda folder: fn(folder / sub / f"{index}.{ext}")


def _sampled_colour_damaged(folder: Path) -> None:
    """The colour images of the frames `run` samples for features (every 5th: 0 and 5) are unreadable."""
    for i in (0, 5):
        inp.png_crc_error(folder / "color" / f"{i}.png")


def _pose(index: int, M):
    return lambda folder: inp.write_matrix(folder / "pose" / f"{index}.txt", np.asarray(M, dtype=float))


def _projective(folder: Path, index: int) -> None:
    M = np.loadtxt(folder / "pose" / f"{index}.txt")
    M[3] = (0.0, 0.0, 0.5, 1.0)
    inp.write_matrix(folder / "pose" / f"{index}.txt", M)


def _all_projective(folder: Path) -> None:
    for i in range(6):
        _projective(folder, i)


def _zero_intrinsics(folder: Path) -> None:
    for name in ("intrinsic_color.txt", "intrinsic_depth.txt"):
        inp.write_matrix(folder / "intrinsic" / name, np.zeros((4, 4)))


def _remove(rel: str):
    def apply(folder: Path) -> None:
        import shutil

        shutil.rmtree(folder / rel)

    return apply


def cases(dead_pid: int) -> list[Case]:
    """Every case of the corpus (files are made by `make_corpus`)."""
    stale = f".run.rrd.{dead_pid}.partial"
    F, M = "folder", "log.mcap"
    c: list[Case] = []
    add = c.append
    # 1 data loss
    g = "1 data loss"
    add(Case("run_out_is_input_log", g, _run(M, "--out", M), 2, mentions=("input",), setup=_copy("mcap")))
    add(Case("run_scene_out_is_input_log", g, _run(M, "--scene-out", M), 2, mentions=("input",), setup=_copy("mcap")))
    add(Case("query_out_is_scene", g, ["query", "scene.s3d", "--query", "chair", "--out", "scene.s3d"], 2,
             mentions=("input",), setup=_copy("scene")))
    add(Case("run_out_equals_scene_out", g, _run(F, "--out", "same.bin", "--scene-out", "same.bin"), 2,
             mentions=("same",), setup=_copy("folder")))
    add(Case("run_top0_keeps_old_scene", g, _run(F, "--top", "0", "--query", "chair"), 2, mentions=("--top",),
             setup=_both(_copy("folder"), _old_scene())))
    add(Case("run_out_existing_dir_keeps_old_scene", g, _run(F), 2, mentions=("director",),
             setup=_both(_copy("folder"), _old_scene(), _mkdir("run.rrd"))))
    add(Case("run_out_is_input_folder", g, _run(F, "--out", F), 2, setup=_copy("folder")))
    add(Case("run_scene_out_inside_input", g, _run(F, "--scene-out", "folder/pose/0.txt"), 2, mentions=("input",),
             setup=_copy("folder")))
    add(Case("query_out_other_spelling_of_scene", g,
             ["query", "scene.s3d", "--query", "chair", "--out", "sub/../scene.s3d"], 2, mentions=("input",),
             setup=_both(_copy("scene"), _mkdir("sub"))))
    add(Case("run_out_symlink_to_input", g, _run(M, "--out", "link.rrd"), 2, mentions=("input",),
             setup=_both(_copy("mcap"), lambda d, b: (d / "link.rrd").symlink_to("log.mcap"))))
    # 2 validated late
    g = "2 late validation"
    for name, extra, words in [
        ("top_zero", ["--top", "0"], ("--top",)),
        ("top_negative", ["--top", "-3"], ("--top",)),
        ("objects_bogus", ["--objects", "bogus"], ("objects",)),
        ("objects_gt_without_gt", ["--objects", "gt"], ("ground truth",)),
        ("segments2d_bogus", ["--segments2d", "bogus"], ("segment",)),
        ("segments2d_sam_missing", ["--segments2d", "sam:missing/sam_vit_h.pth"], ("checkpoint",)),
        ("objects_masks_missing", ["--objects", "masks:missing.npy"], ("mask",)),
        ("out_under_proc", ["--out", "/proc/no-such-dir/run.rrd"], ("--out",)),
        ("out_under_regular_file", ["--out", "afile/run.rrd"], ("--out",)),
        ("scene_out_under_regular_file", ["--scene-out", "afile/scene.s3d"], ("--scene-out",)),
        ("scene_out_existing_dir", ["--scene-out", "adir"], ("director",)),
        ("frame_step_zero", ["--frame-step", "0"], ("--frame-step",)),
        ("max_frames_zero", ["--max-frames", "0"], ("--max-frames",)),
        ("encoder_bogus", ["--encoder", "bogus"], ("encoder",)),
        ("device_cuda_without_gpu", ["--device", "cuda"], ("cuda",)),
        ("query_empty", ["--query", "  "], ("query",)),
    ]:
        setup = _both(_copy("folder"), _old_scene(), _file("afile", "x"), _mkdir("adir"))
        add(Case(name, g, _run(F, *extra), 2, mentions=words, setup=setup))
    add(Case("query_top_zero", g, ["query", "scene.s3d", "--query", "chair", "--top", "0"], 2, mentions=("--top",),
             setup=_copy("scene")))
    add(Case("query_scene_missing", g, ["query", "nothing.s3d", "--query", "chair"], 2, mentions=("not found",)))
    add(Case("query_out_under_proc", g, ["query", "scene.s3d", "--query", "chair", "--out", "/proc/x/q.rrd"], 2,
             mentions=("--out",), setup=_copy("scene")))
    # 3 exit 1 for bad input
    g = "3 wrong exit code"
    add(Case("all_zero_depth", g, _run(F), 2, mentions=("depth",), setup=_copy("folder", then=inp.zero_depth)))
    for name, opt, words in [
        ("opt_depth_scale_zero", "depth_scale=0", ("depth_scale",)),
        ("opt_depth_scale_negative", "depth_scale=-1", ("depth_scale",)),
        ("opt_depth_scale_text", "depth_scale=abc", ("depth_scale",)),
        ("opt_frobnicate", "frobnicate=1", ("frobnicate",)),
        ("opt_stride_zero", "stride=0", ("stride",)),
        ("opt_without_value", "novalue", ("key=value",)),
    ]:
        add(Case(name, g, _run(F, "--opt", opt), 2, mentions=words, setup=_copy("folder")))
    masks = [
        ("masks_text_file", "masks.npy", lambda p: p.write_text("these are not masks\n")),
        ("masks_object_array", "masks.npy", lambda p: np.save(p, np.array([{"a": 1}, None], dtype=object),
                                                              allow_pickle=True)),
        ("masks_pickle_pt", "masks.pt", lambda p: p.write_bytes(pickle.dumps({"masks": [Fraction(1, 3)]}))),
        ("masks_npz_wrong_keys", "masks.npz", lambda p: np.savez(p, a=np.zeros((3, 2)), b=np.ones(2))),
        ("masks_wrong_vertex_count", "masks.npy", lambda p: np.save(p, np.ones((7, 2), dtype=bool))),
        ("masks_one_dimensional", "masks.npy", lambda p: np.save(p, np.arange(7))),
        ("masks_unknown_suffix", "masks.txt", lambda p: p.write_text("1 0 1\n")),
    ]
    for name, fname, writer in masks:
        add(Case(name, g if "dimensional" not in name else "8 wrong cause", _run("folder_mesh", "--objects", f"masks:{fname}"),
                 2, mentions=("mask",), setup=_both(_copy("folder_mesh"), _masks(fname, writer))))
    # 4 leftovers
    g = "4 leftovers"
    add(Case("stale_partial_of_dead_pid", g, _run(F), 0, mentions=("stale",), outputs=RUN_OUTPUTS,
             removes=(stale,), pipeline=True, setup=_both(_copy("folder"), _file(stale, b"\0" * 1024))))
    add(Case("partial_of_live_pid_kept", g, _run(F), 0, lines=(0,), outputs=RUN_OUTPUTS, pipeline=True,
             setup=_both(_copy("folder"), _file(".run.rrd.1.partial", b"\0" * 64))))
    add(Case("fails_after_recorder_started", g, _run("folder_mesh", "--objects", "masks:m.npy"), 2, mentions=("mask",),
             setup=_both(_copy("folder_mesh"), _masks("m.npy", lambda p: np.save(p, np.ones((5, 3), bool))))))
    # 5 one bad first message
    g = "5 damaged first message"
    depth0 = _log(inp.wrong_depth_encoding)
    color0 = _log(inp.garbage_color, compressed=True)
    add(Case("mcap_first_depth_undecodable_run", g, _run(M), 0, mentions=("skip",), outputs=RUN_OUTPUTS,
             pipeline=True, setup=depth0))
    add(Case("mcap_first_depth_undecodable_inspect", g, ["inspect", M], 0, lines=(0, 1), setup=depth0))
    add(Case("mcap_first_color_garbage_run", g, _run(M), 0, mentions=("skip",), outputs=RUN_OUTPUTS,
             pipeline=True, setup=color0))
    add(Case("mcap_first_color_garbage_inspect", g, ["inspect", M], 0, lines=(0, 1), setup=color0))
    add(Case("mcap_fourth_depth_undecodable_run", g, _run(M), 0, mentions=("skip",), outputs=RUN_OUTPUTS,
             pipeline=True, setup=_log(lambda t, n, m: inp.wrong_depth_encoding(t, n, m, which=3))))
    add(Case("mcap_first_color_short_raw_inspect", g, ["inspect", M], 0, lines=(0, 1), setup=_log(inp.garbage_color)))
    # 6 noise and silent damage
    g = "6 codec noise"
    for name, key, damage in [
        ("png_crc_error_colour", "folder", _frame("color", 2, inp.png_crc_error)),
        ("png_crc_error_depth", "folder", _frame("depth", 2, inp.png_crc_error)),
        ("jpeg_truncated_colour", "folder_jpg", _frame("color", 1, lambda p: inp.truncate_file(p, 0.5), "jpg")),
        ("jpeg_corrupt_data_colour", "folder_jpg", _frame("color", 1, inp.corrupt_jpeg_scan, "jpg")),
        ("pose_overflow", "folder", _pose(3, np.full((4, 4), 1e308))),
        ("pose_not_numbers", "folder", lambda f: (f / "pose" / "2.txt").write_text("pose? what pose\n")),
    ]:
        add(Case(name, g, _run(key), 0, mentions=("skip",), outputs=RUN_OUTPUTS, pipeline=True,
                 setup=_copy(key, then=damage)))
    add(Case("inspect_png_crc_error_first_colour", g, ["inspect", F], 0, lines=(0, 1),
             setup=_copy("folder", then=_frame("color", 0, inp.png_crc_error))))
    # 7 nonsense accepted
    g = "7 nonsense accepted"
    add(Case("projective_pose_one_frame", g, _run(F), 0, mentions=("skip",), outputs=RUN_OUTPUTS, pipeline=True,
             setup=_copy("folder", then=lambda f: _projective(f, 1))))
    add(Case("projective_pose_all_frames", g, _run(F), 2, mentions=("pose",), setup=_copy("folder", then=_all_projective)))
    add(Case("scene_all_nan_features", g, ["query", "nan.s3d", "--query", "chair"], 2, mentions=("feature",),
             setup=lambda d, b: inp.scene_with_nan_features(b["scene"], d / "nan.s3d")))
    add(Case("nothing_seen", g, _run("folder_mesh"), 2, mentions=("frame",),
             setup=_copy("folder_mesh", then=_sampled_colour_damaged)))
    add(Case("all_poses_invalid", g, _run(F), 2, mentions=("pose",),
             setup=_copy("folder", then=lambda f: [_pose(i, np.full((4, 4), -np.inf))(f) for i in range(6)])))
    # 8 wrong cause named
    g = "8 wrong cause"
    trunc = _copy("mcap", then=lambda p: inp.truncate_file(p, 0.5))
    add(Case("mcap_truncated_run", g, _run(M), 2, mentions=("damaged",), setup=trunc))
    add(Case("mcap_truncated_inspect", g, ["inspect", M], 2, mentions=("damaged",), setup=trunc))
    add(Case("zero_intrinsics", g, _run(F), 2, mentions=("intrinsic",), setup=_copy("folder", then=_zero_intrinsics)))
    add(Case("depth_8bit", g, _run(F), 2, mentions=("16-bit",), setup=_copy("folder", then=inp.depth_to_8bit)))
    add(Case("missing_depth_dir", g, _run(F), 2, mentions=("depth",), setup=_copy("folder", then=_remove("depth"))))
    add(Case("query_10k_characters", g, _run(F, "--query", "sofa " * 2000), 2, mentions=("query",),
             setup=_copy("folder")))
    add(Case("topic_with_control_bytes", g, _run(M, "--rgb-topic", "/cam\x1b[31mera\x07"), 2, mentions=("topic",),
             setup=_copy("mcap")))
    # 9 other hostile inputs
    g = "9 other"
    add(Case("input_missing", g, _run("no_such_input"), 2, mentions=("no_such_input",)))
    add(Case("empty_mcap_file", g, _run(M), 2, setup=_file(M, b"")))
    add(Case("random_bytes_mcap", g, _run(M), 2,
             setup=_file(M, np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())))
    add(Case("empty_folder", g, _run("empty"), 2, setup=_mkdir("empty")))
    add(Case("loader_bogus", g, _run(F, "--loader", "bogus"), 2, mentions=("loader",), setup=_copy("folder")))
    add(Case("synthetic_bogus_kind", g, _run("synthetic:castle"), 2, mentions=("castle",)))
    add(Case("synthetic_bad_seed", g, _run("synthetic:small?seed=abc"), 2, mentions=("seed",)))
    add(Case("query_not_a_zip", g, ["query", "x.s3d", "--query", "chair"], 2, setup=_file("x.s3d", "not a zip")))
    add(Case("query_truncated_scene", g, ["query", "scene.s3d", "--query", "chair"], 2,
             setup=_copy("scene", then=lambda p: inp.truncate_file(p, 0.5))))
    add(Case("intrinsic_garbage", g, _run(F), 2, mentions=("intrinsic",),
             setup=_copy("folder", then=lambda f: (f / "intrinsic" / "intrinsic_color.txt").write_text("no\n"))))
    add(Case("inspect_nav_only_log", g, ["inspect", "nav_only.mcap"], 0, lines=(0,),
             stdout_mentions=("/odom", "/amcl_pose", "runnable"), setup=_copy("nav_mcap")))
    add(Case("inspect_nav_only_log_json", g, ["inspect", "nav_only.mcap", "--json"], 0, lines=(0,),
             stdout_mentions=('"runnable": false',), setup=_copy("nav_mcap")))
    add(Case("run_nav_only_log", g, _run("nav_only.mcap"), 2, mentions=("image",), setup=_copy("nav_mcap")))
    add(Case("quiet_after_subcommand", g, ["inspect", F, "--quiet"], 0, lines=(0,), quiet_first=False,
             setup=_copy("folder")))
    add(Case("debug_after_subcommand", g, ["inspect", "missing_input", "--debug"], 2, quiet_first=False,
             mentions=("missing_input",)))
    add(Case("run_quiet_after_subcommand", g, _run(F, "--top", "0", "--quiet"), 2, quiet_first=False,
             mentions=("--top",), setup=_copy("folder")))
    add(Case("unknown_flag", g, _run(F, "--frobnicate"), 2, mentions=("frobnicate",), setup=_copy("folder")))
    return c


def make_corpus(root: Path) -> list[Case]:
    """Write the base inputs and every case folder under `root`; return the cases."""
    root = Path(root)
    base = inp.build_base(root / "_base")
    out = cases(_dead_pid())
    for case in out:
        d = root / case.name
        d.mkdir(parents=True, exist_ok=True)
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
