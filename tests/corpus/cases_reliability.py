"""Corpus cases of groups 10-17: concurrent index writers, output targets that are no files, signals at
the commit, clean-up of only this tool's files, exit codes of unusable inputs, a failing environment,
library noise and offline models, `view`, `batch`'s signals. Each reproduces a finding of the second
reliability review; the runners that need several processes are in `reliability.py`."""

from __future__ import annotations

import signal

import numpy as np

from corpus import inputs as inp
from corpus import reliability as rel
from corpus.setups import RUN_OUTPUTS, Case, a_dir, a_file, both, cli_run, copy_of, dead_pid

F, M = "folder", "log.mcap"
INDEX_FILES = tuple(
    f"fleet.index/{name}"
    for name in (
        "manifest.json",
        "objects.f16",
        "objects.meta",
        "segments.f16",
        "segments.meta",
        "index.lock",
    )
)
QUERY = ["query", "scene.s3d", "--query", "chair"]
VIEW = ["--headless", "--port", "19871"]


def _users_files_like_partials(d, base) -> None:
    """Files a user (or another program) made whose names look like a killed run's leftovers."""
    dead = dead_pid()
    (d / f".notes.txt.{dead}.tmp").write_text("an editor's backup\n")
    (d / f".q.rrd.{dead}.partial").write_text("someone else's partial download\n")
    (d / f".q.rrd.{dead}.s3drec-0123456789.partial").write_text("a forged mark (wrong tag)\n")


def reliability_cases() -> list[Case]:
    c: list[Case] = []
    add = c.append
    # 10 concurrent writers of one index (review item 1)
    g = "10 concurrent writers"
    for writers in (2, 4):
        add(
            Case(
                f"index_add_{writers}_writers_and_a_search",
                g,
                ["index", "add", "fleet.index", "..."],
                0,
                lines=(0,),
                outputs=INDEX_FILES,
                pipeline=True,
                setup=rel.index_with_scenes(2 * writers),
                runner=rel.concurrent_adds(writers),
            )
        )
    add(
        Case(
            "index_add_while_another_writer_holds_it",
            g,
            ["--quiet", "index", "add", "fleet.index", "new_1.s3d", "--lock-wait", "0"],
            2,
            mentions=("being updated by process",),
            outputs=INDEX_FILES,
            setup=rel.index_with_scenes(2),
            runner=rel.lock_held,
        )
    )
    # 11 outputs that are no regular files, or the input under another name (items 2, 5)
    g = "11 output hazards"
    for name, numbers in (("dev_full", (1, 7)), ("dev_null", (1, 3))):
        add(
            Case(
                f"query_out_char_device_like_{name}",
                g,
                [*QUERY, "--out", "devnode"],
                2,
                mentions=("character device",),
                needs="mknod",
                setup=both(copy_of("scene"), rel.device_node("devnode", *numbers)),
                check=rel.still_special("devnode", "char"),
            )
        )
    add(
        Case(
            "run_scene_out_char_device",
            g,
            cli_run(F, "--scene-out", "devnode"),
            2,
            mentions=("character device",),
            needs="mknod",
            setup=both(copy_of("folder"), rel.device_node("devnode", 1, 3)),
            check=rel.still_special("devnode", "char"),
        )
    )
    add(
        Case(
            "query_out_fifo",
            g,
            [*QUERY, "--out", "pipe.rrd"],
            2,
            mentions=("fifo",),
            setup=both(copy_of("scene"), rel.fifo("pipe.rrd")),
            check=rel.still_special("pipe.rrd", "fifo"),
        )
    )
    add(
        Case(
            "query_out_socket",
            g,
            [*QUERY, "--out", "sock.rrd"],
            2,
            mentions=("socket",),
            setup=both(copy_of("scene"), rel.unix_socket("sock.rrd")),
            check=rel.still_special("sock.rrd", "socket"),
        )
    )
    add(
        Case(
            "query_out_hard_link_of_the_scene",
            g,
            [*QUERY, "--out", "link.rrd"],
            2,
            mentions=("hard link",),
            setup=both(copy_of("scene"), rel.hard_link("scene.s3d", "link.rrd")),
        )
    )
    add(
        Case(
            "run_out_hard_link_of_the_log",
            g,
            cli_run(M, "--out", "link.rrd"),
            2,
            mentions=("hard link",),
            setup=both(copy_of("mcap"), rel.hard_link("log.mcap", "link.rrd")),
        )
    )
    add(
        Case(
            "run_out_hard_link_of_a_file_in_the_input_folder",
            g,
            cli_run(F, "--out", "pose0.rrd"),
            2,
            mentions=("hard link",),
            setup=both(copy_of("folder"), rel.hard_link("folder/pose/0.txt", "pose0.rrd")),
        )
    )
    add(
        Case(
            "run_scene_out_new_name_inside_the_input_folder",
            g,
            cli_run(F, "--scene-out", "folder/new.s3d"),
            2,
            mentions=("inside the input folder",),
            setup=copy_of("folder"),
        )
    )
    add(
        Case(
            "run_out_new_name_in_an_input_subfolder",
            g,
            cli_run(F, "--out", "folder/color/run.rrd"),
            2,
            mentions=("inside the input folder",),
            setup=copy_of("folder"),
        )
    )
    # 12 a signal at a known point of a run (item 3): before the commit nothing, after it everything
    g = "12 signals at commit"
    for point, sig, code, words, replaced in (
        ("commit", signal.SIGTERM, 0, ("finished",), True),
        ("commit", signal.SIGINT, 0, ("finished",), True),
        ("after-commit", signal.SIGTERM, 0, ("finished",), True),
        ("after-commit", signal.SIGINT, 0, ("finished",), True),
        ("before-commit", signal.SIGTERM, 143, ("terminated",), False),
        ("before-commit", signal.SIGINT, 130, ("interrupted",), False),
        ("pipeline", signal.SIGTERM, 143, ("terminated",), False),
    ):
        add(
            Case(
                f"{signal.Signals(sig).name.lower()}_at_{point.replace('-', '_')}",
                g,
                cli_run(F),
                code,
                mentions=words,
                outputs=RUN_OUTPUTS,
                pipeline=True,
                setup=both(copy_of("folder"), rel.old_run_outputs),
                runner=rel.signal_at(point, sig, replaced),
            )
        )
    # 13 clean-up removes only this tool's own leftovers (item 4)
    g = "13 stale clean-up"
    add(
        Case(
            "users_files_named_like_partials_are_kept",
            g,
            [*QUERY, "--out", "q.rrd"],
            0,
            lines=(0,),
            outputs=("q.rrd",),
            setup=both(copy_of("scene"), _users_files_like_partials),
        )
    )
    # 14 bad input or usage: exit 2 and one line, or a counted skip (item 6)
    g = "14 exit codes"
    add(
        Case(
            "all_frames_1x1_pixels",
            g,
            cli_run(F),
            2,
            mentions=("pixels",),
            setup=copy_of("folder", then=rel.tiny_frames),
        )
    )
    add(
        Case(
            "camera_json_width_height_zero",
            g,
            cli_run("redwood"),
            2,
            mentions=("width",),
            setup=lambda d, b: inp.write_redwood(b["folder"], d / "redwood", (0, 0)),
        )
    )
    add(Case("opt_fps_zero", g, cli_run(F, "--opt", "fps=0"), 2, mentions=("fps",), setup=copy_of("folder")))
    add(
        Case(
            "depth_png_header_claims_100000px",
            g,
            cli_run(F),
            0,
            mentions=("skip",),
            outputs=RUN_OUTPUTS,
            pipeline=True,
            setup=copy_of("folder", then=lambda f: rel.huge_png_header(f / "depth" / "2.png")),
        )
    )
    for name, key, target in (
        ("unreadable_trajectory_file", "redwood", "redwood/trajectory.log"),
        ("unreadable_input_folder", "folder", "folder"),
        ("unreadable_colour_folder", "folder", "folder/color"),
    ):
        add(
            Case(
                name,
                g,
                cli_run(key),
                2,
                mentions=("permission",),
                unprivileged=True,
                setup=both(copy_of(key), rel.unreadable(target)),
            )
        )
    add(
        Case(
            "unreadable_single_colour_png",
            g,
            cli_run(F),
            0,
            mentions=("skip",),
            outputs=RUN_OUTPUTS,
            unprivileged=True,
            pipeline=True,
            setup=both(copy_of("folder"), rel.unreadable("folder/color/2.png")),
        )
    )
    for name, mode in (("unwritable", 0o555), ("unsearchable", 0o000)):
        add(
            Case(
                f"out_in_an_{name}_folder",
                g,
                [*QUERY, "--out", "locked/q.rrd"],
                2,
                mentions=("--out",),
                unprivileged=True,
                setup=both(copy_of("scene"), a_dir("locked"), rel.unreadable("locked", mode)),
            )
        )
    for table, query in (("objects", "chair"), ("segments", "seat of the armchair")):
        add(
            Case(
                f"search_garbage_{table}_meta",
                g,
                ["search", "fleet.index", "--query", query, "--level", table.rstrip("s")],
                2,
                mentions=("damaged",),
                setup=both(rel.index_with_scenes(0), rel.garbage_meta(table)),
            )
        )
    batch = ["batch", F, "--no-ray"]
    add(
        Case(
            "batch_out_dir_is_a_file",
            g,
            [*batch, "--out-dir", "afile"],
            2,
            mentions=("--out-dir",),
            setup=both(copy_of("folder"), a_file("afile", "x")),
        )
    )
    add(
        Case(
            "batch_out_dir_inside_the_input",
            g,
            [*batch, "--out-dir", "folder/scenes"],
            2,
            mentions=("inside the input folder",),
            setup=copy_of("folder"),
        )
    )
    for value in ("-1", "nan", "inf"):
        add(
            Case(
                f"batch_worker_memory_{value.lstrip('-')}{'_negative' if value.startswith('-') else ''}",
                g,
                [*batch, "--out-dir", "out", "--worker-memory", value],
                2,
                mentions=("--worker-memory",),
                setup=copy_of("folder"),
            )
        )
    # 15 the environment fails: one line, exit 3, nothing replaced, no partial (item 7)
    g = "15 environment"
    add(
        Case(
            "query_out_on_a_full_disk",
            g,
            [*QUERY, "--out", "full/old.rrd"],
            3,
            mentions=("no space",),
            needs="mount",
            setup=copy_of("scene"),
            runner=rel.full_disk(256),
        )
    )
    add(
        Case(
            "run_scene_out_on_a_full_disk",
            g,
            cli_run(F, "--out", "", "--scene-out", "full/old.s3d"),
            3,
            mentions=("no space",),
            needs="mount",
            pipeline=True,
            setup=copy_of("folder"),
            runner=rel.full_disk(64),
        )
    )
    for name, how in (("dev_full", "full"), ("closed", "closed")):
        add(
            Case(
                f"query_stdout_{name}",
                g,
                [*QUERY, "--out", "q.rrd"],
                3,
                mentions=("standard output",),
                stdout=how,
                setup=copy_of("scene"),
            )
        )
    add(
        Case(
            "search_stdout_closed",
            g,
            ["search", "fleet.index", "--query", "chair"],
            3,
            mentions=("standard output",),
            stdout="closed",
            setup=rel.index_with_scenes(0),
        )
    )
    add(
        Case(
            "inspect_stdout_dev_full",
            g,
            ["inspect", F],
            3,
            mentions=("standard output",),
            stdout="full",
            setup=copy_of("folder"),
        )
    )
    # 16 one line (library noise), offline models, `view` (item 8)
    g = "16 noise, offline, view"
    add(
        Case(
            "garbage_ros2_image_schema",
            g,
            cli_run(M),
            2,
            mentions=("damaged",),
            setup=lambda d, b: rel.garbage_image_schema(b["mcap"], d / M),
        )
    )
    add(
        Case(
            "siglip_without_local_weights_stays_offline",
            g,
            cli_run(F, "--encoder", "siglip"),
            2,
            mentions=("huggingface-cli download",),
            offline=True,
            setup=copy_of("folder"),
        )
    )
    add(Case("view_zero_byte_rrd", g, ["view", "empty.rrd", "--frame", "1", *VIEW], 2,
             mentions=("recording",), setup=a_file("empty.rrd", b"")))
    garbage = np.random.default_rng(3).integers(0, 256, 5000, np.uint8).tobytes()
    add(Case("view_garbage_rrd", g, ["view", "garbage.rrd", "--frame", "1", *VIEW], 2,
             mentions=("recording",), setup=a_file("garbage.rrd", garbage)))
    add(Case("view_frame_beyond_the_recording", g, ["view", "run.rrd", "--frame", "1000000000", *VIEW], 2,
             mentions=("outside",), setup=copy_of("run_rrd")))
    # 17 batch without Ray, stopped (item 9)
    g = "17 batch signals"
    for sig, code, words in ((signal.SIGTERM, 143, ("terminated",)), (signal.SIGINT, 130, ("interrupted",))):
        add(
            Case(
                f"batch_no_ray_{signal.Signals(sig).name.lower()}",
                g,
                ["batch", F, "--out-dir", "scenes", "--no-ray", "--encoder", "demo"],
                code,
                mentions=words,
                keeps=("scenes/batch_summary.json",),
                pipeline=True,
                setup=copy_of("folder"),
                runner=rel.signal_at("batch-recording", sig),
            )
        )
    return c
