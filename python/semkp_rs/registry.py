"""The keypoint contract: network channel *j* of an object and 3D keypoint *j* of its shape model are
the same semantic point, matched by name; and the :class:`Catalogue` of what an estimator can pose
— known objects (by id) and object classes (by name) alike.

:func:`build_registry` joins a keypoint network's metadata (object names, keypoint names, channel
ranges) with shape models whose ``keypoint_names`` are known: a model whose names are the network's
in another order is reordered to the network's order; any other difference is a
:class:`ModelFileError` that names the keypoints. A model without names is taken in channel order
(its count must agree). :func:`class_catalogue` does the same for class networks, whose
"objects" are classes with a PCA model each. The pipeline, evaluation and the CLI read objects from
this one catalogue.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass

import numpy as np

from semkp_rs._core import ShapeModel
from semkp_rs.class_fit import symmetric_swaps
from semkp_rs.errors import ModelFileError, UnknownObjectError
from semkp_rs.model_info import KeypointModelInfo, ObjectChannels


@dataclass(frozen=True)
class ObjectEntry:
    """One object the pipeline can estimate: its network channels and its shape model, aligned.
    A class entry (``is_class``) is posed with the class rules: the viewpoint prior picks among
    planar solutions, and the pose reports its viewpoint."""

    id: int
    name: str
    keypoint_names: tuple[str, ...]
    channels: ObjectChannels
    shape_model: ShapeModel
    is_class: bool = False
    #: A class's keypoint permutations its network may confuse views with (left/right,
    #: front/back; :func:`semkp_rs.class_fit.symmetric_swaps`); empty for known objects and for
    #: a body of revolution, whose network is taught the keypoints as the image shows them.
    swaps: tuple = ()
    #: A class that is a body of revolution (:mod:`semkp_rs.class_symmetry`): no azimuth to read.
    revolution: bool = False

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


class Catalogue(Mapping):
    """What an estimator can pose: :class:`ObjectEntry` by network id (a mapping), also found by
    name (:meth:`resolve`), so a class is asked for as ``"car"`` and a known object as ``5``."""

    def __init__(self, entries: list[ObjectEntry], shape_only: tuple[str, ...] = ()):
        self._by_id = {e.id: e for e in sorted(entries, key=lambda e: e.id)}
        self._by_name = {e.name: e for e in self._by_id.values()}
        #: Names with a shape model but no network channels (e.g. ``keypointnet_chair``).
        self.shape_only = tuple(shape_only)

    def __getitem__(self, obj_id: int) -> ObjectEntry:
        return self._by_id[obj_id]

    def __iter__(self) -> Iterator[int]:
        return iter(self._by_id)

    def __len__(self) -> int:
        return len(self._by_id)

    def names(self) -> list[str]:
        return sorted(self._by_name)

    def resolve(self, key) -> ObjectEntry:
        """The entry of an id or a name; :class:`UnknownObjectError` naming what is known."""
        entry = self._by_name.get(key) if isinstance(key, str) else None
        if entry is None and not isinstance(key, str):
            try:
                entry = self._by_id.get(key)
            except TypeError:  # unhashable
                entry = None
        if entry is None:
            why = (
                ": it has a shape model, but the network has no keypoints for it;"
                if key in self.shape_only
                else ""
            )
            known = ", ".join(f"{e.id} {e.name}" for e in self._by_id.values())
            what = "class" if any(e.is_class for e in self._by_id.values()) else "object"
            raise UnknownObjectError(f"no {what} {key!r} in this model{why} (it knows {known})")
        return entry


def build_registry(info: KeypointModelInfo, shape_models: Mapping[int, ShapeModel]) -> Catalogue:
    """The objects with both network channels and a shape model, keyed by id (see the module)."""
    channels = {o.id: o for o in info.objects}
    entries = []
    for obj_id, model in sorted(shape_models.items()):
        if obj_id not in channels:
            raise ModelFileError(f"shape model for object {obj_id}, which the keypoint model does not know")
        ch = channels[obj_id]
        aligned = align_shape_model(model, ch.keypoint_names, f"object {obj_id} ({ch.name})")
        entries.append(ObjectEntry(obj_id, ch.name, ch.keypoint_names, ch, aligned))
    return Catalogue(entries)


def class_catalogue(
    info: KeypointModelInfo, class_models: Mapping[str, ShapeModel], revolution: Iterable[str] = ()
) -> Catalogue:
    """The classes of a class network with a shape model of that name (by class name; keypoints
    matched by name), as class entries; the names with a model but no channels are ``shape_only``.
    ``revolution``: the classes that are bodies of revolution (no swaps: no azimuth cue)."""
    revolution = set(revolution)
    entries = []
    for o in info.objects:
        if o.name in class_models:
            aligned = align_shape_model(class_models[o.name], o.keypoint_names, f"class {o.name}")
            turns = o.name in revolution
            swaps = () if turns else symmetric_swaps(aligned.mean)
            entries.append(ObjectEntry(o.id, o.name, o.keypoint_names, o, aligned, True, swaps, turns))
    if not entries:
        raise ModelFileError(
            f"the network's classes {[o.name for o in info.objects]} have no class model among "
            f"{sorted(class_models)}"
        )
    shape_only = tuple(sorted(set(class_models) - {e.name for e in entries}))
    return Catalogue(entries, shape_only)
