"""Batch pose jobs: image lists, the job folder (parts, resume, merge, refusals), the local engine,
the Ray engine on a local cluster (same answers, a killed actor, a corrupt image), the CLI."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.bop_results import read_results
from semkp_rs.cli import main, sample_dataset
from semkp_rs.datasets.frames import image_digest
from semkp_rs.engines import (
    EstimatorConfig,
    JobFolder,
    dataset_tasks,
    image_tasks,
    job_folder,
    jobs,
    run_local,
)

RGB = sample_dataset() / "test" / "000002" / "rgb"
K_ARG = "572.4114,573.57043,325.2611,242.04899"
SPEC = EstimatorConfig(hypotheses=8)


def _poses(folder: Path) -> list[dict]:
    """The records without their running times (which differ from run to run)."""
    return job_folder.read_records(folder, times=False)


@pytest.fixture()
def images(tmp_path):
    """The three sample frames and a file that claims to be a PNG but is not."""
    folder = tmp_path / "images"
    folder.mkdir()
    for p in sorted(RGB.iterdir()):
        shutil.copy(p, folder / p.name)
    (folder / "000999.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    return folder


def test_image_lists(images, tmp_path):
    tasks = image_tasks([str(images)])
    assert [t.im_id for t in tasks] == [750, 801, 850, 999]  # BOP-style names give the ids
    assert image_tasks([str(images / "*.png"), str(images / "000750.png")]) == tasks  # each once
    (images / "a.png").write_bytes(b"x")
    assert [t.im_id for t in image_tasks([str(images)])] == [0, 1, 2, 3, 4]  # else: the place
    with pytest.raises(sk.InvalidParameterError, match="no images"):
        image_tasks([str(tmp_path / "nothing*.png")])
    frames = dataset_tasks(sample_dataset(), None, (800, 900))
    assert [(t.scene_id, t.im_id) for t in frames] == [(2, 801), (2, 850)] and frames[0].K is not None
    with pytest.raises(sk.DatasetError, match="no frames"):
        dataset_tasks(sample_dataset(), None, (0, 10))


def test_local_job_reports_a_corrupt_image_resumes_and_reruns_to_nothing(images, tmp_path, monkeypatch):
    out = tmp_path / "job"
    tasks = image_tasks([str(images)], K=np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]]))
    # Ctrl-C after the first block: complete parts stay, no results file.
    monkeypatch.setattr(jobs, "BLOCK_SIZE", 2)
    monkeypatch.setattr("semkp_rs.engines.local.BLOCK_SIZE", 2)
    real = jobs.PoseWorker.run
    calls = []

    def interrupted(self, task):
        calls.append(task.key)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, task)

    monkeypatch.setattr(jobs.PoseWorker, "run", interrupted)
    job = JobFolder(out, tasks, SPEC)
    with pytest.raises(KeyboardInterrupt):
        run_local(job, SPEC, threads=1, progress=False)
    assert not (out / "results.jsonl").exists() and len(job.done()) == 2 and not job.merge()
    monkeypatch.setattr(jobs.PoseWorker, "run", real)
    assert run_local(JobFolder(out, tasks, SPEC), SPEC, threads=1, progress=False) == 2  # the rest only
    job = JobFolder(out, tasks, SPEC)
    assert job.merge()
    records = _poses(out)
    assert [r["im_id"] for r in records] == [750, 801, 850, 999]
    bad = records[-1]
    assert bad["objects"] == [] and "InvalidImageError" in bad["error"] and "000999.png" in bad["error"]
    assert all(r["error"] is None and len(r["objects"]) >= 4 for r in records[:3])
    rows = read_results(out / "results.csv")
    assert len(rows) == sum(len(r["objects"]) for r in records)
    assert {(e.im_id, e.obj_id) for e in rows} == {
        (r["im_id"], o["object"]) for r in records for o in r["objects"]
    }
    # A rerun: nothing to pose, nothing written.
    stamp = {p: p.stat().st_mtime_ns for p in out.rglob("*")}
    assert run_local(JobFolder(out, tasks, SPEC), SPEC, threads=1, progress=False) == 0
    assert not JobFolder(out, tasks, SPEC).merge()
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*")} == stamp


def test_a_job_folder_holds_one_job(images, tmp_path):
    tasks = image_tasks([str(images)])
    out = tmp_path / "job"
    JobFolder(out, tasks, SPEC).start()
    with pytest.raises(sk.InvalidParameterError, match="another job"):
        JobFolder(out, tasks, EstimatorConfig(hypotheses=0))
    with pytest.raises(sk.InvalidParameterError, match="another job"):
        JobFolder(out, tasks[:2], SPEC)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(sk.InvalidParameterError, match="holds no semkp job"):
        JobFolder(foreign, tasks, SPEC)
    (tmp_path / "file").write_text("x")
    with pytest.raises(sk.InvalidParameterError, match="not a folder"):
        JobFolder(tmp_path / "file", tasks, SPEC)


def test_cli_batch_predict(images, tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["predict", str(images), "--K", K_ARG, "--out", str(out), "--threads", "1", "--hypotheses", "8"]
    assert main(args + ["--overlays", "2"]) == 0
    printed = capsys.readouterr().out
    assert "4 images (0 already done, 4 posed now)" in printed and "1 images failed" in printed
    assert sorted(p.name for p in (out / "overlays").iterdir()) == ["000750.png", "000801.png"]  # by image
    assert main(args) == 0 and "unchanged" in capsys.readouterr().out
    assert main(["predict", "--dataset", str(sample_dataset()), "--out", str(tmp_path / "ds"),
                 "--threads", "1", "--image-ids", "801:850", "--no-hypotheses"]) == 0  # fmt: skip
    assert [r["im_id"] for r in _poses(tmp_path / "ds")] == [801, 850]
    capsys.readouterr()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["{images}", "--box", "1,2,3,4", "--object", "1"], "--box applies to one image"),
        (["{images}", "--dataset", "{sample}"], "not both"),
        (["--dataset", "{sample}", "--K", K_ARG], "--K applies to images"),
        (["{images}", "--image-ids", "1:2"], "apply to --dataset"),
        (["{images}", "--address", "x:1"], "--address applies"),
        (["{images}", "--overlays", "-1"], "--overlays"),
        (["{images}", "--json", "-"], "--json applies"),
        (["{tmp}/none*.png"], "no images"),
        (["--engine", "local"], "give images"),
    ],
)
def test_cli_batch_predict_refuses_bad_arguments_in_one_line(images, tmp_path, capsys, extra, message):
    extra = [e.format(images=images, sample=sample_dataset(), tmp=tmp_path) for e in extra]
    assert main(["predict", *extra, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("command", ["predict", "evaluate"])
def test_engine_ray_without_ray_is_one_line(images, tmp_path, capsys, monkeypatch, command):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray → ImportError
    where = [str(images)] if command == "predict" else ["--dataset", str(sample_dataset())]
    assert main([command, *where, "--engine", "ray", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "pip install 'semkp[ray]'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()
    assert (
        main(
            ["evaluate", "--dataset", str(sample_dataset()), "--address", "h:1", "--out", str(tmp_path / "a")]
        )
        == 2
    )
    assert "--address applies" in capsys.readouterr().err


def test_an_address_nobody_answers_at_is_one_line_at_once(images, tmp_path, capsys):
    pytest.importorskip("ray")
    args = [
        "predict",
        str(images),
        "--engine",
        "ray",
        "--address",
        "127.0.0.1:1",
        "--out",
        str(tmp_path / "r"),
    ]
    assert main(args) == 2  # (Ray itself would retry for minutes)
    err = capsys.readouterr().err
    assert "no Ray cluster answers at 127.0.0.1:1" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "address, message",
    [("ray://10.0.0.5:10001", "not through Ray Client"), ("localhost", "not host:port"),
     ("a:b:c", "not host:port"), ("host:99999", "not host:port"), (":6379", "not host:port"),
     ("10.0.0.5: 6379", "not host:port")],
)  # fmt: skip
def test_a_malformed_address_is_one_line_before_any_work(images, tmp_path, capsys, address, message):
    args = ["predict", str(images), "--engine", "ray", "--address", address, "--out", str(tmp_path / "r")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "r").exists()


def test_a_port_that_only_listens_is_one_line_within_seconds(images, tmp_path, capfd):
    """Something accepts connections there, but it is no Ray head: Ray would wait for minutes."""
    import socket
    import time

    pytest.importorskip("ray")
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)
    address = f"127.0.0.1:{listener.getsockname()[1]}"
    t0 = time.perf_counter()
    try:
        code = main(
            ["predict", str(images), "--engine", "ray", "--address", address, "--out", str(tmp_path / "r")]
        )
    finally:
        listener.close()
    err = capfd.readouterr().err
    assert code == 2 and time.perf_counter() - t0 < 30
    assert "no Ray head answered" in err and len(err.strip().splitlines()) == 1, err


def test_ray_logs_are_filtered_from_this_process_stderr(capfd):
    import os

    from semkp_rs.engines.ray_engine import ray_log_filtered

    with ray_log_filtered(True):
        os.write(2, b"[2026-12-22 12:49:11,662 E 3143 3143] core_worker.cc:2478: Actor ... restarts\n")
        os.write(2, b"ours, a whole line\n")
        os.write(2, b"images:  50%|##  | 1/2\r")  # a progress bar's partial line passes at once
        os.write(2, b"[a bracket that is no log line]\n")
    err = capfd.readouterr().err
    assert err == "ours, a whole line\nimages:  50%|##  | 1/2\r[a bracket that is no log line]\n"


# --- the Ray engine on a local cluster ---------------------------------------------------------


@pytest.fixture(scope="module")
def cluster():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    yield ray
    ray.shutdown()


def test_threads_on_ray_are_each_actors_and_a_node_must_hold_them(cluster, images, tmp_path):
    from semkp_rs.engines.ray_engine import run_ray

    tasks = image_tasks([str(images / "000750.png")])
    with pytest.raises(sk.InvalidParameterError, match="largest node has 2 CPUs"):
        run_ray(JobFolder(tmp_path / "big", tasks, SPEC), SPEC, cpus_per_actor=1_000_000, progress=False)
    assert run_ray(JobFolder(tmp_path / "two", tasks, SPEC), SPEC, cpus_per_actor=2, progress=False) == 1


def test_ray_gives_the_local_answers_and_survives_a_killed_actor(cluster, images, tmp_path):
    from semkp_rs.engines.ray_engine import run_ray

    tasks = image_tasks([str(images)], K=np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]]))
    local = JobFolder(tmp_path / "local", tasks, SPEC)
    run_local(local, SPEC, threads=2, progress=False)
    local.merge()
    marker = tmp_path / "crash"
    marker.write_text("the first actor to find this dies")
    remote = JobFolder(tmp_path / "ray", tasks, SPEC)
    assert run_ray(remote, SPEC, progress=False, crash_once=str(marker)) == len(tasks)
    assert not marker.exists()  # an actor did die, and its batch was run again
    assert remote.merge()
    assert _poses(tmp_path / "ray") == _poses(tmp_path / "local")  # bit for bit: JSON floats round-trip
    assert len(remote.done()) == len(tasks)  # every image exactly once
    assert "InvalidImageError" in _poses(tmp_path / "ray")[-1]["error"]
    assert run_ray(JobFolder(tmp_path / "ray", tasks, SPEC), SPEC, progress=False) == 0  # resumable


def test_evaluate_on_ray_gives_the_local_figures(cluster, tmp_path):
    from semkp_rs.evaluation import evaluate

    spec = EstimatorConfig(hypotheses=8)
    est = sk.PoseEstimator.from_config(replace(spec, threads=1))
    kw = {"boxes": "detect", "overlays": 1, "progress": False, "methods": ("fp", "epnp")}
    local = evaluate(sample_dataset(), tmp_path / "local", est, **kw)
    remote = evaluate(sample_dataset(), tmp_path / "ray", est, engine="ray", spec=spec, **kw)
    assert local["variants"] == remote["variants"] and local["detection"] == remote["detection"]
    for name in ("results.csv", "results_epnp.csv"):
        a, b = read_results(tmp_path / "local" / name), read_results(tmp_path / "ray" / name)
        assert [(e.im_id, e.obj_id, e.score, e.R.tolist(), e.t.tolist()) for e in a] == [
            (e.im_id, e.obj_id, e.score, e.R.tolist(), e.t.tolist()) for e in b
        ]
    assert sorted(p.name for p in (tmp_path / "ray" / "overlays").iterdir()) == sorted(
        p.name for p in (tmp_path / "local" / "overlays").iterdir()
    )
    with pytest.raises(sk.InvalidParameterError, match="spec"):
        evaluate(sample_dataset(), tmp_path / "x", est, engine="ray", **kw)
    with pytest.raises(sk.InvalidParameterError, match="engine"):
        evaluate(sample_dataset(), tmp_path / "x", est, engine="dask", **kw)


def test_a_task_that_raises_is_retried_and_a_persistent_error_stops_the_job(images, tmp_path, monkeypatch):
    from semkp_rs.pipeline import PoseEstimator

    tasks = image_tasks([str(images / "000750.png")])
    real, failures = PoseEstimator.estimate, []

    def flaky(self, *args, **kwargs):
        if len(failures) < jobs.TASK_RETRIES:
            failures.append(1)
            raise RuntimeError("transient")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(PoseEstimator, "estimate", flaky)
    job = JobFolder(tmp_path / "flaky", tasks, SPEC)
    assert run_local(job, SPEC, threads=1, progress=False) == 1 and job.merge()
    assert _poses(tmp_path / "flaky")[0]["error"] is None and len(failures) == jobs.TASK_RETRIES

    def broken(self, *args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(PoseEstimator, "estimate", broken)
    job = JobFolder(tmp_path / "broken", tasks, SPEC)
    with pytest.raises(RuntimeError, match="a bug"):
        run_local(job, SPEC, threads=1, progress=False)
    assert not (tmp_path / "broken" / "results.jsonl").exists()


def test_a_part_file_that_is_not_one_is_named(images, tmp_path):
    tasks = image_tasks([str(images / "000750.png")])
    job = JobFolder(tmp_path / "j", tasks, SPEC)
    job.start()
    (tmp_path / "j" / "parts" / "x.jsonl").write_text("{not json\n")
    with pytest.raises(sk.DatasetError, match="not a semkp part file"):
        JobFolder(tmp_path / "j", tasks, SPEC).todo()


def test_a_job_is_its_cameras_too_and_its_arguments_are_checked_once(images, tmp_path, capsys):
    out = tmp_path / "k"
    base = ["predict", str(images / "000750.png"), str(images / "000801.png"), "--out", str(out),
            "--threads", "1", "--hypotheses", "8"]  # fmt: skip
    assert main(base + ["--K", K_ARG]) == 0
    capsys.readouterr()
    assert main(base + ["--K", "600,600,320,240"]) == 2  # other cameras: another job
    assert "another job" in capsys.readouterr().err
    fresh = tmp_path / "fp"
    assert main(base[:4] + [str(fresh), "--method", "fp"]) == 2  # fp needs K: the job's mistake
    err = capsys.readouterr().err
    assert "K" in err and len(err.strip().splitlines()) == 1 and not fresh.exists()


def test_merge_leaves_failed_and_non_finite_poses_out_of_the_bop_file(images, tmp_path):
    tasks = image_tasks([str(images / "000750.png")], K=np.eye(3))
    job = JobFolder(tmp_path / "m", tasks, SPEC)
    job.start()
    pose = {"object": 1, "name": "ape", "R": np.eye(3).tolist(), "t": [1.0, 2.0, 3.0], "pose_score": 0.5,
            "failure": None, "time_s": 0.01}  # fmt: skip
    objects = [pose, {**pose, "object": 5, "t": [1.0, None, 3.0]}, {**pose, "object": 6, "failure": "no"}]
    record = {"key": tasks[0].key, "image": tasks[0].path, "scene_id": 0, "im_id": 750, "objects": objects,
              "error": None, "detect_s": 0.0, "sha256": image_digest(tasks[0].path)}  # fmt: skip
    job.write_part([json.dumps(record)])
    assert job.merge()
    assert [e.obj_id for e in read_results(tmp_path / "m" / "results.csv")] == [1]


def test_a_frame_that_fails_on_ray_raises_the_local_error(cluster, tmp_path):
    from semkp_rs.evaluation import evaluate

    data = tmp_path / "lmo"
    shutil.copytree(sample_dataset(), data)
    (data / "test" / "000002" / "rgb" / "000801.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    spec = EstimatorConfig(hypotheses=0)
    est = sk.PoseEstimator.from_config(replace(spec, threads=1))
    with pytest.raises(sk.InvalidImageError, match="000801"):
        evaluate(data, tmp_path / "l", est, progress=False, methods=("fp",), overlays=0)
    with pytest.raises(sk.InvalidImageError, match="000801"):
        evaluate(
            data, tmp_path / "r", est, progress=False, methods=("fp",), overlays=0, engine="ray", spec=spec
        )


def test_two_jobs_into_one_new_folder_one_claims_it(images, tmp_path):
    """Both look before either writes (the race of two jobs started together): the first to
    start claims the folder, the second is refused while it runs and after it ends."""
    tasks = image_tasks([str(images)])
    out = tmp_path / "both"
    first, second = JobFolder(out, tasks, SPEC), JobFolder(out, tasks, EstimatorConfig(hypotheses=0))
    first.start()
    with pytest.raises(sk.InvalidParameterError, match="in use by another semkp job"):
        second.start()
    same = JobFolder(out, tasks, SPEC)  # even the same job waits its turn
    with pytest.raises(sk.InvalidParameterError, match="in use"):
        same.start()
    first.release()
    with pytest.raises(sk.InvalidParameterError, match="holds another job"):
        second.start()
    same.start()  # the first job's own rerun claims it again
    same.release()
    assert json.loads((out / "job.json").read_text()) == first.identity
    assert sorted(p.name for p in out.iterdir()) == ["job.json", "job.lock", "parts"]


def test_a_job_knows_its_images_by_content(images, tmp_path):
    out = tmp_path / "content"
    tasks = image_tasks([str(images / "000750.png"), str(images / "000801.png")])
    assert run_local(JobFolder(out, tasks, SPEC), SPEC, threads=1, progress=False) == 2
    assert JobFolder(out, tasks, SPEC).merge()
    before = _poses(out)
    assert before[0]["sha256"] == image_digest(images / "000750.png")
    shutil.copy(images / "000850.png", images / "000750.png")  # replaced in place, same name
    job = JobFolder(out, tasks, SPEC)
    assert [t.key for t in job.todo()] == [tasks[0].key]
    assert run_local(job, SPEC, threads=1, progress=False) == 1
    assert JobFolder(out, tasks, SPEC).merge()
    after = _poses(out)
    assert after[0]["sha256"] == image_digest(images / "000850.png") != before[0]["sha256"]
    assert after[0]["objects"] != before[0]["objects"] and after[1] == before[1]


def test_symbolic_links_are_images_by_their_own_names(images, tmp_path):
    links = tmp_path / "links"
    links.mkdir()
    (links / "000010.png").symlink_to(images / "000750.png")
    (links / "000011.png").symlink_to(images / "000750.png")  # two links to one file: two images
    (links / "000012.png").symlink_to(tmp_path / "gone.png")  # broken: an image whose record says so
    tasks = image_tasks([str(links)], K=np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]]))
    assert [(Path(t.path).name, t.im_id) for t in tasks] == [
        ("000010.png", 10),
        ("000011.png", 11),
        ("000012.png", 12),
    ]
    out = tmp_path / "linked"
    assert run_local(JobFolder(out, tasks, SPEC), SPEC, threads=1, progress=False) == 3
    assert JobFolder(out, tasks, SPEC).merge()
    records = _poses(out)
    assert [r["im_id"] for r in records] == [10, 11, 12]
    assert records[0]["objects"] == records[1]["objects"] and records[0]["error"] is None
    assert records[2]["objects"] == [] and "not found" in records[2]["error"]
    assert {e.im_id for e in read_results(out / "results.csv")} == {10, 11}


def test_a_part_that_does_not_validate_is_named_and_nothing_non_finite_is_read(images, tmp_path):
    tasks = image_tasks([str(images / "000750.png")])
    out = tmp_path / "p"
    run_local(JobFolder(out, tasks, SPEC), SPEC, threads=1, progress=False)
    part = next((out / "parts").glob("*.jsonl"))
    good = part.read_text()
    record = json.loads(good)
    for broken in (
        {k: v for k, v in record.items() if k != "objects"},  # a record without its objects
        {**record, "objects": [{**record["objects"][0], "time_s": "soon"}]},
        {**record, "im_id": "750"},
    ):
        part.write_text(json.dumps(broken) + "\n")
        with pytest.raises(sk.DatasetError, match=f"{part.name} is not a semkp part file"):
            JobFolder(out, tasks, SPEC).todo()
    part.write_text(good.replace(str(record["objects"][0]["confidences"][0]), "NaN", 1))
    with pytest.raises(sk.DatasetError, match="NaN is not a number a record holds"):
        JobFolder(out, tasks, SPEC).merge()
    part.write_text(good)
    assert JobFolder(out, tasks, SPEC).merge()
    assert "NaN" not in (out / "results.jsonl").read_text()


def test_an_image_that_would_block_and_a_missing_frame_are_their_records(images, tmp_path, capsys):
    import os

    fifo = images / "000500.png"
    os.mkfifo(fifo)  # reading it would wait forever for a writer
    out = tmp_path / "fifo"
    tasks = image_tasks([str(fifo), str(images / "000750.png")])
    assert run_local(JobFolder(out, tasks, SPEC), SPEC, threads=1, progress=False) == 2
    JobFolder(out, tasks, SPEC).merge()
    records = _poses(out)
    assert "not a regular file" in records[0]["error"] and records[1]["error"] is None
    # A dataset frame whose image is missing is that frame's error, the job goes on.
    data = tmp_path / "data"
    shutil.copytree(sample_dataset(), data)
    (data / "test" / "000002" / "rgb" / "000801.png").unlink()
    frames = dataset_tasks(data, None, None)
    assert [t.im_id for t in frames] == [750, 801, 850]
    assert main(["predict", "--dataset", str(data), "--out", str(tmp_path / "ds"), "--threads", "1",
                 "--hypotheses", "8"]) == 0  # fmt: skip
    assert "1 images failed" in capsys.readouterr().out
    records = _poses(tmp_path / "ds")
    assert "not found" in records[1]["error"] and records[0]["error"] is None is records[2]["error"]


def test_overlay_files_are_named_by_image():
    from semkp_rs.cli.batch import overlay_names

    records = [
        {"key": "00000000", "image": "/a/x.png", "scene_id": 0},
        {"key": "00000001", "image": "/b/x.png", "scene_id": 0},  # the same name in another folder
        {"key": "00000002", "image": "/a/y.jpg", "scene_id": 0},
        {"key": "000002_000750", "image": "/d/test/000002/rgb/000750.png", "scene_id": 2},
    ]
    assert overlay_names(records) == {
        "00000000": "x_00000000.png", "00000001": "x_00000001.png", "00000002": "y.png",
        "000002_000750": "000002_000750.png",
    }  # fmt: skip
