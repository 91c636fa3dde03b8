"""Where a `lite0` keypoint training step's time goes (issue 29, item 6), on real training data.

Runs the trainer's own task (the crops, augmentation, loss and optimiser of ``semkp train --arch
lite0``) for a few steps and splits each step into: drawing the batch (decode, crop, augment,
targets), the forward pass of the frozen stem and first blocks, of the trainable encoder, of the
decoder (pyramid, head, heatmaps), the loss, the backward pass and the optimiser step. Forward
parts are timed by module hooks; the ratios are what matter (machines differ by 3×).

    python benches/bench_train_step.py --dataset ../shared/data/lmo [--dataset runs/renders]
        [--steps 20] [--threads 1] [--batch-size 16] [--nchw] [--compile]

``--nchw`` runs the step on NCHW tensors instead of the trainer's channels-last ones,
``--compile`` its forward under ``torch.compile`` and ``--plain-depthwise`` the wide-kernel depthwise
convolutions' weight gradient as oneDNN computes it: the layouts of the same arithmetic that
docs/keypoints.md compares.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch

from semkp_rs.training import encoder, engine
from semkp_rs.training.configs import TrainConfig
from semkp_rs.training.data import CropSampler
from semkp_rs.training.encoder import freeze_stem
from semkp_rs.training.loop import KeypointTask, _datasets, model_info_for


def _timed_modules(task) -> dict[str, list]:
    """Forward-pass seconds of the frozen part, the trainable encoder and the decoder, by hooks
    on their first and last modules."""
    model = task.model
    blocks = model.encoder._blocks
    frozen_last = blocks[task.cfg.frozen_blocks - 1] if task.cfg.frozen_blocks else model.encoder._bn0
    spans = {
        "forward: frozen stem and blocks": (model.encoder._conv_stem, frozen_last),
        "forward: trainable encoder": (blocks[task.cfg.frozen_blocks], blocks[-1]),
        "forward: decoder": (model.lateral[-1], model.heatmap),
    }
    times: dict[str, list] = {name: [] for name in spans}
    for name, (first, last) in spans.items():
        start = {}
        first.register_forward_pre_hook(lambda m, i, s=start: s.__setitem__("t", time.perf_counter()))
        last.register_forward_hook(
            lambda m, i, o, s=start, n=name: times[n].append(time.perf_counter() - s["t"])
        )
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", action="append", required=True, help="BOP dataset(s) with kpts3d.json")
    ap.add_argument("--steps", type=int, default=20, help="timed steps (after 2 warm-up steps)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--frozen-blocks", type=int, default=3, help="encoder blocks frozen (default 3)")
    ap.add_argument("--width", type=int, default=128, help="decoder width (default 128)")
    ap.add_argument("--bf16", action="store_true", help="forward under torch.autocast(cpu, bfloat16)")
    ap.add_argument("--nchw", action="store_true", help="NCHW tensors instead of the trainer's channels-last")
    ap.add_argument("--compile", action="store_true", help="the network's forward under torch.compile")
    ap.add_argument("--plain-depthwise", action="store_true",
                    help="oneDNN's weight gradient for the wide-kernel depthwise convolutions")  # fmt: skip
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as out:
        cfg = TrainConfig(dataset=args.dataset, out=out, arch="lite0", threads=args.threads,
                          batch_size=args.batch_size, pretrained=False, frozen_blocks=args.frozen_blocks,
                          width=args.width)  # fmt: skip
        device, rng = engine.start(cfg)
        datasets, train_sets, _, _, mix = _datasets(cfg)
        info = model_info_for(datasets, cfg)
        samplers = [CropSampler(ds, t, info) for ds, t in zip(datasets, train_sets) if t]
        weights = [w for w, t in zip(mix, train_sets) if t]
        # pretrained=False only skips the ImageNet file; the frozen stem is frozen the same way.
        task = KeypointTask(cfg, info, samplers, weights, None, None, device)
        task.frozen = freeze_stem(task.encoder, cfg.frozen_blocks)
        if args.nchw:
            task.model = task.model.to(memory_format=torch.contiguous_format)
        encoder.WIDE_KERNEL_GRADIENT = not args.plain_depthwise
        if args.compile:
            task.model.forward_all = torch.compile(task.model.forward_all)
        optimizer = task.optimizer()
        task.model.train()
        for m in task.frozen:
            m.eval()
        forward = _timed_modules(task)
        parts = {
            "batch (decode, crop, augment, targets)": [],
            "loss": [],
            "backward": [],
            "optimiser step": [],
        }
        totals = []
        for step in range(args.steps + 2):
            t0 = time.perf_counter()
            batch = task.batch(rng)
            if args.nchw:
                batch = (batch[0].contiguous(), *batch[1:])
            t1 = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
                loss, _ = task.loss(batch)
            t2 = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            t3 = time.perf_counter()
            optimizer.step()
            t4 = time.perf_counter()
            if step >= 2:
                parts["batch (decode, crop, augment, targets)"].append(t1 - t0)
                parts["loss"].append(t2 - t1)  # forward included; the forward parts are taken out below
                parts["backward"].append(t3 - t2)
                parts["optimiser step"].append(t4 - t3)
                totals.append(t4 - t0)
        fwd = {k: float(np.sum(v[-args.steps :])) / args.steps for k, v in forward.items()}
        rows = {k: float(np.mean(v)) for k, v in parts.items()}
        rows["loss"] -= sum(fwd.values())
        rows = {**{k: rows[k] for k in list(rows)[:1]}, **fwd, **{k: rows[k] for k in list(rows)[1:]}}
        total = float(np.mean(totals))
    flags = (("bf16 autocast", args.bf16), ("NCHW", args.nchw), ("compiled", args.compile),
             ("plain depthwise gradient", args.plain_depthwise))  # fmt: skip
    extras = "".join(f", {name}" for name, on in flags if on)
    kind = f"lite0 (width {args.width}, {args.frozen_blocks} blocks frozen{extras})"
    print(f"{kind}, batch {args.batch_size}, {args.threads} thread(s), {args.steps} steps: "
          f"{1e3 * total:.0f} ms per step, {args.batch_size / total:.1f} crops/s")  # fmt: skip
    for name, seconds in rows.items():
        print(f"  {name:42s} {1e3 * seconds:7.1f} ms  {100 * seconds / total:5.1f} %")


if __name__ == "__main__":
    main()
