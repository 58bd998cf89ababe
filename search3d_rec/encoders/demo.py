"""The offline demo encoder: a small CNN image tower and a word-embedding text tower, trained
contrastively on crops of the procedural rooms (`loaders.synthetic`) and shipped with the package.

It knows only the closed vocabulary of those rooms (object classes, part names, materials and their
adjectives, colours, a few function words, simple plurals). A query with any other word is refused with
one InputError line — words are never silently dropped. For open vocabulary use SigLIP.

Inference is deterministic: crops resized to the input size with cv2.INTER_AREA, scaled to [-1, 1]
(`prepare`, which training uses too). On the CPU the network runs in numpy (`demo_numpy`: torch is never
imported, which keeps about 180 MB and 1.6 s out of a run); `--device cuda` runs it in torch
(`demo_torch`). `train_demo.py` reproduces the shipped weights from a seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from search3d_rec.encoders.base import Encoder, resolve_device
from search3d_rec.encoders.demo_numpy import NumpyDemoNet, pad_ids
from search3d_rec.encoders.demo_spec import (  # re-exported: the demo encoder's public names
    DEFAULT_WEIGHTS,
    MAX_LOG_ASPECT,
    RETRAIN_HINT,
    WEIGHTS_DIR,
    PreparedCrops,
    TowerConfig,
    Vocabulary,
    prepare,
    read_checkpoint,
    texture_patch,
    words_of,
)
from search3d_rec.errors import InputError

if TYPE_CHECKING:
    from search3d_rec.encoders.demo_torch import DemoModel

BACKENDS = ("auto", "numpy", "torch")

__all__ = [
    "DEFAULT_WEIGHTS",
    "MAX_LOG_ASPECT",
    "RETRAIN_HINT",
    "WEIGHTS_DIR",
    "DemoEncoder",
    "PreparedCrops",
    "TowerConfig",
    "Vocabulary",
    "prepare",
    "read_checkpoint",
    "texture_patch",
    "words_of",
]


class DemoEncoder(Encoder):
    """The shipped offline encoder (256-d), closed vocabulary; see the module docstring."""

    def __init__(
        self,
        weights: str | Path | None = None,
        *,
        device: str = "auto",
        batch_size: int = 16,
        backend: str = "auto",
    ) -> None:
        """`backend`: "numpy" (CPU), "torch" (the device torch picks for `device`), or "auto": numpy
        unless `device` is "cuda"."""
        if backend not in BACKENDS:
            raise InputError(f"unknown demo encoder backend {backend!r}; use one of {', '.join(BACKENDS)}")
        if backend == "numpy" and device == "cuda":
            raise InputError(
                "the numpy backend of the demo encoder runs on the CPU; use --device cpu or auto"
            )
        self._backend = backend
        super().__init__(device=device, batch_size=batch_size)
        self.weights = Path(weights) if weights else DEFAULT_WEIGHTS
        state, vocab, meta = read_checkpoint(self.weights)
        self._setup(state, vocab, meta, TowerConfig.from_json(meta["config"]))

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
        """Wrap an in-memory torch model (training, benchmarks) without a checkpoint on disk."""
        from search3d_rec.encoders.demo_torch import state_of

        enc = cls.__new__(cls)
        enc._backend = "auto"
        Encoder.__init__(enc, device=device, batch_size=batch_size)
        enc.weights = None
        enc._setup(state_of(model), vocab, meta or {}, model.cfg)
        return enc

    def _resolve_device(self, device: str):
        """The CPU (numpy, no torch) for 'auto' and 'cpu': the network is small, a GPU buys nothing for
        it; 'cuda' runs the torch network there."""
        if device in ("auto", "cpu") and self._backend != "torch":
            return "cpu"
        return resolve_device(device)

    def _setup(self, state: dict[str, np.ndarray], vocab: Vocabulary, meta: dict, cfg: TowerConfig) -> None:
        self.vocab, self.meta, self.cfg = vocab, meta, cfg
        self.uses_torch = not isinstance(self.device, str)  # "cpu": the numpy network
        if not self.uses_torch:
            self._net = NumpyDemoNet(state, cfg)
        else:
            from search3d_rec.encoders.demo_torch import image_inputs, inference_tower, model_from_state

            self._inputs_of = image_inputs

            model = model_from_state(state, vocab, {"config": cfg.to_json()}).to(self.device)
            self._image_tower, self._text_tower = inference_tower(model.image), model.text
        self.dim = cfg.embed_dim
        self.name = "demo"
        # Calibrated on fused segment features of held-out rooms when the weights were trained
        # (search3d_rec.cli.calibrate; "merge_calibration_fused" in the weights' JSON).
        self.merge_threshold = float(meta.get("merge_threshold", 0.5))

    def _inference(self):
        if not self.uses_torch:
            import contextlib

            return contextlib.nullcontext()
        return super()._inference()

    def check_query(self, text: str) -> None:
        super().check_query(text)
        self.vocab.check(text)

    def _embed_images(self, images: list[np.ndarray]):
        prepared = prepare(images, self.cfg)
        if not self.uses_torch:
            return self._net.image(prepared)
        return self._image_tower(self._inputs_of(prepared).to(self.device))

    def _embed_texts(self, texts: list[str]):
        ids = pad_ids([self.vocab.ids(t) for t in texts])
        if not self.uses_torch:
            return self._net.text(ids)
        import torch

        return self._text_tower(torch.from_numpy(ids).to(self.device))
