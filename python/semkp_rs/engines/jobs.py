"""The workers of a batch pose job: :class:`PoseWorker`, which builds its estimator from the
job's :class:`~semkp_rs.estimator_config.EstimatorConfig` and poses one image (a
:class:`~semkp_rs.datasets.frames.ImageTask`) at a time. What a worker finds becomes the
image's record, and the job's files, in :mod:`.job_folder`; the engines (:mod:`.local`,
:mod:`.ray_engine`) only decide where :meth:`PoseWorker.run` runs.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from semkp_rs._core import InvalidParameterError
from semkp_rs.errors import DatasetError, InvalidImageError, SemkpError
from semkp_rs.estimator_config import EstimatorConfig
from semkp_rs.files import decode_image, read_image_bytes
from semkp_rs.fitting import check_K, check_method
from semkp_rs.pipeline import PoseEstimator

#: Images per part file (and per engine batch): small enough that a cut-off job loses little.
BLOCK_SIZE = 8
#: Tries again of an image whose posing raised something that is not the image's own error.
TASK_RETRIES = 2


class Task(Protocol):
    """What a worker reads of a job's image (an :class:`~semkp_rs.datasets.frames.ImageTask`)."""

    key: str
    path: str
    scene_id: int
    im_id: int
    K: list | None


@dataclass(frozen=True)
class ImagePoses:
    """What a worker found in one image: its task, the SHA-256 of the bytes it posed (None when
    they could not be read), the poses with each one's object name, or the image's own error
    (``"InvalidImageError: …"``). :func:`~semkp_rs.engines.job_folder.image_record` makes it the
    image's record."""

    task: Task
    sha256: str | None
    poses: list = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    error: str | None = None


@dataclass
class PoseWorker:
    """Poses of the objects the detector finds in each image, one :class:`ImagePoses` per image.
    An image that fails for its own reasons (missing, corrupt) gets its error; any other
    exception is the worker's and propagates (an engine retries it)."""

    spec: EstimatorConfig
    #: ONNX Runtime threads of this worker (the engine's; None: the config's).
    threads: int | None = None
    estimator: PoseEstimator = field(default=None, repr=False)

    def __post_init__(self):
        threads = self.spec.threads if self.threads is None else self.threads
        self.estimator = PoseEstimator.from_config(replace(self.spec, threads=threads))
        if self.estimator.object_detector is None:
            raise InvalidParameterError("a batch job detects the objects: give a detector with the model")

    def check_arguments(self, tasks: list[Task]) -> None:
        """The job's own arguments against every camera of its images, once (a worker meeting
        them per image would fail every image the same way): the method with or without K, the
        intrinsics, the detection threshold."""
        for K in {json.dumps(t.K) for t in tasks}:
            given = json.loads(K)
            check_method(
                self.spec.method, self.spec.weighting, check_K(None if given is None else np.asarray(given))
            )
        thr = self.spec.score_threshold
        if thr is not None and (
            isinstance(thr, bool) or not isinstance(thr, (int, float)) or not 0 < thr < 1
        ):
            raise InvalidParameterError(f"score_threshold must lie in (0, 1), got {thr!r}")

    def run(self, task: Task) -> ImagePoses:
        sha256 = None
        for attempt in range(1 + TASK_RETRIES):
            try:
                data = read_image_bytes(task.path)
                sha256 = hashlib.sha256(data).hexdigest()  # what was posed, by content
                image = decode_image(data, task.path, color="rgb")
                K = None if task.K is None else np.asarray(task.K, float)
                poses = self.estimator.estimate(
                    image, color="rgb", K=K, method=self.spec.method, weighting=self.spec.weighting,
                    score_threshold=self.spec.score_threshold,
                )  # fmt: skip
                break
            except (InvalidImageError, DatasetError, OSError) as e:  # the image's own: reported
                return ImagePoses(task, sha256, error=f"{type(e).__name__}: {e}")
            except SemkpError:  # the job's arguments (an option, K): the whole job's mistake
                raise
            except Exception:
                # Anything else is the worker's (a transient runtime error): tried again, and
                # raised when it persists (the job stops with it rather than hide a bug).
                if attempt == TASK_RETRIES:
                    raise
        names = {o: e.name for o, e in self.estimator.objects.items()}
        return ImagePoses(task, sha256, list(poses), [names[p.obj_id] for p in poses])


def worker_threads(cpus: float | int) -> int:
    """ONNX Runtime threads of a worker that holds ``cpus`` CPUs (at least one)."""
    return max(1, int(cpus))


__all__ = [
    "BLOCK_SIZE",
    "ImagePoses",
    "PoseWorker",
    "TASK_RETRIES",
    "Task",
    "worker_threads",
]
