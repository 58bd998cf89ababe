"""`search3d-rec batch`: many recordings → one scene file each, in parallel on Ray.

    search3d-rec batch logs/*.mcap scans/* --out-dir scenes/ [--workers N] [--ray ADDRESS|auto] [--record]

Default: a local Ray started for the batch and stopped after it (127.0.0.1, no dashboard), one worker per
core. `--ray auto` or `--ray ray://host:port` uses an existing cluster (inputs and --out-dir must then be
on storage every node sees). `--no-ray` (with `--workers 1`) runs in this process, for debugging.

A recording whose scene file already carries the same input fingerprint (input size + mtime, pipeline
settings, encoder) is skipped; `--force` redoes it. Exit code: 0 all done, 2 some input bad, 1 an
internal error or a recording stopped above --worker-memory (a resource failure, not bad input: it may
succeed with more memory). Ctrl-C (SIGTERM) stops the workers with exit 130 (143); finished outputs stay, no partial file is left.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import math
import os
import sys
import time

from search3d_rec.cli.batch_worker import Job, Worker, expand_inputs, input_fingerprint, is_done, output_name
from search3d_rec.cli.common import add_method_options, loader_options, pipeline_config
from search3d_rec.errors import InputError
from search3d_rec.interrupts import Terminated
from search3d_rec.outputs import printable


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("batch", help="process many recordings in parallel (Ray) into scene files")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="paths or globs of anything `run` accepts")
    p.add_argument("--out-dir", default="scenes", help="folder for <name>.s3d (+ .rrd)")
    p.add_argument("--workers", type=int, default=None, help="parallel workers (default: one per CPU core)")
    p.add_argument(
        "--ray", default=None, metavar="ADDRESS", help="existing Ray cluster: auto or ray://host:port"
    )
    p.add_argument("--no-ray", action="store_true", help="run in this process, one recording after another")
    p.add_argument("--query", action="append", default=[], help="a text query answered per recording")
    p.add_argument("--record", action="store_true", help="also write <name>.rrd")
    p.add_argument("--force", action="store_true", help="redo recordings whose outputs are up to date")
    p.add_argument(
        "--worker-memory",
        type=float,
        default=6.0,
        metavar="GB",
        help="memory bound per worker (0: none): Ray schedules by it and a recording above it is stopped",
    )
    add_method_options(p)
    p.add_argument("--loader", help="force a loader by name")
    p.add_argument("--opt", action="append", metavar="KEY=VALUE", help="loader option (repeatable)")
    p.add_argument("--poses", choices=["input", "kiss-icp"], default="input")


def _config(args: argparse.Namespace) -> dict:
    import dataclasses

    if (args.frame_step is not None and args.frame_step < 1) or (
        args.max_frames is not None and args.max_frames < 1
    ):
        raise InputError("--frame-step and --max-frames must be at least 1")
    return dataclasses.asdict(pipeline_config(args))


def plan(args: argparse.Namespace, config: dict, encoder_name: str) -> tuple[list[Job], list[dict]]:
    """The jobs to run and the result rows already known (skipped, or globs that matched nothing)."""
    inputs, missing = expand_inputs(args.inputs)
    out_dir = os.path.abspath(args.out_dir)
    options = loader_options(args)
    from search3d_rec.pipeline import PipelineConfig, method_settings

    settings = {
        "config": method_settings(PipelineConfig(**config)),
        "encoder": encoder_name,
        "loader": args.loader,
        "options": options,
        "poses": args.poses,
    }
    taken: set[str] = set()
    jobs, rows = [], []
    for pattern in missing:
        rows.append(
            {
                "name": pattern,
                "input": pattern,
                "status": "bad input",
                "message": f"{pattern}: no such file, folder or matching glob",
            }
        )
    for source in inputs:
        job = Job(
            source,
            output_name(source, taken),
            out_dir,
            input_fingerprint(source, settings),
            args.record,
            args.loader,
            options,
            args.poses,
        )
        if not args.force and is_done(job):
            rows.append(
                {
                    "name": job.name,
                    "input": source,
                    "scene": job.scene_path,
                    "status": "skipped",
                    "message": "up to date (same input fingerprint); --force redoes it",
                }
            )
        else:
            jobs.append(job)
    return jobs, rows


def run(args: argparse.Namespace) -> int:
    from search3d_rec.cli.batch_runner import run_in_process, run_on_ray
    from search3d_rec.cli.batch_summary import FAILED, exit_code, print_summary, write_summary

    if args.workers is not None and args.workers < 1:
        raise InputError("--workers must be at least 1")
    if args.no_ray and (args.workers or 1) != 1:
        raise InputError("--no-ray runs in this process: use it with --workers 1 (or leave --workers out)")
    if args.no_ray and args.ray:
        raise InputError("--no-ray and --ray exclude each other")
    if not math.isfinite(args.worker_memory) or args.worker_memory < 0:
        raise InputError(
            f"--worker-memory must be a number of GB >= 0 (0: no bound), got {args.worker_memory:g}"
        )
    _check_out_dir(args.out_dir, args.inputs)
    os.makedirs(args.out_dir, exist_ok=True)
    config = _config(args)
    from search3d_rec.pipeline import PipelineConfig, prepare_encoder

    encoder = prepare_encoder(
        PipelineConfig(**config), args.query
    )  # fail fast; its name is in the fingerprint
    config["encoder"] = encoder.name  # workers load exactly this encoder ("auto" resolved once)
    jobs, rows = plan(args, config, encoder.name)
    started = time.perf_counter()
    interrupted = False
    try:
        if args.no_ray:
            worker = _reuse(encoder, config, args.query, args.worker_memory)
            rows += run_in_process(jobs, worker, quiet=args.quiet)
        else:
            del encoder  # the workers load their own
            rows += run_on_ray(
                jobs,
                config,
                args.query,
                workers=args.workers,
                address=args.ray,
                memory_gb=args.worker_memory,
                quiet=args.quiet,
            )
    except KeyboardInterrupt as stop:
        interrupted = 143 if isinstance(stop, Terminated) else 130
        rows += list(stop.args[0]) if stop.args and isinstance(stop.args[0], list) else []
    finally:
        _remove_partials(args.out_dir, jobs)
    wall = time.perf_counter() - started
    write_summary(os.path.join(args.out_dir, "batch_summary.json"), rows, wall)
    if not args.quiet:
        print_summary(rows, wall)
    if interrupted:
        how = "terminated (SIGTERM)" if interrupted == 143 else "interrupted"
        print(f"search3d-rec: {how}; finished recordings are kept, rerun to do the rest", file=sys.stderr)
        return interrupted
    for row in rows:
        if row["status"] in FAILED:
            print(
                f"search3d-rec: {row['status']}: {row.get('input', row['name'])}: {row['message']}",
                file=sys.stderr,
            )
    return exit_code(rows)


def _reuse(encoder, config: dict, queries: list[str], memory_gb: float) -> Worker:
    """An in-process worker around the encoder already loaded (no second load); a recording above
    `memory_gb` is stopped at its next pipeline event (exiting would end the whole batch)."""
    return Worker(config, queries, memory_gb * 1024 or None, exit_on_limit=False, encoder=encoder)


def _check_out_dir(out_dir: str, inputs: list[str]) -> None:
    """--out-dir is a folder (or a new name) outside every input folder."""
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError(f"--out-dir {printable(out_dir, 120)} exists and is not a folder; choose a folder")
    real = os.path.realpath(out_dir)
    for given in inputs:
        if os.path.isdir(given):
            folder = os.path.realpath(given)
            if real == folder or real.startswith(folder.rstrip(os.sep) + os.sep):
                raise InputError(
                    f"--out-dir {printable(out_dir, 120)} is inside the input folder {printable(given, 120)}; "
                    "outputs are never written into an input, choose a folder outside it"
                )


def _remove_partials(out_dir: str, jobs: list[Job]) -> None:
    """Temporary files of recordings that were cut off (a stopped worker cannot clean up after itself):
    only names this tool made (`parse_temp_name`) whose writer is gone or is this process."""
    from search3d_rec.atomic import parse_temp_name
    from search3d_rec.outputs import pid_alive

    targets = {f"{job.name}.{ext}" for job in jobs for ext in ("s3d", "rrd")}
    try:
        entries = os.listdir(out_dir)
    except OSError:
        return
    for entry in entries:
        parsed = parse_temp_name(entry)
        stale = parsed is not None and parsed[0] in targets
        if stale and (parsed[1] == os.getpid() or not pid_alive(parsed[1])):
            with contextlib.suppress(OSError):
                os.unlink(os.path.join(out_dir, entry))
    for job in jobs:
        for path in glob.glob(os.path.join(glob.escape(out_dir), f".{glob.escape(job.name)}.over-memory*")):
            with contextlib.suppress(OSError):
                os.unlink(path)
