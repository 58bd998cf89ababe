"""Vision-language encoders behind one interface (see base.py).

    enc = get_encoder("auto")            # SigLIP when its weights are local, else the offline demo encoder
    enc.encode_images(crops)             # (n, enc.dim) float32, unit rows
    enc.encode_texts(["seat of the chair"])

Specs: "auto", "siglip", "siglip:MODEL_ID_OR_DIR", "openclip:MODEL[:PRETRAINED]", "demo".
"""

from __future__ import annotations

import logging

from search3d_rec.encoders.base import Encoder
from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")

SPEC_FORMS = ("auto", "siglip", "siglip:MODEL_ID_OR_DIR", "openclip:MODEL[:PRETRAINED]", "demo")

__all__ = ["Encoder", "SPEC_FORMS", "get_encoder"]


def get_encoder(
    spec: str = "auto", device: str = "auto", *, batch_size: int | None = None, **options
) -> Encoder:
    """Build the encoder a spec names; `encoder.reason` says why it was chosen (logged for "auto").
    `batch_size` None keeps each encoder's own default (16 for the demo network: as fast as 64 on a CPU,
    with a quarter of the activations)."""
    if batch_size is not None:
        options["batch_size"] = batch_size
    kind, _, arg = (spec or "").strip().partition(":")
    kind = kind.lower()
    if kind == "auto" and not arg:
        return _auto(device, options.get("batch_size"))
    if kind == "demo" and not arg:
        from search3d_rec.encoders.demo import DemoEncoder

        return _chosen(DemoEncoder(device=device, **options), "requested")
    if kind == "siglip":
        from search3d_rec.encoders.siglip import DEFAULT_MODEL, SiglipEncoder

        enc = SiglipEncoder(arg or DEFAULT_MODEL, device=device, **options)
        return _chosen(enc, "requested")
    if kind == "openclip" and arg:
        from search3d_rec.encoders.openclip import DEFAULT_PRETRAINED, OpenClipEncoder

        model, pretrained = _split_openclip(arg, DEFAULT_PRETRAINED)
        enc = OpenClipEncoder(model, pretrained, device=device, **options)
        return _chosen(enc, "requested")
    raise InputError(f"unknown encoder {spec!r}; use one of: {', '.join(SPEC_FORMS)}")


def _split_openclip(arg: str, default_pretrained: str) -> tuple[str, str | None]:
    """'MODEL[:PRETRAINED]'; an 'hf-hub:org/name' model carries its own weights."""
    if arg.startswith("hf-hub:"):
        return arg, None
    model, _, pretrained = arg.partition(":")
    return model, pretrained or default_pretrained


def _auto(device: str, batch_size: int | None) -> Encoder:
    """SigLIP when its default checkpoint is resolvable locally, otherwise the offline demo encoder."""
    from search3d_rec.encoders.demo import DemoEncoder
    from search3d_rec.encoders.siglip import DEFAULT_MODEL, SiglipEncoder, is_available_locally

    if is_available_locally(DEFAULT_MODEL):
        try:
            enc = SiglipEncoder(
                DEFAULT_MODEL, device=device, batch_size=batch_size or 32, allow_download=False
            )
            return _logged(enc, f"SigLIP weights for {DEFAULT_MODEL} found locally")
        except InputError as err:
            why = f"SigLIP weights for {DEFAULT_MODEL} are cached but failed to load ({err})"
    else:
        why = f"SigLIP weights for {DEFAULT_MODEL} not found locally"
    enc = DemoEncoder(device=device, batch_size=batch_size or 16)
    return _logged(enc, f"{why}; using the offline demo encoder (closed vocabulary of the synthetic rooms)")


def _chosen(enc: Encoder, reason: str) -> Encoder:
    enc.reason = reason
    return enc


def _logged(enc: Encoder, reason: str) -> Encoder:
    log.info("encoder %s: %s", enc.name, reason)
    return _chosen(enc, reason)
