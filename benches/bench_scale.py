"""Batch pose jobs on the local engine and on Ray Data, in one run: throughput and identical results.

The job: every frame of a BOP dataset (default: LM-O's 150 at ``../shared/data/lmo``), image only
(the shipped detector finds the objects; the frames' cameras give K). The local engine runs one
worker on all CPUs (ONNX Runtime threads = CPUs); the Ray engine runs one actor per CPU (one
thread each) on a local cluster started before the clock (``ray.init(num_cpus=CPUs)``), so the
times include each engine's model loading but not the cluster's start. Prints images per second
of both and their ratio, and whether the results are identical (records without their running
times). ``--two-nodes`` also runs the job on a simulated two-node cluster
(``ray.cluster_utils.Cluster``, one CPU per node), with one actor killed mid-run.

    python benches/bench_scale.py [--dataset ../shared/data/lmo] [--image-ids lo:hi] [--two-nodes]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from semkp_rs import limits
from semkp_rs.engines import EstimatorConfig, JobFolder, dataset_tasks, run_local
from semkp_rs.engines.job_folder import read_records
from semkp_rs.engines.ray_engine import import_ray, run_ray


def _timed(run) -> float:
    t0 = time.perf_counter()
    run()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="../shared/data/lmo")
    ap.add_argument("--image-ids", default=None, help="lo:hi (default: every frame)")
    ap.add_argument("--two-nodes", action="store_true")
    args = ap.parse_args()
    ids = tuple(int(v) for v in args.image_ids.split(":")) if args.image_ids else None
    tasks = dataset_tasks(args.dataset, None, ids)
    spec = EstimatorConfig()
    cpus = limits.cpu_count()
    ray = import_ray()
    with tempfile.TemporaryDirectory() as tmp:
        local = JobFolder(Path(tmp) / "local", tasks, spec)
        t_local = _timed(lambda: run_local(local, spec, threads=cpus, progress=False))
        local.merge()
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
        remote = JobFolder(Path(tmp) / "ray", tasks, spec)
        t_ray = _timed(lambda: run_ray(remote, spec, progress=False))
        remote.merge()
        ray.shutdown()
        same = read_records(Path(tmp) / "ray", False) == read_records(Path(tmp) / "local", False)
        n = len(tasks)
        print(f"{n} images, {cpus} CPUs: local {n / t_local:.2f} images/s ({t_local:.1f} s), "
              f"ray {n / t_ray:.2f} images/s ({t_ray:.1f} s, {cpus} actors): ratio {t_local / t_ray:.2f}; "
              f"identical results: {same}")  # fmt: skip
        if args.two_nodes:
            from ray.cluster_utils import Cluster

            cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
            cluster.add_node(num_cpus=1)
            ray.init(address=cluster.address, log_to_driver=False, logging_level="ERROR")
            marker = Path(tmp) / "crash"
            marker.write_text("one actor dies")
            two = JobFolder(Path(tmp) / "two", tasks, spec)
            t_two = _timed(lambda: run_ray(two, spec, progress=False, crash_once=str(marker)))
            two.merge()
            ray.shutdown()
            cluster.shutdown()
            same2 = read_records(Path(tmp) / "two", False) == read_records(Path(tmp) / "local", False)
            died = "it died" if not marker.exists() else "none died"
            print(f"two nodes of 1 CPU, one actor killed ({died}): "
                  f"{n / t_two:.2f} images/s ({t_two:.1f} s), every image once: {len(two.done()) == n}, "
                  f"identical results: {same2}")  # fmt: skip


if __name__ == "__main__":
    main()
