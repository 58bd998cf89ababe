"""The demo (or any) encoder's merge threshold from held-out synthetic rooms: one feature pass per room,
then the sweep of `search3d_rec.eval.calibration` (training calls this; so does `search3d-rec calibrate`)."""

from __future__ import annotations

import logging

import numpy as np

from search3d_rec.eval.calibration import THRESHOLDS, best_threshold, neighbour_cosines, sweep

log = logging.getLogger("search3d_rec")

DEFAULT_SEEDS = (500, 501, 502)  # held out: below the training rooms, apart from the reported 0–9


def calibrate(
    encoder, seeds=DEFAULT_SEEDS, kind: str = "living_room", thresholds: np.ndarray = THRESHOLDS
) -> dict:
    """{"threshold", "sweep", neighbour-cosine medians, ...} for `encoder` on the rooms `seeds`."""
    from loaders import open_scan
    from search3d_rec.cli.eval import synthetic_vocabulary
    from search3d_rec.eval.synthetic import room_features
    from search3d_rec.pipeline import PipelineConfig

    config = PipelineConfig()
    rooms, same, diff = [], [], []
    for seed in seeds:
        scan = open_scan(f"synthetic:{kind}?seed={seed}")
        raw, _ = room_features(scan, encoder, config)
        rooms.append((scan, raw))
        s, d = neighbour_cosines(scan, raw, config.merge_distance)
        same.append(s)
        diff.append(d)
        log.info(
            "seed %d: %d segments, %d same-part and %d different-part neighbour pairs",
            seed,
            raw.num_segments,
            len(s),
            len(d),
        )
    same, diff = np.concatenate(same), np.concatenate(diff)
    rows = sweep(rooms, encoder, thresholds, config.merge_distance, synthetic_vocabulary())
    best = best_threshold(rows)
    return {
        "threshold": best["threshold"],
        "seeds": list(seeds),
        "kind": kind,
        "criterion": "part AP50 (avg), held-out rooms",
        "same_part_median": float(np.median(same)),
        "different_part_median": float(np.median(diff)),
        "same_part_p10": float(np.percentile(same, 10)),
        "different_part_p90": float(np.percentile(diff, 90)),
        "sweep": rows,
    }
