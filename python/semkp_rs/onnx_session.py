"""What both networks' ONNX files share: the thread bound, opening a session with semkp's
metadata, and the checks of the pixel normalisation the metadata states."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnxruntime as ort

from semkp_rs import limits
from semkp_rs._core import InvalidParameterError
from semkp_rs.errors import ModelFileError

#: The ONNX metadata key under which a semkp model file describes itself (JSON).
METADATA_KEY = "semkp"


def check_threads(threads) -> None:
    """``threads`` as an integer in [1, 4 × CPUs] (:func:`semkp_rs.limits.check_threads`), else
    :class:`InvalidParameterError`."""
    limits.check_threads(threads, InvalidParameterError)


def open_session(
    path: Path, providers: Sequence[str] | None, threads: int | None, what: str
) -> tuple[ort.InferenceSession, str]:
    """An ONNX Runtime session of a semkp model file and its metadata JSON; :class:`ModelFileError`
    when the file is missing, not ONNX or has no semkp metadata (``what`` names the model)."""
    if not path.is_file():
        raise ModelFileError(f"{what} not found: {path}")
    options = ort.SessionOptions()
    # No spin-waiting between runs: the detector's and the keypoint network's sessions share the
    # cores, and one's spinning idle threads took the other's (image-only pipeline on LM-O frames:
    # 87.5 ms with spinning, 56.9 ms without).
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if threads is not None:
        check_threads(threads)
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    try:
        session = ort.InferenceSession(
            str(path), options, providers=list(providers or ["CPUExecutionProvider"])
        )
    except Exception as e:  # onnxruntime raises its own untyped errors for bad files
        raise ModelFileError(f"cannot load {path} as an ONNX model: {e}") from None
    meta = session.get_modelmeta().custom_metadata_map
    if METADATA_KEY not in meta:
        raise ModelFileError(f"{path} has no '{METADATA_KEY}' metadata; export it with semkp")
    return session, meta[METADATA_KEY]


def check_normalisation(color, mean, std, bad) -> None:
    """The colour order and per-channel mean/std of a model's input; ``bad(why)`` makes the error."""
    if color not in ("rgb", "bgr"):
        raise bad(f"color must be 'rgb' or 'bgr', got {color!r}")
    if len(mean) != 3 or len(std) != 3 or not all(np.isfinite(tuple(mean) + tuple(std))):
        raise bad(f"mean and std must be 3 finite values each, got {mean} and {std}")
    if min(std) <= 0:
        raise bad(f"std must be positive, got {std}")
