"""The local engine (the default): the job's images in this process, one part per block."""

from __future__ import annotations

from tqdm import tqdm

from semkp_rs import limits
from semkp_rs.engines.job_folder import JobFolder, image_record, to_json
from semkp_rs.engines.jobs import BLOCK_SIZE, PoseWorker
from semkp_rs.estimator_config import EstimatorConfig


def run_local(
    job: JobFolder, spec: EstimatorConfig, threads: int | None = None, progress: bool = True
) -> int:
    """Pose every image the job still lacks with one worker on ``threads`` ONNX Runtime threads
    (default: the machine's CPUs); returns the number of images posed."""
    todo = job.todo()
    if not todo:
        return 0
    worker = PoseWorker(spec, threads if threads is not None else limits.cpu_count())
    worker.check_arguments(job.tasks)
    job.start()  # the folder is this run's until it ends (a second job into it is refused)
    try:
        block: list[str] = []
        for task in tqdm(todo, desc="images", unit="image", disable=not progress):
            block.append(to_json(image_record(worker.run(task))))
            if len(block) == BLOCK_SIZE:
                job.write_part(block)
                block = []
        job.write_part(block)
    finally:
        job.release()
    return len(todo)


__all__ = ["run_local"]
