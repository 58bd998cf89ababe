"""Quality of paper steps 2–3 on synthetic rooms: object recall/precision at IoU 0.5 (geometric backend)
and part purity / fragmentation of the per-object Felzenszwalb segments.

    python examples/eval_hierarchy.py --seeds 0 1 2 --kind living_room

Object metrics: a GT object is recalled when some proposal has IoU ≥ 0.5 with it; a proposal is precise
when it has IoU ≥ 0.5 with some GT object (one-to-one at that threshold, since masks do not overlap).
Part metrics (on the hierarchy built from the geometric proposals and from the GT objects): purity of a
segment = share of its vertices in its majority GT part (structure counts as a part "none"); segments per
part = number of segments whose majority is that part, averaged over GT parts that have any.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from search3d_rec.eval.proposals import object_scores
from search3d_rec.hierarchy import build_hierarchy, part_scores
from search3d_rec.objects import propose_objects


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--kind", default="living_room")
    ap.add_argument("--objects", type=int, default=None, help="objects per room (default: the kind's)")
    args = ap.parse_args()

    from loaders.synthetic import make_scene

    rows = []
    print(
        f"{'seed':>4} {'verts':>7} {'gt':>3} {'prop':>4} {'recall':>6} {'prec':>6} "
        f"{'purity':>6} {'seg/part':>8} {'purityGT':>8} {'seg/pGT':>7} {'s':>5}"
    )
    for seed in args.seeds:
        scene = make_scene(args.kind, seed=seed, frames=2, num_objects=args.objects)
        mesh, gt = scene.mesh, scene.gt
        t0 = time.perf_counter()
        props = propose_objects(mesh, "geometric", seed=seed)
        recall, precision = object_scores(gt.object_instance, props)
        purity, per_part = part_scores(gt.part_instance, build_hierarchy(mesh, props))
        purity_gt, per_part_gt = part_scores(
            gt.part_instance, build_hierarchy(mesh, propose_objects(mesh, "gt", gt))
        )
        dt = time.perf_counter() - t0
        n_gt = len(np.unique(gt.object_instance[gt.object_instance >= 0]))
        rows.append((recall, precision, purity, per_part, purity_gt, per_part_gt))
        print(
            f"{seed:>4} {mesh.num_vertices:>7} {n_gt:>3} {len(props):>4} {recall:>6.2f} {precision:>6.2f} "
            f"{purity:>6.3f} {per_part:>8.2f} {purity_gt:>8.3f} {per_part_gt:>7.2f} {dt:>5.1f}"
        )
    m = np.mean(rows, axis=0)
    print(f"mean {'':>15} {m[0]:>6.2f} {m[1]:>6.2f} {m[2]:>6.3f} {m[3]:>8.2f} {m[4]:>8.3f} {m[5]:>7.2f}")


if __name__ == "__main__":
    main()
