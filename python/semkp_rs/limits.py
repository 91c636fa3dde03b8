"""What this machine allows: the bounds every count (threads, worker processes) and every size
(images, network inputs) is checked against before work starts, so a typo like ``--workers
1000000`` is a one-line refusal with the numbers, not a machine brought to its knees.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os

#: Largest rendered image side. Mesa's software rasteriser allows 16384, but one 8192² frame with
#: its depth buffer already takes ~0.5 GB, and no camera here needs more.
MAX_IMAGE_SIDE = 8192
#: Largest network input side (keypoint crops, detector frames): at 2048² the CPU activations of
#: one image under training pass 10 GB.
MAX_NETWORK_INPUT = 2048
#: Most threads (ONNX Runtime or torch) a process may ask for, per CPU: more only adds memory and
#: contention (10⁶ ONNX Runtime threads took minutes and gigabytes; a torch conv step at 2000
#: threads ran 13× slower).
THREADS_PER_CPU = 4
#: The most pose hypotheses per object (each is a fit and a heatmap score, ≈ 30 µs).
MAX_HYPOTHESES = 10_000
#: Pose hypotheses per object by default (the estimator's and the CLI's): past 64 the held-out
#: gain flattens while the cost keeps growing (docs/evaluation.md, "Pose hypotheses").
DEFAULT_HYPOTHESES = 64
#: Memory one render worker holds (its OpenGL context, meshes, backgrounds), measured: ~370 MB.
RENDER_WORKER_BYTES = 400 * 2**20


def cpu_count() -> int:
    """The CPUs this process may run on (its affinity where the OS says, else all)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def available_memory() -> int | None:
    """Bytes of memory available to new work (Linux ``MemAvailable``), or None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


#: Largest channel width of a network (hourglass, decoders): 1024 already makes an hourglass of
#: ~90 M parameters, beyond any model file this package loads.
MAX_NETWORK_WIDTH = 1024
#: Largest training batch: a 128-px lite0 or hourglass crop holds ~10 MB of activations under
#: training, so 1024 crops already need ~10 GB.
MAX_BATCH_SIZE = 1024
#: Most hourglass stacks (the paper uses 2, Newell et al. at most 8).
MAX_STACKS = 8


def _integer(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def check_integer(value, error, name: str, lo: int, hi: int | None = None, why: str = "") -> None:
    """``value`` an integer in [lo, hi] (no upper bound when ``hi`` is None); else ``error``
    naming the option, the range and ``why`` that bound."""
    if not _integer(value) or value < lo or (hi is not None and value > hi):
        span = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise error(f"invalid {name}: must be an integer {span}{f' ({why})' if why else ''}, got {value!r}")


#: Seeds are integers in [0, SEED_LIMIT): numpy's generators take any integer >= 0, torch's a 64-bit one.
SEED_LIMIT = 2**63


def check_seed(value, error, name: str = "seed") -> None:
    """``value`` is a seed, an integer in [0, :data:`SEED_LIMIT`); else ``error`` naming it."""
    if not _integer(value) or not 0 <= value < SEED_LIMIT:
        raise error(f"invalid {name}: must be an integer in [0, 2⁶³), got {value!r}")


def check_threads(value, error, name: str = "threads") -> None:
    """``value`` is a thread count in [1, THREADS_PER_CPU × this machine's CPUs]; else ``error`` (an
    exception class) with the numbers. ``None`` (the library's own choice) passes."""
    if value is None:
        return
    limit = THREADS_PER_CPU * cpu_count()
    if not _integer(value) or not 1 <= value <= limit:
        raise error(
            f"invalid {name}: must be an integer in [1, {limit}] ({THREADS_PER_CPU} per CPU of this "
            f"machine), got {value!r}"
        )


def check_workers(value, error, per_worker_bytes: int = RENDER_WORKER_BYTES, name: str = "workers") -> None:
    """``value`` worker processes fit this machine: at least 1, at most its CPUs and at most what
    its available memory holds at ``per_worker_bytes`` each; else ``error`` with the numbers."""
    n = cpu_count()
    if not _integer(value) or value < 1:
        raise error(f"invalid {name}: must be an integer >= 1, got {value!r}")
    if value > n:
        raise error(f"invalid {name}: this machine has {n} CPUs, got {value} worker processes")
    free = available_memory()
    if free is not None and value * per_worker_bytes > free:
        fit = max(1, free // per_worker_bytes)
        raise error(
            f"invalid {name}: {value} workers need ~{value * per_worker_bytes / 2**30:.1f} GiB, "
            f"{free / 2**30:.1f} GiB is available (at most {fit} workers)"
        )


def check_side(value, error, name: str, upper: int, lower: int = 1) -> None:
    """An image or network side in [lower, upper] pixels; else ``error`` naming the bound."""
    if not _integer(value) or not lower <= value <= upper:
        raise error(f"invalid {name}: must be an integer in [{lower}, {upper}] pixels, got {value!r}")


def check_finite_fields(cfg, error) -> None:
    """Every number of the dataclass ``cfg`` (fields that are numbers or tuples of numbers) finite;
    else ``error`` naming the field: a NaN range compares false everywhere and slips past the
    ordering checks into every sample."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        items = value if isinstance(value, (tuple, list)) else (value,)
        numbers = [v for v in items if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if any(not math.isfinite(v) for v in numbers):
            raise error(f"invalid {f.name}: must be finite, got {value!r}")
