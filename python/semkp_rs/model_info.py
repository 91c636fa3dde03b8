"""What a keypoint model file says about itself: input, normalisation, heatmaps, objects' channels.

Stored as JSON under the ONNX metadata key :data:`METADATA_KEY`, so inference needs only the file.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from semkp_rs.codec import HeatmapCodec
from semkp_rs.errors import ModelFileError
from semkp_rs.onnx_session import METADATA_KEY, check_normalisation
from semkp_rs.pose_score import PoseScoreCalibration

__all__ = [
    "FORMAT", "KEYPOINT_SCALE_RANGE", "METADATA_KEY", "KeypointModelInfo", "KeypointScale", "ObjectChannels",
    "TrainingRecord",
]  # fmt: skip

FORMAT = "semkp-keypoints/1"

#: Pixel normalisation of the network input (RGB in [0, 1], then ``(x - mean) / std``).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class ObjectChannels:
    """One object's keypoints: heatmap channels ``[start, stop)`` of the network output."""

    id: int
    name: str
    keypoint_names: tuple[str, ...]
    start: int
    stop: int

    @property
    def num_keypoints(self) -> int:
        return self.stop - self.start


@dataclass(frozen=True)
class TrainingRecord:
    """What a network's weights cost, summed over every training run that led to them (a run
    started from another network's weights adds to that network's record): optimiser steps,
    training samples (crops) drawn, CPU seconds of the training processes, and runs."""

    steps: int
    samples: int
    cpu_s: float
    runs: int

    def plus(self, steps: int, samples: int, cpu_s: float) -> TrainingRecord:
        """This record with one more run of ``steps``, ``samples`` and ``cpu_s``."""
        return TrainingRecord(self.steps + steps, self.samples + samples, self.cpu_s + cpu_s, self.runs + 1)

    @classmethod
    def from_dict(cls, d: dict) -> TrainingRecord:
        values = [float(d[k]) for k in ("steps", "samples", "cpu_s", "runs")]
        if not all(math.isfinite(v) for v in values):  # JSON's Infinity and NaN read as floats
            raise ValueError(f"training record {d} has a non-finite count")
        record = cls(int(values[0]), int(values[1]), values[2], int(values[3]))
        if min(record.steps, record.samples, record.runs, record.cpu_s) < 0:
            raise ValueError(f"training record {d} has a negative count")
        return record


#: The range a keypoint-scale calibration may lie in (a network that shrinks or spreads its
#: keypoints by more than a fifth needs training, not a calibration).
KEYPOINT_SCALE_RANGE = (0.8, 1.25)


@dataclass(frozen=True)
class KeypointScale:
    """A network's keypoint-scale calibration (``semkp calibrate-score``): the factor its decoded
    keypoints are spread by about the crop's centre (:class:`~semkp_rs.codec.HeatmapCodec`), the
    inverse of the median spread ratio measured on ``calibrated_on`` (frames it did not train on)."""

    factor: float
    calibrated_on: str

    @classmethod
    def from_dict(cls, d: dict) -> KeypointScale:
        scale = cls(float(d["factor"]), str(d["calibrated_on"]))
        lo, hi = KEYPOINT_SCALE_RANGE
        if not lo <= scale.factor <= hi:
            raise ValueError(f"keypoint scale {scale.factor} lies outside [{lo}, {hi}]")
        return scale


#: The most azimuth bins a viewpoint head may have (one per degree).
MAX_VIEWPOINT_BINS = 360


@dataclass(frozen=True)
class KeypointModelInfo:
    """The network's contract: crops of ``input_size`` (box side × ``crop_margin``), heatmaps of
    ``heatmap_size``, the objects' channel ranges, pixel normalisation; and the network's
    architecture (``arch``: ``hourglass`` or ``lite0``, with its ``width`` and ``stacks``), which
    inference does not need but a reader of the file wants to know."""

    input_size: int
    heatmap_size: int
    crop_margin: float
    objects: tuple[ObjectChannels, ...]
    width: int
    stacks: int
    color: str = "rgb"
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD
    arch: str = "hourglass"
    # Azimuth bins of the optional second output ``viewpoint`` (class networks): its softmax over
    # ``viewpoint_bins`` equal bins of PASCAL3D+'s azimuth, the first centred on 0°; 0: none.
    viewpoint_bins: int = 0
    # How the pose score turns heatmap agreement into a probability (``semkp calibrate-score``);
    # None: the file carries none, poses get the uncalibrated score (:mod:`semkp_rs.pose_score`).
    pose_score: PoseScoreCalibration | None = None
    # The cumulative cost of the weights (:class:`TrainingRecord`); None: not recorded (files
    # written before it was). In a checkpoint it is the record of the weights the run started from.
    training: TrainingRecord | None = None
    # The keypoint-scale calibration (:class:`KeypointScale`); None: the decoded keypoints as they are.
    keypoint_scale: KeypointScale | None = None

    @classmethod
    def for_objects(
        cls,
        input_size: int,
        crop_margin: float,
        objects: list[tuple[int, str, list[str]]],
        width: int,
        stacks: int,
        arch: str = "hourglass",
        viewpoint_bins: int = 0,
    ) -> KeypointModelInfo:
        """Concatenate the objects' keypoints (id order) into one channel layout."""
        chans, start = [], 0
        for obj_id, name, names in sorted(objects):
            chans.append(ObjectChannels(obj_id, name, tuple(names), start, start + len(names)))
            start += len(names)
        return cls(
            input_size, input_size // 4, crop_margin, tuple(chans), width, stacks,
            arch=arch, viewpoint_bins=viewpoint_bins,
        )  # fmt: skip

    @property
    def num_heatmaps(self) -> int:
        return self.objects[-1].stop if self.objects else 0

    @property
    def stride(self) -> float:
        return self.input_size / self.heatmap_size

    @property
    def codec(self) -> HeatmapCodec:
        """Crops, targets and decoding of this network (:class:`~semkp_rs.codec.HeatmapCodec`)."""
        return HeatmapCodec.of(self)

    def normalise(self, crops: np.ndarray) -> np.ndarray:
        """uint8 crops (N,S,S,3) in the model's colour order → float32 network input (N,3,S,S)."""
        x = crops.astype(np.float32) / 255.0
        x = (x - np.asarray(self.mean, np.float32)) / np.asarray(self.std, np.float32)
        return np.ascontiguousarray(x.transpose(0, 3, 1, 2))

    def object(self, obj_id: int) -> ObjectChannels:
        for o in self.objects:
            if o.id == obj_id:
                return o
        raise KeyError(obj_id)

    def to_json(self) -> str:
        d = asdict(self)
        d["format"] = FORMAT
        if self.pose_score is None:
            del d["pose_score"]  # files without a calibration read as before
        else:
            d["pose_score"] = self.pose_score.to_dict()
        for optional in ("training", "keypoint_scale"):
            if getattr(self, optional) is None:
                del d[optional]
        return json.dumps(d)

    @classmethod
    def from_json(cls, text: str) -> KeypointModelInfo:
        try:
            d = json.loads(text)
            if d.pop("format", None) != FORMAT:
                raise ValueError(f"format is not {FORMAT}")
            objects = tuple(
                ObjectChannels(
                    int(o["id"]), str(o["name"]), tuple(o["keypoint_names"]), int(o["start"]), int(o["stop"])
                )
                for o in d.pop("objects")
            )
            info = cls(
                input_size=int(d["input_size"]),
                heatmap_size=int(d["heatmap_size"]),
                crop_margin=float(d["crop_margin"]),
                objects=objects,
                width=int(d["width"]),
                stacks=int(d["stacks"]),
                color=str(d["color"]),
                mean=tuple(float(v) for v in d["mean"]),
                std=tuple(float(v) for v in d["std"]),
                arch=str(d.get("arch", "hourglass")),  # files written before lite0 name none
                viewpoint_bins=int(d.get("viewpoint_bins", 0)),  # nor before the viewpoint head
                pose_score=(
                    None if d.get("pose_score") is None else PoseScoreCalibration.from_dict(d["pose_score"])
                ),
                training=None if d.get("training") is None else TrainingRecord.from_dict(d["training"]),
                keypoint_scale=(
                    None if d.get("keypoint_scale") is None else KeypointScale.from_dict(d["keypoint_scale"])
                ),
            )
        except (ValueError, KeyError, TypeError, AttributeError, OverflowError) as e:
            raise ModelFileError(f"malformed semkp metadata: {e}") from None
        info.check()
        return info

    def check(self) -> None:
        """Each value in its domain, the channel layout contiguous and unique; else ModelFileError."""

        def bad(why: str) -> ModelFileError:
            return ModelFileError(f"malformed semkp metadata: {why}")

        check_normalisation(self.color, self.mean, self.std, bad)
        if not (np.isfinite(self.crop_margin) and self.crop_margin >= 1.0):
            raise bad(f"crop_margin must be a finite factor >= 1, got {self.crop_margin}")
        if self.input_size < 16 or self.heatmap_size < 1 or self.heatmap_size > self.input_size:
            raise bad(
                f"input_size {self.input_size} and heatmap_size {self.heatmap_size} are not a network's"
            )
        if not 0 <= self.viewpoint_bins <= MAX_VIEWPOINT_BINS:
            raise bad(f"viewpoint_bins must lie in [0, {MAX_VIEWPOINT_BINS}], got {self.viewpoint_bins}")
        if not self.objects:
            raise bad("no objects")
        ids = [o.id for o in self.objects]
        if len(set(ids)) != len(ids):
            raise bad(f"duplicate object ids {sorted(i for i in set(ids) if ids.count(i) > 1)}")
        stop = 0
        for o in self.objects:
            if o.start != stop or o.stop <= o.start or len(o.keypoint_names) != o.num_keypoints:
                raise bad(f"object {o.id}: channels [{o.start}, {o.stop}) with {len(o.keypoint_names)} names")
            stop = o.stop

    def check_network(self, input_shape, output_shape) -> None:
        """The graph's real input (N, 3, S, S) and output (N, C, h, w) agree with this metadata
        (dimensions that are symbolic in the graph are not checked)."""

        def fixed(dim):
            return dim if isinstance(dim, int) else None

        ins = [fixed(d) for d in input_shape]
        outs = [fixed(d) for d in output_shape]
        if len(ins) != 4 or ins[1] not in (None, 3) or any(d not in (None, self.input_size) for d in ins[2:]):
            raise ModelFileError(
                f"the network's input {list(input_shape)} is not (N, 3, {self.input_size}, {self.input_size})"
            )
        if len(outs) != 4:
            raise ModelFileError(f"the network's output {list(output_shape)} is not (N, C, h, w)")
        if outs[1] is not None and outs[1] < self.num_heatmaps:
            raise ModelFileError(
                f"the metadata names {self.num_heatmaps} heatmap channels, the network has {outs[1]}"
            )
        if any(d not in (None, self.heatmap_size) for d in outs[2:]):
            raise ModelFileError(
                f"the metadata's heatmap size {self.heatmap_size} is not the network's {outs[2:]}"
            )
