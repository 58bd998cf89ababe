"""The "rosbag2" (sqlite3) and "rosbag1" loaders: detection by content, the cached index, `open_*`."""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from loaders.robotlog.index import LogIndex
from loaders.robotlog.reader import check_options, open_log
from loaders.rosbag.source import ROS1_MAGIC, SQLITE_MAGIC, has_magic, index_ros1, index_sqlite, sqlite_files
from loaders.spec import LoaderSpec
from search3d_rec.errors import InputError
from search3d_rec.scan import Scan


def _sqlite_bag(path: Path) -> bool:
    """A sqlite database with rosbag2's `messages` and `topics` tables (named in its schema page)."""
    if not has_magic(path, SQLITE_MAGIC):
        return False
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    return b"messages" in head and b"topics" in head


def detect_rosbag2(path: str) -> bool:
    p = Path(path)
    if p.is_dir():
        meta = p / "metadata.yaml"
        if meta.is_file() and "sqlite3" in meta.read_text(errors="replace"):
            return True
        return any(p.glob("*.db3"))
    return p.suffix.lower() == ".db3" or _sqlite_bag(p)


def detect_rosbag1(path: str) -> bool:
    p = Path(path)
    return p.is_file() and (p.suffix.lower() == ".bag" or has_magic(p, ROS1_MAGIC))


def _stat_key(files: list[Path]) -> tuple[tuple[str, int, int], ...]:
    return tuple((str(f.resolve()), f.stat().st_size, f.stat().st_mtime_ns) for f in files)


def index_for_rosbag2(path: str | os.PathLike) -> LogIndex:
    """The index of a .db3 or rosbag2 sqlite3 folder (one pass, reused while the files are unchanged)."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{path} does not exist; pass a .db3 file or a rosbag2 folder")
    files = sqlite_files(p)
    if not files:
        raise InputError(f"{path} holds no sqlite3 (.db3) storage files; expected a rosbag2 folder or a .db3")
    for f in files:
        if not has_magic(f, SQLITE_MAGIC):
            raise InputError(
                f"{f.name} is not a sqlite3 database (no 'SQLite format 3' header); expected a rosbag2 .db3"
            )
    return _cached(_stat_key(files), "rosbag2")


def index_for_rosbag1(path: str | os.PathLike) -> LogIndex:
    """The index of a ROS 1 .bag (one pass, reused while the file is unchanged)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{path} does not exist; pass a ROS 1 .bag file")
    if not has_magic(p, ROS1_MAGIC):
        raise InputError(
            f"{p.name} is not a ROS 1 bag (no '#ROSBAG V2.0' line at its start); expected a .bag recorded by "
            "rosbag or the RealSense Viewer"
        )
    return _cached(_stat_key([p]), "rosbag1")


@lru_cache(maxsize=4)
def _cached(files: tuple[tuple[str, int, int], ...], container: str) -> LogIndex:
    paths = [Path(f) for f, _, _ in files]
    return index_ros1(paths[0]) if container == "rosbag1" else index_sqlite(paths)


def open_rosbag2(path: str, **options) -> Scan:
    """Open a rosbag2 sqlite3 recording (.db3 or folder) as a Scan; the options of the mcap loader."""
    check_options("rosbag2", options)
    return open_log(index_for_rosbag2(path), path, options, "rosbag2")


def open_rosbag1(path: str, **options) -> Scan:
    """Open a ROS 1 bag (RealSense recordings included) as a Scan; the options of the mcap loader."""
    check_options("rosbag1", options)
    return open_log(index_for_rosbag1(path), path, options, "rosbag1")


LOADERS = (
    LoaderSpec(
        "rosbag2",
        detect_rosbag2,
        open_rosbag2,
        "a ROS 2 bag with sqlite3 storage: a .db3 file or a rosbag2 folder (metadata.yaml + *.db3)",
        10,
    ),
    LoaderSpec("rosbag1", detect_rosbag1, open_rosbag1, "a ROS 1 .bag (rosbag, RealSense Viewer)", 10),
)
