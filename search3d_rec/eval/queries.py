"""The benchmark's query sets, built from a vocabulary that the caller passes in (the synthetic world's
catalogue lives in `loaders.synthetic`; the evaluation never imports it)."""

from __future__ import annotations

from dataclasses import dataclass

from search3d_rec.eval.ground_truth import joint_id
from search3d_rec.scan import GroundTruth


@dataclass(frozen=True)
class Vocabulary:
    """Words of a labelled world: each object class's part names, and one adjective per material."""

    object_parts: dict[str, list[str]]  # "chair" → ["seat", "backrest", ...]
    material_adjectives: dict[str, str]  # "wood" → "wooden"


@dataclass(frozen=True)
class QuerySet:
    """Query texts and the class id each one stands for (same order)."""

    texts: list[str]
    class_ids: list[int]


def part_queries(gt: GroundTruth, vocabulary: Vocabulary) -> QuerySet:
    """Every (object, part) pair of the vocabulary: "seat of the chair" → its joint id."""
    texts, ids = [], []
    for obj, parts in vocabulary.object_parts.items():
        for p in parts:
            texts.append(f"{p} of the {obj}")
            ids.append(int(joint_id(gt.object_labels.index(obj), gt.part_labels.index(p))))
    return QuerySet(texts, ids)


def object_queries(gt: GroundTruth, vocabulary: Vocabulary) -> QuerySet:
    """Every object class of the vocabulary ("chair", "washing machine") → object_class + 1."""
    names = list(vocabulary.object_parts)
    return QuerySet(names, [gt.object_labels.index(o) + 1 for o in names])


def material_queries(gt: GroundTruth, vocabulary: Vocabulary) -> QuerySet:
    """One adjective per material ("wooden", "metal", …, "painted" for plaster) → material index."""
    adjectives = vocabulary.material_adjectives
    return QuerySet([adjectives[m] for m in gt.material_labels], list(range(len(gt.material_labels))))
