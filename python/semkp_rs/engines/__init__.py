"""Batch pose jobs over many images, on this machine (:mod:`.local`, the default) or a Ray
cluster (:mod:`.ray_engine`, ``pip install 'semkp[ray]'``); both write the same output folder
(:mod:`.jobs`)."""

from semkp_rs.engines.jobs import EstimatorSpec, ImageTask, JobFolder, dataset_tasks, image_tasks
from semkp_rs.engines.local import run_local

#: The engines ``--engine`` names.
ENGINES = ("local", "ray")

__all__ = ["ENGINES", "EstimatorSpec", "ImageTask", "JobFolder", "dataset_tasks", "image_tasks", "run_local"]
