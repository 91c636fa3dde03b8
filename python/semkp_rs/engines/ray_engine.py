"""The Ray engine: the job's images as a Ray Dataset, posed by an actor pool that holds one
:class:`~semkp_rs.engines.jobs.PoseWorker` (its ONNX sessions, loaded once) per actor, streamed
back to the driver, which writes the parts. Ray Data retries what fails — an actor whose process
dies is restarted and its batch run again — so every image is posed exactly once; an image that
fails for its own reasons is a record with its error, not a failure of the job."""

from __future__ import annotations

import math

from tqdm import tqdm

from semkp_rs._core import InvalidParameterError
from semkp_rs.engines.jobs import BLOCK_SIZE, EstimatorSpec, JobFolder, PoseWorker, task_json, worker_threads
from semkp_rs.errors import SemkpError


class RayMissingError(SemkpError):
    """``--engine ray`` without Ray installed."""


def import_ray():
    """The ``ray`` module with Ray Data, or :class:`RayMissingError` saying what to install."""
    try:
        import ray
        import ray.data  # noqa: F401 - Ray Data is its own extra of the ray package
    except ImportError:
        raise RayMissingError("--engine ray needs Ray: pip install 'semkp[ray]'") from None
    return ray


def run_ray(
    job: JobFolder,
    spec: EstimatorSpec,
    address: str | None = None,
    cpus_per_actor: int = 1,
    actors: int | None = None,
    progress: bool = True,
    crash_once: str | None = None,
) -> int:
    """Pose every image the job still lacks on the Ray cluster at ``address`` (None: the one this
    process is connected to, else a new local one), ``actors`` workers of ``cpus_per_actor`` CPUs
    each (default: as many as the cluster's CPUs allow); returns the number of images posed.

    ``crash_once`` (fault tests): a file whose first finder among the actors deletes it and dies."""
    ray = import_ray()
    if not (isinstance(cpus_per_actor, int) and cpus_per_actor >= 1):
        raise InvalidParameterError(f"cpus_per_actor must be a positive integer, got {cpus_per_actor!r}")
    todo = job.todo()
    if not todo:
        return 0
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    try:
        from ray.data import DataContext

        context = DataContext.get_current()
        context.enable_progress_bars = False  # ours counts images
        cpus = int(ray.cluster_resources().get("CPU", 1))
        n = actors if actors is not None else max(1, cpus // cpus_per_actor)
        if not (isinstance(n, int) and 1 <= n):
            raise InvalidParameterError(f"actors must be a positive integer, got {actors!r}")
        items = [{"task": task_json(t)} for t in todo]
        data = ray.data.from_items(items, override_num_blocks=max(1, math.ceil(len(items) / BLOCK_SIZE)))
        worker = {"spec": spec, "threads": worker_threads(cpus_per_actor), "crash_once": crash_once}
        # An actor pool restarts a dead actor and reruns its batch (Ray Data's defaults for actors:
        # unlimited restarts and task retries).
        posed = data.map_batches(
            PoseWorker,
            fn_constructor_kwargs=worker,
            batch_size=BLOCK_SIZE,
            compute=ray.data.ActorPoolStrategy(size=n),
            num_cpus=cpus_per_actor,
        )
        job.start()
        done = 0
        with tqdm(total=len(todo), desc="images", unit="image", disable=not progress) as bar:
            for batch in posed.iter_batches(batch_size=BLOCK_SIZE, batch_format="numpy"):
                records = [str(r) for r in batch["record"]]
                job.write_part(records)
                done += len(records)
                bar.update(len(records))
        return done
    finally:
        if started:
            ray.shutdown()


__all__ = ["RayMissingError", "import_ray", "run_ray"]
