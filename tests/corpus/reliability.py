"""Runners and builders of the corpus cases that need more than one call: concurrent `index add`s with a
search running meanwhile, a signal sent at a named point of a run (the pause points of
`search3d_rec.interrupts`), a writer that finds the index locked, a full disk.

Each runner returns the harness's `Outcome` for the case's folder; what the case must show beyond the
exit code and the stderr line (every index row equals its scene's row, the device node is still a device,
both outputs replaced or neither) is in `Outcome.extra`.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np

from corpus import harness as H  # used at call time (the harness imports the cases, which import this)

WAIT_S = 600.0  # bounds on waiting for a child: generous, a loaded machine only makes them slower

# ---------------------------------------------------------------------------------------------- scenes


def scene_variant(src: Path, dst: Path, seed: int) -> None:
    """A copy of a scene file whose feature dimensions are permuted by `seed`: the same encoder and shapes,
    different features, so that rows of two recordings can be told apart in an index."""
    perm = np.random.default_rng(seed).permutation
    order = None
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename in ("object_features.npy", "segment_features.npy"):
                arr = np.lib.format.read_array(io.BytesIO(data))
                order = perm(arr.shape[1]) if order is None else order
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(arr[:, order]))
                data = buf.getvalue()
            zout.writestr(item, data)


def index_with_scenes(count: int):
    """Setup: `fleet.index` over `base.s3d`, plus `new_<k>.s3d` (k < count) to add."""

    def setup(d: Path, base: dict) -> None:
        from search3d_rec.fleet import build_index

        scene_variant(base["scene"], d / "base.s3d", 0)
        for k in range(count):
            scene_variant(base["scene"], d / f"new_{k}.s3d", k + 1)
        with contextlib.redirect_stderr(io.StringIO()):
            build_index([str(d / "base.s3d")], d / "fleet.index")

    return setup


def index_rows_problems(folder: Path, expected: set[str]) -> list[str]:
    """Every recording of the index at `folder` is expected, complete, and its rows equal its scene's."""
    from search3d_rec.fleet import FleetIndex
    from search3d_rec.fleet.rows import scene_rows
    from search3d_rec.scenefile import load_scene

    found = []
    index = FleetIndex.open(folder)
    names = [r["name"] for r in index.recordings]
    if sorted(names) != sorted(expected):
        lost = sorted(expected - set(names))
        found.append(f"index holds {len(names)} of {len(expected)} recordings (lost {lost[:3]})")
    for k, rec in enumerate(index.recordings):
        rows = scene_rows(load_scene(rec["scene"]), rec["name"])
        for table, feats, meta in (
            ("objects", rows.object_features, rows.object_meta),
            ("segments", rows.segment_features, rows.segment_meta),
        ):
            a, b = rec[table]
            if b - a != len(meta):
                found.append(f"{rec['name']}: {b - a} {table} rows, its scene has {len(meta)}")
                continue
            stored = index.feature_rows(table, np.arange(a, b))
            stored_meta = index.meta_rows(table, np.arange(a, b))
            key = "object" if table == "objects" else "segment"
            if not np.array_equal(stored, feats) or not np.array_equal(stored_meta[key], meta[key]):
                found.append(f"{rec['name']}: its {table} rows hold another scene's data")
            if not (stored_meta["recording"] == k).all():
                found.append(f"{rec['name']}: {table} rows name another recording")
    if index.rows("objects") != sum(r["objects"][1] - r["objects"][0] for r in index.recordings):
        found.append("object row count does not match the recordings")
    return found


def search_hits_problems(stdout: str) -> list[str]:
    """Every hit of a `search --json` answer names an indexed scene and that scene's own object."""
    from search3d_rec.scenefile import load_scene

    try:
        answers = json.loads(stdout)
    except ValueError:
        return [f"search printed no JSON: {stdout[:80]!r}"]
    found = []
    for answer in answers:
        for hit in answer["hits"]:
            scene = load_scene(hit["scene"])
            if not 0 <= hit["object_id"] < scene.hierarchy.num_objects:
                found.append(f"search hit {hit['recording']} object {hit['object_id']} is not in its scene")
    return found


# ---------------------------------------------------------------------------------------------- runners


def concurrent_adds(writers: int, per_writer: int = 2):
    """Runner: `writers` concurrent `index add`s of `per_writer` scenes each, `search`es meanwhile."""

    def run(case, folder: Path) -> H.Outcome:
        before = H.snapshot(folder)
        start = time.perf_counter()
        groups = [
            [f"new_{k}.s3d" for k in range(w * per_writer, (w + 1) * per_writer)] for w in range(writers)
        ]
        wait = ["--lock-wait", str(WAIT_S)] if _has_lock_wait() else []  # (an older tool lacks the flag)
        adds = [
            subprocess.Popen(
                H.cli_argv(["--quiet", "index", "add", "fleet.index", *names, *wait]),
                cwd=folder,
                env=H.child_env(),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            for names in groups
        ]
        searches: list[tuple[int, str, str]] = []
        while any(p.poll() is None for p in adds) or not searches:
            searches.append(
                H.call_child(["--quiet", "search", "fleet.index", "--query", "chair", "--json"], folder)
            )
        errs = [p.communicate(timeout=WAIT_S)[1].decode(errors="replace") for p in adds]
        codes = [p.returncode for p in adds]
        seconds = time.perf_counter() - start
        code = max(codes, key=lambda c: c != 0)
        new, changed, after = H.judge_files(case, folder, before, code)
        outcome = H.Outcome(case.name, code, "".join(errs), "", seconds, new, changed, after)
        expected = {"base", *(f"new_{k}" for k in range(writers * per_writer))}
        outcome.extra += index_rows_problems(folder / "fleet.index", expected)
        for s_code, s_out, s_err in searches:
            if s_code != 0:
                outcome.extra.append(f"a search meanwhile exited {s_code}: {s_err.strip()[:100]}")
            else:
                outcome.extra += search_hits_problems(s_out)
        outcome.extra = list(dict.fromkeys(outcome.extra))
        return outcome

    return run


def _has_lock_wait() -> bool:
    try:
        import search3d_rec.fleet.lock  # noqa: F401
    except ImportError:
        return False
    return True


class Paused:
    """A CLI child that stops at a pause point (`search3d_rec.interrupts.pause_point`) until released."""

    def __init__(self, argv: list[str], folder: Path, point: str) -> None:
        self.point = point
        self.control = Path(tempfile.mkdtemp(prefix="s3d-pause-"))
        env = H.child_env({"SEARCH3D_REC_PAUSE_AT": point, "SEARCH3D_REC_PAUSE_DIR": str(self.control)})
        self.proc = subprocess.Popen(
            H.cli_argv(argv), cwd=folder, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )

    def wait_reached(self) -> bool:
        """True once the child waits at the point; False if it ended without reaching it."""
        marker = self.control / f"{self.point}.reached"
        deadline = time.monotonic() + WAIT_S
        while not marker.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def release(self, sig: int | None = None) -> None:
        """Let the child go on; with `sig`, that signal is sent first and the child handles it before it
        goes on (it knows which signal to wait for from the go file)."""
        if sig is not None:
            self.proc.send_signal(sig)
        tmp = self.control / f".{self.point}.go"
        tmp.write_text("" if sig is None else str(int(sig)))
        os.replace(tmp, self.control / f"{self.point}.go")

    def finish(self) -> tuple[int, str, str]:
        try:
            out, err = self.proc.communicate(timeout=WAIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        for f in self.control.iterdir():
            f.unlink()
        self.control.rmdir()
        return self.proc.returncode, out.decode(errors="replace"), err.decode(errors="replace")


def signal_at(point: str, sig: int, replaced: bool | None = None):
    """Runner: the case's command, `sig` sent while it waits at `point`. `replaced`: the outputs named in
    the case must then all be new (True) or all be the old ones (False)."""

    def run(case, folder: Path) -> H.Outcome:
        before = H.snapshot(folder)
        start = time.perf_counter()
        child = Paused(["--quiet", *case.argv], folder, point)
        reached = child.wait_reached()
        if reached:
            child.release(sig)
        code, out, err = child.finish()
        new, changed, after = H.judge_files(case, folder, before, code)
        outcome = H.Outcome(case.name, code, err, out, time.perf_counter() - start, new, changed, after)
        if not reached:
            outcome.extra.append(f"never paused at {point!r} (no deterministic signal point)")
        if replaced is not None:
            now = H.snapshot(folder)
            same = [rel for rel in case.outputs if rel in before and now.get(rel) == before[rel]]
            if replaced and same:
                outcome.extra.append(f"not replaced although it exited {code}: {same}")
            if not replaced and len(same) != len([r for r in case.outputs if r in before]):
                outcome.extra.append("an output was replaced although the run was stopped")
        return outcome

    return run


def lock_held(case, folder: Path) -> H.Outcome:
    """Runner: one `index add` holds the lock (paused), a second gives up at once with its pid."""
    before = H.snapshot(folder)
    start = time.perf_counter()
    holder = Paused(["--quiet", "index", "add", "fleet.index", "new_0.s3d"], folder, "index-locked")
    extra = []
    if holder.wait_reached():
        code, out, err = H.call_child(case.argv, folder)
        holder.release()
        if f"process {holder.proc.pid}" not in err:
            extra.append(f"the message does not name the holder's pid {holder.proc.pid}")
    else:
        code, out, err = 1, "", ""
        extra.append("the first writer never held the lock")
    h_code, _, h_err = holder.finish()
    if h_code != 0:
        extra.append(f"the lock holder exited {h_code}: {h_err.strip()[:100]}")
    new, changed, after = H.judge_files(case, folder, before, h_code)  # the holder's changes are its own
    outcome = H.Outcome(case.name, code, err, out, time.perf_counter() - start, new, changed, after, extra)
    outcome.extra += index_rows_problems(folder / "fleet.index", {"base", "new_0"})
    return outcome


def full_disk(size_kb: int, inside: str = "full"):
    """Runner: the case's command with a `size_kb` tmpfs mounted at `<folder>/<inside>` (its files made by
    `setup_inside` first), judged before the mount goes."""

    def run(case, folder: Path) -> H.Outcome:
        mount = folder / inside
        mount.mkdir(exist_ok=True)
        subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(mount)], check=True)
        try:
            (mount / "old.rrd").write_bytes(b"old recording")
            (mount / "old.s3d").write_bytes(b"old scene")
            before = H.snapshot(folder)
            start = time.perf_counter()
            code, out, err = H.call_child(["--quiet", *case.argv], folder)
            new, changed, after = H.judge_files(case, folder, before, code)
            return H.Outcome(case.name, code, err, out, time.perf_counter() - start, new, changed, after)
        finally:
            subprocess.run(["umount", str(mount)], check=False)

    return run


# ---------------------------------------------------------------------------------------------- setups


def device_node(name: str, major: int, minor: int):
    def setup(d: Path, base: dict) -> None:
        os.mknod(d / name, 0o666 | 0o020000, os.makedev(major, minor))

    return setup


def fifo(name: str):
    return lambda d, base: os.mkfifo(d / name)


def unix_socket(name: str):
    def setup(d: Path, base: dict) -> None:
        here = os.getcwd()
        os.chdir(d)  # AF_UNIX paths are short: bind by relative name
        try:
            with socket.socket(socket.AF_UNIX) as s:
                s.bind(name)
        finally:
            os.chdir(here)

    return setup


def still_special(name: str, kind: str):
    """Check: `<folder>/<name>` is still a character device / FIFO / socket."""
    import stat as st

    test = {"char": st.S_ISCHR, "fifo": st.S_ISFIFO, "socket": st.S_ISSOCK}[kind]

    def check(folder: Path, outcome: H.Outcome) -> list[str]:
        mode = os.lstat(folder / name).st_mode
        return [] if test(mode) else [f"{name} is no longer a {kind} node"]

    return check


def hard_link(src: str, link: str):
    return lambda d, base: os.link(d / src, d / link)


def unreadable(rel: str, mode: int = 0):
    """Setup step: take the permissions of `<folder>/<rel>` away (restored by the harness afterwards)."""

    def apply(d: Path, base: dict) -> None:
        os.chmod(d / rel, mode)
        os.chmod(d, 0o777)  # the unprivileged child must be able to write its outputs here

    return apply


def garbage_meta(table: str):
    """Setup step: `fleet.index/<table>.meta` overwritten with seeded random bytes of the same size."""

    def apply(d: Path, base: dict) -> None:
        path = d / "fleet.index" / f"{table}.meta"
        path.write_bytes(np.random.default_rng(7).integers(0, 256, path.stat().st_size, np.uint8).tobytes())

    return apply


def huge_png_header(path: Path, width: int = 100_000, height: int = 100_000) -> None:
    """A 16-bit grey PNG whose header claims `width`×`height` pixels (a few bytes of data follow)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)
    path.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 16)) + chunk(b"IEND", b"")
    )


def tiny_frames(folder: Path) -> None:
    """Every colour and depth image of a scan folder replaced by a 1×1 pixel one."""
    import cv2

    for p in (folder / "color").glob("*.png"):
        cv2.imwrite(str(p), np.zeros((1, 1, 3), np.uint8))
    for p in (folder / "depth").glob("*.png"):
        cv2.imwrite(str(p), np.full((1, 1), 1500, np.uint16))


def garbage_image_schema(src: Path, dst: Path) -> None:
    """A copy of a ROS 2 log whose sensor_msgs/Image schema text is garbage (the ROS 2 parser complains)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        summary = reader.get_summary()
        writer = Writer(fout)
        writer.start()
        schemas, channels = {}, {}
        for sid, schema in summary.schemas.items():
            data = schema.data
            if schema.name == "sensor_msgs/msg/Image":
                data = b"uint32 height\n%%% garbage &&& <<>>\nfloat99 x y z\n"
            schemas[sid] = writer.register_schema(schema.name, schema.encoding, data)
        for cid, ch in summary.channels.items():
            channels[cid] = writer.register_channel(ch.topic, ch.message_encoding, schemas.get(ch.schema_id, 0), ch.metadata)
        for _, channel, msg in reader.iter_messages():
            writer.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        writer.finish()


def old_run_outputs(d: Path, base: dict) -> None:
    """Pre-existing run.rrd and scene.s3d that a stopped run must leave as they are."""
    (d / "run.rrd").write_bytes(b"old recording")
    (d / "scene.s3d").write_bytes(b"old scene")


SIGNALS = {"SIGINT": signal.SIGINT, "SIGTERM": signal.SIGTERM}
