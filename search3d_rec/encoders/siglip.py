"""SigLIP / SigLIP2 through `transformers` — the encoder of the paper (So400m/14 at 224 px, 1152-d).

Faithful to the original model: texts are padded to the text tower's full length (`padding="max_length"`,
16 tokens for the default checkpoint; the tower pools the last position) and only `input_ids` are fed (the
original has no attention mask). Images go through the checkpoint's own processor (square resize, mean/std
0.5). Weights are loaded from a local directory or the Hugging Face cache; a missing checkpoint is one
InputError line, never a hub stack trace.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from search3d_rec.encoders.base import Encoder, downloads_allowed, go_offline
from search3d_rec.errors import InputError

if TYPE_CHECKING:
    import torch

DEFAULT_MODEL = "google/siglip-so400m-patch14-224"
_WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin")


def missing_weights_message(model_id: str) -> str:
    """The one-line error for a checkpoint that is not available here (nothing is downloaded at run time
    unless SEARCH3D_REC_ALLOW_DOWNLOAD=1)."""
    return (
        f"SigLIP weights for {model_id} not found locally; download them with "
        f"`huggingface-cli download {model_id}` (or pass a local directory), "
        "or use `--encoder demo`, which works offline"
    )


def is_available_locally(model_id: str) -> bool:
    """True when `model_id` is a checkpoint directory or is fully in the Hugging Face cache."""
    path = Path(model_id).expanduser()
    if path.is_dir():
        return (path / "config.json").is_file() and any((path / f).is_file() for f in _WEIGHT_FILES)
    if _looks_like_path(model_id):
        return False
    from huggingface_hub import try_to_load_from_cache  # reads the cache only, never the network

    def cached(name: str) -> bool:
        try:
            return isinstance(try_to_load_from_cache(model_id, name), str)
        except Exception:  # malformed repo id and the like
            return False

    return cached("config.json") and any(cached(f) for f in _WEIGHT_FILES)


def _looks_like_path(model_id: str) -> bool:
    """A hub id is `name` or `org/name`; anything else is meant as a directory."""
    return model_id.startswith((".", "/", "~")) or model_id.count("/") > 1 or "\\" in model_id


def _offline() -> bool:
    return not downloads_allowed() or os.environ.get("HF_HUB_OFFLINE", "0").lower() in ("1", "true", "yes")


class SiglipEncoder(Encoder):
    """A SigLIP or SigLIP2 checkpoint (hub id or local directory) behind the `Encoder` interface."""

    merge_threshold = 0.13  # paper value, tuned for SigLIP's small cosines

    def __init__(
        self,
        model_id: str = DEFAULT_MODEL,
        *,
        device: str = "auto",
        batch_size: int = 32,
        allow_download: bool | None = None,
    ) -> None:
        super().__init__(device=device, batch_size=batch_size)
        self.model_id = model_id
        if allow_download is None:
            allow_download = not _offline()
        if not allow_download:
            go_offline()  # the hub libraries must not try the network, not even to check for updates
        local = is_available_locally(model_id)
        is_dir = _looks_like_path(model_id) or Path(model_id).expanduser().exists()
        if not local and (is_dir or not allow_download):
            raise InputError(missing_weights_message(model_id))
        self.model, self.tokenizer, self.processor = _load(model_id, local_files_only=local)
        self.model.to(self.device).eval()
        text_cfg = self.model.config.text_config
        self.max_length = int(text_cfg.max_position_embeddings)
        self.dim = int(getattr(text_cfg, "projection_size", None) or text_cfg.hidden_size)
        self.name = f"siglip:{model_id}"

    @classmethod
    def from_model(
        cls, model, tokenizer, processor, *, name: str, device: str = "cpu", batch_size: int = 32
    ) -> SiglipEncoder:
        """Wrap an in-memory SigLIP model (benchmarks and tests, e.g. an architecture built from its config
        with random weights to measure speed); never used to pick an encoder for a run."""
        enc = cls.__new__(cls)
        Encoder.__init__(enc, device=device, batch_size=batch_size)
        enc.model_id = name
        enc.model, enc.tokenizer, enc.processor = model.to(enc.device).eval(), tokenizer, processor
        text_cfg = model.config.text_config
        enc.max_length = int(text_cfg.max_position_embeddings)
        enc.dim = int(getattr(text_cfg, "projection_size", None) or text_cfg.hidden_size)
        enc.name = f"siglip:{name}"
        return enc

    def check_query(self, text: str) -> None:
        """Refuse empty queries and queries longer than the text tower (they would be truncated)."""
        super().check_query(text)
        n = len(self.tokenizer(text, add_special_tokens=True)["input_ids"])
        if n > self.max_length:
            raise InputError(
                f"query {text!r} is {n} tokens but {self.model_id} encodes at most {self.max_length}; shorten it"
            )

    def tokenize(self, texts: list[str]) -> torch.Tensor:
        """input_ids padded to the tower's full length, as the model was trained."""
        ids = self.tokenizer(
            texts, padding="max_length", max_length=self.max_length, truncation=True, return_tensors="pt"
        )["input_ids"]
        if ids.shape[1] != self.max_length:
            raise RuntimeError(f"tokenizer returned {ids.shape[1]} positions, expected {self.max_length}")
        return ids

    def _embed_texts(self, texts: list[str]) -> torch.Tensor:
        ids = self.tokenize(texts).to(self.device)
        return _pooled(self.model.get_text_features(input_ids=ids))

    def _embed_images(self, images: list[np.ndarray]) -> torch.Tensor:
        # crops are (h, w, 3); without the format a 3-px-tall crop (3, w, 3) is read as channels-first
        import torch

        inputs = self.processor(images=images, return_tensors="pt", input_data_format="channels_last")
        inputs = {k: v.to(self.device) for k, v in inputs.items() if isinstance(v, torch.Tensor)}
        return _pooled(self.model.get_image_features(**inputs))


def _pooled(out: object) -> torch.Tensor:
    """transformers 5.x returns an output object (projected embedding in `.pooler_output`); 4.x a tensor."""
    import torch

    return out if isinstance(out, torch.Tensor) else out.pooler_output


def _load(model_id: str, *, local_files_only: bool) -> tuple:
    """(model, tokenizer, image processor); any hub/file error becomes the one-line InputError."""
    from transformers import AutoImageProcessor, AutoModel, AutoTokenizer
    from transformers.utils import logging as hf_logging

    verbosity = hf_logging.get_verbosity()
    hf_logging.set_verbosity_error()  # hides "falling back to the PIL processor" and progress chatter
    try:
        model = AutoModel.from_pretrained(model_id, local_files_only=local_files_only)
        tokenizer = AutoTokenizer.from_pretrained(model_id, local_files_only=local_files_only)
        processor = AutoImageProcessor.from_pretrained(model_id, local_files_only=local_files_only)
    except (OSError, ValueError) as err:
        raise InputError(missing_weights_message(model_id)) from err
    finally:
        hf_logging.set_verbosity(verbosity)
    if not hasattr(model, "get_text_features") or not hasattr(getattr(model, "config", None), "text_config"):
        raise InputError(
            f"{model_id} is not a SigLIP-style dual encoder; pass a SigLIP or SigLIP2 checkpoint"
        )
    return model, tokenizer, processor
