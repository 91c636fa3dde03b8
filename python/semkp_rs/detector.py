"""KeypointDetector: image + boxes + object ids → 2D keypoints and confidences (ONNX Runtime, no torch)."""

from __future__ import annotations

import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from semkp_rs.crop import CropTransform, check_box, check_image
from semkp_rs.errors import InvalidBoxError, InvalidImageError, ModelFileError, UnknownObjectError
from semkp_rs.files import asset_path
from semkp_rs.model_info import KeypointModelInfo, ObjectChannels
from semkp_rs.onnx_session import open_session

#: Boxes sent through the network at once by :meth:`KeypointDetector.detect`.
NETWORK_CHUNK = 16

#: The shipped model's file name inside ``semkp_rs/assets``.
DEFAULT_MODEL = "lmo_keypoints.onnx"


def default_model_path() -> Path:
    """The keypoint network shipped with the package (all 8 LM-O objects)."""
    return asset_path(DEFAULT_MODEL)


@dataclass(frozen=True)
class Keypoints2D:
    """Detected keypoints of one box."""

    obj_id: int
    keypoints: np.ndarray  # (p,2) image pixels, pixel i covering [i, i+1)
    confidences: np.ndarray  # (p,) heatmap peak values
    crop: CropTransform
    heatmaps: np.ndarray | None = None  # (p,h,w) float32, when asked for
    timing_ms: dict[str, float] = field(default_factory=dict)  # per box: crop, network, decode
    #: A class network's azimuth-bin probabilities (``info.viewpoint_bins``), if it has that output.
    azimuth_probs: np.ndarray | None = None


def _is_detection(obj) -> bool:
    """Whether ``obj`` is a detection (a :class:`~semkp_rs.Detection`, or anything with a ``box``
    and an ``obj_id``) rather than a plain box."""
    return not isinstance(obj, np.ndarray) and hasattr(obj, "box") and hasattr(obj, "obj_id")


def _boxes_from_detections(boxes, obj_ids):
    """``(boxes, obj_ids)`` as given, or taken from ``boxes`` when it holds detections (then
    ``obj_ids`` must be left out: the detections carry their ids); a typed error otherwise."""
    items = [boxes] if _is_detection(boxes) else boxes
    if isinstance(items, (list, tuple)) and any(_is_detection(d) for d in items):
        if not all(_is_detection(d) for d in items):
            raise InvalidBoxError("boxes mix detections and plain [x, y, w, h] boxes: give one kind")
        if obj_ids is not None:
            raise UnknownObjectError(
                "boxes are detections, which carry their object ids: leave obj_ids out "
                "(or give plain boxes [d.box for d in detections] with obj_ids)"
            )
        return [d.box for d in items], [d.obj_id for d in items]
    if obj_ids is None:
        if isinstance(items, (list, tuple)) and not items:
            return [], []  # no detections: nothing to do
        raise UnknownObjectError(
            "obj_ids is missing beside plain boxes [x, y, w, h]: give one object id per box "
            "(only the Detection list of ObjectDetector().detect carries its own ids)"
        )
    return boxes, obj_ids


class KeypointDetector:
    """Stacked-hourglass keypoints from a self-describing ``.onnx`` file (``semkp export``).

    ``path=None`` loads the shipped LM-O model. ``providers`` are ONNX Runtime execution providers
    (default: CPU); ``threads`` caps ONNX Runtime's intra-op threads (default: its own choice).
    """

    def __init__(
        self,
        path: str | Path | None = None,
        providers: Sequence[str] | None = None,
        threads: int | None = None,
    ):
        self.path = Path(path) if path is not None else default_model_path()
        self._session, meta = open_session(self.path, providers, threads, "keypoint model")
        self.info = KeypointModelInfo.from_json(meta)
        # The metadata must describe this graph: a lie would give wrong or NaN keypoints silently.
        outputs = self._session.get_outputs()
        self.info.check_network(self._session.get_inputs()[0].shape, outputs[0].shape)
        if self.info.viewpoint_bins and (
            len(outputs) < 2 or outputs[1].shape[-1] not in (None, self.info.viewpoint_bins)
        ):
            raise ModelFileError(
                f"the metadata names {self.info.viewpoint_bins} azimuth bins, but the network has no "
                "such second output"
            )
        #: The objects this model knows, by id.
        self.objects: dict[int, ObjectChannels] = {o.id: o for o in self.info.objects}
        self._input = self._session.get_inputs()[0].name

    def crops(
        self, image: np.ndarray, boxes, obj_ids=None, *, color: str
    ) -> tuple[np.ndarray, list[CropTransform]]:
        """The network's input batch (N,3,S,S) float32 for these boxes, and each crop's transform."""
        image, boxes, _ = self.check_inputs(image, boxes, obj_ids, color=color)
        return self._crops(image, boxes, color)

    def check_inputs(
        self, image, boxes, obj_ids=None, *, color: str
    ) -> tuple[np.ndarray, np.ndarray, list[int]]:
        """Everything :meth:`detect` is given, checked once: the image, the colour order, the boxes
        (each inside the image) and the ids (known integers, one per box); else a typed error."""
        image = check_image(image)
        if color not in ("rgb", "bgr"):
            raise InvalidImageError(f"color must be 'rgb' or 'bgr', got {color!r}")
        boxes, ids = self.check_boxes_and_ids(boxes, obj_ids)
        boxes = np.array([check_box(box, image.shape) for box in boxes]).reshape(-1, 4)
        return image, boxes, ids

    def _crops(
        self, image: np.ndarray, boxes: np.ndarray, color: str
    ) -> tuple[np.ndarray, list[CropTransform]]:
        """:meth:`crops` on inputs :meth:`check_inputs` has checked."""
        size = self.info.input_size
        codec = self.info.codec
        transforms = [codec.crop(box) for box in boxes]
        crops = np.empty((len(boxes), size, size, 3), np.uint8)
        for k, tf in enumerate(transforms):
            crops[k] = tf.warp(image)
        if color != self.info.color:
            crops = crops[..., ::-1]
        return self.info.normalise(crops), transforms

    def check_boxes_and_ids(self, boxes, obj_ids=None) -> tuple[np.ndarray, list[int]]:
        """Boxes as an (N, 4) float array and ids as N known integer ids, or a typed error.
        ``boxes`` may be :class:`~semkp_rs.Detection` objects (``ObjectDetector().detect``'s
        list): their boxes and object ids are used, and ``obj_ids`` is left out."""
        boxes, obj_ids = _boxes_from_detections(boxes, obj_ids)
        try:
            arr = np.asarray(boxes, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidBoxError(
                f"boxes must be numbers [x, y, w, h] (or a list of them), got {boxes!r}"
            ) from None
        if arr.size == 0:
            arr = arr.reshape(0, 4)
        elif arr.ndim == 1 and arr.size == 4:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise InvalidBoxError(f"boxes must have shape (N, 4) or (4,), got {arr.shape}")
        raw = [obj_ids] if np.ndim(obj_ids) == 0 else list(np.asarray(obj_ids, dtype=object).ravel())
        by_name = {o.name: o.id for o in self.objects.values()}
        ids = []
        for i in raw:
            if isinstance(i, str):  # an object asked for by name
                if i not in by_name:
                    known = ", ".join(f"{o} {c.name}" for o, c in sorted(self.objects.items()))
                    raise UnknownObjectError(f"no object {i!r} in this model (it knows {known})")
                i = by_name[i]
            if isinstance(i, (bool, np.bool_)) or not isinstance(i, (numbers.Integral, np.integer)):
                raise UnknownObjectError(f"object ids must be integers or names, got {i!r}")
            if int(i) not in self.objects:
                raise UnknownObjectError(
                    f"object id {int(i)} is not in this model (it knows {sorted(self.objects)})"
                )
            ids.append(int(i))
        if len(ids) != len(arr):
            raise InvalidBoxError(f"got {len(arr)} boxes but {len(ids)} object ids")
        return arr, ids

    def heatmaps(self, batch: np.ndarray) -> np.ndarray:
        """Raw network output (N, all channels, h, w) for an input batch from :meth:`crops`;
        :class:`ModelFileError` when it is not finite (the weights are broken, e.g. by a diverged
        training run), never NaN keypoints."""
        return self._network(batch)[0]

    def _network(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The heatmaps and, for a class network with a viewpoint head, the azimuth-bin
        probabilities (N, bins) of a batch; both checked finite."""
        outs = self._session.run(None, {self._input: batch})
        azimuths = outs[1] if self.info.viewpoint_bins and len(outs) > 1 else None
        for out in (outs[0],) if azimuths is None else (outs[0], azimuths):
            if not np.isfinite(out).all():
                raise ModelFileError(
                    f"the keypoint network {self.path} gave non-finite outputs (NaN/inf): its weights "
                    "are broken (a diverged training run?)"
                )
        return outs[0], azimuths

    def decode(
        self, heatmaps: np.ndarray, transforms: list[CropTransform], obj_ids, *, return_heatmaps: bool = False
    ) -> list[Keypoints2D]:
        """Keypoints in image pixels from a :meth:`heatmaps` output and the crops' transforms."""
        out = []
        codec = self.info.codec
        for obj_id, tf, h in zip(np.atleast_1d(obj_ids), transforms, heatmaps):
            ch = self.objects[int(obj_id)]
            maps = h[ch.start : ch.stop]
            keypoints, conf = codec.decode(tf, maps)
            out.append(
                Keypoints2D(
                    obj_id=int(obj_id),
                    keypoints=keypoints,
                    confidences=conf,
                    crop=tf,
                    heatmaps=maps.copy() if return_heatmaps else None,
                )
            )
        return out

    def detect(
        self, image: np.ndarray, boxes, obj_ids=None, *, color: str, return_heatmaps: bool = False
    ) -> list[Keypoints2D]:
        """Keypoints of each ``[x, y, w, h]`` box (one batch through the network), with the time of
        each stage per box in ``timing_ms``.

        ``image`` is H×W×3 uint8 in the colour order ``color`` ('rgb' or 'bgr', OpenCV's imread).
        ``boxes`` with ``obj_ids`` (one id per box), or the :class:`~semkp_rs.Detection` list of
        ``ObjectDetector().detect`` alone, whose boxes and object ids are used.
        """
        return self.detect_checked(
            *self.check_inputs(image, boxes, obj_ids, color=color), color, return_heatmaps
        )

    def detect_checked(
        self, image: np.ndarray, boxes: np.ndarray, ids: list[int], color: str, return_heatmaps: bool = False
    ) -> list[Keypoints2D]:
        """:meth:`detect` on inputs :meth:`check_inputs` has checked (no second check per call)."""
        dets: list[Keypoints2D] = []
        spent = {"crop": 0.0, "network": 0.0, "decode": 0.0}
        # Bounded chunks: the network's memory grows with its batch (≈ 3.6 MB per box at once).
        for lo in range(0, len(ids), NETWORK_CHUNK):
            t0 = time.perf_counter()
            batch, transforms = self._crops(image, boxes[lo : lo + NETWORK_CHUNK], color)
            t1 = time.perf_counter()
            heat, azimuths = self._network(batch)
            t2 = time.perf_counter()
            chunk = self.decode(
                heat, transforms, ids[lo : lo + NETWORK_CHUNK], return_heatmaps=return_heatmaps
            )
            if azimuths is not None:
                chunk = [replace(d, azimuth_probs=a.astype(np.float64)) for d, a in zip(chunk, azimuths)]
            dets += chunk
            t3 = time.perf_counter()
            for key, dt in (("crop", t1 - t0), ("network", t2 - t1), ("decode", t3 - t2)):
                spent[key] += dt
        if not dets:
            return []
        timing = {key: dt * 1e3 / len(dets) for key, dt in spent.items()}
        return [replace(d, timing_ms=dict(timing)) for d in dets]
