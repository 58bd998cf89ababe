"""Training and zero-shot benchmark of the demo encoder (its merge threshold: `merge_calibration`).

Contrastive training (symmetric InfoNCE with a learned temperature) on crops of procedural rooms with
seeds ≥ TRAIN_SEED_START. A batch holds many captions that describe several of its crops ("wooden",
"chair"), so the targets are label-aware: caption j is a target of crop i whenever every attribute it
mentions matches crop i (a bare object word matches that object's part crops with a small weight, so parts
learn their object's context modestly). Both directions use the row/column-normalised target matrix.
Each epoch draws crops with replacement, rare materials and object classes more often (`sampling_weights`).
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from search3d_rec.atomic import atomic_output
from search3d_rec.cli.training.config import TrainConfig
from search3d_rec.cli.training.synthetic_crops import (
    KIND_OBJECT,
    KIND_PART,
    KIND_SUBPART,
    CropSet,
    World,
    article,
    build_vocabulary,
    caption,
    render_crops_parallel,
)
from search3d_rec.encoders.demo import MAX_LOG_ASPECT, DemoEncoder, TowerConfig, Vocabulary, prepare
from search3d_rec.encoders.demo_torch import DemoModel, ImageInputs, image_inputs, pad_ids
from search3d_rec.errors import InputError

log = logging.getLogger("search3d_rec")


# -- loss -------------------------------------------------------------------------------------------------
def target_matrix(labels: torch.Tensor, attrs: torch.Tensor, context_weight: float) -> torch.Tensor:
    """(B, B) weights: crop i (labels: kind, obj, part, mat, col) vs caption j (attrs: obj, part, mat, col)."""
    kind, obj, part, mat, col = (labels[:, k : k + 1] for k in range(5))
    a_obj, a_part, a_mat, a_col = (attrs[None, :, k] for k in range(4))
    is_part = (kind == KIND_PART) | (kind == KIND_SUBPART)
    w = torch.ones(len(labels), len(attrs))
    w = w * torch.where(a_part >= 0, (part == a_part).float(), 1.0)
    obj_ok = (obj == a_obj).float()
    obj_w = torch.where(a_part >= 0, obj_ok, obj_ok * torch.where(is_part, context_weight, 1.0))
    w = w * torch.where(a_obj >= 0, obj_w, 1.0)
    w = w * torch.where(a_mat >= 0, (mat == a_mat).float(), 1.0)
    return w * torch.where(a_col >= 0, (col == a_col).float(), 1.0)


def contrastive_loss(img: torch.Tensor, txt: torch.Tensor, scale: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Symmetric InfoNCE with soft, label-aware targets (rows for crop→text, columns for text→crop)."""
    logits = scale * nn.functional.normalize(img, dim=-1) @ nn.functional.normalize(txt, dim=-1).T
    t_rows = targets / targets.sum(1, keepdim=True)
    t_cols = targets / targets.sum(0, keepdim=True)
    loss_i = -(t_rows * logits.log_softmax(1)).sum(1).mean()
    loss_t = -(t_cols * logits.log_softmax(0)).sum(0).mean()
    return 0.5 * (loss_i + loss_t)


# -- training ---------------------------------------------------------------------------------------------
def augment(inputs: ImageInputs, gen: torch.Generator) -> ImageInputs:
    """Flips, brightness and slight white-balance changes (the same for a crop and its texture patch),
    box jitter, lower effective resolution for some crops and a little aspect-ratio noise (renderer,
    camera and 2D-segment changes should not move the embedding; no hue jitter, colour names must hold)."""
    x, patch = inputs.image, inputs.patch
    n, _, size, _ = x.shape
    flip = (torch.rand(n, generator=gen) < 0.5)[:, None, None, None]
    gain = 1.0 + 0.2 * (2 * torch.rand(n, 1, 1, 1, generator=gen) - 1)
    balance = 1.0 + 0.04 * (2 * torch.rand(n, 3, 1, 1, generator=gen) - 1)

    def photometric(t: torch.Tensor) -> torch.Tensor:
        return ((torch.where(flip, t.flip(3), t) + 1) * gain * balance - 1).clamp(-1, 1)

    x = _jitter_boxes(photometric(x), gen)
    low = torch.rand(n, generator=gen) < 0.3
    if low.any():
        small = int(size * (0.5 + 0.35 * float(torch.rand(1, generator=gen))))
        blurred = nn.functional.interpolate(x[low], size=small, mode="area")
        x[low] = nn.functional.interpolate(blurred, size=size, mode="bilinear", align_corners=False)
    aspect = (inputs.aspect + 0.1 * (2 * torch.rand(n, generator=gen) - 1)).clamp(-MAX_LOG_ASPECT, MAX_LOG_ASPECT)
    return ImageInputs(x, None if patch is None else photometric(patch), aspect)


def _jitter_boxes(x: torch.Tensor, gen: torch.Generator, min_scale: float = 0.8) -> torch.Tensor:
    """Zoom into a random sub-box of each crop (scale 0.8–1, shifted within the margin), as another
    box around the same object or segment would frame it."""
    n = x.shape[0]
    scale = min_scale + (1 - min_scale) * torch.rand(n, generator=gen)
    shift = (1 - scale)[:, None] * (2 * torch.rand(n, 2, generator=gen) - 1)
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0], theta[:, 1, 1] = scale, scale
    theta[:, :, 2] = shift
    grid = nn.functional.affine_grid(theta, list(x.shape), align_corners=False)
    return nn.functional.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)


def train(data: CropSet, world: World, vocab: Vocabulary, tcfg: TrainConfig, mcfg: TowerConfig) -> DemoModel:
    """Train both towers on `data` (captions drawn afresh for every crop in every epoch)."""
    torch.manual_seed(tcfg.seed)
    gen = torch.Generator().manual_seed(tcfg.seed)
    rng = np.random.default_rng(tcfg.seed)
    prepared = prepare(list(data.images), mcfg)
    model = DemoModel(len(vocab), mcfg).to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    steps_per_epoch = len(data) // tcfg.batch_size
    total = steps_per_epoch * tcfg.epochs
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _warmup_cosine(s, total))
    labels_all = torch.from_numpy(data.labels).long()
    draw_p = sampling_weights(data.labels, tcfg.balance, tcfg.class_balance, tcfg.object_boost)
    step, t0 = 0, time.time()
    for epoch in range(tcfg.epochs):
        model.train()
        order = rng.choice(len(data), size=len(data), p=draw_p) if tcfg.balance else rng.permutation(len(data))
        for b in range(steps_per_epoch):
            idx = np.sort(order[b * tcfg.batch_size : (b + 1) * tcfg.batch_size])
            caps = [caption(rng, world, *data.labels[i]) for i in idx]
            ids = pad_ids([vocab.ids(c) for c, _ in caps])
            attrs = torch.tensor([a for _, a in caps], dtype=torch.long)
            inputs = augment(image_inputs(prepared, idx), gen)
            inputs.image = inputs.image.contiguous(memory_format=torch.channels_last)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=tcfg.bf16):
                img = model.image(inputs).float()
            txt = model.text(ids)
            scale = model.logit_scale.clamp(max=math.log(100.0)).exp()
            loss = contrastive_loss(img, txt, scale, target_matrix(labels_all[idx], attrs, tcfg.context_weight))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            if step % 50 == 0:
                log.info("epoch %d step %d/%d loss %.3f scale %.1f (%.0f s)", epoch, step, total, loss.item(),
                         scale.item(), time.time() - t0)
    return model.to(memory_format=torch.contiguous_format).eval()


def sampling_weights(labels: np.ndarray, balance: float, class_balance: float = 0.0, object_boost: float = 1.0
                     ) -> np.ndarray:
    """Probability of drawing each crop: within each crop kind (object, part, ...) a material's crops
    are drawn in proportion to count ** (1 - balance), so rare materials (leather) are seen more often than
    the world's abundance (books are a third of all part crops) would give; object crops are also weighted
    by count(object class) ** -class_balance (beds are rare, chairs common); each kind keeps its share,
    object crops `object_boost` times theirs."""
    w = np.ones(len(labels))
    for kind in np.unique(labels[:, 0]):
        m = labels[:, 0] == kind
        counts = np.bincount(labels[m, 3].clip(0))
        w[m] = counts[labels[m, 3].clip(0)] ** -balance
        if kind == KIND_OBJECT and class_balance:
            per_class = np.bincount(labels[m, 1].clip(0))
            w[m] *= per_class[labels[m, 1].clip(0)] ** -class_balance
        w[m] *= m.sum() / w[m].sum() * (object_boost if kind == KIND_OBJECT else 1.0)
    return w / w.sum()


def _warmup_cosine(step: int, total: int, warmup: int = 100) -> float:
    return min(1.0, (step + 1) / warmup) * 0.5 * (1 + math.cos(math.pi * min(step, total) / max(total, 1)))


# -- zero-shot benchmark ----------------------------------------------------------------------------------
CLEAR_COVERAGE = 0.5  # a crop whose labelled object/part covers at least this much has a clear material/colour


def zero_shot(encoder, data: CropSet, world: World, emb: np.ndarray | None = None) -> dict[str, float]:
    """Top-1 accuracies: object class of object crops (all classes), material and colour of object and
    part crops — over all crops and over the "clear" ones (the labelled object or part covers ≥ half the
    crop; a part box that is mostly books or floor has no single material) — and part name of part crops
    among all parts and among that object's parts. `emb`: the crops' embeddings, when already computed."""
    emb = encoder.encode_images(list(data.images)) if emb is None else emb
    lab = data.labels
    obj_m = lab[:, 0] == KIND_OBJECT
    part_m = lab[:, 0] == KIND_PART
    clear = data.coverage >= CLEAR_COVERAGE
    res: dict[str, float] = {}

    def top1(mask: np.ndarray, prompts: list[str], truth: np.ndarray) -> float:
        t = encoder.encode_texts(prompts)
        return float((np.argmax(emb[mask] @ t.T, 1) == truth[mask]).mean()) if mask.any() else float("nan")

    res["object"] = top1(obj_m, [f"{article(c)} {c}" for c in world.objects], lab[:, 1])
    adjectives = [world.adjectives.get(m, m) for m in world.materials]
    for kind, mask in (("object", obj_m), ("part", part_m)):
        res[f"material_{kind}"] = top1(mask, adjectives, lab[:, 3])
        res[f"color_{kind}"] = top1(mask, world.colors, lab[:, 4])
        res[f"material_{kind}_clear"] = top1(mask & clear, adjectives, lab[:, 3])
        res[f"color_{kind}_clear"] = top1(mask & clear, world.colors, lab[:, 4])
        res[f"n_{kind}_crops_clear"] = int((mask & clear).sum())
    res["part_all"] = top1(part_m, [f"the {p}" for p in world.parts], lab[:, 2])
    res["part_in_object"] = _part_in_object(encoder, emb, lab, part_m, world)
    res["n_object_crops"], res["n_part_crops"] = int(obj_m.sum()), int(part_m.sum())
    return res


def _part_in_object(encoder, emb: np.ndarray, lab: np.ndarray, mask: np.ndarray, world: World) -> float:
    """Part name among the parts its object class can have ('the seat of the chair', ...)."""
    hits = []
    for ci, cname in enumerate(world.objects):
        sel = mask & (lab[:, 1] == ci)
        if not sel.any() or cname not in world.object_parts:
            continue
        names = world.object_parts[cname]
        t = encoder.encode_texts([f"the {p} of the {cname}" for p in names])
        pred = np.array([world.parts.index(names[k]) for k in np.argmax(emb[sel] @ t.T, 1)])
        hits.append(pred == lab[sel, 2])
    return float(np.concatenate(hits).mean()) if hits else float("nan")


# -- saving -----------------------------------------------------------------------------------------------
def save(model: DemoModel, vocab: Vocabulary, out: Path, meta: dict) -> None:
    """Weights as a float32 state dict (`out`, safetensors) and vocabulary/config/metrics as JSON beside it,
    each written under a temporary name and renamed when complete."""
    from safetensors.torch import save

    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(out) as f:
        f.write(save({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}))
    write_meta(out, {"vocabulary": vocab.to_json(), "config": model.cfg.to_json(), **meta})


def write_meta(weights: Path, meta: dict) -> None:
    """The JSON beside the weights `weights` (vocabulary, config, calibration, training record)."""
    with atomic_output(weights.with_suffix(".json"), "w") as f:
        f.write(json.dumps(meta, indent=1) + "\n")


# -- the whole recipe -------------------------------------------------------------------------------------
def training_seeds(tcfg: TrainConfig) -> list[int]:
    """Room seeds of the training set (all ≥ TRAIN_SEED_START, never a benchmark room)."""
    from loaders.synthetic import TRAIN_SEED_START

    return [TRAIN_SEED_START + k for k in range(tcfg.scenes)]


def training_crops(tcfg: TrainConfig) -> CropSet:
    """Render the training crops, raw (the network's inputs come from `demo.prepare`, as at inference);
    deterministic for a config."""
    if tcfg.scenes < 1 or tcfg.frames < 1:
        raise InputError(f"training needs at least one room and one frame (got --scenes {tcfg.scenes}, "
                         f"--frames {tcfg.frames})")
    return render_crops_parallel(training_seeds(tcfg), frames=tcfg.frames, width=tcfg.width, height=tcfg.height,
                                 seed=tcfg.seed, workers=tcfg.workers)


def build(tcfg: TrainConfig, mcfg: TowerConfig, out: Path, data: CropSet | None = None, render_s: float = 0.0
          ) -> dict:
    """Render (unless `data` is given), train, calibrate the merge threshold on fused segment features of
    held-out rooms (`merge_calibration`), save `out` (+ .json)."""
    from search3d_rec.cli.training.merge_calibration import calibrate

    torch.set_num_threads(max(1, min(torch.get_num_threads(), 2 * tcfg.workers)))
    world = World.load()
    vocab = build_vocabulary(world)
    t0 = time.time()
    data = data if data is not None else training_crops(tcfg)
    t_data = time.time() - t0 + render_s
    log.info("training crops: %d (%.0f s)", len(data), t_data)
    model = train(data, world, vocab, tcfg, mcfg)
    t_train = time.time() - t0 - (t_data - render_s)
    training = {**asdict(tcfg), "crops": len(data), "render_s": round(t_data), "train_s": round(t_train)}
    common = {"mean": 0.5, "std": 0.5, "resize": "cv2.INTER_AREA square"}
    # The trained weights are kept before the (pipeline-running) calibration, so a failure there loses
    # no training: `examples/calibrate_merge_threshold.py --weights <partial> --write` finishes the job.
    partial = out.with_name(out.stem + ".partial.safetensors")
    save(model, vocab, partial, {"training": training, **common})
    t1 = time.time()
    merge = calibrate(DemoEncoder.from_model(model, vocab))
    log.info("merge threshold %.3f (%.0f s)", merge["threshold"], time.time() - t1)
    meta = {"merge_threshold": merge["threshold"], "merge_calibration_fused": merge,
            "training": {**training, "calibrate_s": round(time.time() - t1)}, **common}
    save(model, vocab, out, meta)
    partial.unlink()
    partial.with_suffix(".json").unlink()
    return meta
