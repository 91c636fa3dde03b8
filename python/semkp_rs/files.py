"""File helpers every format shares: the package's shipped files, JSON reading with a typed error,
and atomic writing."""

from __future__ import annotations

import json
import os
import tempfile
from importlib import resources
from pathlib import Path

from semkp_rs.errors import DatasetError


def asset_path(*parts: str) -> Path:
    """A file or folder shipped in ``semkp_rs/assets`` (``asset_path("lmo_sample", "kpts3d.json")``)."""
    path = resources.files("semkp_rs") / "assets"
    for part in parts:  # one at a time: Traversable.joinpath takes one argument before 3.11
        path = path / part
    return Path(str(path))


def read_json(path: Path, missing: str):
    """The parsed JSON of ``path``; :class:`DatasetError` with the message ``missing`` when there is
    no such file, and naming the file and the reason when it cannot be read or parsed."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DatasetError(missing) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not readable JSON ({e})") from None


def write_atomically(path: Path, write, binary: bool = False) -> Path:
    """``write(file)`` into a temporary file beside ``path`` (text, or bytes with ``binary``),
    renamed over it once complete, so a reader never sees half a file and an interrupted run
    leaves none."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0600); results and shipped files are for others to read
        # (reading the umask would mean setting it, which is process-wide and not thread-safe).
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", newline="") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
