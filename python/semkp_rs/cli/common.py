"""What every command shares: the usage error, argument parsers for numbers, ranges, K, object
names, the engine options, and the parser class whose errors are one line (the estimator's
options come from :class:`~semkp_rs.estimator_config.EstimatorConfig`)."""

from __future__ import annotations

import argparse
import importlib
import os
from pathlib import Path

import numpy as np

import semkp_rs as sk
from semkp_rs import limits
from semkp_rs.engines import ENGINES
from semkp_rs.files import asset_path


class UsageError(sk.SemkpError):
    """A command-line value that cannot be parsed."""


def parse_floats(text: str, n: tuple[int, ...], what: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise UsageError(f"{what} must be comma-separated numbers, got '{text}'") from None
    if len(values) not in n or not np.all(np.isfinite(values)):
        raise UsageError(f"{what} needs {' or '.join(map(str, n))} finite numbers, got '{text}'")
    return values


def parse_id_list(text: str, what: str = "--objects") -> list[int]:
    """Comma-separated non-negative integer object ids (``1,5,6``)."""
    ids = parse_floats(text, tuple(range(1, 1000)), what)
    if np.any(ids != np.round(ids)) or np.any(ids < 0):
        raise UsageError(f"{what} needs non-negative integer ids, got '{text}'")
    return [int(o) for o in ids]


def parse_intrinsics(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    fx, fy, cx, cy = parse_floats(text, (4,), "--K (fx,fy,cx,cy)")
    if fx <= 0 or fy <= 0:
        raise UsageError(f"--K needs positive focal lengths, got '{text}'")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def sample_dataset() -> Path:
    """The three bundled LM-O frames (held out from the shipped network's training)."""
    return asset_path("lmo_sample")


def parse_pair(text: str, what: str, sep: str = ":") -> tuple[float, float]:
    """Two numbers written ``a<sep>b`` (``lo:hi``, ``WxH``)."""
    try:
        values = [float(v) for v in text.split(sep)]
    except ValueError:
        values = []
    if len(values) != 2 or not np.all(np.isfinite(values)):
        raise UsageError(f"{what} must be two numbers separated by '{sep}', got '{text}'")
    return values[0], values[1]


def parse_id_range(text: str | None, what: str) -> tuple[int, int] | None:
    """An inclusive range of image ids written ``lo:hi``."""
    if not text:
        return None
    parts = text.split(":")
    if len(parts) != 2 or not all(p.strip().isdecimal() for p in parts):
        raise UsageError(f"{what} takes an inclusive range of image ids lo:hi (e.g. 750:770), got '{text}'")
    lo, hi = (int(p) for p in parts)
    if lo > hi:
        raise UsageError(f"{what} must be integers lo:hi with 0 <= lo <= hi, got '{text}'")
    return lo, hi


def parse_object_ids(given: list[str] | None, names: dict[int, str]) -> list[int] | None:
    """``--object`` values as object ids: each an id (``8``) or a name (``driller``, any case)
    of an object the model knows; else an error that lists them."""
    if not given:
        return None
    by_name = {n.lower(): o for o, n in names.items()}
    ids = []
    for text in given:
        key = text.strip()
        if key.isdecimal() and int(key) in names:
            ids.append(int(key))
        elif key.lower() in by_name:
            ids.append(by_name[key.lower()])
        else:
            what = f"object id {int(key)}" if key.isdecimal() else f"object {key!r}"
            known = ", ".join(f"{o} {n}" for o, n in sorted(names.items()))
            raise sk.UnknownObjectError(
                f"--object {text}: {what} is not in this model; it knows {known} (give an id or a name)"
            )
    return ids


def render_workers(given: int | None) -> int:
    """Render processes: as given (checked by the renderer against the machine), else 2 where
    there are 2 CPUs."""
    return given if given is not None else min(2, limits.cpu_count())


def training_module(name: str, what: str):
    """``semkp_rs.training.<name>``, or a one-line error when the ``train`` extra is missing."""
    try:
        return importlib.import_module(f"semkp_rs.training.{name}")
    except ImportError as exc:
        raise sk.SemkpError(f"{what} needs PyTorch and onnx: pip install 'semkp[train]' ({exc})") from None


def add_engine_args(p: argparse.ArgumentParser, what: str, default: str | None = "local") -> None:
    """``--engine local|ray`` and ``--address``; ``what`` says what runs where on Ray."""
    p.add_argument(
        "--engine", choices=ENGINES, default=default,
        help=f"local (this machine, the default) or ray ({what}; needs semkp[ray])",
    )  # fmt: skip
    p.add_argument(
        "--address", default=None,
        help="with --engine ray: the cluster's head host:port, or auto (default: a new cluster here)",
    )  # fmt: skip
    p.add_argument("--verbose", action="store_true", help="with --engine ray: show Ray's own log lines")


def check_address(args: argparse.Namespace) -> None:
    """``--address`` and ``--verbose`` belong to ``--engine ray``; the address is checked here,
    before any work (:func:`semkp_rs.engines.ray_engine.check_address`)."""
    if args.address and args.engine != "ray":
        raise UsageError("--address applies to --engine ray")
    if getattr(args, "verbose", False) and args.engine != "ray":
        raise UsageError("--verbose applies to --engine ray")
    if args.engine == "ray":
        from semkp_rs.engines.ray_engine import VERBOSE_ENV
        from semkp_rs.engines.ray_engine import check_address as check_ray_address

        check_ray_address(args.address)
        if getattr(args, "verbose", False):
            os.environ[VERBOSE_ENV] = "1"


class Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line (exit 2), as every other error of the CLI."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        self.exit(2, f"semkp: error: {message} (see {self.prog} --help)\n")


class LineTracking:
    """A text stream that remembers whether its output ends a line: a progress bar cut off by an
    error leaves its line open, and the error must start on a line of its own."""

    def __init__(self, stream):
        self._stream = stream
        self.at_line_start = True

    def write(self, text: str) -> int:
        if text:
            self.at_line_start = text.endswith(("\n", "\r"))
        return self._stream.write(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)
