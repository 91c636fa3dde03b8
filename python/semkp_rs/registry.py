"""The keypoint contract: network channel *j* of an object and 3D keypoint *j* of its shape model are
the same semantic point, matched by name.

:func:`build_registry` joins a keypoint network's metadata (object names, keypoint names, channel
ranges) with shape models whose ``keypoint_names`` are known: a model whose names are the network's
in another order is reordered to the network's order; any other difference is a
:class:`ModelFileError` that names the keypoints. A model without names is taken in channel order
(its count must agree). The pipeline, evaluation and the CLI read objects from this one registry.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from semkp_rs._core import ShapeModel
from semkp_rs.errors import ModelFileError
from semkp_rs.model_info import KeypointModelInfo, ObjectChannels


@dataclass(frozen=True)
class ObjectEntry:
    """One object the pipeline can estimate: its network channels and its shape model, aligned."""

    id: int
    name: str
    keypoint_names: tuple[str, ...]
    channels: ObjectChannels
    shape_model: ShapeModel

    @property
    def keypoints_3d(self) -> np.ndarray:
        """The mean shape's 3D keypoints (p,3), in channel order (a rigid model: its keypoints)."""
        return self.shape_model.mean

    @property
    def num_keypoints(self) -> int:
        return self.channels.num_keypoints


def align_shape_model(model: ShapeModel, names: tuple[str, ...], what: str) -> ShapeModel:
    """``model`` with its keypoints in the order ``names`` (the network's), matched by name."""
    if model.num_keypoints != len(names):
        raise ModelFileError(
            f"{what}: the shape model has {model.num_keypoints} keypoints, the network {len(names)}"
        )
    own = model.keypoint_names
    if own is None or list(own) == list(names):
        return model
    missing = [n for n in names if n not in own]
    extra = [n for n in own if n not in names]
    if missing or extra or len(set(own)) != len(own):
        raise ModelFileError(
            f"{what}: the shape model's keypoints do not match the network's by name "
            f"(the network's missing from the model: {missing or 'none'}; the model's not in the "
            f"network: {extra or 'none'})"
        )
    return model.reordered([list(own).index(n) for n in names])


def build_registry(info: KeypointModelInfo, shape_models: Mapping[int, ShapeModel]) -> dict[int, ObjectEntry]:
    """The objects with both network channels and a shape model, keyed by id (see the module)."""
    channels = {o.id: o for o in info.objects}
    registry = {}
    for obj_id, model in sorted(shape_models.items()):
        if obj_id not in channels:
            raise ModelFileError(f"shape model for object {obj_id}, which the keypoint model does not know")
        ch = channels[obj_id]
        aligned = align_shape_model(model, ch.keypoint_names, f"object {obj_id} ({ch.name})")
        registry[obj_id] = ObjectEntry(obj_id, ch.name, ch.keypoint_names, ch, aligned)
    return registry
