"""Corpus cases of groups 1-4: data loss, late validation, wrong exit codes, leftovers."""

from __future__ import annotations

import pickle
from fractions import Fraction

import numpy as np

from corpus import inputs as inp
from corpus.setups import (
    RUN_OUTPUTS,
    Case,
    a_dir,
    a_file,
    both,
    cli_run,
    copy_of,
    mask_file,
    old_scene,
)


def output_cases(stale: str) -> list[Case]:
    """Cases about outputs, options and clean-up; `stale` names a partial file of a dead process."""
    F, M = "folder", "log.mcap"
    c: list[Case] = []
    add = c.append
    # 1 data loss
    g = "1 data loss"
    add(
        Case("run_out_is_input_log", g, cli_run(M, "--out", M), 2, mentions=("input",), setup=copy_of("mcap"))
    )
    add(
        Case(
            "run_scene_out_is_input_log",
            g,
            cli_run(M, "--scene-out", M),
            2,
            mentions=("input",),
            setup=copy_of("mcap"),
        )
    )
    add(
        Case(
            "query_out_is_scene",
            g,
            ["query", "scene.s3d", "--query", "chair", "--out", "scene.s3d"],
            2,
            mentions=("input",),
            setup=copy_of("scene"),
        )
    )
    add(
        Case(
            "run_out_equals_scene_out",
            g,
            cli_run(F, "--out", "same.bin", "--scene-out", "same.bin"),
            2,
            mentions=("same",),
            setup=copy_of("folder"),
        )
    )
    add(
        Case(
            "run_top0_keeps_old_scene",
            g,
            cli_run(F, "--top", "0", "--query", "chair"),
            2,
            mentions=("--top",),
            setup=both(copy_of("folder"), old_scene()),
        )
    )
    add(
        Case(
            "run_out_existing_dir_keeps_old_scene",
            g,
            cli_run(F),
            2,
            mentions=("director",),
            setup=both(copy_of("folder"), old_scene(), a_dir("run.rrd")),
        )
    )
    add(Case("run_out_is_input_folder", g, cli_run(F, "--out", F), 2, setup=copy_of("folder")))
    add(
        Case(
            "run_scene_out_inside_input",
            g,
            cli_run(F, "--scene-out", "folder/pose/0.txt"),
            2,
            mentions=("input",),
            setup=copy_of("folder"),
        )
    )
    add(
        Case(
            "query_out_other_spelling_of_scene",
            g,
            ["query", "scene.s3d", "--query", "chair", "--out", "sub/../scene.s3d"],
            2,
            mentions=("input",),
            setup=both(copy_of("scene"), a_dir("sub")),
        )
    )
    add(
        Case(
            "run_out_symlink_to_input",
            g,
            cli_run(M, "--out", "link.rrd"),
            2,
            mentions=("input",),
            setup=both(copy_of("mcap"), lambda d, b: (d / "link.rrd").symlink_to("log.mcap")),
        )
    )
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
        setup = both(copy_of("folder"), old_scene(), a_file("afile", "x"), a_dir("adir"))
        add(Case(name, g, cli_run(F, *extra), 2, mentions=words, setup=setup))
    add(
        Case(
            "query_top_zero",
            g,
            ["query", "scene.s3d", "--query", "chair", "--top", "0"],
            2,
            mentions=("--top",),
            setup=copy_of("scene"),
        )
    )
    add(
        Case(
            "query_scene_missing", g, ["query", "nothing.s3d", "--query", "chair"], 2, mentions=("not found",)
        )
    )
    add(
        Case(
            "query_out_under_proc",
            g,
            ["query", "scene.s3d", "--query", "chair", "--out", "/proc/x/q.rrd"],
            2,
            mentions=("--out",),
            setup=copy_of("scene"),
        )
    )
    # 3 exit 1 for bad input
    g = "3 wrong exit code"
    add(
        Case(
            "all_zero_depth",
            g,
            cli_run(F),
            2,
            mentions=("depth",),
            setup=copy_of("folder", then=inp.zero_depth),
        )
    )
    for name, opt, words in [
        ("opt_depth_scale_zero", "depth_scale=0", ("depth_scale",)),
        ("opt_depth_scale_negative", "depth_scale=-1", ("depth_scale",)),
        ("opt_depth_scale_text", "depth_scale=abc", ("depth_scale",)),
        ("opt_frobnicate", "frobnicate=1", ("frobnicate",)),
        ("opt_stride_zero", "stride=0", ("stride",)),
        ("opt_without_value", "novalue", ("key=value",)),
    ]:
        add(Case(name, g, cli_run(F, "--opt", opt), 2, mentions=words, setup=copy_of("folder")))
    masks = [
        ("masks_text_file", "masks.npy", lambda p: p.write_text("these are not masks\n")),
        (
            "masks_object_array",
            "masks.npy",
            lambda p: np.save(p, np.array([{"a": 1}, None], dtype=object), allow_pickle=True),
        ),
        ("masks_pickle_pt", "masks.pt", lambda p: p.write_bytes(pickle.dumps({"masks": [Fraction(1, 3)]}))),
        ("masks_npz_wrong_keys", "masks.npz", lambda p: np.savez(p, a=np.zeros((3, 2)), b=np.ones(2))),
        ("masks_wrong_vertex_count", "masks.npy", lambda p: np.save(p, np.ones((7, 2), dtype=bool))),
        ("masks_one_dimensional", "masks.npy", lambda p: np.save(p, np.arange(7))),
        ("masks_unknown_suffix", "masks.txt", lambda p: p.write_text("1 0 1\n")),
    ]
    for name, fname, writer in masks:
        add(
            Case(
                name,
                g if "dimensional" not in name else "8 wrong cause",
                cli_run("folder_mesh", "--objects", f"masks:{fname}"),
                2,
                mentions=("mask",),
                setup=both(copy_of("folder_mesh"), mask_file(fname, writer)),
            )
        )
    # 4 leftovers
    g = "4 leftovers"
    add(
        Case(
            "stale_partial_of_dead_pid",
            g,
            cli_run(F),
            0,
            mentions=("stale",),
            outputs=RUN_OUTPUTS,
            removes=(stale,),
            pipeline=True,
            setup=both(copy_of("folder"), a_file(stale, b"\0" * 1024)),
        )
    )
    add(
        Case(
            "partial_of_live_pid_kept",
            g,
            cli_run(F),
            0,
            lines=(0,),
            outputs=RUN_OUTPUTS,
            pipeline=True,
            setup=both(copy_of("folder"), a_file(".run.rrd.1.partial", b"\0" * 64)),
        )
    )
    add(
        Case(
            "fails_after_recorder_started",
            g,
            cli_run("folder_mesh", "--objects", "masks:m.npy"),
            2,
            mentions=("mask",),
            setup=both(
                copy_of("folder_mesh"), mask_file("m.npy", lambda p: np.save(p, np.ones((5, 3), bool)))
            ),
        )
    )
    return c
