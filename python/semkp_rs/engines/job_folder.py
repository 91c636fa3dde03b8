"""A batch pose job's output side: each image's record (:func:`image_record`, one strict JSON
line by :func:`to_json`, checked back by :func:`check_record`) and the job's folder
(:class:`JobFolder`).

The folder holds ``parts/`` — one JSON-lines file per finished block of images, each written
atomically — and, once every image is done, ``results.jsonl`` (one record per image, in image
order) and ``results.csv`` (BOP's format, poses with a metric translation), also atomic. A rerun
skips the images its parts already hold, so a job cut off (Ctrl-C, a lost node) resumes where it
stopped, and a finished job rerun writes nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

from semkp_rs import predict_outputs as po
from semkp_rs._core import InvalidParameterError
from semkp_rs.bop_results import estimate_of, metric_pose, write_results
from semkp_rs.datasets.frames import ImageTask, image_digest
from semkp_rs.engines.jobs import ImagePoses
from semkp_rs.errors import DatasetError
from semkp_rs.estimator_config import EstimatorConfig
from semkp_rs.files import write_atomically

try:
    import fcntl
except ImportError:  # pragma: no cover - not on POSIX (Windows): a job folder has no lock
    fcntl = None

#: The job's files in its output folder.
RESULTS_JSONL, RESULTS_CSV, PARTS, JOB_FILE = "results.jsonl", "results.csv", "parts", "job.json"
#: The lock a running job holds on its folder (an advisory ``flock``: a second job into the
#: folder is refused while the first runs).
LOCK_FILE = "job.lock"
#: A record's fields and their JSON types (``check_record``); an object's are checked likewise.
RECORD_FIELDS = {"key": str, "image": str, "scene_id": int, "im_id": int, "objects": list}
OBJECT_FIELDS = {"object": int, "R": (list, type(None)), "t": (list, type(None)), "time_s": (int, float)}


def image_record(posed: ImagePoses) -> dict:
    """One image's record: its task's fields and content digest, then each object found (as
    ``semkp predict`` writes it, with its fit's seconds instead of its stage times) and the
    detector's seconds, or no objects and the image's error."""
    t = posed.task
    base = {"key": t.key, "image": t.path, "scene_id": t.scene_id, "im_id": t.im_id, "sha256": posed.sha256}
    if posed.error is not None:
        return {**base, "objects": [], "error": posed.error}
    objects = []
    for p, name in zip(posed.poses, posed.names):
        r = p.record(name)
        r.pop("timing_ms")  # a record says what was found, not how long it took
        r["time_s"] = p.timing_ms.get("total", 0.0) / 1e3
        objects.append(r)
    detect_s = (posed.poses[0].timing_ms.get("detect", 0.0) / 1e3) if posed.poses else 0.0
    return {**base, "objects": objects, "error": None, "detect_s": detect_s}


def to_json(record: dict) -> str:
    """A record as one strict JSON line (NaN and infinities become null, floats round-trip)."""
    return json.dumps(po.finite_or_null(record), allow_nan=False, separators=(",", ":"))


def task_json(task: ImageTask) -> str:
    return json.dumps(asdict(task), separators=(",", ":"))


class JobFolder:
    """A job's output folder: its parts, what they hold, and the merged results.

    :meth:`claim` makes the folder this job's before any work: it takes the folder's lock (a
    second job into it is refused while this one runs) and writes ``job.json`` exclusively, or
    finds this job's own there. A record counts as done only while its image still has the
    content it was posed from (its SHA-256): an image replaced in place is posed again."""

    def __init__(self, out: str | Path, tasks: list[ImageTask], spec: EstimatorConfig):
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
            "spec": spec.identity(), "files": spec.fingerprint(),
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
                e = estimate_of(r["scene_id"], r["im_id"], o["object"], R=o["R"], t=o["t"],
                                pose_score=o["pose_score"], image_time=image_s,
                                failed=o["failure"] is not None)  # fmt: skip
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
    if fcntl is None:  # pragma: no cover - not on POSIX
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
    return o["failure"] is None and metric_pose(o["R"], o["t"]) is not None


__all__ = [
    "JOB_FILE",
    "JobFolder",
    "LOCK_FILE",
    "OBJECT_FIELDS",
    "PARTS",
    "RECORD_FIELDS",
    "RESULTS_CSV",
    "RESULTS_JSONL",
    "check_record",
    "has_metric_pose",
    "image_record",
    "read_records",
    "task_json",
    "to_json",
]
