"""The demo encoder's inference in numpy: the same network as `demo_torch`, without importing torch.

Importing torch costs a CPU-only run about 180 MB of resident memory and 1.6 s before the first frame,
for a network of 1.3 M weights. This module evaluates the trained network from its state dict with
numpy and BLAS: every conv block folded (BatchNorm's eval statistics into the conv's weights and bias,
ReLU after the max pool — they commute), a 3×3 convolution as one matrix product over the image's nine
shifted copies (channels last; gathered by a compiled loop, as are the bias, 2×2 max pool and ReLU that
follow), then the global pools and the MLP head. Embeddings equal torch's to ~1e-6 (tests/test_encoders.py); the training code stays in torch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from search3d_rec.arrays import single_blas_thread
from search3d_rec.encoders.demo_spec import PreparedCrops, TowerConfig

BN_EPS = 1e-5  # torch.nn.BatchNorm2d's default, which the trained network used


@dataclass(frozen=True)
class ConvBlock:
    """Folded 3×3 conv (+ bias) → 2×2 max pool → ReLU, weights as a (9·C_in, C_out) matrix."""

    weight: np.ndarray  # (9 * C_in, C_out) float32, rows in (dy, dx, c_in) order
    bias: np.ndarray  # (C_out,) float32

    @classmethod
    def fold(cls, state: dict[str, np.ndarray], prefix: str) -> ConvBlock:
        """From `<prefix>.0.weight` (conv, no bias) and `<prefix>.1.*` (BatchNorm) of a state dict."""
        conv = state[f"{prefix}.0.weight"].astype(np.float64)
        scale = state[f"{prefix}.1.weight"] / np.sqrt(state[f"{prefix}.1.running_var"] + BN_EPS)
        bias = state[f"{prefix}.1.bias"] - state[f"{prefix}.1.running_mean"] * scale
        folded = conv * scale[:, None, None, None]  # (C_out, C_in, 3, 3)
        matrix = folded.transpose(2, 3, 1, 0).reshape(-1, conv.shape[0])  # (3·3·C_in, C_out)
        return cls(np.ascontiguousarray(matrix, np.float32), bias.astype(np.float32))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """(n, H, W, C_in) → (n, H/2, W/2, C_out) float32."""
        n, h, w, c = x.shape
        y = _shifted_copies(np.ascontiguousarray(x, np.float32)).reshape(n * h * w, 9 * c) @ self.weight
        return _bias_pool_relu(y.reshape(n, h, w, -1), self.bias)


@numba.njit(cache=True, nogil=True)
def _shifted_copies(x: np.ndarray) -> np.ndarray:
    """(n, H, W, C) → (n, H, W, 9·C): at each pixel its 3×3 neighbourhood, (dy, dx, c) order, zero outside."""
    n, h, w, c = x.shape
    out = np.zeros((n, h, w, 9 * c), np.float32)
    for i in range(n):
        for y in range(h):
            for dy in range(3):
                sy = y + dy - 1
                if sy < 0 or sy >= h:
                    continue
                for xx in range(w):
                    for dx in range(3):
                        sx = xx + dx - 1
                        if sx < 0 or sx >= w:
                            continue
                        base = (dy * 3 + dx) * c
                        for k in range(c):
                            out[i, y, xx, base + k] = x[i, sy, sx, k]
    return out


@numba.njit(cache=True, nogil=True)
def _bias_pool_relu(y: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """max over each 2×2 cell, + bias, then ReLU (the bias is per channel, so it commutes with the max)."""
    n, h, w, c = y.shape
    out = np.empty((n, h // 2, w // 2, c), np.float32)
    for i in range(n):
        for a in range(h // 2):
            for b in range(w // 2):
                for k in range(c):
                    m = max(
                        max(y[i, 2 * a, 2 * b, k], y[i, 2 * a, 2 * b + 1, k]),
                        max(y[i, 2 * a + 1, 2 * b, k], y[i, 2 * a + 1, 2 * b + 1, k]),
                    )
                    out[i, a, b, k] = max(m + bias[k], np.float32(0.0))
    return out


def _linear(state: dict[str, np.ndarray], prefix: str) -> tuple[np.ndarray, np.ndarray]:
    """(W^T, b) of a torch Linear, float32 and contiguous for `x @ W^T + b`."""
    return (
        np.ascontiguousarray(state[f"{prefix}.weight"].T, np.float32),
        state[f"{prefix}.bias"].astype(np.float32),
    )


def _scaled(images: np.ndarray) -> np.ndarray:
    """uint8 NHWC → float32 in [-1, 1] (mean/std 0.5, as in training)."""
    return images.astype(np.float32) * np.float32(1 / 127.5) - np.float32(1.0)


class NumpyDemoNet:
    """Both towers of a trained `DemoModel` state dict (keys as torch writes them), evaluated in numpy."""

    def __init__(self, state: dict[str, np.ndarray], cfg: TowerConfig) -> None:
        self.cfg = cfg
        self.features = [ConvBlock.fold(state, f"image.features.{i}") for i in range(len(cfg.channels))]
        self.texture = [
            ConvBlock.fold(state, f"image.texture.{i}")
            for i in range(len(cfg.patch_channels) if cfg.patch_size else 0)
        ]
        self.head = [_linear(state, "image.head.1"), _linear(state, "image.head.3")]
        self.embed = state["text.embed.weight"].astype(np.float32)
        self.salience = state["text.salience.weight"][:, 0].astype(np.float32)
        self.mlp = [_linear(state, "text.mlp.0"), _linear(state, "text.mlp.2")]
        self.proj = _linear(state, "text.proj")

    def image(self, crops: PreparedCrops) -> np.ndarray:
        """(n, D) raw image embeddings of prepared crops (as `ImageTower.forward`), on one BLAS thread
        (`single_blas_thread`: the pipeline segments the next frame on the other core meanwhile)."""
        with single_blas_thread():
            return self._image(crops)

    def _image(self, crops: PreparedCrops) -> np.ndarray:
        x = _scaled(crops.image)
        for block in self.features:
            x = block(x)
        n, h, w, c = x.shape  # adaptive 2×2 average pool, flattened channel-major as torch does
        grid = x.reshape(n, 2, h // 2, 2, w // 2, c).mean(axis=(2, 4), dtype=np.float32)
        parts = [grid.transpose(0, 3, 1, 2).reshape(n, -1)]
        if self.texture:
            t = _scaled(crops.patch)
            for block in self.texture:
                t = block(t)
            parts.append(t.mean(axis=(1, 2), dtype=np.float32))
        if self.cfg.aspect:
            parts.append(crops.aspect[:, None].astype(np.float32))
        (w1, b1), (w2, b2) = self.head
        hidden = np.concatenate(parts, 1) @ w1 + b1
        return np.maximum(hidden, 0.0, out=hidden) @ w2 + b2

    def text(self, ids: np.ndarray) -> np.ndarray:
        """(n, D) raw text embeddings of right-padded token ids (n, L), 0 = padding (as `TextTower`)."""
        weight = np.logaddexp(0.0, self.salience[ids]).astype(np.float32) * (ids > 0)  # softplus
        pooled = (weight[..., None] * self.embed[ids]).sum(1) / np.maximum(weight.sum(1, keepdims=True), 1e-6)
        (w1, b1), (w2, b2) = self.mlp
        hidden = pooled @ w1 + b1
        residual = np.maximum(hidden, 0.0, out=hidden) @ w2 + b2
        return (pooled + residual) @ self.proj[0] + self.proj[1]


def pad_ids(rows: list[list[int]]) -> np.ndarray:
    """Right-pad token id lists with 0 into one (n, max_len) int64 array."""
    out = np.zeros((len(rows), max(1, max(map(len, rows), default=1))), dtype=np.int64)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out
