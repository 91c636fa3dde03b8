"""What a keypoint model file says about itself: input, normalisation, heatmaps, objects' channels.

Stored as JSON under the ONNX metadata key :data:`METADATA_KEY`, so inference needs only the file.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

from semkp_rs.errors import ModelFileError

METADATA_KEY = "semkp"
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
class KeypointModelInfo:
    """The network's contract: crops of ``input_size`` (box side × ``crop_margin``), heatmaps of
    ``heatmap_size``, the objects' channel ranges, pixel normalisation; and its hourglass shape."""

    input_size: int
    heatmap_size: int
    crop_margin: float
    objects: tuple[ObjectChannels, ...]
    width: int
    stacks: int
    color: str = "rgb"
    mean: tuple[float, float, float] = IMAGENET_MEAN
    std: tuple[float, float, float] = IMAGENET_STD

    @classmethod
    def for_objects(
        cls,
        input_size: int,
        crop_margin: float,
        objects: list[tuple[int, str, list[str]]],
        width: int,
        stacks: int,
    ) -> KeypointModelInfo:
        """Concatenate the objects' keypoints (id order) into one channel layout."""
        chans, start = [], 0
        for obj_id, name, names in sorted(objects):
            chans.append(ObjectChannels(obj_id, name, tuple(names), start, start + len(names)))
            start += len(names)
        return cls(input_size, input_size // 4, crop_margin, tuple(chans), width, stacks)

    @property
    def num_heatmaps(self) -> int:
        return self.objects[-1].stop if self.objects else 0

    @property
    def stride(self) -> float:
        return self.input_size / self.heatmap_size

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
            )
        except (ValueError, KeyError, TypeError) as e:
            raise ModelFileError(f"malformed semkp metadata: {e}") from None
        if info.color not in ("rgb", "bgr") or len(info.mean) != 3 or len(info.std) != 3:
            raise ModelFileError("malformed semkp metadata: colour order or normalisation")
        return info
