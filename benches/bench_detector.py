"""Object detector and image-only pipeline speed on LM-O frames (ONNX Runtime on the CPU, batch 1).

Measures, per 640×480 frame, medians over the frames × repeats:
- the detector's network alone, and the whole ``ObjectDetector.detect`` call (letterbox,
  normalisation, network, peaks, NMS);
- the image-only pipeline ``PoseEstimator.estimate(image, K=K)`` (detection, keypoints of every
  object found, full-perspective fits), and beside it the same pipeline given the ground-truth
  boxes, so the ratio is detection's share measured in one run.

    python benches/bench_detector.py [--dataset ../shared/data/lmo] [--threads 2] [--repeats 10]

Without ``--dataset``, the three bundled frames (``semkp_rs/assets/lmo_sample``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import semkp_rs as sk
from semkp_rs.cli import sample_dataset
from semkp_rs.datasets.bop import BopDataset, find_split
from semkp_rs.object_detector import letterbox, warp_image


def _median_ms(fn, items, repeats: int) -> float:
    fn(items[0])  # warm-up
    times = []
    for _ in range(repeats):
        for item in items:
            t0 = time.perf_counter()
            fn(item)
            times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default=None, help="BOP dataset (default: the bundled sample)")
    ap.add_argument("--image-ids", default="750:856", help="image ids lo:hi (default: LM-O's held-out range)")
    ap.add_argument("--frames", type=int, default=10, help="frames to time (default 10)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()

    root = args.dataset or sample_dataset()
    lo, hi = (int(v) for v in args.image_ids.split(":"))
    ds = BopDataset(root, split=find_split(root), targets_only=True)
    frames: dict[tuple[int, int], list] = {}
    for inst in ds.instances:
        if lo <= inst.im_id <= hi:
            frames.setdefault((inst.scene_id, inst.im_id), []).append(inst)
    keys = sorted(frames)[: args.frames]
    images = [(ds.load_rgb(frames[k][0].image_path), frames[k]) for k in keys]

    estimator = sk.PoseEstimator.from_files(threads=args.threads)
    detector = estimator.object_detector
    info = detector.info
    inputs = [
        info.normalise(
            warp_image(
                img, letterbox(img.shape[:2], (info.height, info.width)),
                (info.height, info.width),
            )[None]
        )
        for img, _ in images
    ]  # fmt: skip
    network = _median_ms(lambda x: detector._session.run(None, {detector._input: x}), inputs, args.repeats)
    detect = _median_ms(lambda item: detector.detect(item[0]), images, args.repeats)
    found = [len(estimator.estimate(img, color="rgb", K=insts[0].K)) for img, insts in images]
    image_only = _median_ms(
        lambda item: estimator.estimate(item[0], color="rgb", K=item[1][0].K), images, args.repeats
    )
    gt_boxes = _median_ms(
        lambda item: estimator.estimate(
            item[0], [i.bbox_visib for i in item[1]], [i.obj_id for i in item[1]], color="rgb", K=item[1][0].K
        ),
        images,
        args.repeats,
    )
    print(f"{len(images)} frames of {root} (ids {lo}–{hi}), {args.threads} ONNX Runtime threads, batch 1")
    print(f"objects found per frame: {np.mean(found):.1f}; GT targets per frame: "
          f"{np.mean([len(i) for _, i in images]):.1f}")  # fmt: skip
    print("| stage | ms per frame (median) |")
    print("|---|---|")
    print(f"| detector network ({info.width}×{info.height} input) | {network:.1f} |")
    print(f"| ObjectDetector.detect (letterbox, network, peaks, NMS) | {detect:.1f} |")
    print(f"| image-only pipeline: detect + keypoints + fp fits | {image_only:.1f} |")
    print(f"| same pipeline with the GT boxes (no detection) | {gt_boxes:.1f} |")
    print(f"| ratio image-only / GT boxes | {image_only / gt_boxes:.2f} |")


if __name__ == "__main__":
    main()
