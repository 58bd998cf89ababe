"""What defines the demo encoder apart from any tensor library: its vocabulary, its network's sizes,
how a crop becomes the network's input, and where the trained weights are.

The weights are a safetensors file of the torch state dict (`<name>.safetensors`) with a JSON beside it
(vocabulary, `TowerConfig`, merge calibration, training record); both `demo_numpy` (inference, no torch)
and `demo_torch` (training, CUDA) read them. `.pt` state dicts written by earlier versions still load.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from search3d_rec.errors import InputError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "demo_encoder.safetensors"
RETRAIN_HINT = "python examples/train_demo_encoder.py --seed 0 --out search3d_rec/encoders/weights/demo_encoder.safetensors"
_PUNCT = re.compile(r"[^a-z0-9]+")
MAX_LOG_ASPECT = 2.0


def words_of(text: str) -> list[str]:
    """Lower-case, punctuation stripped (hyphens and apostrophes become spaces), split on whitespace."""
    return _PUNCT.sub(" ", text.lower()).split()


@dataclass
class Vocabulary:
    """Closed word list; `aliases` maps other surface forms (plurals, adjectives) onto listed words."""

    words: list[str]
    aliases: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.index = {w: i + 1 for i, w in enumerate(self.words)}  # 0 = padding

    def __len__(self) -> int:
        return len(self.words) + 1

    def unknown(self, text: str) -> list[str]:
        """Words of `text` outside the vocabulary, in order of appearance, without repeats."""
        return list(dict.fromkeys(w for w in words_of(text) if self.aliases.get(w, w) not in self.index))

    def ids(self, text: str) -> list[int]:
        """Token ids of `text`; InputError naming the unknown words, if any."""
        self.check(text)
        return [self.index[self.aliases.get(w, w)] for w in words_of(text)]

    def check(self, text: str) -> None:
        if not words_of(text):
            raise InputError(f"query {text!r} has no words; the demo encoder needs e.g. 'seat of the chair'")
        bad = self.unknown(text)
        if bad:
            raise InputError(
                f"the demo encoder does not know {', '.join(repr(w) for w in bad)} (closed vocabulary of the "
                "synthetic rooms); open-vocabulary queries need SigLIP (`--encoder siglip`)"
            )

    def to_json(self) -> dict:
        return {"words": self.words, "aliases": self.aliases}


@dataclass(frozen=True)
class TowerConfig:
    """Sizes of both towers; stored in the weights' JSON so that a checkpoint rebuilds its own network.

    `patch_size` > 0 adds a texture branch that sees the crop's centre at the camera's own resolution
    (a sofa 200 px wide shrunk to 64 px loses the weave that tells fabric from leather); `aspect` feeds the
    crop's log aspect ratio to the head (square resizing hides that a sofa is wider than an armchair).
    Checkpoints written before either existed load with both off."""

    image_size: int = 64
    channels: tuple[int, ...] = (24, 48, 96, 192)
    word_dim: int = 128
    embed_dim: int = 256
    patch_size: int = 48
    patch_channels: tuple[int, ...] = (24, 48, 96)
    aspect: bool = True

    @classmethod
    def from_json(cls, d: dict) -> TowerConfig:
        return cls(
            d["image_size"],
            tuple(d["channels"]),
            d["word_dim"],
            d["embed_dim"],
            d.get("patch_size", 0),
            tuple(d.get("patch_channels", cls.patch_channels)),
            d.get("aspect", False),
        )

    def to_json(self) -> dict:
        return {
            "image_size": self.image_size,
            "channels": list(self.channels),
            "word_dim": self.word_dim,
            "embed_dim": self.embed_dim,
            "patch_size": self.patch_size,
            "patch_channels": list(self.patch_channels),
            "aspect": self.aspect,
        }


@dataclass
class PreparedCrops:
    """The network inputs of many crops, kept as uint8 (training holds tens of thousands of them);
    `demo_torch.image_inputs` turns them into tensors."""

    image: np.ndarray  # (n, S, S, 3) uint8
    patch: np.ndarray | None  # (n, P, P, 3) uint8
    aspect: np.ndarray  # (n,) float32


def texture_patch(img: np.ndarray, size: int) -> np.ndarray:
    """The size×size centre of a crop at the camera's resolution; a crop smaller than that is first
    enlarged (bilinear) until its short side is `size`."""
    h, w = img.shape[:2]
    if min(h, w) < size:
        s = size / min(h, w)
        img = cv2.resize(
            img, (max(size, round(w * s)), max(size, round(h * s))), interpolation=cv2.INTER_LINEAR
        )
        h, w = img.shape[:2]
    y, x = (h - size) // 2, (w - size) // 2
    return np.ascontiguousarray(img[y : y + size, x : x + size])


def prepare(images: list[np.ndarray], cfg: TowerConfig) -> PreparedCrops:
    """Deterministic network inputs of raw RGB crops: square INTER_AREA resize, texture patch, aspect."""
    resized = np.stack(
        [cv2.resize(img, (cfg.image_size,) * 2, interpolation=cv2.INTER_AREA) for img in images]
    )
    patch = np.stack([texture_patch(img, cfg.patch_size) for img in images]) if cfg.patch_size else None
    aspect = np.array([np.log(img.shape[1] / img.shape[0]) for img in images], np.float32)
    return PreparedCrops(resized, patch, aspect.clip(-MAX_LOG_ASPECT, MAX_LOG_ASPECT))


def read_checkpoint(path: Path) -> tuple[dict[str, np.ndarray], Vocabulary, dict]:
    """(state dict as numpy arrays, vocabulary, metadata) from `<name>.safetensors` (or an older `.pt`)
    and `<name>.json`."""
    path = Path(path)
    meta_path = path.with_suffix(".json")
    if not path.is_file() or not meta_path.is_file():
        raise InputError(
            f"demo encoder weights not found at {path} (+ .json); rebuild them with `{RETRAIN_HINT}`"
        )
    try:
        meta = json.loads(meta_path.read_text())
        vocab = Vocabulary(meta["vocabulary"]["words"], meta["vocabulary"]["aliases"])
        TowerConfig.from_json(meta["config"])
    except (ValueError, KeyError, TypeError) as err:
        raise InputError(
            f"{meta_path}: not a demo encoder description ({err}); rebuild with `{RETRAIN_HINT}`"
        ) from err
    if path.suffix == ".pt":  # written before the weights moved to safetensors: needs torch to read
        import torch

        state = {k: v.numpy() for k, v in torch.load(path, map_location="cpu", weights_only=True).items()}
    else:
        from safetensors import SafetensorError
        from safetensors.numpy import load_file

        try:
            state = load_file(str(path))
        except (SafetensorError, OSError, ValueError) as err:
            raise InputError(
                f"{path}: unreadable demo encoder weights ({err}); rebuild with `{RETRAIN_HINT}`"
            ) from err
    return state, vocab, meta
