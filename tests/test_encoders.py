"""Encoders: the SigLIP wrapper against transformers itself (tiny random model, no download), the
OpenCLIP extra's errors, get_encoder's specs, and the shipped demo encoder."""

from __future__ import annotations

import logging
import sys

import numpy as np
import pytest
import torch

from search3d_rec.encoders import get_encoder
from search3d_rec.encoders.demo import TowerConfig
from search3d_rec.errors import InputError

CORPUS = [
    "a wooden chair",
    "the seat of the chair",
    "door of the cabinet",
    "a red fabric sofa",
    "metal legs of the table",
    "black leather",
    "the lid of the trash can",
]


TINY_TOWERS = TowerConfig(  # the demo network's shape at a size tests train and save in seconds
    image_size=32, channels=(8, 8, 16, 16), word_dim=16, embed_dim=16, patch_size=16, patch_channels=(8, 8)
)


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
        input=str(d / "corpus.txt"),
        model_prefix=str(d / "sp"),
        vocab_size=40,
        hard_vocab_limit=False,
        pad_id=0,
        eos_id=1,
        unk_id=2,
        bos_id=-1,
        minloglevel=2,
    )
    tok = SiglipTokenizer(vocab_file=str(d / "sp.model"), model_max_length=16)
    layers = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2)
    cfg = SiglipConfig(
        text_config=dict(
            vocab_size=tok.vocab_size,
            max_position_embeddings=16,
            pad_token_id=1,
            bos_token_id=None,
            eos_token_id=1,
            **layers,
        ),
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
        ids = tok(texts, padding="max_length", max_length=16, truncation=True, return_tensors="pt")[
            "input_ids"
        ]
        t = model.get_text_features(input_ids=ids).pooler_output
        i = model.get_image_features(**proc(images=images, return_tensors="pt")).pooler_output
    return (
        torch.nn.functional.normalize(t, dim=-1).numpy(),
        torch.nn.functional.normalize(i, dim=-1).numpy(),
    )


def _images(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [
        rng.integers(0, 256, (int(rng.integers(20, 60)), int(rng.integers(20, 60)), 3), dtype=np.uint8)
        for _ in range(n)
    ]


def test_siglip_reads_thin_crops_as_channels_last(tiny_siglip: str) -> None:
    """A crop 1–3 px tall is (h, w, 3) like every other; the processor alone would guess channels-first."""
    from PIL import Image
    from transformers import AutoModel

    enc = get_encoder(f"siglip:{tiny_siglip}", device="cpu", batch_size=4)
    rng = np.random.default_rng(1)
    crops = [rng.integers(0, 256, shape, dtype=np.uint8) for shape in [(3, 40, 3), (1, 50, 3), (2, 3, 3)]]
    model = AutoModel.from_pretrained(tiny_siglip).eval()
    pixels = []
    for crop in crops:  # the processor's documented steps: bicubic resize, rescale 1/255, (x − 0.5) / 0.5
        small = np.asarray(Image.fromarray(crop).resize((28, 28), Image.BICUBIC), np.float32) / 255.0
        pixels.append(((small - 0.5) / 0.5).transpose(2, 0, 1))
    with torch.no_grad():
        ref = model.get_image_features(pixel_values=torch.from_numpy(np.stack(pixels))).pooler_output
    ref = torch.nn.functional.normalize(ref, dim=-1).numpy()
    np.testing.assert_allclose(enc.encode_images(crops), ref, atol=1e-5)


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


def test_encoder_name_is_a_spec(tiny_siglip: str) -> None:
    """Scene files store `encoder.name` and rebuild the encoder from it."""
    enc = get_encoder(f"siglip:{tiny_siglip}", device="cpu")
    assert get_encoder(enc.name, device="cpu").name == enc.name


def test_siglip_pads_to_max_length(tiny_siglip: str) -> None:
    """Dynamic padding would change the embedding (the tower pools the last position)."""
    enc = get_encoder(f"siglip:{tiny_siglip}", device="cpu")
    ids = enc.tokenize(["seat"])
    assert ids.shape == (1, 16) and int(ids[0, -1]) == enc.tokenizer.pad_token_id
    with torch.no_grad():
        short = enc.tokenizer(["seat"], return_tensors="pt")["input_ids"]
        dyn = torch.nn.functional.normalize(
            enc.model.get_text_features(input_ids=short).pooler_output, dim=-1
        )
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


# -- the offline demo encoder ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def demo():
    return get_encoder("demo", device="cpu")


@pytest.fixture(scope="module")
def held_out_crops():
    """Raw crops of one room never used in training (seed < TRAIN_SEED_START), a few frames."""
    from search3d_rec.cli.training.synthetic_crops import render_crops

    return render_crops([2], frames=4, width=640, height=480)


def test_demo_zero_shot_on_held_out_room(demo, held_out_crops) -> None:
    from search3d_rec.cli.training.synthetic_crops import World
    from search3d_rec.cli.training.train_demo import zero_shot

    res = zero_shot(demo, held_out_crops, World.load())
    assert res["n_object_crops"] >= 10 and res["n_part_crops"] >= 10
    for key in ("object", "material_object", "material_part", "color_object", "color_part"):
        assert res[key] >= 0.6, (key, res)
    for key in ("material_part_clear", "color_part_clear", "color_object_clear"):  # crops of one thing
        assert res[key] >= 0.75, (key, res)
    assert res["part_in_object"] >= 0.4 and res["part_all"] >= 0.4, res


def test_demo_vectors_are_unit_and_deterministic(demo, held_out_crops) -> None:
    from search3d_rec.encoders.demo import DemoEncoder

    crops = list(held_out_crops.images[:40])
    again = DemoEncoder(device="cpu", batch_size=7)
    assert get_encoder(demo.name, device="cpu").name == demo.name == "demo"
    a = demo.encode_images(crops)
    assert a.shape == (40, demo.dim) and a.dtype == np.float32
    assert np.array_equal(a, demo.encode_images(crops)) and np.array_equal(
        a, DemoEncoder(device="cpu").encode_images(crops)
    )
    np.testing.assert_allclose(a, again.encode_images(crops), atol=1e-6)  # other batching, same result
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)
    t = demo.encode_texts(["seat of the chair", "Wooden chairs!", "grey"])
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(t, demo.encode_texts(["seat of the chair", "Wooden chairs!", "grey"]))


def test_demo_refuses_unknown_words_in_one_line(demo) -> None:
    with pytest.raises(InputError) as err:
        demo.encode_texts(["seat of the chair", "the flux capacitor of the chair"])
    msg = str(err.value)
    assert "\n" not in msg and "'flux'" in msg and "'capacitor'" in msg and "--encoder siglip" in msg
    assert "'chair'" not in msg
    with pytest.raises(InputError):
        demo.check_query("?!")


def test_demo_surface_forms_share_words(demo) -> None:
    """Plurals, material adjectives, case and punctuation map onto the same words."""
    assert demo.vocab.ids("wooden legs of the table") == demo.vocab.ids("Wood leg of the TABLE.")
    assert demo.vocab.ids("grey") == demo.vocab.ids("gray")
    a = demo.encode_texts(["wooden legs of the table", "Wood leg of the TABLE.", "grey", "gray"])
    np.testing.assert_allclose(a[0], a[1], atol=1e-6)
    np.testing.assert_allclose(a[2], a[3], atol=1e-6)


def test_demo_merge_threshold_is_calibrated(demo) -> None:
    fused = demo.meta["merge_calibration_fused"]  # the shipped value: best part AP50 on fused features
    assert fused["different_part_median"] < fused["same_part_median"]
    assert demo.merge_threshold < fused["same_part_median"]
    best = max(fused["sweep"], key=lambda r: (round(r["ap50"], 6), r["threshold"]))
    assert demo.merge_threshold == pytest.approx(best["threshold"])
    no_merging = next(r for r in fused["sweep"] if r["threshold"] == pytest.approx(1.0))
    assert best["ap50"] > no_merging["ap50"]  # merging at this threshold helps
    assert demo.merge_threshold != pytest.approx(0.13)


def test_auto_falls_back_to_demo_offline(monkeypatch, caplog) -> None:
    import search3d_rec.encoders.siglip as siglip

    monkeypatch.setattr(siglip, "is_available_locally", lambda model_id: False)
    with caplog.at_level(logging.INFO, logger="search3d_rec"):
        enc = get_encoder("auto", device="cpu")
    assert enc.name == "demo" and "not found locally" in enc.reason and "demo encoder" in enc.reason
    assert sum("demo" in r.getMessage() for r in caplog.records) == 1


def test_demo_missing_weights_error(tmp_path) -> None:
    from search3d_rec.encoders.demo import DemoEncoder

    with pytest.raises(InputError, match="train_demo_encoder.py"):
        DemoEncoder(tmp_path / "none.pt", device="cpu")


def test_captions_and_targets() -> None:
    """Every generated caption is in the vocabulary; targets follow the labels they mention."""
    from search3d_rec.cli.training.synthetic_crops import (
        KIND_OBJECT,
        KIND_PART,
        World,
        build_vocabulary,
        caption,
    )
    from search3d_rec.cli.training.train_demo import target_matrix

    world = World.load()
    vocab = build_vocabulary(world)
    rng = np.random.default_rng(0)
    chair, seat, wood, metal, red = (
        world.objects.index("chair"),
        world.parts.index("seat"),
        world.materials.index("wood"),
        world.materials.index("metal"),
        world.colors.index("red"),
    )
    for _ in range(300):
        text, _ = caption(
            rng, world, int(rng.integers(2)), chair, seat, int(rng.integers(9)), int(rng.integers(13))
        )
        vocab.check(text)
    labels = torch.tensor([[KIND_OBJECT, chair, -1, wood, red], [KIND_PART, chair, seat, metal, red]])
    attrs = torch.tensor([[-1, -1, wood, -1], [chair, -1, -1, -1], [chair, seat, -1, -1]])
    w = target_matrix(labels, attrs, context_weight=0.25)
    assert w.tolist() == [[1.0, 1.0, 0.0], [0.0, 0.25, 1.0]]


def test_crop_labels_follow_the_visible_pixels(tmp_path) -> None:
    """An object crop is labelled with the material/colour covering most of its visible pixels (not its
    largest part's), and every crop records how much of it the labelled thing covers."""
    from search3d_rec.cli.training.synthetic_crops import (
        KIND_OBJECT,
        KIND_PART,
        CropSet,
        PartInfo,
        World,
        frame_crops,
    )

    world = World.load()
    wood, metal = world.materials.index("wood"), world.materials.index("metal")
    brown, silver = world.colors.index("brown"), world.colors.index("silver")
    table, top, leg = world.objects.index("table"), world.parts.index("top"), world.parts.index("leg")
    H, W = 120, 160
    obj = np.full((H, W), -1, np.int32)
    part = np.full((H, W), -1, np.int32)
    obj[20:100, 20:140] = 0
    part[20:40, 20:140] = 10  # a thin wooden top seen edge-on ...
    part[40:100, 20:140] = 11  # ... above a big metal leg frame
    mat = np.where(part == 10, wood, np.where(part == 11, metal, -1)).astype(np.int32)
    col = np.where(part == 10, brown, np.where(part == 11, silver, -1)).astype(np.int32)
    labels = {"object_instance": obj, "part_instance": part, "material": mat, "color_name": col}
    objects = {0: (table, wood, brown)}  # the largest part in 3D is the top
    parts = {10: PartInfo(0, table, top, wood, brown), 11: PartInfo(0, table, leg, metal, silver)}
    rgb = np.zeros((H, W, 3), np.uint8)
    crops = frame_crops(rgb, labels, objects, parts, world, np.random.default_rng(0), 7)
    is_obj = crops.labels[:, 0] == KIND_OBJECT
    assert (
        is_obj.sum() == 3
        and (crops.labels[is_obj, 3] == metal).all()
        and (crops.labels[is_obj, 4] == silver).all()
    )
    assert crops.coverage[is_obj][0] == pytest.approx(1.0)  # level 0 is the tight box ...
    assert crops.images[np.flatnonzero(is_obj)[0]].shape == (80, 120, 3)  # ... cut at the camera's resolution
    assert (np.diff(crops.coverage[is_obj]) < 0).all()  # wider levels hold more background
    tops = (crops.labels[:, 0] == KIND_PART) & (crops.labels[:, 2] == top)
    assert tops.sum() == 1 and 0.5 < crops.coverage[tops][0] < 1.0 and crops.labels[tops, 3][0] == wood
    crops.save(tmp_path / "c.npz")
    back = CropSet.load(tmp_path / "c.npz")
    assert all(np.array_equal(a, b) for a, b in zip(back.images, crops.images, strict=True))
    assert np.array_equal(back.coverage, crops.coverage)
    np.savez(tmp_path / "old.npz", images=crops.images, labels=crops.labels, instance=crops.instance)
    with pytest.raises(InputError, match="older version"):
        CropSet.load(tmp_path / "old.npz")


def test_sampling_weights_favour_rare_materials() -> None:
    from search3d_rec.cli.training.train_demo import sampling_weights

    # kind, obj, part, material, colour: 6 object crops (5 of material 0, 1 of material 3), 2 part crops
    labels = np.array([[0, 0, -1, 0, 0]] * 5 + [[0, 0, -1, 3, 0]] + [[1, 0, 1, 2, 0]] * 2)
    p = sampling_weights(labels, 0.5)
    assert p.sum() == pytest.approx(1.0)
    assert p[labels[:, 0] == 0].sum() == pytest.approx(6 / 8)  # each kind keeps its share
    assert p[5] == pytest.approx(np.sqrt(5) * p[0])  # count ** -0.5
    assert np.allclose(sampling_weights(labels, 0.0), 1 / 8)
    assert sampling_weights(labels, 0.5, object_boost=2.0)[labels[:, 0] == 0].sum() == pytest.approx(12 / 14)
    # object classes too: 3 chairs (class 0) and 1 bed (class 7), all of one material
    labels = np.array([[0, 0, -1, 0, 0]] * 3 + [[0, 7, -1, 0, 0]])
    p = sampling_weights(labels, 0.5, class_balance=1.0)
    assert p[3] == pytest.approx(3 * p[0]) and p.sum() == pytest.approx(1.0)


def test_training_is_reproducible() -> None:
    """Two runs of the training recipe with one seed give identical weights (tiny towers, one room)."""
    from search3d_rec.cli.training.synthetic_crops import World, build_vocabulary, render_crops
    from search3d_rec.cli.training.train_demo import TrainConfig, train
    from search3d_rec.encoders.demo_torch import DemoModel

    world = World.load()
    vocab = build_vocabulary(world)
    data = render_crops([1000], frames=3, width=160, height=120)
    tcfg = TrainConfig(epochs=1, batch_size=16)
    mcfg = TINY_TOWERS
    a, b = (train(data, world, vocab, tcfg, mcfg).state_dict() for _ in range(2))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    torch.manual_seed(tcfg.seed)
    init = DemoModel(len(vocab), mcfg).state_dict()  # what `train` starts from
    assert not torch.equal(init["image.features.0.0.weight"], a["image.features.0.0.weight"])  # it learned


def test_saved_weights_load_into_both_backends(tmp_path) -> None:
    """`train_demo.save` writes safetensors + JSON that the numpy and the torch backends read back exactly."""
    from search3d_rec.cli.training.synthetic_crops import World, build_vocabulary
    from search3d_rec.cli.training.train_demo import save
    from search3d_rec.encoders.demo import DemoEncoder
    from search3d_rec.encoders.demo_torch import DemoModel

    vocab = build_vocabulary(World.load())
    cfg = TINY_TOWERS
    torch.manual_seed(0)
    model = DemoModel(len(vocab), cfg).eval()
    out = tmp_path / "tiny.safetensors"
    save(model, vocab, out, {"merge_threshold": 0.4})
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "tiny.json",
        "tiny.safetensors",
    ]  # no temporary left
    rng = np.random.default_rng(0)
    crops = [
        rng.integers(0, 255, (int(h), int(w), 3), dtype=np.uint8) for h, w in rng.integers(5, 90, (9, 2))
    ]
    on_numpy, on_torch = DemoEncoder(out, device="cpu"), DemoEncoder(out, device="cpu", backend="torch")
    in_memory = DemoEncoder.from_model(model, vocab)
    assert on_numpy.merge_threshold == 0.4 and on_numpy.cfg == cfg
    ref = in_memory.encode_images(crops)
    assert np.abs(on_numpy.encode_images(crops) - ref).max() < 1e-5
    assert np.abs(on_torch.encode_images(crops) - ref).max() < 1e-5
    out.write_bytes(b"not a weights file")
    with pytest.raises(InputError, match="unreadable demo encoder weights"):
        DemoEncoder(out, device="cpu")


def test_demo_inputs_keep_native_texture_and_shape() -> None:
    """The texture patch is the crop's centre at the camera's resolution (enlarged only when the crop is
    smaller than the patch); the aspect input is log(w / h), clipped; configs without them still load."""
    from search3d_rec.encoders.demo import MAX_LOG_ASPECT, TowerConfig, prepare, texture_patch
    from search3d_rec.encoders.demo_torch import image_inputs

    rng = np.random.default_rng(0)
    wide = rng.integers(0, 256, (40, 200, 3), dtype=np.uint8)
    small = rng.integers(0, 256, (10, 20, 3), dtype=np.uint8)
    assert np.array_equal(texture_patch(wide, 16), wide[12:28, 92:108])
    assert texture_patch(small, 16).shape == (16, 16, 3)
    cfg = TowerConfig(image_size=32, patch_size=16)
    prep = prepare([wide, small, np.zeros((400, 4, 3), np.uint8)], cfg)
    assert prep.image.shape == (3, 32, 32, 3) and prep.patch.shape == (3, 16, 16, 3)
    np.testing.assert_allclose(prep.aspect, [np.log(5), np.log(2), -MAX_LOG_ASPECT])
    inputs = image_inputs(prep, [0, 2])
    assert (
        inputs.image.shape == (2, 3, 32, 32)
        and float(inputs.patch.min()) >= -1
        and float(inputs.image.max()) <= 1
    )
    old = TowerConfig.from_json(
        {"image_size": 64, "channels": [24, 48, 96, 192], "word_dim": 128, "embed_dim": 256}
    )
    assert old.patch_size == 0 and not old.aspect and prepare([wide], old).patch is None
    assert TowerConfig.from_json(cfg.to_json()) == cfg


def test_demo_inference_paths_match_the_trained_form(tmp_path):
    """The numpy network (CPU inference, no torch) and the folded, channels-last torch tower (CUDA) give
    the trained network's embeddings to float rounding, images and texts; a `.pt` state dict of earlier
    versions loads to the same encoder."""
    import torch

    from search3d_rec.encoders.demo import DEFAULT_WEIGHTS, DemoEncoder, prepare
    from search3d_rec.encoders.demo_numpy import NumpyDemoNet
    from search3d_rec.encoders.demo_torch import image_inputs, inference_tower, load_checkpoint, pad_ids

    model, vocab, meta = load_checkpoint(DEFAULT_WEIGHTS)
    enc = DemoEncoder(device="cpu")
    assert isinstance(enc._net, NumpyDemoNet)
    rng = np.random.default_rng(0)
    crops = [
        rng.integers(0, 255, (int(h), int(w), 3), dtype=np.uint8) for h, w in rng.integers(3, 200, (40, 2))
    ]
    crops += [
        rng.integers(0, 255, (1, 7, 3), dtype=np.uint8),
        rng.integers(0, 255, (90, 1, 3), dtype=np.uint8),
    ]
    inputs = image_inputs(prepare(crops, model.cfg))
    texts = ["seat of the chair", "wooden", "door of the washing machine", "grey legs of the table"]
    with torch.inference_mode():
        trained = model.image(inputs)
        fast = inference_tower(model.image)(inputs)
        trained_text = model.text(pad_ids([vocab.ids(t) for t in texts]))
    assert torch.allclose(fast, trained, atol=1e-4, rtol=1e-4)
    ref = torch.nn.functional.normalize(trained, dim=-1).numpy()
    emb = enc.encode_images(crops)
    assert np.abs(emb - ref).max() < 1e-5
    assert np.abs(emb @ ref.T - ref @ ref.T).max() < 1e-5  # so every ranking between them is the same
    text_ref = torch.nn.functional.normalize(trained_text, dim=-1).numpy()
    assert np.abs(enc.encode_texts(texts) - text_ref).max() < 1e-5
    # the torch backend (what --device cuda runs), here on the CPU, encodes alike
    on_torch = DemoEncoder(device="cpu", backend="torch")
    assert on_torch.uses_torch and not enc.uses_torch
    assert np.abs(on_torch.encode_images(crops) - emb).max() < 1e-5
    assert np.abs(on_torch.encode_texts(texts) - text_ref).max() < 1e-5
    with pytest.raises(InputError, match="backend"):
        DemoEncoder(backend="jax")
    # a checkpoint in the earlier .pt format reads to the same weights
    old = tmp_path / "old.pt"
    torch.save(model.state_dict(), old)
    old.with_suffix(".json").write_text(DEFAULT_WEIGHTS.with_suffix(".json").read_text())
    assert np.array_equal(DemoEncoder(old, device="cpu").encode_images(crops), emb)


def test_the_demo_encoder_runs_without_importing_torch():
    """A CPU run with the demo encoder never imports torch (about 180 MB and 1.6 s of a run)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from search3d_rec.encoders import get_encoder\n"
        "import search3d_rec.pipeline, search3d_rec.retrieval, loaders, recorders.rerun\n"
        "enc = get_encoder('auto', device='cpu')\n"
        "import numpy as np\n"
        "enc.encode_images([np.zeros((20, 30, 3), np.uint8)]); enc.encode_texts(['seat of the chair'])\n"
        "assert enc.name == 'demo', enc.name\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'transformers', 'dash', 'plotly')))\n"
        "import open3d\n"  # Open3D's Plotly viewer, deferred by search3d_rec.memory, still works when used
        "fig = open3d.visualization.get_plotly_fig([open3d.geometry.TriangleMesh.create_box()])\n"
        "print(type(fig).__name__, 'dash' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[:2] == ["[]", "Figure True"], out.stdout


def test_siglip_from_model_equals_the_loaded_checkpoint(tiny_siglip: str) -> None:
    """An in-memory model wrapped by `from_model` (the benchmark path) encodes like the checkpoint does."""
    from search3d_rec.encoders.siglip import SiglipEncoder

    loaded = SiglipEncoder(tiny_siglip, device="cpu")
    wrapped = SiglipEncoder.from_model(
        loaded.model, loaded.tokenizer, loaded.processor, name="tiny", device="cpu", batch_size=3
    )
    images = _images(5)
    assert wrapped.dim == loaded.dim and wrapped.max_length == loaded.max_length
    assert np.allclose(wrapped.encode_images(images), loaded.encode_images(images), atol=1e-6)
    assert np.allclose(wrapped.encode_texts(["seat"]), loaded.encode_texts(["seat"]), atol=1e-6)
