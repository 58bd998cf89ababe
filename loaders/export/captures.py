"""Write any `Scan` as the capture formats the capture loaders read: ScanNet `.sens`, Record3D `.r3d`, an
ARKitScenes raw video folder, a ScanNet++ iPhone folder and a nerfstudio `transforms.json` with depth.

Each writer follows the format's public description and the format's own tools where they exist (the
`lzfse` package's compressor for `.r3d`, PyAV/FFmpeg's H.264 encoder for `rgb.mkv`, zlib, LZ4 and
OpenCV's codecs), never the project's readers, so that a round trip tests the readers against an
independent writer. They exist for tests, benchmarks and for trying a format without a device.

Every writer takes `world` (a 4×4 applied to the poses and the mesh, e.g. `Z_UP_TO_Y_UP` for an ARKit-like
y-up world) and `depth_size` (W, H) to store depth at a lower resolution than colour, as the sensors do.
Files appear only when complete (written under a temporary name, renamed at the end).
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from loaders.export.codecs import depth_to_mm, encode_jpeg, encode_png
from loaders.export.scan_folder import safe_name, write_gt, write_ply
from search3d_rec.atomic import atomic_dir, atomic_output
from search3d_rec.errors import FrameReadError, InputError
from search3d_rec.scan import Frame, Mesh, Scan, scale_intrinsics

Z_UP_TO_Y_UP = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])  # z → y
GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes ↔ OpenGL/ARKit camera axes


def _frames(scan: Scan) -> list[Frame]:
    """The readable frames (a writer needs their pixels; unreadable ones are left out)."""
    out = []
    for k in range(len(scan)):
        try:
            out.append(scan[k])
        except FrameReadError:
            continue
    if not out:
        raise InputError(f"scan {scan.name!r}: no frame could be read, nothing to export")
    return out


def _world(world) -> np.ndarray:
    return np.eye(4) if world is None else np.asarray(world, dtype=np.float64)


def _pose(frame: Frame, world: np.ndarray) -> np.ndarray | None:
    return None if frame.cam_to_world is None else world @ np.asarray(frame.cam_to_world, np.float64)


def _moved_mesh(mesh: Mesh, world: np.ndarray) -> Mesh:
    v = mesh.vertices.astype(np.float64) @ world[:3, :3].T + world[:3, 3]
    return Mesh(v, mesh.faces, mesh.colors)


def _small_depth(depth: np.ndarray, depth_size) -> np.ndarray:
    """Depth at the sensor's lower resolution: every pixel a sample of the full-resolution map (nearest)."""
    import cv2

    if depth_size is None or (depth.shape[1], depth.shape[0]) == tuple(depth_size):
        return depth
    return cv2.resize(depth, tuple(depth_size), interpolation=cv2.INTER_NEAREST)


def _size_of(frame: Frame, depth_size) -> tuple[int, int]:
    return (frame.width, frame.height) if depth_size is None else tuple(int(v) for v in depth_size)


# ---------------------------------------------------------------------------------------------- .sens


def export_sens(
    scan: Scan,
    path: str | os.PathLike,
    color: str = "jpeg",
    depth: str = "zlib",
    jpeg_quality: int = 95,
    depth_size: tuple[int, int] | None = None,
    lost_tracking: tuple[int, ...] = (),
    include_mesh: bool = True,
    world=None,
) -> Path:
    """A ScanNet `.sens` (version 4) following `sensorData.h`: header, frames, an empty IMU list.

    `color` jpeg | png | raw, `depth` zlib | raw; frames at the positions in `lost_tracking` get the all
    `-inf` pose ScanNet writes when tracking was lost. With `include_mesh` the mesh and ground truth go
    beside the file as `<stem>_vh_clean_2.ply` and `<stem>_gt.npz`."""
    if color not in ("jpeg", "png", "raw") or depth not in ("zlib", "raw"):
        raise InputError("color must be jpeg, png or raw and depth zlib or raw")
    path = Path(path)
    world = _world(world)
    frames = _frames(scan)
    cw, ch = frames[0].width, frames[0].height
    dw, dh = _size_of(frames[0], depth_size)
    Kc = np.eye(4)
    Kc[:3, :3] = frames[0].K
    Kd = np.eye(4)
    Kd[:3, :3] = scale_intrinsics(frames[0].K, (cw, ch), (dw, dh))
    name = b"search3d-rec export"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as fh:
        fh.write(struct.pack("<IQ", 4, len(name)) + name)
        for intrinsic in (Kc, Kd):  # colour then depth calibration: intrinsic, extrinsic (identity)
            fh.write(struct.pack("<16f", *intrinsic.ravel()) + struct.pack("<16f", *np.eye(4).ravel()))
        ctype = {"raw": 0, "png": 1, "jpeg": 2}[color]
        dtype = {"raw": 0, "zlib": 1}[depth]
        fh.write(struct.pack("<iiIIIIf", ctype, dtype, cw, ch, dw, dh, 1000.0))
        fh.write(struct.pack("<Q", len(frames)))
        for k, frame in enumerate(frames):
            if color == "jpeg":
                cbytes = encode_jpeg(frame.color, jpeg_quality)
            elif color == "png":
                cbytes = encode_png(frame.color[:, :, ::-1])
            else:
                cbytes = np.ascontiguousarray(frame.color, np.uint8).tobytes()
            mm = depth_to_mm(_small_depth(frame.depth, (dw, dh))).astype("<u2").tobytes()
            dbytes = zlib.compress(mm, 6) if depth == "zlib" else mm
            T = _pose(frame, world)
            if T is None or k in lost_tracking:
                T = np.full((4, 4), -np.inf)
            stamp_us = int(frame.timestamp // 1000)
            fh.write(struct.pack("<16f", *T.ravel()))
            fh.write(struct.pack("<QQQQ", stamp_us, stamp_us, len(cbytes), len(dbytes)))
            fh.write(cbytes)
            fh.write(dbytes)
        fh.write(struct.pack("<Q", 0))  # no IMU frames
    if include_mesh and scan.mesh is not None:
        write_ply(path.parent / f"{path.stem}_vh_clean_2.ply", _moved_mesh(scan.mesh, world))
        if scan.gt is not None:
            write_gt(path.parent / f"{path.stem}_gt.npz", scan.gt)
    return path


# ---------------------------------------------------------------------------------------------- .r3d


def export_r3d(
    scan: Scan,
    path: str | os.PathLike,
    depth_size: tuple[int, int] | None = None,
    world=None,
    jpeg_quality: int = 95,
    low_confidence: float = 0.0,
    seed: int = 0,
    skip_depth: tuple[int, ...] = (),
) -> Path:
    """A Record3D `.r3d` (a zip): `metadata` JSON (w, h, dw, dh, K column-major for colour, fps, poses as
    [qx, qy, qz, qw, px, py, pz] ARKit camera-to-world, OpenGL camera axes), `rgbd/<i>.jpg`,
    LZFSE-compressed float32 `rgbd/<i>.depth` and LZFSE-compressed uint8 `rgbd/<i>.conf` (ARKit's 0 low,
    1 medium, 2 high). `low_confidence` is the fraction of valid depth pixels written with confidence 0
    and a wrong depth (what a filter must drop); positions in `skip_depth` get no depth member."""
    import zipfile

    import lzfse
    from scipy.spatial.transform import Rotation

    path = Path(path)
    world = _world(world)
    frames = _frames(scan)
    w, h = frames[0].width, frames[0].height
    dw, dh = _size_of(frames[0], depth_size)
    rng = np.random.default_rng(seed)
    poses, stamps = [], []
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_STORED) as z:
        for k, frame in enumerate(frames):
            T = _pose(frame, world)
            T = np.eye(4) if T is None else T @ GL_FROM_CV
            q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
            poses.append([*map(float, q), *map(float, T[:3, 3])])
            stamps.append(frame.timestamp / 1e9)
            z.writestr(f"rgbd/{k}.jpg", encode_jpeg(frame.color, jpeg_quality))
            d = _small_depth(frame.depth, (dw, dh)).astype(np.float32).copy()
            conf = np.where(d > 0, 2, 0).astype(np.uint8)
            if low_confidence > 0:
                bad = (d > 0) & (rng.random(d.shape) < low_confidence)
                d[bad] += rng.uniform(0.3, 1.0, int(bad.sum())).astype(np.float32)
                conf[bad] = 0
            if k not in skip_depth:
                z.writestr(f"rgbd/{k}.depth", lzfse.compress(d.astype("<f4").tobytes()))
            z.writestr(f"rgbd/{k}.conf", lzfse.compress(conf.tobytes()))
        K = frames[0].K
        duration = (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
        fps = round((len(stamps) - 1) / duration) if duration > 0 else 30
        metadata = {
            "w": w,
            "h": h,
            "dw": dw,
            "dh": dh,
            "fps": int(fps),
            "K": [float(v) for v in np.asarray(K, np.float64).T.ravel()],  # column-major
            "poses": poses,
            "frameTimestamps": stamps,
            "cameraType": 1,
        }
        z.writestr("metadata", json.dumps(metadata))
    return path


# ---------------------------------------------------------------------------------------------- ARKitScenes


def export_arkitscenes(
    scan: Scan,
    out_dir: str | os.PathLike,
    video_id: str = "41069021",
    depth_size: tuple[int, int] | None = None,
    world=None,
    start_s: float = 6845.5,
    traj_every: int = 1,
    traj_shift_s: float = 0.0,
    include_mesh: bool = False,
) -> Path:
    """An ARKitScenes raw video folder: `lowres_wide/<id>_<t>.png` (RGB), `lowres_depth/<id>_<t>.png` (uint16
    mm), `confidence/<id>_<t>.png` (0–2), `lowres_wide_intrinsics/<id>_<t>.pincam` (`w h fx fy cx cy`) and
    `lowres_wide.traj` (`t  rx ry rz  tx ty tz`: world→camera, axis-angle), `t` in seconds with 3 decimals.
    The trajectory holds every `traj_every`-th frame, its stamps shifted by `traj_shift_s` (ARKit's poses are
    not sampled at the frames' times); with `include_mesh` `<id>_3dod_mesh.ply` is written beside."""
    import cv2
    from scipy.spatial.transform import Rotation

    out = Path(out_dir)
    world = _world(world)
    frames = _frames(scan)
    with atomic_dir(out / video_id) as root:
        for sub in ("lowres_wide", "lowres_depth", "confidence", "lowres_wide_intrinsics"):
            (root / sub).mkdir()
        lines = []
        t0 = frames[0].timestamp
        for k, frame in enumerate(frames):
            t = start_s + (frame.timestamp - t0) / 1e9
            stem = f"{video_id}_{t:.3f}"
            dw, dh = _size_of(frame, depth_size)
            K = scale_intrinsics(frame.K, (frame.width, frame.height), (dw, dh))
            color = cv2.resize(frame.color, (dw, dh), interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(root / "lowres_wide" / f"{stem}.png"), cv2.cvtColor(color, cv2.COLOR_RGB2BGR))
            d = _small_depth(frame.depth, (dw, dh))
            cv2.imwrite(str(root / "lowres_depth" / f"{stem}.png"), depth_to_mm(d))
            cv2.imwrite(str(root / "confidence" / f"{stem}.png"), np.where(d > 0, 2, 0).astype(np.uint8))
            (root / "lowres_wide_intrinsics" / f"{stem}.pincam").write_text(
                f"{dw} {dh} {K[0, 0]:.6f} {K[1, 1]:.6f} {K[0, 2]:.6f} {K[1, 2]:.6f}\n"
            )
            T = _pose(frame, world)
            if T is not None and k % traj_every == 0:
                Tw2c = np.linalg.inv(T)
                r = Rotation.from_matrix(Tw2c[:3, :3]).as_rotvec()
                v = [*r, *Tw2c[:3, 3]]
                lines.append(f"{t + traj_shift_s:.6f} " + " ".join(f"{x:.9f}" for x in v))
        (root / "lowres_wide.traj").write_text("\n".join(lines) + "\n")
        if include_mesh and scan.mesh is not None:
            write_ply(root / f"{video_id}_3dod_mesh.ply", _moved_mesh(scan.mesh, world))
    return out / video_id


# ---------------------------------------------------------------------------------------------- ScanNet++


def _write_colmap_text(root: Path, frames: list[Frame], poses: list[np.ndarray | None], every: int) -> None:
    """COLMAP text model (cameras.txt, images.txt, points3D.txt): one PINHOLE camera, world→camera poses
    of every `every`-th frame, named `frame_%06d.jpg`; COLMAP's pixel centres are at +0.5."""
    from scipy.spatial.transform import Rotation

    K = frames[0].K
    w, h = frames[0].width, frames[0].height
    (root / "cameras.txt").write_text(
        "# Camera list with one line of data per camera:\n"
        f"1 PINHOLE {w} {h} {K[0, 0]:.9f} {K[1, 1]:.9f} {K[0, 2] + 0.5:.9f} {K[1, 2] + 0.5:.9f}\n"
    )
    lines = ["# Image list with two lines of data per image:"]
    image_id = 1
    for k, T in enumerate(poses):
        if T is None or k % every:
            continue
        Tw2c = np.linalg.inv(T)
        qx, qy, qz, qw = Rotation.from_matrix(Tw2c[:3, :3]).as_quat()
        tx, ty, tz = Tw2c[:3, 3]
        lines.append(f"{image_id} {qw:.12f} {qx:.12f} {qy:.12f} {qz:.12f} {tx:.12f} {ty:.12f} {tz:.12f} 1 "
                     f"frame_{k:06d}.jpg")
        lines.append("")
        image_id += 1
    (root / "images.txt").write_text("\n".join(lines) + "\n")
    (root / "points3D.txt").write_text("# 3D point list with one line of data per point:\n")


def export_scannetpp_iphone(
    scan: Scan,
    scene_dir: str | os.PathLike,
    depth_size: tuple[int, int] | None = None,
    depth_format: str = "deflate",
    world=None,
    crf: int = 12,
    colmap_every: int = 1,
    include_mesh: bool = False,
) -> Path:
    """A ScanNet++ scene's `iphone/` folder: `rgb.mkv` (H.264 through PyAV), `depth.bin`,
    `pose_intrinsic_imu.json` (`frame_%06d` → `intrinsic` 3×3, `aligned_pose` and `pose` 4×4
    camera-to-world with OpenCV axes, `timestamp` s) and `colmap/` (text model). `depth_format`:
    `deflate` (the whole file one raw-DEFLATE stream of float32 metres), `lz4` (per frame `uint32` size +
    LZ4 block of uint16 mm) or `frame-deflate` (per frame size + raw-DEFLATE float32). With `include_mesh`
    the mesh goes to `scans/mesh_aligned_0.05.ply`."""
    import av

    if depth_format not in ("deflate", "lz4", "frame-deflate"):
        raise InputError("depth_format must be deflate, lz4 or frame-deflate")
    scene = Path(scene_dir)
    world = _world(world)
    frames = _frames(scan)
    w, h = frames[0].width, frames[0].height
    dw, dh = _size_of(frames[0], depth_size)
    fps = 30
    scene.mkdir(parents=True, exist_ok=True)
    with atomic_dir(scene / "iphone") as root:
        with av.open(str(root / "rgb.mkv"), "w", format="matroska") as container:
            stream = container.add_stream("libx264", rate=fps)
            stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
            stream.options = {"crf": str(crf), "g": "10"}
            for frame in frames:
                video_frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame.color), format="rgb24")
                for packet in stream.encode(video_frame):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
        with (root / "depth.bin").open("wb") as fh:
            if depth_format == "deflate":
                packer = zlib.compressobj(6, zlib.DEFLATED, -zlib.MAX_WBITS)
                for frame in frames:
                    fh.write(packer.compress(_small_depth(frame.depth, (dw, dh)).astype("<f4").tobytes()))
                fh.write(packer.flush())
            else:
                import lz4.block

                for frame in frames:
                    d = _small_depth(frame.depth, (dw, dh))
                    if depth_format == "lz4":
                        block = lz4.block.compress(depth_to_mm(d).astype("<u2").tobytes(), store_size=False)
                    else:
                        packer = zlib.compressobj(6, zlib.DEFLATED, -zlib.MAX_WBITS)
                        block = packer.compress(d.astype("<f4").tobytes()) + packer.flush()
                    fh.write(struct.pack("<I", len(block)) + block)
        poses = [_pose(f, world) for f in frames]
        t0 = frames[0].timestamp
        doc = {}
        for k, (frame, T) in enumerate(zip(frames, poses, strict=True)):
            entry = {"timestamp": (frame.timestamp - t0) / 1e9, "intrinsic": np.asarray(frame.K).tolist()}
            if T is not None:
                entry["aligned_pose"] = T.tolist()
                entry["pose"] = T.tolist()
            doc[f"frame_{k:06d}"] = entry
        (root / "pose_intrinsic_imu.json").write_text(json.dumps(doc))
        (root / "colmap").mkdir()
        _write_colmap_text(root / "colmap", frames, poses, colmap_every)
    if include_mesh and scan.mesh is not None:
        (scene / "scans").mkdir(exist_ok=True)
        write_ply(scene / "scans" / "mesh_aligned_0.05.ply", _moved_mesh(scan.mesh, world))
    return scene / "iphone"


# ---------------------------------------------------------------------------------------------- nerfstudio


def export_nerfstudio(
    scan: Scan,
    out_dir: str | os.PathLike,
    depth_size: tuple[int, int] | None = None,
    world=None,
    per_frame_intrinsics: bool = False,
    image_format: str = "jpg",
    depth_format: str = "png",
) -> Path:
    """A nerfstudio dataset: `transforms.json` (OpenGL camera-to-world `transform_matrix`, `fl_x fl_y cx cy
    w h` at the top level or per frame, `camera_model` OPENCV without distortion), `images/` and
    `depth/` (uint16 PNG millimetres, nerfstudio's default `depth_unit_scale_factor` 1e-3; `depth_format="npy"`
    writes float32 millimetres, which nerfstudio scales by the same factor)."""
    import cv2

    out = Path(out_dir)
    world = _world(world)
    frames = _frames(scan)
    with atomic_dir(out) as root:
        (root / "images").mkdir()
        (root / "depth").mkdir()
        entries = []
        for k, frame in enumerate(frames):
            T = _pose(frame, world)
            if T is None:
                continue
            image = f"images/frame_{k + 1:05d}.{image_format}"
            depth = f"depth/frame_{k + 1:05d}.{depth_format}"
            bgr = cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR)
            cv2.imwrite(str(root / image), bgr, [cv2.IMWRITE_JPEG_QUALITY, 95] if image_format == "jpg" else [])
            d = _small_depth(frame.depth, _size_of(frame, depth_size))
            if depth_format == "npy":
                with (root / depth).open("wb") as fh:
                    np.save(fh, (d * 1000.0).astype(np.float32))
            else:
                cv2.imwrite(str(root / depth), depth_to_mm(d))
            entry = {"file_path": image, "transform_matrix": (T @ GL_FROM_CV).tolist(), "depth_file_path": depth}
            if per_frame_intrinsics:
                entry.update(_intrinsics(frame))
            entries.append(entry)
        doc = {"camera_model": "OPENCV", "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0}
        if not per_frame_intrinsics:
            doc.update(_intrinsics(frames[0]))
        doc["frames"] = entries
        (root / "transforms.json").write_text(json.dumps(doc, indent=1))
    return out


def _intrinsics(frame: Frame) -> dict:
    K = frame.K
    return {"fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "w": frame.width, "h": frame.height}


def export_name(scan: Scan) -> str:
    """A file-name-safe stem for a scan's exports."""
    return safe_name(scan.name)
