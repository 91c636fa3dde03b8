"""The Ray engine: the job's images as a Ray Dataset, posed by a pool of actors
(:class:`PoseActor`), each holding one :class:`~semkp_rs.engines.jobs.PoseWorker` (its ONNX
sessions, loaded once), streamed back to the driver, which writes the parts. Ray Data retries
what fails — an actor whose process dies is restarted and its batch run again — so every image
is posed exactly once; an image that fails for its own reasons is a record with its error, not a
failure of the job."""

from __future__ import annotations

import json
import math
import os
import pickle
import re
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, replace

from tqdm import tqdm

from semkp_rs._core import InvalidParameterError
from semkp_rs.datasets.frames import ImageTask
from semkp_rs.engines.job_folder import JobFolder, image_record, task_json, to_json
from semkp_rs.engines.jobs import BLOCK_SIZE, PoseWorker, worker_threads
from semkp_rs.errors import SemkpError
from semkp_rs.estimator_config import EstimatorConfig
from semkp_rs.pipeline import PoseEstimator


class RayMissingError(SemkpError):
    """``--engine ray`` without Ray installed."""


class ClusterUnreachableError(SemkpError):
    """``--address`` names no Ray cluster this machine can reach."""


#: Seconds to wait for a cluster's head before calling it unreachable (Ray itself retries for
#: minutes, printing a line every few seconds).
CONNECT_TIMEOUT_S = 10.0
#: Ray's own loggers, quiet (errors only) unless a run asks to see them (``--verbose``).
RAY_LOGGERS = ("ray", "ray.data", "ray.train", "ray.tune")
#: Set (to anything but 0) to see Ray's own log lines; the commands' ``--verbose`` sets it.
VERBOSE_ENV = "SEMKP_RAY_VERBOSE"


def check_address(address: str | None) -> str | None:
    """``address`` as Ray is given it, or :class:`InvalidParameterError` saying what an address
    is: ``host:port`` of a cluster's head (its GCS, port 6379 by default) or ``auto`` (the cluster
    this machine belongs to). Ray Client's ``ray://`` is not used by semkp's jobs."""
    if address is None or address == "auto":
        return address
    if not isinstance(address, str) or not address.strip():
        raise InvalidParameterError(f"--address must be host:port or auto, got {address!r}")
    if "://" in address:
        raise InvalidParameterError(
            f"--address {address}: semkp joins a cluster at its head's host:port (port 6379 by "
            "default), not through Ray Client (ray://) or a URL"
        )
    host, sep, port = address.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host  # [IPv6]:port
    if (
        not sep
        or not host
        or not port.isdecimal()
        or not 1 <= int(port) <= 65535
        or any(c.isspace() for c in host)
    ):
        raise InvalidParameterError(f"--address {address} is not host:port (e.g. 10.0.0.5:6379) or auto")
    return address


def quiet_ray(verbose: bool) -> None:
    """Ray's Python log lines to errors only, unless ``verbose`` (its C++ core is left at its own
    level: setting ``RAY_BACKEND_LOG_LEVEL`` makes it print a line saying so)."""
    import logging

    if verbose:
        return
    for name in RAY_LOGGERS:
        logging.getLogger(name).setLevel(logging.ERROR)


#: Seconds a given cluster may take to be joined (a reachable head takes one or two).
JOIN_TIMEOUT_S = 10.0
#: The probe that joins a given cluster in a child process first (see :func:`_probe_head`).
_PROBE = """
import sys
try:
    import ray
    ray.init(address=sys.argv[1], include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    ray.shutdown()
except BaseException as e:
    text = str(e).strip()
    print(text.splitlines()[0] if text else type(e).__name__)
    sys.exit(1)
"""


def _probe_head(address: str, timeout: float) -> None:
    """Join the cluster at ``address`` from a child process, which is stopped after ``timeout``
    seconds: a port that only listens keeps ``ray.init`` waiting (and Ray's C++ client printing)
    for minutes, and a join cannot be abandoned in-process. :class:`ClusterUnreachableError`
    unless it joined."""
    env = {**os.environ, "RAY_BACKEND_LOG_LEVEL": "fatal"}
    try:
        done = subprocess.run(
            [sys.executable, "-c", _PROBE, address], capture_output=True, text=True, timeout=timeout, env=env
        )
    except subprocess.TimeoutExpired:
        raise ClusterUnreachableError(
            f"cannot join a Ray cluster at {address}: something listens there but no Ray head answered "
            f"in {timeout:.0f} s"
        ) from None
    if done.returncode != 0:
        why = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else f"status {done.returncode}"
        raise ClusterUnreachableError(f"cannot join a Ray cluster at {address}: {why}")


#: A line of Ray's C++ log (``[2026-12-22 12:00:00,000 E 123 456] core_worker.cc:2478: …``).
RAY_LOG_LINE = re.compile(rb"^\[\d{4}-\d\d-\d\d [\d:,.]+ [A-Z] \d+ \d+\] \S+\.(cc|h):\d+:")


@contextmanager
def ray_log_filtered(active: bool):
    """For the block, this process's file descriptor 2 through a filter that drops the lines of
    Ray's C++ log (which its core writes there whatever Python's logging says; e.g. an error-level
    line about actor restarts on every run) and passes everything else on at once (progress
    bars' partial lines too). Nothing when not ``active``."""
    if not active:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    read_end, write_end = os.pipe()
    os.dup2(write_end, 2)
    os.close(write_end)

    def forward():
        held = b""
        while True:
            chunk = os.read(read_end, 65536)
            if not chunk:
                break
            held += chunk
            *lines, held = held.split(b"\n")
            out = b"".join(line + b"\n" for line in lines if not RAY_LOG_LINE.match(line))
            if held and not held.startswith(b"["):  # a partial line that is no log line: now
                out, held = out + held, b""
            if out:
                os.write(saved, out)
        if held and not RAY_LOG_LINE.match(held):
            os.write(saved, held)

    thread = threading.Thread(target=forward, name="semkp-ray-log-filter", daemon=True)
    thread.start()
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)  # closes the pipe's last write end: the filter sees the end and stops
        thread.join(timeout=5)
        os.close(read_end)
        os.close(saved)


@contextmanager
def connected(ray, address: str | None, verbose: bool | None = None):
    """This process connected to the Ray cluster at ``address`` for the block: the one it is
    already connected to, else a new local cluster (``address`` None) or the one there, which is
    left at the end. Within seconds (:data:`JOIN_TIMEOUT_S`) a ``host:port`` nobody answers at, or one
    that answers but is no Ray head, is :class:`ClusterUnreachableError` (Ray would retry for
    minutes), and so is any failure to join. Quiet unless ``verbose`` (:func:`quiet_ray`; None:
    :data:`VERBOSE_ENV` decides)."""
    if ray.is_initialized():
        yield
        return
    if verbose is None:
        verbose = os.environ.get(VERBOSE_ENV, "") not in ("", "0")
    address = check_address(address)
    quiet_ray(verbose)
    if address not in (None, "auto"):
        host, _, port = address.rpartition(":")
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
        except OSError as e:
            raise ClusterUnreachableError(f"no Ray cluster answers at {address}: {e}") from None
        _probe_head(address, JOIN_TIMEOUT_S)  # within seconds, or a one-line error
    with ray_log_filtered(not verbose):
        try:
            ray.init(
                address=address, include_dashboard=False, log_to_driver=verbose,
                logging_level="INFO" if verbose else "ERROR",
            )  # fmt: skip
        except Exception as e:  # ConnectionError, RuntimeError, ValueError, … from Ray's own checks
            text = str(e).strip()
            first = text.splitlines()[0] if text else type(e).__name__
            raise ClusterUnreachableError(
                f"cannot join a Ray cluster at {address or 'a new local one'}: {first}"
            ) from None
        try:
            yield
        finally:
            ray.shutdown()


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
    spec: EstimatorConfig,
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
    # Built here once first: a bad file or argument is this process's one-line error, not each
    # actor's death.
    PoseWorker(spec, threads=1).check_arguments(job.tasks)
    with connected(ray, address):
        from ray.data import DataContext

        context = DataContext.get_current()
        context.enable_progress_bars = False  # ours counts images
        cpus = int(ray.cluster_resources().get("CPU", 1))
        largest = max((int(n["Resources"].get("CPU", 0)) for n in ray.nodes() if n.get("Alive")), default=0)
        if cpus_per_actor > largest:  # no node could hold an actor: the pool would wait forever
            raise InvalidParameterError(
                f"--threads {cpus_per_actor} per actor: the cluster's largest node has {largest} CPUs"
            )
        n = actors if actors is not None else max(1, cpus // cpus_per_actor)
        if not (isinstance(n, int) and 1 <= n):
            raise InvalidParameterError(f"actors must be a positive integer, got {actors!r}")
        items = [{"task": task_json(t)} for t in todo]
        blocks = min(len(items), max(n, math.ceil(len(items) / BLOCK_SIZE)))  # work for every actor
        data = ray.data.from_items(items, override_num_blocks=blocks)
        worker = {"spec": spec, "threads": worker_threads(cpus_per_actor), "crash_once": crash_once}
        # An actor pool restarts a dead actor and reruns its batch (Ray Data's defaults for actors:
        # unlimited restarts and task retries).
        posed = data.map_batches(
            PoseActor,
            fn_constructor_kwargs=worker,
            batch_size=BLOCK_SIZE,
            compute=ray.data.ActorPoolStrategy(size=n),
            num_cpus=cpus_per_actor,
        )
        job.start()  # the folder is this run's until it ends (a second job into it is refused)
        done = 0
        try:
            with tqdm(total=len(todo), desc="images", unit="image", disable=not progress) as bar:
                for batch in posed.iter_batches(batch_size=BLOCK_SIZE, batch_format="numpy"):
                    records = [str(r) for r in batch["record"]]
                    job.write_part(records)
                    done += len(records)
                    bar.update(len(records))
        finally:
            job.release()
        return done


class PoseActor:
    """An actor of :func:`run_ray`, Ray Data's ``map_batches`` entry: one :class:`PoseWorker`
    (built once), a batch of tasks (as JSON columns) → their records as JSON lines.

    ``crash_once`` (fault tests): the first batch that finds this file deletes it and kills its
    worker process."""

    def __init__(self, spec: EstimatorConfig, threads: int | None = None, crash_once: str | None = None):
        self.worker = PoseWorker(spec, threads)
        self.crash_once = crash_once

    def __call__(self, batch: dict) -> dict:
        if self.crash_once:
            try:
                os.remove(self.crash_once)
            except FileNotFoundError:
                pass
            else:
                os._exit(1)  # as a killed node would: no cleanup, no exception
        tasks = [ImageTask(**json.loads(t)) for t in batch["task"]]
        records = [to_json(image_record(self.worker.run(t))) for t in tasks]
        return {"key": [t.key for t in tasks], "record": records}


class FrameWorker:
    """An actor of :func:`map_frames`: an estimator built from its spec (its ONNX sessions loaded
    once), answering pickled frame requests with the ``answer`` function its caller gives it
    (the evaluation's :func:`~semkp_rs.evaluation.frames.answer_frame`: ``{"kind": "detect", …}``
    → detections and their time, ``{"kind": "pose", …}`` → ``estimate_variants``' poses), as the
    local engine answers them."""

    def __init__(self, spec: EstimatorConfig, threads: int, answer: Callable):
        self.estimator = PoseEstimator.from_config(replace(spec, threads=threads))
        self.answer = answer

    def __call__(self, batch: dict) -> dict:
        answers = []
        for r in batch["request"]:
            try:
                answer = self.answer(self.estimator, pickle.loads(r))
            except SemkpError as e:  # a frame's own error: raised again by the driver, as locally
                answer = _Failed(e)
            answers.append(pickle.dumps(answer))
        return {"index": batch["index"], "answer": answers}


@dataclass(frozen=True)
class _Failed:
    """A :class:`FrameWorker` request that raised a :class:`~semkp_rs.SemkpError`."""

    error: Exception


def map_frames(
    requests: list[dict], spec: EstimatorConfig, answer: Callable, address: str | None = None,
    progress: bool = True, desc: str = "frames",
) -> list:  # fmt: skip
    """Each request's ``answer(estimator, request)`` (:class:`FrameWorker`; ``answer`` a
    module-level function, which the actors import by name), in order, computed by an actor pool of
    one actor per CPU of the cluster at ``address`` (None: the one this process is connected to,
    else a new local one)."""
    ray = import_ray()
    if not requests:
        return []
    with connected(ray, address):
        from ray.data import DataContext

        DataContext.get_current().enable_progress_bars = False
        n = max(1, int(ray.cluster_resources().get("CPU", 1)))
        items = [{"index": k, "request": pickle.dumps(r)} for k, r in enumerate(requests)]
        # At least one block per actor (while there are items), so every actor gets work.
        blocks = min(len(items), max(n, math.ceil(len(items) / BLOCK_SIZE)))
        answered = ray.data.from_items(items, override_num_blocks=blocks).map_batches(
            FrameWorker, fn_constructor_kwargs={"spec": spec, "threads": 1, "answer": answer},
            batch_size=BLOCK_SIZE, compute=ray.data.ActorPoolStrategy(size=n), num_cpus=1,
        )  # fmt: skip
        out: list = [None] * len(items)
        with tqdm(total=len(items), desc=desc, unit="image", disable=not progress) as bar:
            for batch in answered.iter_batches(batch_size=BLOCK_SIZE, batch_format="numpy"):
                for k, a in zip(batch["index"], batch["answer"]):
                    out[int(k)] = pickle.loads(a)
                    if isinstance(out[int(k)], _Failed):
                        raise out[int(k)].error
                bar.update(len(batch["index"]))
        return out


class _IndexedWorker:
    """One actor of :func:`map_indices`: ``init(args)`` once (e.g. its own OpenGL context), then
    ``job(i)`` per index."""

    def __init__(self, init, args, job):
        init(args)
        self.job = job

    def run(self, index: int):
        return self.job(index)


def map_indices(count: int, init, args, job, progress: bool, unit: str, address: str | None = None) -> dict:
    """``job(i)`` → ``(i, result)`` for every ``i < count`` on Ray actors (one CPU each, as many as
    the cluster's CPUs and ``count`` allow), each initialised by ``init(args)``; a dead actor is
    restarted and its index run again. Returns ``{i: result}`` (the local engine's
    ``render_in_workers`` with Ray for the processes): ``job`` must give the same result for the
    same index wherever it runs."""
    ray = import_ray()
    with connected(ray, address):
        from ray.util import ActorPool

        remote = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)(_IndexedWorker)
        n = max(1, min(count, int(ray.cluster_resources().get("CPU", 1))))
        pool = ActorPool([remote.remote(init, args, job) for _ in range(n)])
        results: dict = {}
        with tqdm(total=count, disable=not progress, desc="render", unit=unit) as bar:
            for i, result in pool.map_unordered(lambda actor, i: actor.run.remote(i), range(count)):
                results[i] = result
                bar.update(1)
        return results


__all__ = [
    "ClusterUnreachableError",
    "FrameWorker",
    "PoseActor",
    "VERBOSE_ENV",
    "check_address",
    "quiet_ray",
    "RayMissingError",
    "connected",
    "import_ray",
    "map_frames",
    "map_indices",
    "run_ray",
]
