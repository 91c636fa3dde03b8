"""Batch pose jobs over many images, on this machine (:mod:`.local`, the default) or a Ray
cluster (:mod:`.ray_engine`, ``pip install 'semkp[ray]'``); both write the same output folder
(:mod:`.job_folder`), posed by the workers of :mod:`.jobs` from the images of
:mod:`semkp_rs.datasets.frames` (re-exported here)."""

from semkp_rs.datasets.frames import ImageTask, dataset_tasks, image_tasks
from semkp_rs.engines.job_folder import JobFolder
from semkp_rs.engines.local import run_local
from semkp_rs.estimator_config import EstimatorConfig

#: The engines ``--engine`` names.
ENGINES = ("local", "ray")


def check_engine(engine, error: type[Exception]) -> None:
    """``engine`` is one of :data:`ENGINES`; else ``error`` (the caller's error type) saying so."""
    if engine not in ENGINES:
        raise error(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")


__all__ = [
    "ENGINES",
    "EstimatorConfig",
    "ImageTask",
    "JobFolder",
    "check_engine",
    "dataset_tasks",
    "image_tasks",
    "run_local",
]
