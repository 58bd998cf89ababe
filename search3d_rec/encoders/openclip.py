"""OpenCLIP models (optional extra `openclip`), e.g. `ViT-SO400M-14-SigLIP` with `webli` weights.

`open_clip` is imported only when this encoder is built, so the package works without it. Images go
through the model's own preprocessing transform; texts through its own tokenizer.
"""

from __future__ import annotations

import numpy as np
import torch

from search3d_rec.encoders.base import Encoder, go_offline
from search3d_rec.errors import InputError

DEFAULT_MODEL = "ViT-SO400M-14-SigLIP"
DEFAULT_PRETRAINED = "webli"
_INSTALL = "install the extra: pip install 'search3d-rec[openclip]'"


def _import_open_clip():
    go_offline()  # weights from the Hugging Face cache only, unless downloads are allowed
    try:
        import open_clip
    except ImportError as err:
        raise InputError(f"the openclip encoder needs the open_clip package; {_INSTALL}") from err
    return open_clip


class OpenClipEncoder(Encoder):
    """An open_clip model + pretrained tag behind the `Encoder` interface."""

    def __init__(
        self,
        model: str = DEFAULT_MODEL,
        pretrained: str | None = DEFAULT_PRETRAINED,
        *,
        device: str = "auto",
        batch_size: int = 32,
    ) -> None:
        super().__init__(device=device, batch_size=batch_size)
        open_clip = _import_open_clip()
        try:
            net, _, preprocess = open_clip.create_model_and_transforms(model, pretrained=pretrained or None)
            self.tokenizer = open_clip.get_tokenizer(model)
        except RuntimeError as err:
            if "Unknown model" in str(err) or "not found" in str(err).lower():
                raise InputError(f"open_clip has no model {model!r} with weights {pretrained!r}: {err}") from err
            raise InputError(self._missing(model, pretrained)) from err
        except (OSError, ValueError) as err:
            raise InputError(self._missing(model, pretrained)) from err
        self.model = net.to(self.device).eval()
        self.preprocess = preprocess
        with torch.inference_mode():
            self.dim = int(self.model.encode_text(self.tokenizer(["a"]).to(self.device)).shape[-1])
        self.name = f"openclip:{model}" + (f":{pretrained}" if pretrained else "")
        # 0.13 is the paper's value for SigLIP; recalibrate it for CLIP-style models (larger cosines).
        self.merge_threshold = 0.13

    @staticmethod
    def _missing(model: str, pretrained: str | None) -> str:
        return (
            f"open_clip weights {model}:{pretrained} not found locally; fetch them once with "
            f"`SEARCH3D_REC_ALLOW_DOWNLOAD=1 search3d-rec query SCENE --encoder openclip:{model}:{pretrained} "
            "--query test` on a machine with network access, or use `--encoder demo`, which works offline"
        )

    def _embed_images(self, images: list[np.ndarray]) -> torch.Tensor:
        from PIL import Image

        batch = torch.stack([self.preprocess(Image.fromarray(img)) for img in images]).to(self.device)
        return self.model.encode_image(batch)

    def _embed_texts(self, texts: list[str]) -> torch.Tensor:
        return self.model.encode_text(self.tokenizer(texts).to(self.device))
