"""What SigLIP costs here, without its weights: the architecture built from its config, random weights.

    python examples/bench_siglip.py [--models so400m base] [--batches 8 32 64] [--dtypes fp32 bf16]
                                    [--budget 120] [--pipeline base --max-frames 20]

Speed does not depend on the weights' values, so `SiglipConfig` + `SiglipModel` with normal(0, 0.02)
weights (no download) measure the real cost: image crops/s (the encoder's full path: processor resize +
vision tower, 224 px crops from 640×480-like content) per dtype and batch size, text queries/s (one query,
padded to the tower's length, as search does), and optionally the whole pipeline on the default synthetic
room with the model injected through `SiglipEncoder.from_model` (a benchmark-only path). A case whose
previous, smaller batch already took longer than `--budget` seconds is skipped and says so.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

# Published architectures (config.json of google/siglip-so400m-patch14-224 and siglip-base-patch16-224).
ARCH = {
    "so400m": dict(
        vision=dict(
            hidden_size=1152,
            intermediate_size=4304,
            num_hidden_layers=27,
            num_attention_heads=16,
            image_size=224,
            patch_size=14,
        ),
        text=dict(
            hidden_size=1152,
            intermediate_size=4304,
            num_hidden_layers=27,
            num_attention_heads=16,
            vocab_size=32000,
            max_position_embeddings=16,
        ),
    ),
    "base": dict(
        vision=dict(
            hidden_size=768,
            intermediate_size=3072,
            num_hidden_layers=12,
            num_attention_heads=12,
            image_size=224,
            patch_size=16,
        ),
        text=dict(
            hidden_size=768,
            intermediate_size=3072,
            num_hidden_layers=12,
            num_attention_heads=12,
            vocab_size=32000,
            max_position_embeddings=64,
        ),
    ),
}


def tokenizer(workdir: Path):
    """A small SentencePiece tokenizer (token ids only feed the text tower; its cost is set by the padded
    length, not by the vocabulary)."""
    import sentencepiece as spm
    from transformers import SiglipTokenizer

    corpus = workdir / "corpus.txt"
    corpus.write_text(
        "\n".join(
            [
                "a wooden chair",
                "the seat of the chair",
                "door of the cabinet",
                "a red fabric sofa",
                "metal legs of the table",
                "black leather",
            ]
            * 20
        )
    )
    spm.SentencePieceTrainer.train(
        input=str(corpus),
        model_prefix=str(workdir / "sp"),
        vocab_size=60,
        hard_vocab_limit=False,
        pad_id=0,
        eos_id=1,
        unk_id=2,
        bos_id=-1,
        minloglevel=2,
    )
    return SiglipTokenizer(vocab_file=str(workdir / "sp.model"))


def build(kind: str, workdir: Path, dtype: torch.dtype, batch_size: int):
    from transformers import SiglipConfig, SiglipImageProcessor, SiglipModel

    from search3d_rec.encoders.siglip import SiglipEncoder

    torch.manual_seed(0)
    cfg = SiglipConfig(text_config=ARCH[kind]["text"], vision_config=ARCH[kind]["vision"])
    with torch.device("meta"):
        model = SiglipModel(cfg)
    model = model.to_empty(device="cpu")
    with torch.no_grad():
        for p in model.parameters():
            p.normal_(0.0, 0.02)
        for b in model.buffers():
            if b.is_floating_point():
                b.zero_()
            else:  # position ids
                b.copy_(torch.arange(b.shape[-1]).expand_as(b))
    model = model.to(dtype)
    size = ARCH[kind]["vision"]["image_size"]
    processor = SiglipImageProcessor(size={"height": size, "width": size})
    enc = SiglipEncoder.from_model(
        model, tokenizer(workdir), processor, name=f"random-{kind}", batch_size=batch_size
    )
    if dtype != torch.float32:  # the processor makes float32 pixels
        orig = enc._embed_images
        enc._embed_images = lambda images: _cast_pixels(enc, images, dtype, orig)
    return enc


def _cast_pixels(enc, images, dtype, orig):
    inputs = enc.processor(images=images, return_tensors="pt", input_data_format="channels_last")
    return enc.model.get_image_features(pixel_values=inputs["pixel_values"].to(dtype)).pooler_output


def crops(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [
        rng.integers(0, 256, (int(rng.integers(60, 400)), int(rng.integers(60, 400)), 3), dtype=np.uint8)
        for _ in range(n)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["base", "so400m"], choices=sorted(ARCH))
    ap.add_argument("--batches", type=int, nargs="+", default=[8, 32, 64])
    ap.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    ap.add_argument("--budget", type=float, default=120.0)
    ap.add_argument("--pipeline", choices=sorted(ARCH), help="also run the pipeline on the default room")
    ap.add_argument("--max-frames", type=int, default=None, help="pipeline: use the first N frames only")
    args = ap.parse_args()
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for kind in args.models:
            for dname in args.dtypes:
                dtype = torch.float32 if dname == "fp32" else torch.bfloat16
                enc = build(kind, Path(tmp), dtype, batch_size=max(args.batches))
                with torch.inference_mode():
                    enc.encode_texts(["warm up"])
                    qs = [f"seat of the chair {i}" for i in range(5)]
                    t = time.perf_counter()
                    for q in qs:
                        enc._embed_texts([q])
                    text_rate = len(qs) / (time.perf_counter() - t)
                print(f"{kind} {dname}: text {text_rate:.1f} queries/s (one query per call)", flush=True)
                last = 0.0
                for b in sorted(args.batches):
                    if last > args.budget:
                        print(
                            f"{kind} {dname} batch {b}: skipped (batch before took {last:.0f} s)", flush=True
                        )
                        continue
                    enc.batch_size = b
                    images = crops(b)
                    enc.encode_images(images[:1])
                    t = time.perf_counter()
                    enc.encode_images(images)
                    last = time.perf_counter() - t
                    print(f"{kind} {dname} batch {b}: {b / last:.2f} crops/s ({last:.1f} s)", flush=True)
                del enc
        if args.pipeline:
            run_room(args.pipeline, Path(tmp), args.max_frames)


def run_room(kind: str, workdir: Path, max_frames: int | None) -> None:
    """The whole pipeline on the default synthetic room with the random-weight model (fp32)."""
    from loaders.registry import open_scan
    from search3d_rec.pipeline import PipelineConfig, run_pipeline

    enc = build(kind, workdir, torch.float32, batch_size=32)
    scan = open_scan("synthetic")
    config = PipelineConfig(max_frames=max_frames)
    t = time.perf_counter()
    result = run_pipeline(scan, config, encoder=enc, queries=["a chair", "seat of the chair"])
    wall = time.perf_counter() - t
    frames = len(scan) if max_frames is None else min(len(scan), max_frames)
    print(f"pipeline, default room ({frames} frames), siglip {kind} random weights fp32: {wall:.1f} s")
    for stage, seconds in result.timings.items():
        print(f"  {stage:24s} {seconds:7.2f} s")


if __name__ == "__main__":
    main()
