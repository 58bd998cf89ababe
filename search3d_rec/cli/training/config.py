"""The training settings of the demo encoder, without torch (so that building the parser stays cheap)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class TrainConfig:
    """Everything that decides the shipped weights (stored in their JSON)."""

    seed: int = 0
    # Rooms with seeds TRAIN_SEED_START + k, rendered at the pipeline's resolution: a model trained mostly
    # on 320x240 renders scored 8-10 points lower on 640x480 crops of its own training rooms than on
    # 320x240 ones (textures alias differently), and the pipeline and benchmark cut 640x480 frames.
    scenes: int = 420
    frames: int = 4
    width: int = 640
    height: int = 480
    epochs: int = 8
    batch_size: int = 256
    lr: float = 3e-3
    weight_decay: float = 1e-4
    context_weight: float = 0.25  # target weight of a bare object word for that object's part crops
    balance: float = 0.5  # crops drawn with weight count(material within its crop kind) ** -balance
    class_balance: float = 0.5  # object crops also with weight count(object class) ** -class_balance
    object_boost: float = 1.5  # object crops drawn this many times their share (object crops: 26 % → 34 %)
    bf16: bool = True  # bfloat16 autocast for the image tower (≈1.7× faster on CPUs with AMX/AVX-512 bf16)
    workers: int = 2  # rendering processes
