"""The offline demo encoder: a small CNN image tower and a word-embedding text tower, trained
contrastively on crops of the procedural rooms (`loaders.synthetic`) and shipped with the package.

It knows only the closed vocabulary of those rooms (object classes, part names, materials and their
adjectives, colours, a few function words, simple plurals). A query with any other word is refused with
one InputError line — words are never silently dropped. For open vocabulary use SigLIP.

Inference is deterministic: eval mode, crops resized to the input size with cv2.INTER_AREA, scaled to
[-1, 1] (`prepare`, which training uses too). `train_demo.py` reproduces the shipped weights from a seed.
"""

from __future__ import annotations

import copy
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from search3d_rec.encoders.base import Encoder
from search3d_rec.errors import InputError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "demo_encoder.pt"
RETRAIN_HINT = (
    "python examples/train_demo_encoder.py --seed 0 --out search3d_rec/encoders/weights/demo_encoder.pt"
)
_PUNCT = re.compile(r"[^a-z0-9]+")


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


def _conv_block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(2),
    )


class ImageTower(nn.Module):
    """Conv blocks (each halves the resolution) → 2×2 average pool (keeps coarse layout), joined by the
    texture branch's globally pooled features and the log aspect ratio when configured → MLP."""

    def __init__(self, cfg: TowerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        chans = (3, *cfg.channels)
        self.features = nn.Sequential(
            *[_conv_block(a, b) for a, b in zip(chans[:-1], chans[1:], strict=True)]
        )
        self.pool = nn.AdaptiveAvgPool2d(2)
        width = 4 * chans[-1] + int(cfg.aspect)
        self.texture = None
        if cfg.patch_size:
            tex = (3, *cfg.patch_channels)
            blocks = [_conv_block(a, b) for a, b in zip(tex[:-1], tex[1:], strict=True)]
            self.texture = nn.Sequential(*blocks, nn.AdaptiveAvgPool2d(1), nn.Flatten())
            width += tex[-1]
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(width, 2 * cfg.embed_dim),
            nn.ReLU(inplace=True),
            nn.Linear(2 * cfg.embed_dim, cfg.embed_dim),
        )

    def forward(self, inputs: ImageInputs) -> torch.Tensor:
        feats = [self.pool(self.features(inputs.image)).flatten(1)]
        if self.texture is not None:
            feats.append(self.texture(inputs.patch))
        if self.cfg.aspect:
            feats.append(inputs.aspect[:, None])
        return self.head(torch.cat(feats, 1))


class TextTower(nn.Module):
    """Weighted mean of word embeddings (a learned salience per word, so 'the'/'of' weigh little while
    every content word keeps its identity), then a residual MLP and a projection."""

    def __init__(self, vocab_size: int, cfg: TowerConfig) -> None:
        super().__init__()
        self.embed = nn.Embedding(vocab_size, cfg.word_dim, padding_idx=0)
        self.salience = nn.Embedding(vocab_size, 1)
        nn.init.zeros_(self.salience.weight)
        self.mlp = nn.Sequential(
            nn.Linear(cfg.word_dim, 2 * cfg.word_dim),
            nn.ReLU(inplace=True),
            nn.Linear(2 * cfg.word_dim, cfg.word_dim),
        )
        self.proj = nn.Linear(cfg.word_dim, cfg.embed_dim)

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        w = nn.functional.softplus(self.salience(ids)).squeeze(-1) * (ids > 0)
        pooled = (w.unsqueeze(-1) * self.embed(ids)).sum(1) / w.sum(1, keepdim=True).clamp_min(1e-6)
        return self.proj(pooled + self.mlp(pooled))


class DemoModel(nn.Module):
    """Both towers and the learned temperature (logit scale, in log space as in CLIP)."""

    def __init__(self, vocab_size: int, cfg: TowerConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.image = ImageTower(cfg)
        self.text = TextTower(vocab_size, cfg)
        self.logit_scale = nn.Parameter(torch.tensor(float(np.log(10.0))))


MAX_LOG_ASPECT = 2.0


@dataclass
class ImageInputs:
    """What the image tower sees of a batch of crops: the square-resized crop (n, 3, S, S), the native-
    resolution centre patch (n, 3, P, P) or None, and the log aspect ratio log(w / h) (n,)."""

    image: torch.Tensor
    patch: torch.Tensor | None
    aspect: torch.Tensor

    def to(self, device) -> ImageInputs:
        return ImageInputs(
            self.image.to(device),
            None if self.patch is None else self.patch.to(device),
            self.aspect.to(device),
        )


@dataclass
class PreparedCrops:
    """`ImageInputs` of many crops kept as uint8 (training holds tens of thousands of them)."""

    image: np.ndarray  # (n, S, S, 3) uint8
    patch: np.ndarray | None  # (n, P, P, 3) uint8
    aspect: np.ndarray  # (n,) float32

    def inputs(self, idx=slice(None)) -> ImageInputs:
        """Float tensors in [-1, 1] (mean/std 0.5, fixed) of the crops `idx`."""
        patch = None if self.patch is None else _scaled(self.patch[idx])
        return ImageInputs(_scaled(self.image[idx]), patch, torch.from_numpy(np.asarray(self.aspect[idx])))


def _scaled(batch: np.ndarray) -> torch.Tensor:
    """(n, 3, H, W) float in [-1, 1], channels-last in memory (the NHWC array seen through a permute)."""
    return torch.from_numpy(np.ascontiguousarray(batch)).permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)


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


def _fold_block(block: nn.Sequential) -> nn.Sequential:
    """Conv → BatchNorm (eval statistics) → ReLU → MaxPool as one biased conv → MaxPool → ReLU.

    Folding the normalisation into the conv weights removes a pass over the largest activations, and
    ReLU after the pool runs on a quarter of the values (max and ReLU commute, so that step is exact)."""
    conv, bn, _, pool = block
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    fused = nn.Conv2d(
        conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding, bias=True
    )
    fused.weight.data = (conv.weight * scale[:, None, None, None]).detach().clone()
    fused.bias.data = (bn.bias - bn.running_mean * scale).detach().clone()
    return nn.Sequential(fused, pool, nn.ReLU(inplace=True))


def inference_tower(tower: ImageTower) -> ImageTower:
    """A copy of the image tower for inference only: every conv block folded (`_fold_block`), weights
    channels-last (the layout `_scaled` produces). Embeddings equal the training form's to ~1e-6."""
    fast = copy.deepcopy(tower).eval()
    fast.features = nn.Sequential(*[_fold_block(b) for b in tower.features])
    if tower.texture is not None:
        blocks = [m for m in tower.texture if isinstance(m, nn.Sequential)]
        rest = [m for m in tower.texture if not isinstance(m, nn.Sequential)]
        fast.texture = nn.Sequential(*[_fold_block(b) for b in blocks], *rest)
    return fast.to(memory_format=torch.channels_last).requires_grad_(False)


def pad_ids(rows: list[list[int]]) -> torch.Tensor:
    """Right-pad token id lists with 0 into one (n, max_len) int64 tensor."""
    out = torch.zeros((len(rows), max(1, max(map(len, rows), default=1))), dtype=torch.long)
    for i, r in enumerate(rows):
        out[i, : len(r)] = torch.tensor(r, dtype=torch.long)
    return out


def load_checkpoint(path: Path) -> tuple[DemoModel, Vocabulary, dict]:
    """(model in eval mode, vocabulary, metadata) from `<name>.pt` + `<name>.json`."""
    meta_path = path.with_suffix(".json")
    if not path.is_file() or not meta_path.is_file():
        raise InputError(
            f"demo encoder weights not found at {path} (+ .json); rebuild them with `{RETRAIN_HINT}`"
        )
    meta = json.loads(meta_path.read_text())
    vocab = Vocabulary(meta["vocabulary"]["words"], meta["vocabulary"]["aliases"])
    model = DemoModel(len(vocab), TowerConfig.from_json(meta["config"]))
    state = torch.load(path, map_location="cpu", weights_only=True)
    model.load_state_dict({k: v.float() for k, v in state.items()})
    return model.eval(), vocab, meta


class DemoEncoder(Encoder):
    """The shipped offline encoder (256-d), closed vocabulary; see the module docstring."""

    def __init__(
        self, weights: str | Path | None = None, *, device: str = "auto", batch_size: int = 64
    ) -> None:
        super().__init__(device=device, batch_size=batch_size)
        self.weights = Path(weights) if weights else DEFAULT_WEIGHTS
        self._setup(*load_checkpoint(self.weights))

    @classmethod
    def from_model(
        cls,
        model: DemoModel,
        vocab: Vocabulary,
        meta: dict | None = None,
        *,
        device: str = "cpu",
        batch_size: int = 256,
    ) -> DemoEncoder:
        """Wrap an in-memory model (training, benchmarks) without a checkpoint on disk."""
        enc = cls.__new__(cls)
        Encoder.__init__(enc, device=device, batch_size=batch_size)
        enc.weights = None
        enc._setup(model.eval(), vocab, meta or {})
        return enc

    def _setup(self, model: DemoModel, vocab: Vocabulary, meta: dict) -> None:
        self.model, self.vocab, self.meta = model.to(self.device), vocab, meta
        self._image_tower = inference_tower(self.model.image)
        self.dim = model.cfg.embed_dim
        self.name = "demo"
        # Calibrated on fused segment features of held-out rooms when the weights were trained
        # (search3d_rec.cli.calibrate; "merge_calibration_fused" in the weights' JSON).
        self.merge_threshold = float(meta.get("merge_threshold", 0.5))

    def check_query(self, text: str) -> None:
        super().check_query(text)
        self.vocab.check(text)

    def _embed_images(self, images: list[np.ndarray]) -> torch.Tensor:
        return self._image_tower(prepare(images, self.model.cfg).inputs().to(self.device))

    def _embed_texts(self, texts: list[str]) -> torch.Tensor:
        return self.model.text(pad_ids([self.vocab.ids(t) for t in texts]).to(self.device))
