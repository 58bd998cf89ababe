"""Corpus cases of groups 5-9: damaged MCAP messages, codec noise, nonsense accepted, wrong causes, others."""

from __future__ import annotations

import numpy as np

from corpus import inputs as inp
from corpus.setups import (
    RUN_OUTPUTS,
    Case,
    a_dir,
    a_file,
    all_projective,
    cli_run,
    copy_of,
    log_with,
    make_projective,
    one_frame,
    remove_dir,
    sampled_colour_damaged,
    set_pose,
    zero_intrinsics,
)


def input_cases() -> list[Case]:
    """Cases about damaged or odd inputs."""
    F, M = "folder", "log.mcap"
    c: list[Case] = []
    add = c.append
    # 5 one bad first message
    g = "5 damaged first message"
    depth0 = log_with(inp.wrong_depth_encoding)
    color0 = log_with(inp.garbage_color, compressed=True)
    add(
        Case(
            "mcap_first_depth_undecodable_run",
            g,
            cli_run(M),
            0,
            mentions=("skip",),
            outputs=RUN_OUTPUTS,
            pipeline=True,
            setup=depth0,
        )
    )
    add(Case("mcap_first_depth_undecodable_inspect", g, ["inspect", M], 0, lines=(0, 1), setup=depth0))
    add(
        Case(
            "mcap_first_color_garbage_run",
            g,
            cli_run(M),
            0,
            mentions=("skip",),
            outputs=RUN_OUTPUTS,
            pipeline=True,
            setup=color0,
        )
    )
    add(Case("mcap_first_color_garbage_inspect", g, ["inspect", M], 0, lines=(0, 1), setup=color0))
    add(
        Case(
            "mcap_fourth_depth_undecodable_run",
            g,
            cli_run(M),
            0,
            mentions=("skip",),
            outputs=RUN_OUTPUTS,
            pipeline=True,
            setup=log_with(lambda t, n, m: inp.wrong_depth_encoding(t, n, m, which=3)),
        )
    )
    add(
        Case(
            "mcap_first_color_short_raw_inspect",
            g,
            ["inspect", M],
            0,
            lines=(0, 1),
            setup=log_with(inp.garbage_color),
        )
    )
    # 6 noise and silent damage
    g = "6 codec noise"
    for name, key, damage in [
        ("png_crc_error_colour", "folder", one_frame("color", 2, inp.png_crc_error)),
        ("png_crc_error_depth", "folder", one_frame("depth", 2, inp.png_crc_error)),
        (
            "jpeg_truncated_colour",
            "folder_jpg",
            one_frame("color", 1, lambda p: inp.truncate_file(p, 0.5), "jpg"),
        ),
        ("jpeg_corrupt_data_colour", "folder_jpg", one_frame("color", 1, inp.corrupt_jpeg_scan, "jpg")),
        ("pose_overflow", "folder", set_pose(3, np.full((4, 4), 1e308))),
        ("pose_not_numbers", "folder", lambda f: (f / "pose" / "2.txt").write_text("pose? what pose\n")),
    ]:
        add(
            Case(
                name,
                g,
                cli_run(key),
                0,
                mentions=("skip",),
                outputs=RUN_OUTPUTS,
                pipeline=True,
                setup=copy_of(key, then=damage),
            )
        )
    add(
        Case(
            "inspect_png_crc_error_first_colour",
            g,
            ["inspect", F],
            0,
            lines=(0, 1),
            setup=copy_of("folder", then=one_frame("color", 0, inp.png_crc_error)),
        )
    )
    # 7 nonsense accepted
    g = "7 nonsense accepted"
    add(
        Case(
            "projective_pose_one_frame",
            g,
            cli_run(F),
            0,
            mentions=("skip",),
            outputs=RUN_OUTPUTS,
            pipeline=True,
            setup=copy_of("folder", then=lambda f: make_projective(f, 1)),
        )
    )
    add(
        Case(
            "projective_pose_all_frames",
            g,
            cli_run(F),
            2,
            mentions=("pose",),
            setup=copy_of("folder", then=all_projective),
        )
    )
    add(
        Case(
            "scene_all_nan_features",
            g,
            ["query", "nan.s3d", "--query", "chair"],
            2,
            mentions=("feature",),
            setup=lambda d, b: inp.scene_with_nan_features(b["scene"], d / "nan.s3d"),
        )
    )
    add(
        Case(
            "nothing_seen",
            g,
            cli_run("folder_mesh"),
            2,
            mentions=("frame",),
            setup=copy_of("folder_mesh", then=sampled_colour_damaged),
        )
    )
    add(
        Case(
            "all_poses_invalid",
            g,
            cli_run(F),
            2,
            mentions=("pose",),
            setup=copy_of(
                "folder", then=lambda f: [set_pose(i, np.full((4, 4), -np.inf))(f) for i in range(6)]
            ),
        )
    )
    # 8 wrong cause named
    g = "8 wrong cause"
    trunc = copy_of("mcap", then=lambda p: inp.truncate_file(p, 0.5))
    add(Case("mcap_truncated_run", g, cli_run(M), 2, mentions=("damaged",), setup=trunc))
    add(Case("mcap_truncated_inspect", g, ["inspect", M], 2, mentions=("damaged",), setup=trunc))
    add(
        Case(
            "zero_intrinsics",
            g,
            cli_run(F),
            2,
            mentions=("intrinsic",),
            setup=copy_of("folder", then=zero_intrinsics),
        )
    )
    add(
        Case(
            "depth_8bit",
            g,
            cli_run(F),
            2,
            mentions=("16-bit",),
            setup=copy_of("folder", then=inp.depth_to_8bit),
        )
    )
    add(
        Case(
            "missing_depth_dir",
            g,
            cli_run(F),
            2,
            mentions=("depth",),
            setup=copy_of("folder", then=remove_dir("depth")),
        )
    )
    add(
        Case(
            "query_10k_characters",
            g,
            cli_run(F, "--query", "sofa " * 2000),
            2,
            mentions=("query",),
            setup=copy_of("folder"),
        )
    )
    add(
        Case(
            "topic_with_control_bytes",
            g,
            cli_run(M, "--rgb-topic", "/cam\x1b[31mera\x07"),
            2,
            mentions=("topic",),
            setup=copy_of("mcap"),
        )
    )
    # 8b damaged bags and recordings: read what is readable (one warning) or one line
    g = "8 wrong cause"
    bag_cut = copy_of("bag", then=lambda p: inp.truncate_file(p, 0.6))
    add(Case("bag_cut_mid_chunk_inspect", g, ["inspect", "log.bag"], 0, lines=(1,), mentions=("cut off",),
             setup=bag_cut))
    add(Case("bag_cut_mid_chunk_run", g, cli_run("log.bag"), 0, lines=(1, 2), mentions=("damaged",),
             outputs=RUN_OUTPUTS, pipeline=True, setup=bag_cut))
    add(Case("bag_header_only_run", g, cli_run("log.bag"), 2, mentions=("damaged",),
             setup=copy_of("bag", then=lambda p: inp.truncate_file(p, 0.002))))
    add(Case("db3_corrupt_schema_page_inspect", g, ["inspect", "log.db3"], 2, mentions=("sqlite3",),
             setup=copy_of("db3", then=inp.corrupt_middle)))
    add(Case("db3_truncated_run", g, cli_run("log.db3"), 2, mentions=("sqlite3",),
             setup=copy_of("db3", then=lambda p: inp.truncate_file(p, 0.5))))
    add(Case("db3_hot_journal_inspect", g, ["inspect", "log.db3"], 0, lines=(1,), mentions=("not closed",),
             setup=copy_of("db3", then=inp.with_hot_journal)))
    add(Case("rrd_cut_in_data_run", g, cli_run("log.rrd"), 2, mentions=("cut off",),
             setup=copy_of("rrd", then=lambda p: inp.truncate_file(p, 0.3))))
    add(Case("rrd_cut_in_footer_inspect", g, ["inspect", "log.rrd"], 0, lines=(1,), mentions=("footer",),
             setup=copy_of("rrd", then=lambda p: inp.drop_tail(p, 8))))
    add(Case("bag_random_bytes_run", g, cli_run("log.bag"), 2, mentions=("ros 1 bag",),
             setup=a_file("log.bag", np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8).tobytes())))
    # 9 other hostile inputs
    g = "9 other"
    add(Case("input_missing", g, cli_run("no_such_input"), 2, mentions=("no_such_input",)))
    add(Case("empty_mcap_file", g, cli_run(M), 2, setup=a_file(M, b"")))
    add(
        Case(
            "random_bytes_mcap",
            g,
            cli_run(M),
            2,
            setup=a_file(M, np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes()),
        )
    )
    add(Case("empty_folder", g, cli_run("empty"), 2, setup=a_dir("empty")))
    add(
        Case(
            "loader_bogus",
            g,
            cli_run(F, "--loader", "bogus"),
            2,
            mentions=("loader",),
            setup=copy_of("folder"),
        )
    )
    add(Case("synthetic_bogus_kind", g, cli_run("synthetic:castle"), 2, mentions=("castle",)))
    add(Case("synthetic_bad_seed", g, cli_run("synthetic:small?seed=abc"), 2, mentions=("seed",)))
    add(
        Case(
            "query_not_a_zip",
            g,
            ["query", "x.s3d", "--query", "chair"],
            2,
            setup=a_file("x.s3d", "not a zip"),
        )
    )
    add(
        Case(
            "query_truncated_scene",
            g,
            ["query", "scene.s3d", "--query", "chair"],
            2,
            setup=copy_of("scene", then=lambda p: inp.truncate_file(p, 0.5)),
        )
    )
    add(
        Case(
            "intrinsic_garbage",
            g,
            cli_run(F),
            2,
            mentions=("intrinsic",),
            setup=copy_of(
                "folder", then=lambda f: (f / "intrinsic" / "intrinsic_color.txt").write_text("no\n")
            ),
        )
    )
    add(
        Case(
            "inspect_nav_only_log",
            g,
            ["inspect", "nav_only.mcap"],
            0,
            lines=(0,),
            stdout_mentions=("/odom", "/amcl_pose", "runnable"),
            setup=copy_of("nav_mcap"),
        )
    )
    add(
        Case(
            "inspect_nav_only_log_json",
            g,
            ["inspect", "nav_only.mcap", "--json"],
            0,
            lines=(0,),
            stdout_mentions=('"runnable": false',),
            setup=copy_of("nav_mcap"),
        )
    )
    add(
        Case(
            "run_nav_only_log", g, cli_run("nav_only.mcap"), 2, mentions=("image",), setup=copy_of("nav_mcap")
        )
    )
    add(
        Case(
            "quiet_after_subcommand",
            g,
            ["inspect", F, "--quiet"],
            0,
            lines=(0,),
            quiet_first=False,
            setup=copy_of("folder"),
        )
    )
    add(
        Case(
            "debug_after_subcommand",
            g,
            ["inspect", "missing_input", "--debug"],
            2,
            quiet_first=False,
            mentions=("missing_input",),
        )
    )
    add(
        Case(
            "run_quiet_after_subcommand",
            g,
            cli_run(F, "--top", "0", "--quiet"),
            2,
            quiet_first=False,
            mentions=("--top",),
            setup=copy_of("folder"),
        )
    )
    add(
        Case(
            "unknown_flag",
            g,
            cli_run(F, "--frobnicate"),
            2,
            mentions=("frobnicate",),
            setup=copy_of("folder"),
        )
    )
    return c
