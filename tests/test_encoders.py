"""Encoders: the SigLIP wrapper against transformers itself (tiny random model, no download), the
OpenCLIP extra's errors, get_encoder's specs, and the shipped demo encoder."""

from __future__ import annotations

import logging
import sys

import numpy as np
import pytest
import torch

from search3d_rec.encoders import get_encoder
from search3d_rec.errors import InputError

CORPUS = ["a wooden chair", "the seat of the chair", "door of the cabinet", "a red fabric sofa",
          "metal legs of the table", "black leather", "the lid of the trash can"]


# -- a tiny SigLIP built offline ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_siglip(tmp_path_factory) -> str:
    """A randomly initialised SigLIP (hidden 32, 2 layers, 28 px) with a locally trained SentencePiece
    tokenizer and a SiglipImageProcessor, saved like a hub checkpoint."""
    import sentencepiece as spm
    from transformers import SiglipConfig, SiglipImageProcessor, SiglipModel, SiglipTokenizer

    d = tmp_path_factory.mktemp("tiny_siglip")
    (d / "corpus.txt").write_text("\n".join(CORPUS * 5))
    spm.SentencePieceTrainer.train(
        input=str(d / "corpus.txt"), model_prefix=str(d / "sp"), vocab_size=40, hard_vocab_limit=False,
        pad_id=0, eos_id=1, unk_id=2, bos_id=-1, minloglevel=2,
    )
    tok = SiglipTokenizer(vocab_file=str(d / "sp.model"), model_max_length=16)
    layers = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2)
    cfg = SiglipConfig(
        text_config=dict(vocab_size=tok.vocab_size, max_position_embeddings=16, pad_token_id=1, bos_token_id=None,
                         eos_token_id=1, **layers),
        vision_config=dict(image_size=28, patch_size=14, **layers),
    )
    torch.manual_seed(0)
    SiglipModel(cfg).save_pretrained(d)
    tok.save_pretrained(d)
    SiglipImageProcessor(size={"height": 28, "width": 28}).save_pretrained(d)
    return str(d)


def _reference(model_dir: str, texts: list[str], images: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """transformers' own normalised features, computed the documented way."""
    from transformers import AutoImageProcessor, AutoModel, AutoTokenizer

    model = AutoModel.from_pretrained(model_dir).eval()
    tok = AutoTokenizer.from_pretrained(model_dir)
    proc = AutoImageProcessor.from_pretrained(model_dir)
    with torch.no_grad():
        ids = tok(texts, padding="max_length", max_length=16, truncation=True, return_tensors="pt")["input_ids"]
        t = model.get_text_features(input_ids=ids).pooler_output
        i = model.get_image_features(**proc(images=images, return_tensors="pt")).pooler_output
    return (torch.nn.functional.normalize(t, dim=-1).numpy(), torch.nn.functional.normalize(i, dim=-1).numpy())


def _images(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (int(rng.integers(20, 60)), int(rng.integers(20, 60)), 3), dtype=np.uint8)
            for _ in range(n)]


def test_siglip_matches_transformers(tiny_siglip: str) -> None:
    enc = get_encoder(f"siglip:{tiny_siglip}", device="cpu", batch_size=2)
    assert enc.dim == 32 and enc.max_length == 16 and enc.merge_threshold == pytest.approx(0.13)
    images = _images(5)
    ref_t, ref_i = _reference(tiny_siglip, CORPUS, images)
    t, i = enc.encode_texts(CORPUS), enc.encode_images(images)
    assert t.dtype == np.float32 and t.shape == (len(CORPUS), 32) and i.shape == (5, 32)
    assert np.abs(t - ref_t).max() < 1e-5
    assert np.abs(i - ref_i).max() < 1e-5
    np.testing.assert_allclose(np.linalg.norm(i, axis=1), 1.0, atol=1e-5)


def test_siglip_pads_to_max_length(tiny_siglip: str) -> None:
    """Dynamic padding would change the embedding (the tower pools the last position)."""
    enc = get_encoder(f"siglip:{tiny_siglip}", device="cpu")
    ids = enc.tokenize(["seat"])
    assert ids.shape == (1, 16) and int(ids[0, -1]) == enc.tokenizer.pad_token_id
    with torch.no_grad():
        short = enc.tokenizer(["seat"], return_tensors="pt")["input_ids"]
        dyn = torch.nn.functional.normalize(enc.model.get_text_features(input_ids=short).pooler_output, dim=-1)
    assert np.abs(enc.encode_texts(["seat"]) - dyn.numpy()).max() > 1e-4


def test_siglip_text_cache_and_long_query(tiny_siglip: str) -> None:
    enc = get_encoder(f"siglip:{tiny_siglip}", device="cpu")
    a = enc.encode_texts(["the seat of the chair", "wooden"])
    b = enc.encode_texts(["wooden", "the seat of the chair"])
    assert np.array_equal(a[::-1], b) and len(enc._text_cache) == 2
    with pytest.raises(InputError, match="at most 16"):
        enc.encode_texts(["the metal legs of the wooden table " * 3])


def test_siglip_missing_weights_is_one_line(tmp_path) -> None:
    for spec in (f"siglip:{tmp_path / 'nowhere'}", "siglip:no-such-org/no-such-siglip"):
        with pytest.raises(InputError) as err:
            get_encoder(spec, device="cpu", allow_download=False)
        msg = str(err.value)
        assert "\n" not in msg and "not found locally" in msg and "--encoder demo" in msg
        assert "huggingface-cli download" in msg


# -- OpenCLIP extra ----------------------------------------------------------------------------------------
def test_openclip_not_installed_error(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "open_clip", None)  # makes `import open_clip` fail
    with pytest.raises(InputError, match=r"pip install 'search3d-rec\[openclip\]'"):
        get_encoder("openclip:ViT-SO400M-14-SigLIP:webli", device="cpu")


def test_openclip_missing_weights_offline(monkeypatch) -> None:
    pytest.importorskip("open_clip")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(InputError, match="not found locally"):
        get_encoder("openclip:ViT-B-32:no-such-weights-tag", device="cpu")


# -- get_encoder -------------------------------------------------------------------------------------------
def test_unknown_spec_lists_forms() -> None:
    for spec in ("clip", "demo:x", "openclip", ""):
        with pytest.raises(InputError, match=r"siglip:MODEL_ID_OR_DIR.*openclip:MODEL\[:PRETRAINED\]"):
            get_encoder(spec)


def test_bad_device_and_images(tiny_siglip: str) -> None:
    with pytest.raises(InputError, match="unknown device"):
        get_encoder(f"siglip:{tiny_siglip}", device="tpu")
    enc = get_encoder(f"siglip:{tiny_siglip}", device="cpu")
    with pytest.raises(InputError, match="uint8"):
        enc.encode_images([np.zeros((8, 8, 3), np.float32)])


def test_auto_prefers_local_siglip(tiny_siglip: str, monkeypatch, caplog) -> None:
    import search3d_rec.encoders.siglip as siglip

    monkeypatch.setattr(siglip, "DEFAULT_MODEL", tiny_siglip)
    with caplog.at_level(logging.INFO, logger="search3d_rec"):
        enc = get_encoder("auto", device="cpu")
    assert enc.name == f"siglip:{tiny_siglip}" and "found locally" in enc.reason
    assert any("found locally" in r.getMessage() for r in caplog.records)
