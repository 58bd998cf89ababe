"""Test-only stand-ins that exercise the plumbing around an encoder (never used by the product)."""

import zlib

import numpy as np


def colour_histograms(images) -> np.ndarray:
    """(n, 64) unit 4×4×4 RGB histograms of uint8 images."""
    out = np.zeros((len(images), 64), np.float32)
    for i, img in enumerate(images):
        q = (img.reshape(-1, 3) // 64).astype(int)
        out[i] = np.bincount(q[:, 0] * 16 + q[:, 1] * 4 + q[:, 2], minlength=64)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)


class HashEncoder:
    """Images → unit 4×4×4 colour histogram, texts → a fixed random unit vector each."""

    name = "test-hash"
    dim = 64
    merge_threshold = 0.9

    def check_query(self, text: str) -> None:
        assert text.strip()

    def encode_images(self, images):
        return colour_histograms(images)

    def encode_texts(self, texts):
        rows = [np.random.default_rng(zlib.crc32(t.encode())).standard_normal(self.dim) for t in texts]
        out = np.asarray(rows, np.float32)
        return out / np.linalg.norm(out, axis=1, keepdims=True)
