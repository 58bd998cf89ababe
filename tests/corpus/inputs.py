"""Builders of the clean inputs the bad-input corpus starts from, and of the damage done to them.

Everything is generated (no binary files in the repository): a tiny procedural room exported as a scan
folder (PNG and JPEG colour, with and without a mesh), the same room as ROS 2 MCAP logs (raw and JPEG
colour), a scene file built from the folder, and a ROS 2 log with navigation topics only. Damage helpers
edit one message of a log or one file of a folder so that a single, named thing is wrong.
"""

from __future__ import annotations

import contextlib
import io
import shutil
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

ROOM = "synthetic:small?seed=1&frames=6&width=64&height=48&objects=2"
COLOR_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
# Files of the exported scan folder (`build_base`) that the fuzzers damage: images, poses, intrinsics, info.
FOLDER_FILES = [
    "color/0.png",
    "color/3.png",
    "depth/0.png",
    "depth/4.png",
    "pose/0.txt",
    "pose/2.txt",
    "intrinsic/intrinsic_depth.txt",
    "intrinsic/intrinsic_color.txt",
    "scan_info.json",
]

MessageEdit = Callable[[str, int, dict], dict | None]  # (topic, n-th message on it, message) → message


def _exporters():
    """The scan-folder and MCAP writers (imported late: they pull in OpenCV and mcap)."""
    from loaders.export.mcap import export_mcap
    from loaders.export.scan_folder import export_scan_folder

    return export_scan_folder, export_mcap


@contextlib.contextmanager
def edited_messages(edit: MessageEdit) -> Iterator[None]:
    """While active, every message the ROS 2 exporter writes passes through `edit` (None drops it)."""
    from loaders.export import ros2_messages

    original = ros2_messages.Ros2LogWriter.write
    seen: dict[str, int] = {}

    def write(self, topic: str, datatype: str, message: dict, log_time: int) -> None:
        n = seen.get(topic, 0)
        seen[topic] = n + 1
        message = edit(topic, n, message)
        if message is not None:
            original(self, topic, datatype, message, log_time)

    ros2_messages.Ros2LogWriter.write = write
    try:
        yield
    finally:
        ros2_messages.Ros2LogWriter.write = original


def build_base(root: Path) -> dict[str, Path]:
    """The clean inputs every case copies from, written once under `root`."""
    export_scan_folder, export_mcap = _exporters()
    root.mkdir(parents=True, exist_ok=True)
    base = {
        "folder": root / "folder",
        "folder_jpg": root / "folder_jpg",
        "folder_mesh": root / "folder_mesh",
        "mcap": root / "log.mcap",
        "mcap_jpeg": root / "log_jpeg.mcap",
        "nav_mcap": root / "nav_only.mcap",
        "bag": root / "log.bag",
        "db3": root / "log.db3",
        "rrd": root / "log.rrd",
        "scene": root / "scene.s3d",
        "sens": root / "capture.sens",
        "r3d": root / "capture.r3d",
        "run_rrd": root / "run.rrd",
        "redwood": root / "redwood",
    }
    done = root / ".complete"  # an earlier run under the same root made them all: reuse them
    if done.is_file():
        return base
    for leftover in root.iterdir():
        shutil.rmtree(leftover) if leftover.is_dir() else leftover.unlink()
    scan = room()
    export_scan_folder(scan, base["folder"], include_mesh=False, color_format="png")
    export_scan_folder(scan, base["folder_jpg"], include_mesh=False, color_format="jpg", jpeg_quality=90)
    export_scan_folder(scan, base["folder_mesh"], include_mesh=True, color_format="png")
    export_mcap(scan, base["mcap"])
    export_mcap(scan, base["mcap_jpeg"], compressed=True)
    from loaders.export.rosbag import export_rosbag
    from loaders.export.rrd import export_rrd

    export_rosbag(scan, base["bag"])
    export_rosbag(scan, base["db3"])
    export_rrd(scan, base["rrd"], timelines=("frame",))
    write_nav_only_log(base["nav_mcap"])
    write_captures(scan, base)
    write_redwood(base["folder"], base["redwood"])
    build_scene(base["folder"], base["scene"], base["run_rrd"])
    done.write_text("")
    return base


def write_captures(scan, base: dict[str, Path]) -> None:
    """The base room as a ScanNet .sens and a Record3D .r3d (no mesh beside them: TSDF fusion)."""
    from loaders.export.captures import Z_UP_TO_Y_UP, export_r3d, export_sens

    export_sens(scan, base["sens"], include_mesh=False)
    export_r3d(scan, base["r3d"], world=Z_UP_TO_Y_UP)


def build_scene(folder: Path, out: Path, rrd: Path | None = None) -> None:
    """A real scene file (and its recording) from the folder, with the demo encoder."""
    from search3d_rec.cli import main

    argv = ["--quiet", "run", str(folder), "--encoder", "demo", "--out", str(rrd or ""), "--scene-out", str(out)]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = main(argv)
    if code != 0 or not out.is_file():
        raise RuntimeError(f"could not build the base scene file (exit {code})")


def write_redwood(folder: Path, out: Path, size: tuple[int, int] | None = None) -> None:
    """The scan folder as a Redwood/Open3D folder: color/ depth/ trajectory.log and an Open3D camera JSON
    (`size` overrides the width and height the JSON claims)."""
    import json

    (out / "color").mkdir(parents=True)
    (out / "depth").mkdir()
    blocks = []
    ids = sorted(int(p.stem) for p in (folder / "pose").glob("*.txt"))
    for i in ids:
        shutil.copyfile(folder / "color" / f"{i}.png", out / "color" / f"{i}.png")
        shutil.copyfile(folder / "depth" / f"{i}.png", out / "depth" / f"{i}.png")
        T = np.loadtxt(folder / "pose" / f"{i}.txt")
        blocks.append(f"{i} {i} {len(ids)}\n" + "\n".join(" ".join(repr(float(v)) for v in row) for row in T))
    (out / "trajectory.log").write_text("\n".join(blocks) + "\n")
    K = np.loadtxt(folder / "intrinsic" / "intrinsic_depth.txt")[:3, :3]
    import cv2

    h, w = cv2.imread(str(folder / "depth" / f"{ids[0]}.png"), cv2.IMREAD_UNCHANGED).shape[:2]
    width, height = size or (w, h)
    camera = {"width": width, "height": height, "intrinsic_matrix": K.T.reshape(-1).tolist()}
    (out / "camera.json").write_text(json.dumps(camera))


_ROOMS: dict[str, object] = {}


def room():
    """The base room's Scan (built once: rendering takes seconds)."""
    if ROOM not in _ROOMS:
        from loaders import open_scan

        _ROOMS[ROOM] = open_scan(ROOM)
    return _ROOMS[ROOM]


def damaged_log(out: Path, edit: MessageEdit, compressed: bool = False) -> None:
    """The base room as an MCAP log with `edit` applied to its messages."""
    _, export_mcap = _exporters()
    with edited_messages(edit):
        export_mcap(room(), out, compressed=compressed)


def write_nav_only_log(out: Path) -> None:
    """A ROS 2 log as a mobile robot without cameras writes it: /odom, /tf, /tf_static, /amcl_pose."""
    from mcap_ros2.writer import Writer

    from loaders.export.ros2_messages import _BLOCKS, _SEP, msgdef, ros_header, ros_tf, ros_transform

    amcl_deps = [
        "std_msgs/Header",
        "geometry_msgs/PoseWithCovariance",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
        "builtin_interfaces/Time",
    ]
    amcl_def = (
        "\n".join(
            ["std_msgs/Header header\ngeometry_msgs/PoseWithCovariance pose"]
            + [f"{_SEP}\nMSG: {d}\n{_BLOCKS[d]}" for d in amcl_deps]
        )
        + "\n"
    )
    t0 = 1_700_000_000 * 1_000_000_000
    with open(out, "wb") as f:
        writer = Writer(f)
        odom = writer.register_msgdef("nav_msgs/msg/Odometry", msgdef("nav_msgs/msg/Odometry"))
        tf = writer.register_msgdef("tf2_msgs/msg/TFMessage", msgdef("tf2_msgs/msg/TFMessage"))
        amcl = writer.register_msgdef("geometry_msgs/msg/PoseWithCovarianceStamped", amcl_def)
        static = ros_tf([ros_transform(t0, "base_link", "laser", np.eye(4))])
        writer.write_message("/tf_static", tf, static, log_time=t0, publish_time=t0)
        for i in range(20):
            t = t0 + i * 50_000_000
            T = np.eye(4)
            T[0, 3] = 0.05 * i
            pose = {
                "pose": {
                    "position": {"x": 0.05 * i, "y": 0.0, "z": 0.0},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                },
                "covariance": [0.0] * 36,
            }
            twist = {
                "twist": {
                    "linear": {"x": 1.0, "y": 0.0, "z": 0.0},
                    "angular": {"x": 0.0, "y": 0.0, "z": 0.0},
                },
                "covariance": [0.0] * 36,
            }
            writer.write_message(
                "/odom",
                odom,
                {
                    "header": ros_header(t, "odom"),
                    "child_frame_id": "base_link",
                    "pose": pose,
                    "twist": twist,
                },
                log_time=t,
                publish_time=t,
            )
            writer.write_message(
                "/tf", tf, ros_tf([ros_transform(t, "odom", "base_link", T)]), log_time=t, publish_time=t
            )
            if i % 5 == 0:
                writer.write_message(
                    "/amcl_pose",
                    amcl,
                    {"header": ros_header(t, "map"), "pose": pose},
                    log_time=t,
                    publish_time=t,
                )
        writer.finish()


# ---------------------------------------------------------------------------------------------- damage


def r3d_without(path: Path, member: str, replacement: bytes | None = None) -> None:
    """Rewrite an .r3d zip without one member (or with other bytes in it)."""
    with zipfile.ZipFile(path) as z:
        items = [(info, z.read(info.filename)) for info in z.infolist()]
    with zipfile.ZipFile(path, "w") as z:
        for info, data in items:
            if info.filename == member:
                if replacement is None:
                    continue
                data = replacement
            z.writestr(info, data)


def copy_input(src: Path, dst: Path) -> Path:
    """A private copy of a base input for one case."""
    if src.is_dir():
        shutil.copytree(src, dst)
    else:
        shutil.copyfile(src, dst)
    return dst


def png_crc_error(path: Path) -> None:
    """Flip one byte inside the first IDAT chunk's data (libpng: "IDAT: CRC error")."""
    data = bytearray(path.read_bytes())
    at = data.index(b"IDAT") + 4 + 2
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))


def corrupt_middle(path: Path, size: int = 8192) -> None:
    """Overwrite `size` bytes in the middle of a file with seeded noise (a damaged disk page)."""
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid : mid + size] = np.random.default_rng(0).integers(0, 256, size, dtype=np.uint8).tobytes()
    path.write_bytes(bytes(data))


def with_hot_journal(path: Path) -> None:
    """The database as a writer left it when it was killed mid-transaction: a hot -journal beside it."""
    import shutil
    import sqlite3

    work = path.with_name(path.name + ".live")
    shutil.copy(path, work)
    con = sqlite3.connect(work, isolation_level=None)
    try:
        con.execute("PRAGMA cache_size=1")
        con.execute("BEGIN EXCLUSIVE")
        con.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (1, 5, x'00')")
        shutil.copy(work.with_name(work.name + "-journal"), path.with_name(path.name + "-journal"))
    finally:
        con.execute("ROLLBACK")
        con.close()
        work.unlink(missing_ok=True)
        work.with_name(work.name + "-journal").unlink(missing_ok=True)


def truncate_file(path: Path, fraction: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: max(1, int(len(data) * fraction))])


def drop_tail(path: Path, count: int) -> None:
    """Cut the last `count` bytes (an .rrd's end-of-stream footer is the last few bytes: the messages
    before it stay whole, whatever the recording's size)."""
    data = path.read_bytes()
    path.write_bytes(data[: max(1, len(data) - count)])


def corrupt_jpeg_scan(path: Path) -> None:
    """Overwrite bytes in the entropy-coded data after the start-of-scan marker ("Corrupt JPEG data")."""
    data = bytearray(path.read_bytes())
    sos = data.index(b"\xff\xda")
    for k in range(sos + 20, min(len(data) - 4, sos + 60), 3):
        data[k] = 0xFF
    path.write_bytes(bytes(data))


def write_matrix(path: Path, M: np.ndarray) -> None:
    path.write_text("\n".join(" ".join(repr(float(v)) for v in row) for row in np.asarray(M)) + "\n")


def zero_depth(folder: Path) -> None:
    import cv2

    for p in sorted((folder / "depth").glob("*.png")):
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(p), np.zeros_like(img))


def depth_to_8bit(folder: Path) -> None:
    import cv2

    for p in sorted((folder / "depth").glob("*.png")):
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(p), np.clip(img // 16, 0, 255).astype(np.uint8))


def scene_with_nan_features(src: Path, dst: Path) -> None:
    """A copy of a scene file whose object features are all NaN."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "object_features.npy":
                arr = np.lib.format.read_array(io.BytesIO(data))
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.full_like(arr, np.nan))
                data = buf.getvalue()
            zout.writestr(item, data)


def wrong_depth_encoding(topic: str, n: int, msg: dict, which: int = 0) -> dict:
    """Depth message number `which` claims 8-bit RGB: undecodable as depth."""
    if topic == DEPTH_TOPIC and n == which:
        msg = dict(msg, encoding="rgb8")
    return msg


def garbage_color(topic: str, n: int, msg: dict, which: int = 0) -> dict:
    """Colour message number `which` carries bytes that are no image (JPEG topic) or too few pixels."""
    if topic.startswith(COLOR_TOPIC) and n == which:
        if "format" in msg:
            msg = dict(msg, data=b"\x00not a jpeg\x00" * 8)
        else:
            msg = dict(msg, data=msg["data"][:10])
    return msg
