"""Benchmark: generate and render a default synthetic room, and print its size.

    python examples/bench_synthetic.py [--kind living_room] [--seed 0] [--frames 120] [--width 640 --height 480]

Prints generation time, total and per-frame render time (colour + depth), label rendering time per frame,
and the room's size (vertices, faces, objects, parts, frames). Wall-clock numbers on a shared machine vary
with load; CPU time of this process is printed alongside.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from loaders.synthetic import make_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", default="living_room")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--label-frames", type=int, default=10, help="frames to time render_labels on")
    args = parser.parse_args()

    import open3d  # noqa: F401  (import cost is not part of generation)

    wall, cpu = time.perf_counter(), time.process_time()
    scene = make_scene(args.kind, seed=args.seed, frames=args.frames, width=args.width, height=args.height)
    gen_wall, gen_cpu = time.perf_counter() - wall, time.process_time() - cpu

    wall, cpu = time.perf_counter(), time.process_time()
    valid = 0.0
    for i in range(len(scene)):
        _, depth = scene.render(i)
        valid += float((depth > 0).mean())
    render_wall, render_cpu = time.perf_counter() - wall, time.process_time() - cpu

    n_labels = min(args.label_frames, len(scene))
    wall = time.perf_counter()
    for i in range(n_labels):
        scene.render_labels(i)
    label_wall = (time.perf_counter() - wall) / max(n_labels, 1)

    gt = scene.gt
    n_parts = len(np.unique(gt.part_instance[gt.part_instance >= 0]))
    n = len(scene)
    print(
        f"room            {args.kind} seed={args.seed} {scene.room_size[0]:.2f} x {scene.room_size[1]:.2f} "
        f"x {scene.room_size[2]:.2f} m, {args.width}x{args.height}"
    )
    print(f"vertices        {scene.mesh.num_vertices}")
    print(f"faces           {len(scene.mesh.faces)}")
    print(f"objects         {len(scene.objects)} ({', '.join(o.cls for o in scene.objects)})")
    print(f"parts           {n_parts}")
    print(f"frames          {n}")
    print(f"generate        {gen_wall:.2f} s wall, {gen_cpu:.2f} s cpu")
    print(
        f"render          {render_wall:.2f} s wall for {n} frames ({render_wall / n * 1000:.0f} ms/frame, "
        f"{render_cpu / n * 1000:.0f} ms cpu/frame), valid depth {valid / n:.1%}"
    )
    print(f"render_labels   {label_wall * 1000:.0f} ms/frame")
    print(f"total           {gen_wall + render_wall:.2f} s (generate + render {n} frames)")


if __name__ == "__main__":
    main()
