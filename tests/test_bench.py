"""`search3d-rec bench --quick`: every section runs on the small room and prints numbers."""

import argparse
import json
import re
import zlib

import numpy as np

from search3d_rec import bench


class HashEncoder:
    """Test-only encoder: images → unit colour histogram, texts → a fixed random unit vector each."""

    name = "test-hash"
    dim = 64
    merge_threshold = 0.9

    def check_query(self, text: str) -> None:
        assert text.strip()

    def encode_images(self, images):
        out = np.zeros((len(images), self.dim), np.float32)
        for i, img in enumerate(images):
            q = (img.reshape(-1, 3) // 64).astype(int)
            out[i] = np.bincount(q[:, 0] * 16 + q[:, 1] * 4 + q[:, 2], minlength=64)
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)

    def encode_texts(self, texts):
        rows = [np.random.default_rng(zlib.crc32(t.encode())).standard_normal(self.dim) for t in texts]
        out = np.asarray(rows, np.float32)
        return out / np.linalg.norm(out, axis=1, keepdims=True)


def _args(**kw):
    return argparse.Namespace(**{"quick": True, "encoder": "demo", "device": "cpu", "json": False, "quiet": True,
                                 **kw})


def _number_after(label: str, text: str) -> float:
    m = re.search(re.escape(label) + r"[^0-9\n]*([0-9][0-9,.e+-]*)", text)
    assert m, f"no number for {label!r}"
    return float(m.group(1).replace(",", ""))


def test_quick_bench_prints_every_section(capsys):
    assert bench.run(_args(json=True), encoder=HashEncoder()) == 0
    report = json.loads(capsys.readouterr().out)
    room = report["rooms"]["small"]
    assert room["frames"] == 10 and room["vertices"] > 0
    assert room["visibility dense/sparse memory"] > 1  # the dense tensor is the memory problem
    assert [r["segments"] for r in report["search"]] == [1_000, 10_000]

    out = bench.format_report(report)  # what `bench --quick` prints without --json
    for label in ("synthetic render frames/s", "scan folder export frames/s", "scan folder read frames/s",
                  "MCAP write frames/s", "MCAP read frames/s", "stage 3 segments (Felzenszwalb) s",
                  "visibility dense/sparse time", "visibility dense/sparse memory", "stage 5b merging (semantic) s",
                  "recorder overhead %", ".rrd MB", ".s3d MB", "peak RSS MB", "crops/s", "ms per text query"):
        assert label in out, label
        if label != "recorder overhead %":  # may be negative on a busy machine
            assert _number_after(label, out) > 0, label
    assert "search latency" in out and "10,000" in out


def test_two_rooms_get_a_ratio_column():
    room = {"frames": 10, "vertices": 100, "resolution": "320×240"}
    text = bench.format_report({
        "rooms": {"default": room, "scaled": {**room, "frames": 20}}, "uris": {"default": "a", "scaled": "b"},
        "encoder": {"encoder": "x", "dim": 4, "crops/s": 1.0, "ms per text query": 1.0}, "search": [],
    })
    assert "scaled/default" in text
    assert re.search(r"frames\s*│\s*10\s*│\s*20\s*│\s*2\b", text)
