"""File helpers every format shares: the package's shipped files, JSON and image reading with typed
errors, and atomic writing."""

from __future__ import annotations

import json
import os
import stat
import tempfile
import threading
import zlib
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

import numpy as np

from semkp_rs.errors import DatasetError, InvalidImageError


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


def read_image(path: str | Path, color: str = "bgr") -> np.ndarray:
    """An image file as H×W×3 uint8 (``color``: 'bgr', OpenCV's order, or 'rgb'), decoded as
    ``cv2.imread`` would (EXIF orientation applied); :class:`InvalidImageError` naming the file when
    it is missing, unreadable, truncated or not an image, with nothing written to stderr.

    Every image the package reads (inputs, dataset frames, textures) goes through here. libpng
    prints its own line on stderr ("libpng error: …") before failing on a truncated or corrupt
    PNG, so a PNG's chunk structure is checked first (:func:`_checked_png`) and such a file never
    reaches libpng. Redirecting fd 2 around the decoder instead would also swallow, or capture, what
    other threads write to stderr meanwhile; the check has no process-wide state. OpenCV's own log
    lines for other formats' failures (e.g. a truncated BMP or TIFF) are muted while decoding (its
    log level is process-wide: another thread's OpenCV log lines are muted meanwhile too, nothing
    else)."""
    if color not in ("bgr", "rgb"):
        raise InvalidImageError(f"color must be 'rgb' or 'bgr', got {color!r}")
    return decode_image(read_image_bytes(path), path, color)


def read_image_bytes(path: str | Path) -> bytes:
    """The bytes of an image file, or :class:`InvalidImageError` naming the file: missing, a
    folder, empty, unreadable, or not a regular file (a named pipe or a device would block the
    read, or never end)."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InvalidImageError(f"image not found: {path}") from None
    except OSError as e:
        raise InvalidImageError(f"cannot read image {path}: {e.strerror or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InvalidImageError(f"cannot read image {path}: it is a folder")
    if not stat.S_ISREG(st.st_mode):
        raise InvalidImageError(f"cannot read image {path}: not a regular file (a pipe, socket or device)")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InvalidImageError(f"image not found: {path}") from None
    except OSError as e:
        raise InvalidImageError(f"cannot read image {path}: {e.strerror or e}") from None
    if not data:
        raise InvalidImageError(f"cannot read image {path}: the file is empty")
    return data


def decode_image(data: bytes, path: str | Path, color: str = "bgr") -> np.ndarray:
    """:func:`read_image` of bytes already read from ``path`` (named in the errors)."""
    import cv2

    path = Path(path)
    if color not in ("bgr", "rgb"):
        raise InvalidImageError(f"color must be 'rgb' or 'bgr', got {color!r}")
    if data.startswith(PNG_SIGNATURE):
        data = _checked_png(data, path)
    with _opencv_log_muted(cv2):
        try:
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        except cv2.error as e:  # e.g. more pixels than OpenCV allows
            raise InvalidImageError(f"cannot read image {path}: OpenCV refuses it ({e.err})") from None
    if image is None:
        raise InvalidImageError(f"cannot read image {path} (not an image file, or a damaged one)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if color == "rgb" else image


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _checked_png(data: bytes, path: Path) -> bytes:
    """The bytes of a PNG to decode, or :class:`InvalidImageError` for what libpng would fail on
    (and print): a chunk cut short, no IHDR first, no IDAT or IEND, a malformed chunk, a CRC error
    in a critical chunk. Ancillary chunks with a CRC error are left out (libpng would warn on
    stderr and skip them)."""

    def bad(problem: str):
        return InvalidImageError(f"cannot read image {path}: {problem}")

    pos, seen, view, skipped = len(PNG_SIGNATURE), [], memoryview(data), []
    while True:
        if pos + 8 > len(data):
            last = f"after chunk {seen[-1]} " if seen else ""
            raise bad(f"truncated PNG ({len(data)} bytes: it ends {last}before its IEND chunk)")
        length = int.from_bytes(view[pos : pos + 4], "big")
        kind = bytes(view[pos + 4 : pos + 8])
        if not kind.isalpha() or length >= 2**31:
            raise bad(f"corrupt PNG (no valid chunk at byte {pos})")
        name = kind.decode()
        end = pos + 12 + length
        if end > len(data):
            raise bad(
                f"truncated PNG (chunk {name} at byte {pos} ends at {end}, the file has {len(data)} bytes)"
            )
        if not seen and name != "IHDR":
            raise bad(f"corrupt PNG (its first chunk is {name}, not IHDR)")
        if zlib.crc32(view[pos + 4 : end - 4]) != int.from_bytes(view[end - 4 : end], "big"):
            if name[0].isupper():  # critical
                raise bad(f"corrupt PNG (CRC error in chunk {name} at byte {pos})")
            skipped.append((pos, end))
        seen.append(name)
        if name == "IEND":
            break
        pos = end
    if "IDAT" not in seen:
        raise bad("corrupt PNG (no image data: no IDAT chunk)")
    _check_png_image(view, bad)
    if not skipped:
        return data
    kept, start = [], 0
    for a, b in skipped:
        kept.append(view[start:a])
        start = b
    return b"".join([*kept, view[start:]])


#: PNG's colour types and the bit depths each allows, with its samples per pixel (the PNG spec).
PNG_COLOUR_TYPES = {0: ((1, 2, 4, 8, 16), 1), 2: ((8, 16), 3), 3: ((1, 2, 4, 8), 1), 4: ((8, 16), 2),
                    6: ((8, 16), 4)}  # fmt: skip
#: Adam7's passes: (x start, y start, x step, y step).
ADAM7 = ((0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2))
#: Bytes of decompressed image data read at a time while checking it (memory stays bounded).
PNG_CHECK_CHUNK = 1 << 20


def _check_png_image(view: memoryview, bad) -> None:
    """What libpng would print on, checked before it sees the file: the IHDR fields (size, a bit
    depth the colour type allows, compression, filter and interlace methods), and the image data
    — the IDAT chunks' zlib stream, whole, each row's filter byte 0–4, and not a byte short. The
    data are inflated a megabyte at a time and dropped (nothing kept but the position)."""
    pos = len(PNG_SIGNATURE)
    width, height = (
        int.from_bytes(view[pos + 8 : pos + 12], "big"),
        int.from_bytes(view[pos + 12 : pos + 16], "big"),
    )
    depth, colour, compression, filtering, interlace = bytes(view[pos + 16 : pos + 21])
    if int.from_bytes(view[pos : pos + 4], "big") != 13:
        raise bad("corrupt PNG (its IHDR chunk is not 13 bytes)")
    if not (0 < width < 2**31 and 0 < height < 2**31):
        raise bad(f"corrupt PNG (its IHDR gives a {width}×{height} image)")
    allowed = PNG_COLOUR_TYPES.get(colour)
    if allowed is None or depth not in allowed[0]:
        raise bad(f"corrupt PNG (IHDR: colour type {colour} with bit depth {depth} is not PNG)")
    if compression != 0 or filtering != 0 or interlace not in (0, 1):
        raise bad("corrupt PNG (IHDR: unknown compression, filter or interlace method)")
    bits = allowed[1] * depth
    passes = [(width, height)] if interlace == 0 else [
        (max(0, (width - x0 + dx - 1) // dx), max(0, (height - y0 + dy - 1) // dy))
        for x0, y0, dx, dy in ADAM7
    ]  # fmt: skip
    rows = [(w * bits + 7) // 8 + 1 for w, h in passes if w and h for _ in range(h)]  # filter byte + row
    inflate = zlib.decompressobj()
    row, offset = 0, 0  # the row being read, and the offset in it
    for kind, start, end in _png_chunks(view):
        if kind != b"IDAT":
            continue
        pending = bytes(view[start:end])
        while pending:
            try:
                out = inflate.decompress(pending, PNG_CHECK_CHUNK)
            except zlib.error as e:
                raise bad(f"corrupt PNG (its image data do not inflate: {e})") from None
            pending = inflate.unconsumed_tail
            k = 0
            while k < len(out):
                if row == len(rows):
                    raise bad("corrupt PNG (more image data than its IHDR's size)")
                if offset == 0 and out[k] > 4:
                    raise bad(f"corrupt PNG (row {row} has filter type {out[k]}, not 0–4)")
                step = min(rows[row] - offset, len(out) - k)
                k, offset = k + step, offset + step
                if offset == rows[row]:
                    row, offset = row + 1, 0
    if not inflate.eof or row < len(rows):
        raise bad(f"corrupt PNG (its image data end early: {row} of {len(rows)} rows)")


def _png_chunks(view: memoryview):
    """(type, data start, data end) of each chunk of a PNG whose structure is checked."""
    pos = len(PNG_SIGNATURE)
    while pos + 8 <= len(view):
        length = int.from_bytes(view[pos : pos + 4], "big")
        kind = bytes(view[pos + 4 : pos + 8])
        yield kind, pos + 8, pos + 8 + length
        if kind == b"IEND":
            return
        pos += 12 + length


#: OpenCV's silent log level (``cv2.utils.logging.LOG_LEVEL_SILENT``).
OPENCV_LOG_SILENT = 0
_MUTE_LOCK = threading.Lock()
_muting = {"decodes": 0, "level": None}  # decodes in progress; the log level to restore after the last


@contextmanager
def _opencv_log_muted(cv2):
    """OpenCV's log silent while any thread decodes: a count under a lock, so that overlapping
    decodes in several threads restore the level the first one found, once the last one ends."""
    # cv2.utils.logging came with OpenCV 4.13; before it, cv2.setLogLevel (same levels: 0 silent).
    log = getattr(cv2.utils, "logging", None)
    set_level = log.setLogLevel if log is not None else cv2.setLogLevel
    silent = log.LOG_LEVEL_SILENT if log is not None else OPENCV_LOG_SILENT
    with _MUTE_LOCK:
        if _muting["decodes"] == 0:
            _muting["level"] = set_level(silent)
        _muting["decodes"] += 1
    try:
        yield
    finally:
        with _MUTE_LOCK:
            _muting["decodes"] -= 1
            if _muting["decodes"] == 0:
                set_level(_muting["level"])
