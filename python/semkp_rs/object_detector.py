"""ObjectDetector: a whole image → boxes, object ids and scores (CenterNet on ONNX Runtime, no torch).

The network sees the image letterboxed into its fixed input (:func:`letterbox`) and predicts, per
class, a heatmap of object centres at ¼ of the input, with each centre's box size and sub-cell
offset. :func:`decode_detections` turns that into boxes in image pixels: local maxima of the
heatmaps, above a score, then per-class non-maximum suppression. Boxes are ``[x, y, w, h]``
spanning ``[x, x+w) × [y, y+h)`` (the convention of ``semkp_rs.crop``), the visible part of each
object, as BOP's ``bbox_visib``.
"""

from __future__ import annotations

import json
import numbers
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from semkp_rs._core import InvalidParameterError
from semkp_rs.crop import check_image
from semkp_rs.errors import InvalidImageError, ModelFileError
from semkp_rs.files import asset_path
from semkp_rs.onnx_session import check_normalisation, open_session

FORMAT = "semkp-detector/1"
#: Input pixels per heatmap cell.
STRIDE = 4
#: Colour of the letterbox's bars (and of frame borders in training): the ImageNet mean, so the
#: normalised input is ~0 there.
LETTERBOX_FILL = (124, 116, 104)
#: Pixel normalisation of EfficientNet-Lite's pretrained weights: (x·255 − 127) / 128.
LITE_MEAN = (127.0 / 255.0,) * 3
LITE_STD = (128.0 / 255.0,) * 3
#: Default per-class IoU above which the lower-scored of two boxes is suppressed.
NMS_IOU = 0.5
#: The shipped detector's file name inside ``semkp_rs/assets``.
DEFAULT_MODEL = "lmo_centernet.onnx"


def _is_real(x) -> bool:
    """A real number (numpy scalars included), not a bool."""
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


def default_detector_path() -> Path:
    """The object detector shipped with the package (the 8 LM-O objects)."""
    return asset_path(DEFAULT_MODEL)


@dataclass(frozen=True)
class DetectorClass:
    """One class of the detector: heatmap channel ``index`` is the object ``id``."""

    id: int
    name: str


@dataclass(frozen=True)
class DetectorModelInfo:
    """The detector's contract: input ``width``×``height``, heatmaps at 1/``stride``, one channel per
    class, pixel normalisation, and the operating ``score_threshold`` chosen at training time."""

    width: int
    height: int
    classes: tuple[DetectorClass, ...]
    stride: int = STRIDE
    score_threshold: float = 0.3
    color: str = "rgb"
    mean: tuple[float, float, float] = LITE_MEAN
    std: tuple[float, float, float] = LITE_STD

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    @property
    def output_size(self) -> tuple[int, int]:
        return self.height // self.stride, self.width // self.stride

    @property
    def object_ids(self) -> list[int]:
        return [c.id for c in self.classes]

    def class_index(self, obj_id: int) -> int | None:
        for i, c in enumerate(self.classes):
            if c.id == obj_id:
                return i
        return None

    def normalise(self, frames: np.ndarray) -> np.ndarray:
        """uint8 frames (N,H,W,3) in the model's colour order → float32 network input (N,3,H,W)."""
        x = frames.astype(np.float32) / 255.0
        x = (x - np.asarray(self.mean, np.float32)) / np.asarray(self.std, np.float32)
        return np.ascontiguousarray(x.transpose(0, 3, 1, 2))

    def to_json(self) -> str:
        d = asdict(self)
        d["format"] = FORMAT
        return json.dumps(d)

    @classmethod
    def from_json(cls, text: str) -> DetectorModelInfo:
        try:
            d = json.loads(text)
            if not isinstance(d, dict) or d.get("format") != FORMAT:
                raise ValueError(f"format is not {FORMAT}")
            info = cls(
                width=int(d["width"]),
                height=int(d["height"]),
                classes=tuple(DetectorClass(int(c["id"]), str(c["name"])) for c in d["classes"]),
                stride=int(d["stride"]),
                score_threshold=float(d["score_threshold"]),
                color=str(d["color"]),
                mean=tuple(float(v) for v in d["mean"]),
                std=tuple(float(v) for v in d["std"]),
            )
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise ModelFileError(f"malformed semkp detector metadata: {e}") from None
        info.check()
        return info

    def check(self) -> None:
        """Each value in its domain and the class ids unique; else :class:`ModelFileError`."""

        def bad(why: str) -> ModelFileError:
            return ModelFileError(f"malformed semkp detector metadata: {why}")

        check_normalisation(self.color, self.mean, self.std, bad)
        if self.stride < 1 or self.width < self.stride or self.height < self.stride:
            raise bad(f"input {self.width}×{self.height} with stride {self.stride} is not a network's")
        if self.width % self.stride or self.height % self.stride:
            raise bad(f"input {self.width}×{self.height} is not a multiple of the stride {self.stride}")
        if not 0.0 < self.score_threshold < 1.0:
            raise bad(f"score_threshold must lie in (0, 1), got {self.score_threshold}")
        if not self.classes:
            raise bad("no classes")
        ids = self.object_ids
        if len(set(ids)) != len(ids):
            raise bad(f"duplicate class ids {sorted(i for i in set(ids) if ids.count(i) > 1)}")

    def check_network(self, input_shape, output_shapes) -> None:
        """The graph's input (N,3,H,W) and outputs (heatmaps, sizes, offsets) match this metadata."""

        def agree(shape, expected) -> bool:
            return len(shape) == len(expected) and all(
                not isinstance(d, int) or e is None or d == e for d, e in zip(shape, expected)
            )

        h, w = self.output_size
        if not agree(input_shape, (None, 3, self.height, self.width)):
            raise ModelFileError(
                f"the network's input {list(input_shape)} is not (N, 3, {self.height}, {self.width})"
            )
        expected = [(None, self.num_classes, h, w), (None, 2, h, w), (None, 2, h, w)]
        if len(output_shapes) != 3 or not all(agree(s, e) for s, e in zip(output_shapes, expected)):
            raise ModelFileError(
                f"the network's outputs {[list(s) for s in output_shapes]} are not heatmaps, sizes and "
                f"offsets of {self.num_classes} classes at {h}×{w}"
            )


@dataclass(frozen=True)
class Detection:
    """One detected object: its id, its visible box ``[x, y, w, h]`` in image pixels, its score."""

    obj_id: int
    box: np.ndarray
    score: float


def letterbox(image_hw: tuple[int, int], input_hw: tuple[int, int]) -> np.ndarray:
    """The 2×3 affine map from image to network input that fits the whole image, centred."""
    ih, iw = image_hw
    h, w = input_hw
    s = min(w / iw, h / ih)
    return np.array([[s, 0.0, (w - s * iw) / 2], [0.0, s, (h - s * ih) / 2]])


def warp_image(image: np.ndarray, matrix: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
    """``image`` under the affine ``matrix`` (continuous pixel coordinates), :data:`LETTERBOX_FILL`
    outside it. A shrink without rotation or flip is area-averaged first (``cv2.resize``), so
    small objects keep their pixels instead of aliasing; the rest of the map is bilinear."""
    m = matrix.astype(np.float64).copy()
    h, w = out_hw
    if m[0, 1] == 0 and m[1, 0] == 0 and 0 < m[0, 0] < 1 and 0 < m[1, 1] < 1:
        ih, iw = image.shape[:2]
        rw, rh = max(round(iw * m[0, 0]), 1), max(round(ih * m[1, 1]), 1)
        small = cv2.resize(image, (rw, rh), interpolation=cv2.INTER_AREA)
        # The small image's continuous coordinate is p·(rw/iw): what remains of the map.
        m[0, 0] *= iw / rw
        m[1, 1] *= ih / rh
        image = small
        shift = m[:, 2]
        if np.allclose(np.diag(m[:, :2]), 1.0, atol=1e-9) and np.allclose(shift, np.round(shift), atol=1e-9):
            out = np.empty((h, w, 3), np.uint8)
            out[:] = LETTERBOX_FILL
            x0, y0 = int(round(shift[0])), int(round(shift[1]))
            xs, ys, xe, ye = max(x0, 0), max(y0, 0), min(x0 + rw, w), min(y0 + rh, h)
            if xe > xs and ye > ys:
                out[ys:ye, xs:xe] = small[ys - y0 : ye - y0, xs - x0 : xe - x0]
            return out
    # OpenCV maps integer pixel centres: q_cv = q - ½ and p_cv = p - ½.
    m[:, 2] += m[:, :2] @ np.array([0.5, 0.5]) - 0.5
    return cv2.warpAffine(
        image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=LETTERBOX_FILL
    )


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one ``[x, y, w, h]`` box with each of ``boxes`` (n,4)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    x0 = np.maximum(box[0], boxes[:, 0])
    y0 = np.maximum(box[1], boxes[:, 1])
    x1 = np.minimum(box[0] + box[2], boxes[:, 0] + boxes[:, 2])
    y1 = np.minimum(box[1] + box[3], boxes[:, 1] + boxes[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = box[2] * box[3] + boxes[:, 2] * boxes[:, 3] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float = NMS_IOU) -> np.ndarray:
    """Indices of the boxes kept by greedy non-maximum suppression, highest score first
    (OpenCV's ``dnn.NMSBoxes``: IoU of the continuous boxes, no +1 pixel)."""
    boxes = np.asarray(boxes, np.float64).reshape(-1, 4)
    if not len(boxes):
        return np.zeros(0, dtype=np.int64)
    keep = cv2.dnn.NMSBoxes(boxes.tolist(), np.asarray(scores, np.float64).tolist(), 0.0, iou_threshold)
    return np.asarray(keep, dtype=np.int64).reshape(-1)


def decode_detections(
    heatmaps: np.ndarray,
    sizes: np.ndarray,
    offsets: np.ndarray,
    matrix: np.ndarray,
    image_hw: tuple[int, int],
    class_ids: Sequence[int],
    score_threshold: float,
    max_detections: int = 100,
    nms_iou: float = NMS_IOU,
    stride: int = STRIDE,
) -> list[Detection]:
    """One image's network outputs → detections in image pixels, best first.

    ``heatmaps`` (C,h,w) in [0,1]; ``sizes`` (2,h,w) log box width and height in input pixels;
    ``offsets`` (2,h,w) the centre within its cell; ``matrix`` the image → input map of
    :func:`letterbox`. A peak is a cell that is the maximum of its 3×3 neighbourhood.
    """
    peaks = heatmaps == cv2.dilate(heatmaps.transpose(1, 2, 0), np.ones((3, 3), np.uint8)).reshape(
        heatmaps.shape[1], heatmaps.shape[2], -1
    ).transpose(2, 0, 1)
    cls, ys, xs = np.nonzero(peaks & (heatmaps >= score_threshold))
    scores = heatmaps[cls, ys, xs]
    order = np.argsort(-scores, kind="stable")[: max(4 * max_detections, 1)]
    cls, ys, xs, scores = cls[order], ys[order], xs[order], scores[order]
    cx = (xs + offsets[0, ys, xs]) * stride
    cy = (ys + offsets[1, ys, xs]) * stride
    bw = np.exp(np.clip(sizes[0, ys, xs], -10, 10))
    bh = np.exp(np.clip(sizes[1, ys, xs], -10, 10))
    # Input → image: the letterbox is a zoom s and a shift.
    s, tx, ty = matrix[0, 0], matrix[0, 2], matrix[1, 2]
    x0 = np.clip((cx - bw / 2 - tx) / s, 0, image_hw[1])
    y0 = np.clip((cy - bh / 2 - ty) / s, 0, image_hw[0])
    x1 = np.clip((cx + bw / 2 - tx) / s, 0, image_hw[1])
    y1 = np.clip((cy + bh / 2 - ty) / s, 0, image_hw[0])
    boxes = np.stack([x0, y0, x1 - x0, y1 - y0], axis=1)
    valid = (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
    out: list[Detection] = []
    for c in np.unique(cls[valid]):
        idx = np.nonzero(valid & (cls == c))[0]
        for k in idx[nms(boxes[idx], scores[idx], nms_iou)]:
            out.append(Detection(int(class_ids[c]), boxes[k], float(scores[k])))
    out.sort(key=lambda d: -d.score)
    return out[:max_detections]


class ObjectDetector:
    """CenterNet boxes from a self-describing ``.onnx`` file (``semkp export-detector``).

    ``path=None`` loads the shipped LM-O detector. ``providers`` and ``threads`` as for
    :class:`semkp_rs.KeypointDetector`.
    """

    def __init__(
        self,
        path: str | Path | None = None,
        providers: Sequence[str] | None = None,
        threads: int | None = None,
    ):
        self.path = Path(path) if path is not None else default_detector_path()
        self._session, meta = open_session(self.path, providers, threads, "detector model")
        self.info = DetectorModelInfo.from_json(meta)
        self.info.check_network(
            self._session.get_inputs()[0].shape, [o.shape for o in self._session.get_outputs()]
        )
        self._input = self._session.get_inputs()[0].name

    @property
    def object_ids(self) -> list[int]:
        """The objects this detector finds."""
        return self.info.object_ids

    def detect(
        self,
        image: np.ndarray,
        *,
        color: str = "rgb",
        score_threshold: float | None = None,
        max_detections: int = 100,
        nms_iou: float = NMS_IOU,
    ) -> list[Detection]:
        """Every object found in ``image`` (H×W×3 uint8), best first.

        ``score_threshold`` defaults to the model's operating threshold; ``max_detections`` caps
        the list; ``nms_iou`` is the per-class suppression overlap.
        """
        image = check_image(image)
        if color not in ("rgb", "bgr"):
            raise InvalidImageError(f"color must be 'rgb' or 'bgr', got {color!r}")
        thr = self.info.score_threshold if score_threshold is None else score_threshold
        if not _is_real(thr) or not 0.0 < thr < 1.0:
            raise InvalidParameterError(f"score_threshold must lie in (0, 1), got {thr!r}")
        if (
            not isinstance(max_detections, numbers.Integral)
            or isinstance(max_detections, (bool, np.bool_))
            or max_detections < 1
        ):
            raise InvalidParameterError(f"max_detections must be an integer ≥ 1, got {max_detections!r}")
        if not _is_real(nms_iou) or not 0.0 < nms_iou <= 1.0:
            raise InvalidParameterError(f"nms_iou must lie in (0, 1], got {nms_iou!r}")
        if color != self.info.color:
            image = image[..., ::-1]
        info = self.info
        matrix = letterbox(image.shape[:2], (info.height, info.width))
        frame = warp_image(np.ascontiguousarray(image), matrix, (info.height, info.width))
        heat, size, offset = self._session.run(None, {self._input: info.normalise(frame[None])})
        return decode_detections(
            heat[0], size[0], offset[0], matrix, image.shape[:2], info.object_ids, thr,
            max_detections, nms_iou, info.stride,
        )  # fmt: skip
