"""The evaluation's frame protocol: what :func:`~semkp_rs.evaluation.evaluate` asks of one
frame, answered by :func:`answer_frame` alike on this machine and on a Ray actor (the driver
hands it to :func:`~semkp_rs.engines.ray_engine.map_frames`, whose workers call it)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from semkp_rs.datasets.bop import BopDataset


def answer_frame(estimator, request: dict, image: np.ndarray | None = None):
    """What an evaluation asks of one frame, answered alike on this machine and on a Ray actor
    (:class:`~semkp_rs.engines.ray_engine.FrameWorker`): ``{"kind": "detect", "image",
    "score_threshold"}`` → the object detector's detections and the seconds they took;
    ``{"kind": "pose", "image", "K", "boxes", "ids", "variants", "return_heatmaps"}`` →
    ``estimate_variants``' poses. ``image`` is the frame's pixels when the caller has them (RGB),
    else they are read from ``request["image"]``."""
    if image is None:
        image = BopDataset.load_rgb(Path(request["image"]))
    if request["kind"] == "detect":
        t0 = time.perf_counter()
        found = estimator.object_detector.detect(image, score_threshold=request["score_threshold"])
        return found, time.perf_counter() - t0
    return estimator.estimate_variants(
        image, request["boxes"], request["ids"], color="rgb", K=request["K"],
        variants=request["variants"], return_heatmaps=request["return_heatmaps"],
    )  # fmt: skip


__all__ = ["answer_frame"]
