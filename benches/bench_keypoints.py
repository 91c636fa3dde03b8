"""Keypoint network speed: ONNX Runtime CPU time per crop, and training throughput.

For the shipped model (``semkp_rs/assets``) and, when torch is installed, for freshly initialised
networks of both architectures (``hourglass`` at several sizes, the paper's input 256 / width 256
among them, and ``lite0``, the ImageNet encoder with its stem and first blocks frozen as it
trains), measures:
- ONNX Runtime time per crop at batch 1 and 8 (network only), and the whole
  ``KeypointDetector.detect`` call per box (crop, network, decoding) at batch 1;
- training images per second (forward, backward, Adam; channels_last; same process as the data).

    python benches/bench_keypoints.py [--threads 2] [--repeats 30] [--train-steps 6] [--models A.onnx ...]

``--models`` adds ONNX files to time beside them in the same run (e.g. the shipped class network
and the one it replaced), ONNX Runtime only.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from semkp_rs.detector import KeypointDetector, default_model_path


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def onnx_times(path: Path, threads: int, repeats: int) -> dict:
    det = KeypointDetector(path, threads=threads)
    size = det.info.input_size
    rng = np.random.default_rng(0)
    out = {}
    for batch in (1, 8):
        x = rng.normal(size=(batch, 3, size, size)).astype(np.float32)
        out[f"b{batch}"] = median_ms(lambda x=x: det.heatmaps(x), repeats) / batch
    img = rng.integers(0, 255, size=(480, 640, 3), dtype=np.uint8)
    obj = det.info.objects[0].id
    out["detect"] = median_ms(lambda: det.detect(img, [250, 180, 90, 110], obj, color="rgb"), repeats)
    return out


def network(arch: str, input_size: int, width: int, heatmaps: int):
    from semkp_rs.training.model import build_network

    fields = {"arch": arch, "num_heatmaps": heatmaps, "input_size": input_size, "width": width}
    return build_network(fields)


def training_rate(arch: str, input_size: int, width: int, heatmaps: int, threads: int, steps: int) -> float:
    import torch

    from semkp_rs.training.encoder import FROZEN_BLOCKS, freeze_stem

    torch.set_num_threads(threads)
    model = network(arch, input_size, width, heatmaps).to(memory_format=torch.channels_last).train()
    frozen = freeze_stem(model.encoder, FROZEN_BLOCKS) if arch == "lite0" else []
    for m in frozen:
        m.eval()
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], 1e-3)
    x = torch.randn(8, 3, input_size, input_size).contiguous(memory_format=torch.channels_last)
    y = torch.rand(8, heatmaps, input_size // 4, input_size // 4)

    def step():
        loss = model.loss(model.forward_all(x), y, 20.0)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return 8 * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--train-steps", type=int, default=6)
    ap.add_argument("--models", nargs="*", default=[], help="more .onnx files to time (ONNX Runtime only)")
    args = ap.parse_args()

    shipped = KeypointDetector(default_model_path())
    heatmaps = shipped.info.num_heatmaps
    info = shipped.info
    rows = [(f"shipped {info.arch} {info.input_size}/{info.width}", info.arch, info.input_size, info.width,
             default_model_path())]  # fmt: skip
    try:
        import torch

        from semkp_rs.model_info import KeypointModelInfo
        from semkp_rs.training.export import export_model

        tmp = Path(tempfile.mkdtemp())
        configs = [("hourglass", 128, 128), ("lite0", 128, 128), ("lite0", 192, 128), ("hourglass", 128, 64),
                   ("hourglass", 256, 128), ("hourglass", 256, 256)]  # fmt: skip
        for arch, size, width in configs:
            torch.manual_seed(0)
            model = network(arch, size, width, heatmaps)
            stacks = 2 if arch == "hourglass" else 1
            meta = KeypointModelInfo(
                size, size // 4, info.crop_margin, info.objects, width, stacks, arch=arch
            )
            path = tmp / f"{arch}{size}_{width}.onnx"
            export_model(model, meta, path)
            rows.append((f"{arch} {size}/{width}", arch, size, width, path))
    except ImportError:
        torch = None
        print("(torch not installed: only the shipped model, no training throughput)")

    print(f"ONNX Runtime on {args.threads} threads, {heatmaps} heatmaps, median of {args.repeats}")
    print(f"{'model':<26}{'MB':>6}{'ms/crop b1':>12}{'ms/crop b8':>12}{'detect ms':>11}{'train img/s':>13}")
    for name, arch, size, width, path in rows:
        t = onnx_times(path, args.threads, args.repeats)
        rate = (
            training_rate(arch, size, width, heatmaps, args.threads, args.train_steps)
            if torch
            else float("nan")
        )
        mb = path.stat().st_size / 1e6
        print(f"{name:<26}{mb:>6.1f}{t['b1']:>12.1f}{t['b8']:>12.1f}{t['detect']:>11.1f}{rate:>13.1f}")
    for given in map(Path, args.models):
        t = onnx_times(given, args.threads, args.repeats)
        mb = given.stat().st_size / 1e6
        name = given.name[:25]
        print(f"{name:<26}{mb:>6.1f}{t['b1']:>12.1f}{t['b8']:>12.1f}{t['detect']:>11.1f}{'–':>13}")


if __name__ == "__main__":
    main()
