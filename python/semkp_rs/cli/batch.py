"""``semkp predict`` over many images (a folder, globs, several files, or a BOP dataset's frames)
on an engine (``--engine local``, the default, or ``--engine ray``): one results folder."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from semkp_rs.cli.common import UsageError, add_engine_args, check_address, parse_id_range, parse_intrinsics


def is_batch(args: argparse.Namespace) -> bool:
    """Whether ``predict`` was asked for a batch job rather than one image."""
    if args.dataset or args.engine is not None or len(args.images) != 1:
        return True
    one = args.images[0]
    return Path(one).is_dir() or any(c in one for c in "*?[")


def predict_batch(args: argparse.Namespace) -> int:
    from semkp_rs.cli.options import config_from_args
    from semkp_rs.engines import EstimatorConfig, JobFolder, dataset_tasks, image_tasks, run_local

    for option, given in (("--box", args.box), ("--object", args.object), ("--dist", args.dist),
                          ("--json", args.json), ("--mesh", args.mesh)):  # fmt: skip
        if given:
            raise UsageError(f"{option} applies to one image; a batch job detects the objects in every image")
    if args.dataset and args.images:
        raise UsageError("give images or --dataset, not both")
    if not args.dataset and not args.images:
        raise UsageError("give images (files, folders or globs) or --dataset")
    if (args.split or args.image_ids) and not args.dataset:
        raise UsageError("--split and --image-ids apply to --dataset")
    if args.dataset and args.K:
        raise UsageError("--K applies to images; a dataset's frames have their own cameras")
    check_address(args)
    if args.overlays < 0:
        raise UsageError(f"--overlays must be >= 0, got {args.overlays}")
    if args.dataset:
        tasks = dataset_tasks(args.dataset, args.split, parse_id_range(args.image_ids, "--image-ids"))
    else:
        tasks = image_tasks(args.images, parse_intrinsics(args.K))
    spec = config_from_args(EstimatorConfig, args).resolved()
    # The engine claims the folder (JobFolder.start) once it has checked the arguments.
    job = JobFolder(args.out, tasks, spec)
    before = len(tasks) - len(job.todo())
    if args.engine == "ray":
        from semkp_rs.engines.ray_engine import import_ray, run_ray

        import_ray()  # the missing extra is a one-line error before any work
        # --threads on Ray: each actor's CPUs and ONNX Runtime threads (default one).
        per_actor = 1 if args.threads is None else args.threads
        posed = run_ray(job, spec, address=args.address, cpus_per_actor=per_actor)
    else:
        posed = run_local(job, spec, threads=args.threads)
    merged = job.merge()
    if args.overlays:
        _overlays(job, spec, args.overlays, redraw=merged)
    errors = [json.loads(line) for line in job.done().values()]
    failed = [r for r in errors if r["error"]]
    found = sum(len(r["objects"]) for r in errors)
    print(f"{len(tasks)} images ({before} already done, {posed} posed now): {found} objects found"
          + (f", {len(failed)} images failed" if failed else ""))  # fmt: skip
    for r in failed[:5]:
        print(f"  {r['image']}: {r['error']}")
    state = "wrote" if merged else "unchanged:"
    print(f"{state} results.jsonl and results.csv in {job.out}/")
    return 0


def _overlays(job, spec, count: int, redraw: bool) -> None:
    """The first ``count`` images' poses drawn into ``overlays/<image name>.png`` (the key added
    where two images share a name): each object in its own colour — its mesh's tint and outline
    and its model axes where the pose is metric and the shipped meshes know it — with its box
    and a label "name, pose score 0.83"; with unchanged results (not ``redraw``), only those not
    drawn yet."""
    from semkp_rs import predict_outputs as po
    from semkp_rs.engines.job_folder import has_metric_pose, read_records
    from semkp_rs.files import read_image
    from semkp_rs.viz import draw_axes, draw_boxes, draw_mesh, object_colour, save_png

    records = read_records(job.out)[:count]
    cameras = {t.key: t.K for t in job.tasks}
    ids = {o["object"] for r in records for o in r["objects"]}
    names = {o["object"]: o["name"] for r in records for o in r["objects"]}
    meshes = po.load_meshes(po.resolve_meshes(None, names, sorted(ids), shipped=spec.keypoints is None))
    files = overlay_names(records)
    for r in records:
        png = job.out / "overlays" / files[r["key"]]
        if r["error"] or (png.is_file() and not redraw):
            continue
        image = read_image(r["image"], color="rgb")
        K = cameras[r["key"]]
        for o in r["objects"]:
            mesh = meshes.get(o["object"])
            if mesh is not None and K is not None and has_metric_pose(o):
                R, t = np.asarray(o["R"]), np.asarray(o["t"])
                image = draw_mesh(
                    image, *mesh, R, t, np.asarray(K), colour=object_colour(o["object"]), thickness=2
                )
                size = 0.5 * float(np.max(np.ptp(mesh[0], axis=0)))
                image = draw_axes(image, size, R, t, np.asarray(K))
        labels = [o["name"] + (f", pose score {o['pose_score']:.2f}" if o["pose_score"] is not None else "")
                  for o in r["objects"]]  # fmt: skip
        image = draw_boxes(image, [o["box"] for o in r["objects"]], labels)
        save_png(png, image)


def overlay_names(records: list[dict]) -> dict[str, str]:
    """Each record's overlay file name: its image's name (a dataset frame's ``<scene>_<image>``
    key), with the job's key added to every name two images share."""
    stems = {r["key"]: (r["key"] if r.get("scene_id") else Path(r["image"]).stem) for r in records}
    counts: dict[str, int] = {}
    for s in stems.values():
        counts[s] = counts.get(s, 0) + 1
    return {k: (f"{s}.png" if counts[s] == 1 else f"{s}_{k}.png") for k, s in stems.items()}


def add_batch_args(p: argparse.ArgumentParser) -> None:
    """``predict``'s options for batch jobs."""
    p.add_argument("--dataset", default=None, help="a BOP dataset: pose every frame of its split (batch job)")
    p.add_argument("--split", default=None, help="with --dataset: the split folder (default: its only one)")
    p.add_argument("--image-ids", default=None, help="with --dataset: only image ids lo:hi (inclusive)")
    add_engine_args(p, "batch jobs on a Ray cluster's actors; the same answers", default=None)
    p.add_argument("--overlays", type=int, default=0, help="batch jobs: draw the first N images' poses")
