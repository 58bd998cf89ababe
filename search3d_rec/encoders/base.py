"""The encoder interface every vision-language backend implements.

An encoder maps RGB crops and query texts into one embedding space. Both `encode_images` and
`encode_texts` return L2-normalised float32 arrays, computed in batches in eval mode (deterministic), on
CUDA when available. Text embeddings are cached per encoder because search embeds the same queries again
and again.
"""

from __future__ import annotations

import logging
import os
from abc import ABC, abstractmethod
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np

from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")

DEVICES = ("auto", "cpu", "cuda")
ALLOW_DOWNLOAD = "SEARCH3D_REC_ALLOW_DOWNLOAD"  # "1": model weights may be fetched from the network


def downloads_allowed() -> bool:
    """Model loading is strictly offline unless the user sets SEARCH3D_REC_ALLOW_DOWNLOAD=1 (a robot
    without network must fail at once, not retry a model hub for half a minute)."""
    return os.environ.get(ALLOW_DOWNLOAD, "").strip().lower() in ("1", "true", "yes")


def go_offline() -> None:
    """Tell Hugging Face's libraries not to touch the network (read when they are first imported)."""
    if not downloads_allowed():
        os.environ["HF_HUB_OFFLINE"] = "1"
        os.environ["TRANSFORMERS_OFFLINE"] = "1"


def check_device(device: str) -> None:
    if device not in DEVICES:
        raise InputError(f"unknown device {device!r}; use one of {', '.join(DEVICES)}")


def resolve_device(device: str):
    """'auto' → CUDA when available else CPU; 'cuda' without CUDA is a usage error. A torch.device
    (torch is imported here, not at module level: the demo encoder runs without it)."""
    import torch

    check_device(device)
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cuda" and not torch.cuda.is_available():
        raise InputError("device 'cuda' requested but CUDA is not available; use --device cpu (or auto)")
    return torch.device(device)


def check_images(images: Sequence[np.ndarray]) -> None:
    """Every image must be a non-empty HxWx3 uint8 RGB array."""
    for i, img in enumerate(images):
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            got = f"{type(img).__name__} {getattr(img, 'shape', '')} {getattr(img, 'dtype', '')}".strip()
            raise InputError(f"image {i} must be an HxWx3 uint8 RGB array, got {got}")
        if img.shape[0] == 0 or img.shape[1] == 0:
            raise InputError(f"image {i} is empty ({img.shape[0]}x{img.shape[1]}); crop boxes must have area")


class Encoder(ABC):
    """Base class: batching, normalisation, the text cache and query checks.

    Subclasses set `name` (a spec `get_encoder` accepts, so a scene file can rebuild its encoder) and
    `dim`, and implement `_embed_images` / `_embed_texts` (raw, unnormalised
    embeddings of one batch). `merge_threshold` is the cosine above which two neighbouring segments are
    merged (paper: 0.13 for SigLIP); `reason` says why `get_encoder` picked this encoder.
    """

    name: str = ""
    dim: int = 0
    merge_threshold: float = 0.13
    reason: str = ""

    def __init__(self, *, device: str = "auto", batch_size: int = 32, text_cache_size: int = 4096) -> None:
        if batch_size < 1:
            raise InputError(f"batch size must be ≥ 1, got {batch_size}")
        check_device(device)
        self.device = self._resolve_device(device)
        self.batch_size = int(batch_size)
        self._text_cache: OrderedDict[str, np.ndarray] = OrderedDict()
        self._text_cache_size = int(text_cache_size)

    # -- what subclasses provide ------------------------------------------------------------------------
    @abstractmethod
    def _embed_images(self, images: list[np.ndarray]):
        """(n, dim) raw embeddings (torch tensor or numpy array) of one batch of RGB uint8 images."""

    @abstractmethod
    def _embed_texts(self, texts: list[str]):
        """(n, dim) raw embeddings (torch tensor or numpy array) of one batch of texts."""

    def _resolve_device(self, device: str):
        """Where the model runs: a torch.device by default."""
        return resolve_device(device)

    def _inference(self):
        """The context a forward pass runs in (torch's inference mode by default)."""
        import torch

        return torch.inference_mode()

    def check_query(self, text: str) -> None:
        """Raise InputError (one line) for a query this encoder cannot encode."""
        if not isinstance(text, str) or not text.strip():
            raise InputError(f"query must be non-empty text, got {text!r}")

    def prompt(self, text: str) -> str:
        """The text actually embedded for a user query (identity unless an encoder needs a template)."""
        return text

    # -- public API -------------------------------------------------------------------------------------
    def encode_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """(n, dim) float32 unit vectors for RGB uint8 crops, computed in batches of `batch_size`."""
        images = list(images)
        check_images(images)
        out = np.zeros((len(images), self.dim), dtype=np.float32)
        with self._inference():
            for s in range(0, len(images), self.batch_size):
                emb = self._embed_images(images[s : s + self.batch_size])
                out[s : s + len(emb)] = _unit(emb)
        return out

    def encode_texts(self, texts: Sequence[str]) -> np.ndarray:
        """(n, dim) float32 unit vectors for texts; repeated texts come from an LRU cache."""
        texts = list(texts)
        for t in texts:
            self.check_query(t)
        missing = list(dict.fromkeys(t for t in texts if t not in self._text_cache))
        fresh: dict[str, np.ndarray] = {}
        with self._inference():
            for s in range(0, len(missing), self.batch_size):
                batch = missing[s : s + self.batch_size]
                fresh.update(zip(batch, _unit(self._embed_texts(batch)), strict=True))
        out = np.zeros((len(texts), self.dim), dtype=np.float32)
        for i, t in enumerate(texts):
            out[i] = fresh[t] if t in fresh else self._text_cache[t]
            self._remember(t, out[i].copy())
        return out

    def _remember(self, text: str, emb: np.ndarray) -> None:
        self._text_cache[text] = emb
        self._text_cache.move_to_end(text)
        while len(self._text_cache) > self._text_cache_size:
            self._text_cache.popitem(last=False)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim}, device={getattr(self.device, 'type', self.device)})"


def _unit(emb) -> np.ndarray:
    """Row-wise L2 normalisation in float32, returned as numpy (from a numpy array or a torch tensor).

    A tensor stays in torch (on the encoder's device, before the copy to the host) rather than using
    `search3d_rec.arrays.normalize_rows`: a model's embedding is never all-zero, and the scene's arrays are
    normalised once more with `normalize_rows` where zero rows matter (fused sums, the scene file)."""
    if isinstance(emb, np.ndarray):
        emb = emb.astype(np.float32, copy=False)
        return (emb / np.maximum(np.linalg.norm(emb, axis=-1, keepdims=True), 1e-12)).astype(np.float32)
    emb = emb.detach().float()
    emb = emb / emb.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return emb.cpu().numpy().astype(np.float32, copy=False)
