"""A batch pose job: the images (a folder, globs, files, or a BOP dataset's frames), the estimator
every worker builds, the per-image records, and the job's output folder.

The folder holds ``parts/`` — one JSON-lines file per finished block of images, each written
atomically — and, once every image is done, ``results.jsonl`` (one record per image, in image
order) and ``results.csv`` (BOP's format, poses with a metric translation), also atomic. A rerun
skips the images its parts already hold, so a job cut off (Ctrl-C, a lost node) resumes where it
stopped, and a finished job rerun writes nothing. The engines (:mod:`.local`, :mod:`.ray_engine`)
only decide where :meth:`PoseWorker.run` runs.
"""

from __future__ import annotations

import glob as globbing
import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from semkp_rs._core import InvalidParameterError
from semkp_rs.errors import DatasetError, InvalidImageError, SemkpError
from semkp_rs.files import write_atomically

#: Image files a folder contributes (lower-case suffixes).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
#: Images per part file (and per engine batch): small enough that a cut-off job loses little.
BLOCK_SIZE = 8
#: Tries again of an image whose posing raised something that is not the image's own error.
TASK_RETRIES = 2
#: The job's files in its output folder.
RESULTS_JSONL, RESULTS_CSV, PARTS, JOB_FILE = "results.jsonl", "results.csv", "parts", "job.json"


@dataclass(frozen=True)
class ImageTask:
    """One image of a job: ``key`` orders and identifies it (unique in the job); ``K`` (3×3, as a
    nested list so the task pickles and prints plainly) when known; BOP ids when it is a
    dataset's frame, else ``scene_id`` 0 and ``im_id`` its place in the job."""

    key: str
    path: str
    scene_id: int
    im_id: int
    K: list | None = None


def image_tasks(sources: list[str], K: np.ndarray | None = None) -> list[ImageTask]:
    """The images of folders (their image files, not recursive), globs and files, sorted by path,
    each once; a source that names nothing is an :class:`InvalidParameterError`. Their ``im_id``
    is the file name's number when every name is a distinct number (``000750.png``: BOP's
    naming), else the image's place in the job."""
    paths: set[Path] = set()
    for s in sources:
        p = Path(s)
        if p.is_dir():
            found = [q for q in p.iterdir() if _listed(q) and q.suffix.lower() in IMAGE_SUFFIXES]
        elif any(c in s for c in "*?["):
            found = [Path(q) for q in globbing.glob(s) if _listed(Path(q))]
        else:
            found = [p]  # a file (a missing one is that image's error, reported in its record)
        if not found:
            raise InvalidParameterError(f"{s}: no images there")
        # Absolute but as named: a symbolic link is its own image (its name gives the id; two
        # links to one file are two images; a broken one is an image whose record says so).
        paths.update(Path(os.path.abspath(q)) for q in found)
    k = None if K is None else np.asarray(K, float).tolist()
    ordered = sorted(paths)
    stems = [p.stem for p in ordered]
    numbered = all(s.isdecimal() for s in stems) and len({int(s) for s in stems}) == len(stems)
    ids = [int(s) for s in stems] if numbered else list(range(len(ordered)))
    return [ImageTask(f"{i:08d}", str(p), 0, im_id, k) for i, (p, im_id) in enumerate(zip(ordered, ids))]


def _listed(q: Path) -> bool:
    """Whether a folder's or a glob's entry is an image of the job: a file, or a symbolic link
    (a broken one too: its record reports it), never a folder."""
    return q.is_symlink() and not q.is_dir() or q.is_file()


def image_digest(path: str | Path) -> str | None:
    """The SHA-256 of an image file's bytes (a job knows its images by content), None when it
    cannot be read as a regular file (its record then holds the error)."""
    from semkp_rs.files import read_image_bytes

    try:
        return hashlib.sha256(read_image_bytes(path)).hexdigest()
    except InvalidImageError:
        return None


def dataset_tasks(root: str | Path, split: str | None, image_ids: tuple[int, int] | None) -> list[ImageTask]:
    """A BOP dataset's frames (every scene of the split, ids in ``image_ids`` when given) with
    their cameras."""
    from semkp_rs.datasets.bop import find_split
    from semkp_rs.datasets.bop_scenes import read_scene, scene_folders

    root = Path(root).resolve()  # workers elsewhere (Ray actors) read the frames by this path
    split_dir = root / (split or find_split(root))
    tasks = []
    for scene in scene_folders(split_dir):
        # A frame without its image is that frame's error record, not the job's end.
        for f in read_scene(scene, with_info=False, image_ids=image_ids, missing_images_ok=True):
            key = f"{f.scene_id:06d}_{f.im_id:06d}"
            tasks.append(ImageTask(key, str(f.image_path), f.scene_id, f.im_id, np.asarray(f.K).tolist()))
    if not tasks:
        raise DatasetError(f"{split_dir}: no frames" + (f" with ids in {image_ids}" if image_ids else ""))
    return tasks


@dataclass(frozen=True)
class EstimatorSpec:
    """What each worker builds its :class:`~semkp_rs.PoseEstimator` from (files and options, so
    it pickles to other processes and machines), and how it fits."""

    model: str | None = None
    keypoints: str | None = None
    detector: str | None = None
    robust: bool = True
    hypotheses: int | None = None
    second_look: bool = False
    method: str | None = None
    weighting: str = "confidence"
    score_threshold: float | None = None

    def resolved(self) -> EstimatorSpec:
        """The spec with its files as absolute paths (workers elsewhere read them by these)."""

        def absolute(p):
            return None if p is None else str(Path(p).resolve())

        return replace(self, model=absolute(self.model), keypoints=absolute(self.keypoints),
                       detector=absolute(self.detector))  # fmt: skip

    def fingerprint(self) -> dict:
        """A digest of each file the estimator is built from (the shipped ones where none is
        named), so a job folder notices a model replaced in place."""
        from semkp_rs.detector import default_model_path
        from semkp_rs.object_detector import default_detector_path
        from semkp_rs.pipeline import default_keypoints_path

        files = {
            "model": self.model or default_model_path(),
            "keypoints": self.keypoints or default_keypoints_path(),
            "detector": self.detector or (default_detector_path() if self.model is None else None),
        }
        out = {}
        for name, path in files.items():
            if path is not None and Path(path).is_file():
                out[name] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        return out

    def build(self, threads: int | None):
        import semkp_rs as sk

        options = {"robust": self.robust, "second_look": self.second_look}
        if self.hypotheses is not None:
            options["hypotheses"] = self.hypotheses
        return sk.PoseEstimator.from_files(
            self.model, self.keypoints, threads=threads, object_detector=self.detector, **options
        )


@dataclass
class PoseWorker:
    """Poses of the objects the detector finds in each image of a batch, one record per image.
    An image that fails for its own reasons (missing, corrupt) gets a record with its error; any
    other exception is the worker's and propagates (an engine retries it)."""

    spec: EstimatorSpec
    threads: int | None = None
    #: Fault tests: the first batch that finds this file deletes it and kills its worker process.
    crash_once: str | None = None
    estimator: object = field(default=None, repr=False)

    def __post_init__(self):
        self.estimator = self.spec.build(self.threads)
        if self.estimator.object_detector is None:
            raise InvalidParameterError("a batch job detects the objects: give a detector with the model")

    def check_arguments(self, tasks: list[ImageTask]) -> None:
        """The job's own arguments against every camera of its images, once (a worker meeting
        them per image would fail every image the same way): the method with or without K, the
        intrinsics, the detection threshold."""
        from semkp_rs.fitting import check_K, check_method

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

    def run(self, task: ImageTask) -> dict:
        from semkp_rs import predict_outputs as po
        from semkp_rs.files import decode_image, read_image_bytes

        base = {"key": task.key, "image": task.path, "scene_id": task.scene_id, "im_id": task.im_id,
                "sha256": None}  # fmt: skip
        for attempt in range(1 + TASK_RETRIES):
            try:
                data = read_image_bytes(task.path)
                base["sha256"] = hashlib.sha256(data).hexdigest()  # what was posed, by content
                image = decode_image(data, task.path, color="rgb")
                K = None if task.K is None else np.asarray(task.K, float)
                poses = self.estimator.estimate(
                    image, color="rgb", K=K, method=self.spec.method, weighting=self.spec.weighting,
                    score_threshold=self.spec.score_threshold,
                )  # fmt: skip
                break
            except (InvalidImageError, DatasetError, OSError) as e:  # the image's own: reported
                return {**base, "objects": [], "error": f"{type(e).__name__}: {e}"}
            except SemkpError:  # the job's arguments (an option, K): the whole job's mistake
                raise
            except Exception:
                # Anything else is the worker's (a transient runtime error): tried again, and
                # raised when it persists (the job stops with it rather than hide a bug).
                if attempt == TASK_RETRIES:
                    raise
        names = {o: e.name for o, e in self.estimator.objects.items()}
        objects = []
        for p in poses:
            r = po.record(p, names[p.obj_id])
            r.pop("timing_ms")  # a record says what was found, not how long it took
            r["time_s"] = p.timing_ms.get("total", 0.0) / 1e3
            objects.append(r)
        detect_s = (poses[0].timing_ms.get("detect", 0.0) / 1e3) if poses else 0.0
        return {**base, "objects": objects, "error": None, "detect_s": detect_s}

    def __call__(self, batch: dict) -> dict:
        """Ray Data's ``map_batches`` entry: a batch of tasks (as columns) → their records as JSON."""
        if self.crash_once:
            try:
                os.remove(self.crash_once)
            except FileNotFoundError:
                pass
            else:
                os._exit(1)  # as a killed node would: no cleanup, no exception
        tasks = [ImageTask(**json.loads(t)) for t in batch["task"]]
        return {"key": [t.key for t in tasks], "record": [to_json(self.run(t)) for t in tasks]}


def to_json(record: dict) -> str:
    """A record as one strict JSON line (NaN and infinities become null, floats round-trip)."""
    from semkp_rs.predict_outputs import finite_or_null

    return json.dumps(finite_or_null(record), allow_nan=False, separators=(",", ":"))


def task_json(task: ImageTask) -> str:
    return json.dumps(asdict(task), separators=(",", ":"))


#: The lock a running job holds on its folder (an advisory ``flock``: a second job into the
#: folder is refused while the first runs).
LOCK_FILE = "job.lock"


class JobFolder:
    """A job's output folder: its parts, what they hold, and the merged results.

    :meth:`claim` makes the folder this job's before any work: it takes the folder's lock (a
    second job into it is refused while this one runs) and writes ``job.json`` exclusively, or
    finds this job's own there. A record counts as done only while its image still has the
    content it was posed from (its SHA-256): an image replaced in place is posed again."""

    def __init__(self, out: str | Path, tasks: list[ImageTask], spec: EstimatorSpec):
        self.out = Path(out)
        if self.out.exists() and not self.out.is_dir():
            raise InvalidParameterError(f"--out {self.out} exists and is not a folder")
        self.tasks = tasks
        keys = [t.key for t in tasks]
        if len(set(keys)) != len(keys):
            raise InvalidParameterError("the job names an image twice")
        # A folder holds one job: its images and estimator, so a rerun with other settings does
        # not mix their records.
        images = "\n".join(f"{t.key} {t.path} {t.K}" for t in tasks)
        self.identity = {
            "spec": asdict(spec), "files": spec.fingerprint(),
            "images": hashlib.sha256(images.encode()).hexdigest(),
        }  # fmt: skip
        self._lock = None
        self._digests: dict[str, str | None] | None = None
        self._check_identity()

    def _check_identity(self) -> None:
        """The folder holds nothing, or this job (its ``job.json``); else :class:`InvalidParameterError`."""
        job = self.out / JOB_FILE
        if job.is_file():
            try:
                before = json.loads(job.read_text())
            except (OSError, UnicodeDecodeError, ValueError):
                before = None
            if before != self.identity:
                raise InvalidParameterError(
                    f"{self.out} holds another job (other images or settings): give another --out"
                )
        elif self.out.is_dir() and any(not _job_own(p.name) for p in self.out.iterdir()):
            raise InvalidParameterError(f"{self.out} is not empty and holds no semkp job: give another --out")

    def claim(self) -> None:
        """Make the folder this job's, atomically, before any work (see the class): its lock, then
        ``job.json`` written exclusively (or this job's found there). Two jobs started at once into
        one new folder: one claims it, the other is refused."""
        self.out.mkdir(parents=True, exist_ok=True)
        if self._lock is None:
            self._lock = _lock_folder(self.out)
        try:
            self._check_identity()  # what another job may have written since __init__ looked
            job = self.out / JOB_FILE
            if not job.is_file():
                _create_exclusively(job, json.dumps(self.identity, indent=1))
                self._check_identity()
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        """Give up the folder's lock (the process's end does too)."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def start(self) -> None:
        """Ready the folder for parts (claiming it first if the caller has not)."""
        if self._lock is None:
            self.claim()
        (self.out / PARTS).mkdir(parents=True, exist_ok=True)

    def digests(self) -> dict[str, str | None]:
        """Each image's content digest now (:func:`image_digest`), read once per job run."""
        if self._digests is None:
            self._digests = {t.key: image_digest(t.path) for t in self.tasks}
        return self._digests

    def records(self) -> dict[str, list[str]]:
        """Every record the parts hold, by key (a part is complete: it was written atomically);
        a part that is not a semkp part file — unreadable, not strict JSON (NaN), a record
        without its fields — is a :class:`DatasetError` naming it."""
        out: dict[str, list[str]] = {}
        parts = self.out / PARTS
        for p in sorted(parts.glob("*.jsonl")) if parts.is_dir() else []:
            try:
                for line in p.read_text().splitlines():
                    out.setdefault(check_record(line)["key"], []).append(line)
            except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as e:
                raise DatasetError(
                    f"{p} is not a semkp part file ({e}): remove it to pose its images again"
                ) from None
        return out

    def done(self) -> dict[str, str]:
        """The record of each image whose content is still what it was posed from, by key."""
        digests = self.digests()
        out = {}
        for key, lines in self.records().items():
            if key not in digests:
                continue
            for line in lines:
                if json.loads(line).get("sha256") == digests[key]:
                    out[key] = line
                    break
        return out

    def todo(self) -> list[ImageTask]:
        done = self.done()
        return [t for t in self.tasks if t.key not in done]

    def write_part(self, records: list[str]) -> None:
        """A block of finished records as one part file (named by its first key and a digest, so a
        retried block rewrites the same name)."""
        if not records:
            return
        keys = [json.loads(r)["key"] for r in records]
        digest = hashlib.sha256("\n".join(sorted(keys)).encode()).hexdigest()[:12]
        name = f"{min(keys)}_{digest}.jsonl"
        write_atomically(self.out / PARTS / name, lambda f: f.write("\n".join(records) + "\n"))

    def merge(self) -> bool:
        """``results.jsonl`` and ``results.csv`` from the parts once every image is done (each
        record once, in key order); False, writing nothing, when images are missing or the
        results already hold exactly these records."""
        from semkp_rs.bop_results import estimate_of, write_results

        done = self.done()
        if any(t.key not in done for t in self.tasks):
            return False
        lines = [done[t.key] for t in self.tasks]
        text = "\n".join(lines) + "\n"
        merged = self.out / RESULTS_JSONL
        if merged.is_file() and merged.read_text() == text and (self.out / RESULTS_CSV).is_file():
            return False
        estimates = []
        for line in lines:
            r = json.loads(line)
            image_s = r.get("detect_s", 0.0) + sum(x["time_s"] for x in r["objects"])
            for o in r["objects"]:
                if o["failure"] is None:
                    e = estimate_of(r["scene_id"], r["im_id"], o["object"], o["R"], o["t"], o["pose_score"],
                                    image_s)  # fmt: skip
                    estimates += [e] if e is not None else []
        write_results(self.out / RESULTS_CSV, estimates)
        write_atomically(merged, lambda f: f.write(text))
        return True


def _job_own(name: str) -> bool:
    """Whether a file name in a job folder without ``job.json`` is the job machinery's own: the
    lock, or a ``job.json`` being created (left behind when a process died mid-write)."""
    return name == LOCK_FILE or (name.startswith(f".{JOB_FILE}.") and name.endswith(".tmp"))


def _lock_folder(out: Path):
    """The open lock file of ``out``, locked exclusively; :class:`InvalidParameterError` when
    another job holds it. Where ``fcntl`` is missing (Windows) there is no lock."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on POSIX
        return None
    f = open(out / LOCK_FILE, "a")  # noqa: SIM115 - held open for the job's life
    try:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        raise InvalidParameterError(
            f"{out} is in use by another semkp job still running: wait for it or give another --out"
        ) from None
    return f


def _create_exclusively(path: Path, text: str) -> None:
    """Write ``path`` whole, or not at all when it exists (a hard link of a complete temporary
    file: never a half-written file, never two writers' mix)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    try:
        os.link(tmp, path)
    except FileExistsError:
        pass  # another job's: the caller compares it with its own
    finally:
        tmp.unlink(missing_ok=True)


#: A record's fields and their JSON types (``check_record``); an object's are checked likewise.
RECORD_FIELDS = {"key": str, "image": str, "scene_id": int, "im_id": int, "objects": list}
OBJECT_FIELDS = {"object": int, "R": (list, type(None)), "t": (list, type(None)), "time_s": (int, float)}


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number a record holds")


def check_record(line: str) -> dict:
    """One part line as a record, or ValueError saying what is wrong: strict JSON (no NaN or
    infinity), the fields a record has, each of its objects with theirs."""
    r = json.loads(line, parse_constant=_no_constant)
    if not isinstance(r, dict):
        raise ValueError("a record is a JSON object")
    for name, kind in RECORD_FIELDS.items():
        if not isinstance(r.get(name), kind) or isinstance(r.get(name), bool):
            raise ValueError(f"record {r.get('key')!r}: {name} is missing or not a {kind.__name__}")
    if r.get("error") is not None and not isinstance(r["error"], str):
        raise ValueError(f"record {r['key']!r}: error is not text")
    for o in r["objects"]:
        if not isinstance(o, dict):
            raise ValueError(f"record {r['key']!r}: an object is not a JSON object")
        for name, kind in OBJECT_FIELDS.items():
            if name not in o or not isinstance(o[name], kind) or isinstance(o[name], bool):
                raise ValueError(f"record {r['key']!r}: an object's {name} is missing or malformed")
    return r


def read_records(out: str | Path, times: bool = True) -> list[dict]:
    """A finished job's records (``results.jsonl``), in image order; without ``times``, without
    the running times, which differ from run to run (to compare two runs' answers)."""
    records = []
    for line in (Path(out) / RESULTS_JSONL).read_text().splitlines():
        r = json.loads(line)
        if not times:
            r.pop("detect_s", None)
            for o in r["objects"]:
                o.pop("time_s", None)
        records.append(r)
    return records


def has_metric_pose(o: dict) -> bool:
    """A record's object has a pose for BOP's format: a fit that did not fail, R and t all finite
    (:func:`~semkp_rs.bop_results.metric_pose`)."""
    from semkp_rs.bop_results import metric_pose

    return o["failure"] is None and metric_pose(o["R"], o["t"]) is not None


def answer_frame(estimator, request: dict, image: np.ndarray | None = None):
    """What an evaluation asks of one frame, answered alike on this machine and on a Ray actor
    (:class:`~semkp_rs.engines.ray_engine.FrameWorker`): ``{"kind": "detect", "image",
    "score_threshold"}`` → the object detector's detections and the seconds they took;
    ``{"kind": "pose", "image", "K", "boxes", "ids", "variants", "return_heatmaps"}`` →
    ``estimate_variants``' poses. ``image`` is the frame's pixels when the caller has them (RGB),
    else they are read from ``request["image"]``."""
    from semkp_rs.datasets.bop import BopDataset

    if image is None:
        image = BopDataset.load_rgb(Path(request["image"]))
    if request["kind"] == "detect":
        t0 = time.perf_counter()
        found = estimator.object_detector.detect(image, score_threshold=request["score_threshold"])
        return found, time.perf_counter() - t0
    return estimator.estimate_variants(
        image, request["boxes"], request["ids"], color="rgb", K=request["K"],
        variants=request["variants"], return_heatmaps=request["return_heatmaps"],
    )  # fmt: skip


def worker_threads(cpus: float | int) -> int:
    """ONNX Runtime threads of a worker that holds ``cpus`` CPUs (at least one)."""
    return max(1, int(cpus))


__all__ = [
    "answer_frame",
    "BLOCK_SIZE",
    "EstimatorSpec",
    "ImageTask",
    "JobFolder",
    "PoseWorker",
    "dataset_tasks",
    "has_metric_pose",
    "image_tasks",
    "read_records",
    "task_json",
    "to_json",
    "worker_threads",
]
