"""Renderer speed: one lit RGB + depth + mask pass of LM-O objects, and synthetic frames per second.

Measures, on the CPU (Mesa's llvmpipe through EGL):
- one render call of a single LM-O object and of all 8 in one pass at 640×480 (ground-truth
  poses of a real frame), and the same at a 128×128 crop's K;
- a whole synthetic frame (``SceneSynthesizer.frame``: background, one lit pass, one mask pass
  per object, occluders, sensor effects), one process.

    python benches/bench_render.py --dataset ../shared/data/lmo [--repeats 30]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from bench_keypoints import median_ms  # the benches' one timing helper (same folder)

from semkp_rs.datasets.bop import BopDataset
from semkp_rs.mesh import load_mesh
from semkp_rs.render import Renderer
from semkp_rs.render.synthesis import SceneSynthesizer, SynthesisConfig, dataset_like


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="BOP dataset with models/ (e.g. ../shared/data/lmo)")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--backgrounds", default=None, help="background photos for the synthetic frames")
    args = ap.parse_args()
    root = Path(args.dataset)
    ds = BopDataset(root)
    frame = max({i.im_id for i in ds.instances}, key=lambda m: sum(i.im_id == m for i in ds.instances))
    insts = [i for i in ds.instances if i.im_id == frame]
    meshes = {o: load_mesh(root / "models" / f"obj_{o:06d}.ply") for o in ds.object_ids}
    print(
        f"frame {frame}: {len(insts)} objects, {sum(len(m.faces) for m in meshes.values())} triangles in all"
    )
    r = Renderer(640, 480)
    for o, m in meshes.items():
        r.add_mesh(o, m)
    K = insts[0].K
    one = insts[0]
    print(f"one object ({len(meshes[one.obj_id].faces)} triangles), 640×480: "
          f"{median_ms(lambda: r.render(K, [(one.obj_id, one.R, one.t)]), args.repeats):.1f} ms")  # fmt: skip
    objs = [(i.obj_id, i.R, i.t) for i in insts]
    ms = median_ms(lambda: r.render(K, objs), args.repeats)
    print(f"{len(objs)} objects in one pass, 640×480: {ms:.1f} ms")
    r.close()
    crop = Renderer(128, 128)
    crop.add_mesh(one.obj_id, meshes[one.obj_id])
    x, y, w, h = one.bbox_obj
    s = 128 / (1.3 * max(w, h))
    Kc = np.array([[s, 0, 64 - s * (x + w / 2)], [0, s, 64 - s * (y + h / 2)], [0, 0, 1.0]]) @ K
    ms = median_ms(lambda: crop.render(Kc, [(one.obj_id, one.R, one.t)]), args.repeats)
    print(f"one object at a 128×128 crop's K: {ms:.1f} ms")
    crop.close()
    cfg = SynthesisConfig(**dataset_like(root))
    bg = sorted(Path(args.backgrounds).glob("*")) if args.backgrounds else []
    synth = SceneSynthesizer({o: root / "models" / f"obj_{o:06d}.ply" for o in ds.object_ids}, cfg, bg)
    counter = iter(range(10**9))
    ms = median_ms(lambda: synth.frame(next(counter), 0), args.repeats)
    print(f"synthetic frame (3–8 objects, one process): {ms:.1f} ms → {1e3 / ms:.1f} frames/s per process")
    synth.renderer.close()


if __name__ == "__main__":
    main()
