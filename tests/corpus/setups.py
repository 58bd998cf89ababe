"""The pieces corpus cases are made of: the `Case` record and small setup builders (copy a base input,
damage one file, write a file, make a folder)."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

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
    outputs: tuple[str, ...] = ()  # files the command may create (or change) when it succeeds
    keeps: tuple[str, ...] = ()  # files a stopped or failed command may still leave (its report)
    removes: tuple[str, ...] = ()  # pre-existing files the command may remove
    stdout_mentions: tuple[str, ...] = ()
    quiet_first: bool = True  # prepend the global --quiet
    pipeline: bool = False  # runs the whole method (seconds, not milliseconds)
    setup: Callable[[Path, dict], None] | None = field(default=None, repr=False)
    # --- cases that need more than one in-process call (see harness.py)
    process: bool = False  # run `python -m search3d_rec.cli` as a child process
    stdout: str = "pipe"  # child's standard output: "pipe", "closed" (reader gone) or "full" (/dev/full)
    unprivileged: bool = False  # child without the rights that override file permissions (root: no DAC caps)
    env: dict = field(default_factory=dict)  # extra environment of a child
    offline: bool = False  # any network connection attempted (in process) is a problem
    needs: str = ""  # "mknod", "mount" or "viewer": skipped where the machine cannot provide it
    runner: Callable | None = field(default=None, repr=False)  # (case, folder) -> Outcome, replaces the call
    check: Callable | None = field(default=None, repr=False)  # (folder, outcome) -> extra problems


def cli_run(inp_name: str, *extra: str) -> list[str]:
    return ["run", inp_name, "--encoder", "demo", "--out", "run.rrd", "--scene-out", "scene.s3d", *extra]


def copy_of(key: str, as_name: str | None = None, then: Callable[[Path], None] | None = None):
    def setup(d: Path, base: dict) -> None:
        target = inp.copy_input(base[key], d / (as_name or base[key].name))
        if then is not None:
            then(target)

    return setup


def both(*setups):
    def setup(d: Path, base: dict) -> None:
        for s in setups:
            s(d, base)

    return setup


def a_file(name: str, data: bytes | str):
    def setup(d: Path, base: dict) -> None:
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_bytes(data.encode() if isinstance(data, str) else data)

    return setup


def a_dir(name: str):
    return lambda d, base: (d / name).mkdir(parents=True, exist_ok=True)


def old_scene():
    """A pre-existing scene.s3d that a failing run must leave untouched."""
    return copy_of("scene")


def mask_file(name: str, writer: Callable[[Path], None]):
    def setup(d: Path, base: dict) -> None:
        writer(d / name)

    return setup


def log_with(edit, compressed: bool = False, name: str = "log.mcap"):
    return lambda d, base: inp.damaged_log(d / name, edit, compressed=compressed)


def dead_pid() -> int:
    for pid in range(32000, 2, -1):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            continue
    raise RuntimeError("no free process id found")


def one_frame(sub: str, index: int, fn: Callable[[Path], None], ext: str = "png"):
    return lambda folder: fn(folder / sub / f"{index}.{ext}")


def sampled_colour_damaged(folder: Path) -> None:
    """The colour images of the frames `run` samples for features (every 5th: 0 and 5) are unreadable."""
    for i in (0, 5):
        inp.png_crc_error(folder / "color" / f"{i}.png")


def set_pose(index: int, M):
    return lambda folder: inp.write_matrix(folder / "pose" / f"{index}.txt", np.asarray(M, dtype=float))


def make_projective(folder: Path, index: int) -> None:
    M = np.loadtxt(folder / "pose" / f"{index}.txt")
    M[3] = (0.0, 0.0, 0.5, 1.0)
    inp.write_matrix(folder / "pose" / f"{index}.txt", M)


def all_projective(folder: Path) -> None:
    for i in range(6):
        make_projective(folder, i)


def zero_intrinsics(folder: Path) -> None:
    for name in ("intrinsic_color.txt", "intrinsic_depth.txt"):
        inp.write_matrix(folder / "intrinsic" / name, np.zeros((4, 4)))


def remove_dir(rel: str):
    def apply(folder: Path) -> None:
        import shutil

        shutil.rmtree(folder / rel)

    return apply
