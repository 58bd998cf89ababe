"""The demo encoder's network in torch: the towers that training fits, and a CUDA inference path.

`DemoModel` = `ImageTower` (conv blocks on the square-resized crop, a texture branch on its native-
resolution centre, the log aspect ratio, an MLP head) + `TextTower` (salience-weighted word embeddings,
residual MLP, projection), trained contrastively by `search3d_rec.cli.training.train_demo`. CPU inference
uses `demo_numpy`, which computes the same function without importing torch.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from search3d_rec.encoders.demo_spec import PreparedCrops, TowerConfig, Vocabulary, read_checkpoint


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


def image_inputs(crops: PreparedCrops, idx=slice(None)) -> ImageInputs:
    """Float tensors in [-1, 1] (mean/std 0.5, fixed) of the crops `idx`."""
    patch = None if crops.patch is None else _scaled(crops.patch[idx])
    return ImageInputs(_scaled(crops.image[idx]), patch, torch.from_numpy(np.asarray(crops.aspect[idx])))


def _scaled(batch: np.ndarray) -> torch.Tensor:
    """(n, 3, H, W) float in [-1, 1], channels-last in memory (the NHWC array seen through a permute)."""
    return torch.from_numpy(np.ascontiguousarray(batch)).permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)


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


def model_from_state(state: dict[str, np.ndarray], vocab: Vocabulary, meta: dict) -> DemoModel:
    """A `DemoModel` in eval mode holding a state dict read by `read_checkpoint`."""
    model = DemoModel(len(vocab), TowerConfig.from_json(meta["config"]))
    model.load_state_dict({k: torch.from_numpy(np.array(v)).float() for k, v in state.items()})
    return model.eval()


def load_checkpoint(path: Path) -> tuple[DemoModel, Vocabulary, dict]:
    """(model in eval mode, vocabulary, metadata) from a weights file and its JSON."""
    state, vocab, meta = read_checkpoint(path)
    return model_from_state(state, vocab, meta), vocab, meta


def state_of(model: DemoModel) -> dict[str, np.ndarray]:
    """The model's state dict as numpy arrays (what `read_checkpoint` returns for a saved model)."""
    return {k: v.detach().cpu().numpy() for k, v in model.state_dict().items()}
