"""Whole pipeline per object (crop, ONNX Runtime, decoding, fit) on the bundled LM-O frames.

Each frame's BOP'19 targets go through ``PoseEstimator.estimate`` as one call (one network batch),
repeated; prints the median time per object and per stage, for ``fp`` and ``epnp`` with one fit
per object (``--no-hypotheses``), and for ONNX Runtime on the given thread count; then ``fp`` with
pose hypotheses (``--hypotheses``, the counts to time; the default is 64) and with the default
hypotheses plus the second look, beside the single fit, interleaved in one run, as the added time
per object and the ratio. Every pose is scored against its heatmaps in every row.

    python benches/bench_pipeline.py [--threads 2] [--repeats 20] [--hypotheses 32 64 128]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from semkp_rs.cli import sample_dataset
from semkp_rs.datasets import BopDataset
from semkp_rs.limits import DEFAULT_HYPOTHESES
from semkp_rs.pipeline import PoseEstimator


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--hypotheses", type=int, nargs="*", default=[32, 64, 128])
    args = ap.parse_args()
    est = PoseEstimator.from_files(threads=args.threads, hypotheses=0)
    ds = BopDataset(sample_dataset(), targets_only=True)
    frames: dict[int, list] = {}
    for inst in ds.instances:
        frames.setdefault(inst.im_id, []).append(inst)
    images = {i: ds.load_rgb(v[0].image_path) for i, v in frames.items()}
    for method in ("fp", "epnp"):
        per_object, stages = [], {}
        for _ in range(args.repeats):
            for im_id, insts in frames.items():
                boxes = [i.bbox_visib for i in insts]
                t0 = time.perf_counter()
                poses = est.estimate(
                    images[im_id], boxes, [i.obj_id for i in insts], color="rgb", K=insts[0].K, method=method
                )
                per_object.append((time.perf_counter() - t0) * 1e3 / len(insts))
                for p in poses:
                    for k, v in p.timing_ms.items():
                        stages.setdefault(k, []).append(v)
        med = {k: float(np.median(v)) for k, v in stages.items()}
        print(
            f"{method:<5} {np.median(per_object):6.2f} ms/object (wall, {len(ds.instances)} objects in "
            f"{len(frames)} frames, ORT {args.threads} threads) — stages: "
            + ", ".join(f"{k} {v:.2f}" for k, v in med.items())
        )
    counts = [0, *args.hypotheses]
    estimators = {h: PoseEstimator.from_files(threads=args.threads, hypotheses=h) for h in counts}
    # The second look, with the default hypotheses (keyed by a label, not a count).
    estimators["second look"] = PoseEstimator.from_files(threads=args.threads, second_look=True)
    counts.append("second look")
    times: dict[int | str, list[float]] = {h: [] for h in counts}
    for _ in range(args.repeats):
        for im_id, insts in frames.items():
            for h in counts:  # interleaved: the same load for every count
                t0 = time.perf_counter()
                estimators[h].estimate(
                    images[im_id], [i.bbox_visib for i in insts], [i.obj_id for i in insts], color="rgb",
                    K=insts[0].K,
                )  # fmt: skip
                times[h].append((time.perf_counter() - t0) * 1e3 / len(insts))
    single = float(np.median(times[0]))
    for h in counts[1:]:
        t = float(np.median(times[h]))
        added = f"+{t - single:.2f} ms over the single fit ({t / single:.2f}×)"
        what = f"{h} hypotheses" if isinstance(h, int) else f"{DEFAULT_HYPOTHESES} hypotheses + second look"
        print(f"fp, {what}: {t:6.2f} ms/object, {added}")


if __name__ == "__main__":
    main()
