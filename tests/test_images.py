"""Every image file the package reads goes through files.read_image: a typed one-line error naming
the file for a missing, truncated or corrupt one, and nothing from libpng or OpenCV on stderr."""

from __future__ import annotations

import re
import struct
import threading
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.cli import sample_dataset
from semkp_rs.datasets.bop import BopDataset
from semkp_rs.files import OPENCV_LOG_SILENT, read_image
from semkp_rs.mesh import load_mesh

FRAME = sample_dataset() / "test" / "000002" / "rgb" / "000750.png"


def _chunk(kind: bytes, data: bytes, crc_flip: int = 0) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) ^ crc_flip)


def test_reads_what_imread_reads_in_either_colour_order(tmp_path):
    bgr = cv2.imread(str(FRAME), cv2.IMREAD_COLOR)
    assert np.array_equal(read_image(FRAME), bgr)
    assert np.array_equal(read_image(str(FRAME), color="rgb"), bgr[..., ::-1])
    # A JPEG whose EXIF says "rotate 90°": turned as imread turns it.
    jpg = cv2.imencode(".jpg", bgr[:40, :60])[1].tobytes()
    tiff = b"MM\x00*" + struct.pack(">IH", 8, 1) + struct.pack(">HHIHH", 0x0112, 3, 1, 6, 0) + b"\0" * 4
    app1 = b"Exif\x00\x00" + tiff
    segment = b"\xff\xe1" + struct.pack(">H", len(app1) + 2) + app1
    (tmp_path / "r.jpg").write_bytes(jpg[:2] + segment + jpg[2:])
    turned = read_image(tmp_path / "r.jpg")
    assert turned.shape == (60, 40, 3) and np.array_equal(turned, cv2.imread(str(tmp_path / "r.jpg")))
    with pytest.raises(sk.InvalidImageError, match="color"):
        read_image(FRAME, color="hsv")


@pytest.mark.parametrize("keep", [0.5, 8, 20, 33, 100, -12, -1])
def test_a_truncated_png_is_one_typed_error_and_libpng_stays_quiet(tmp_path, capfd, keep):
    data = FRAME.read_bytes()
    cut = tmp_path / "cut.png"
    cut.write_bytes(data[: int(len(data) * keep) if isinstance(keep, float) else keep])
    named = rf"cannot read image {re.escape(str(cut))}: truncated PNG"
    with pytest.raises(sk.InvalidImageError, match=named):
        read_image(cut)
    assert capfd.readouterr().err == ""  # fd 2 itself: libpng writes there, not to sys.stderr


def test_png_corruption_libpng_would_print_is_refused_first(tmp_path, capfd):
    img = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    png = cv2.imencode(".png", img)[1].tobytes()
    ihdr_end = 8 + 12 + 13
    idat = png[ihdr_end:-12]
    length = int.from_bytes(idat[:4], "big")
    cases = {
        "CRC error in chunk IDAT": png[:-13] + bytes([png[-13] ^ 1]) + png[-12:],  # last byte of IDAT's CRC
        "not IHDR": png[:8] + idat + png[8:ihdr_end] + png[-12:],
        "no IDAT": png[:ihdr_end] + png[-12:],
        "no valid chunk": png[:ihdr_end] + b"\0\0\0\0\x01\x02\x03\x04" + png[ihdr_end:],
    }
    assert length > 0 and idat[4:8] == b"IDAT"
    for message, data in cases.items():
        (tmp_path / "x.png").write_bytes(data)
        with pytest.raises(sk.InvalidImageError, match=message):
            read_image(tmp_path / "x.png")
    # An ancillary chunk with a bad CRC: libpng would warn and skip it; it is left out, the image read.
    (tmp_path / "t.png").write_bytes(png[:ihdr_end] + _chunk(b"tEXt", b"k\0v", crc_flip=1) + png[ihdr_end:])
    assert np.array_equal(read_image(tmp_path / "t.png"), img)
    assert capfd.readouterr().err == ""


def _png(width, height, colour, depth, rows: bytes, interlace=0, idat: bytes | None = None) -> bytes:
    """A PNG of raw filtered rows (each with its filter byte), written by hand (``idat``: the
    image data chunk's bytes as given instead)."""
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, interlace)
    data = zlib.compress(rows) if idat is None else idat
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", data) + _chunk(b"IEND", b"")


def _adam7_rows(img: np.ndarray) -> bytes:
    """An RGB image's rows in Adam7's seven passes, each row with filter 0."""
    out = b""
    for x0, y0, dx, dy in (
        (0, 0, 8, 8),
        (4, 0, 8, 8),
        (0, 4, 4, 8),
        (2, 0, 4, 4),
        (0, 2, 2, 4),
        (1, 0, 2, 2),
        (0, 1, 1, 2),
    ):
        sub = img[y0::dy, x0::dx]
        if sub.size:
            out += b"".join(b"\0" + row.tobytes() for row in sub)
    return out


def test_png_image_data_libpng_would_print_on_is_refused_first(tmp_path, capfd):
    """Chunks whose CRCs are right but whose contents are not PNG: a colour type or bit depth PNG
    has not, a zlib stream that does not inflate, a filter type above 4, rows missing or extra."""
    rgb = np.arange(6 * 7 * 3, dtype=np.uint8).reshape(6, 7, 3)
    rows = b"".join(b"\0" + r.tobytes() for r in rgb)
    good = _png(7, 6, 2, 8, rows)
    assert np.array_equal(read_image(_write(tmp_path / "ok.png", good), color="rgb"), rgb)
    squeezed = zlib.compress(rows)
    cases = {
        "colour type 7 with bit depth 8": _png(7, 6, 7, 8, rows),
        "colour type 2 with bit depth 4": _png(7, 6, 2, 4, rows),
        "a 0×6 image": _png(0, 6, 2, 8, rows),
        "filter type 9": _png(7, 6, 2, 8, b"\x09" + rows[1:]),
        "end early: 5 of 6 rows": _png(7, 6, 2, 8, rows[: -len(rows) // 6]),
        "more image data": _png(7, 6, 2, 8, rows + b"\0" * 22),
        "do not inflate": _png(7, 6, 2, 8, rows, idat=squeezed[:8] + bytes(b ^ 0x5A for b in squeezed[8:])),
    }
    for message, data in cases.items():
        with pytest.raises(sk.InvalidImageError, match=message):
            read_image(_write(tmp_path / "x.png", data))
    assert capfd.readouterr().err == ""
    # Interlaced (Adam7), grey, 16-bit and palette-free RGBA images are PNG: read as imread reads them.
    img = (np.arange(13 * 11 * 3) % 251).astype(np.uint8).reshape(13, 11, 3)
    laced = _write(tmp_path / "adam7.png", _png(11, 13, 2, 8, _adam7_rows(img), interlace=1))
    assert np.array_equal(read_image(laced, color="rgb"), img)
    for arr in (img[..., 0], (img.astype(np.uint16) * 257), np.dstack([img, img[..., :1]])):
        path = tmp_path / "kind.png"
        cv2.imwrite(str(path), arr)
        assert np.array_equal(read_image(path), cv2.imread(str(path), cv2.IMREAD_COLOR))
    assert capfd.readouterr().err == ""


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def test_other_bad_files_are_typed_errors_without_stderr_and_opencv_logging_is_restored(tmp_path, capfd):
    bgr = cv2.imread(str(FRAME))
    bmp = cv2.imencode(".bmp", bgr)[1].tobytes()
    (tmp_path / "cut.bmp").write_bytes(bmp[:1000])  # OpenCV would log "[ERROR:…] … readBlock"
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "text.png").write_text("not an image")
    for name, message in [
        ("cut.bmp", "damaged"), ("empty.png", "empty"), ("text.png", "not an image file"),
        ("missing.png", "image not found"), (".", "folder"),
    ]:  # fmt: skip
        with pytest.raises(sk.InvalidImageError, match=message) as info:
            read_image(tmp_path / name)
        assert str(tmp_path / name) in str(info.value)
    assert capfd.readouterr().err == ""
    log = getattr(cv2.utils, "logging", cv2)  # cv2.utils.logging since OpenCV 4.13, cv2's own before
    level = log.getLogLevel()
    assert level != OPENCV_LOG_SILENT  # restored after every read

    def reads():
        for _ in range(5):
            read_image(FRAME)
            with pytest.raises(sk.InvalidImageError):
                read_image(tmp_path / "cut.bmp")

    threads = [threading.Thread(target=reads) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert log.getLogLevel() == level and capfd.readouterr().err == ""


def test_dataset_frames_and_mesh_textures_are_read_the_same_way(tmp_path, capfd):
    half = FRAME.read_bytes()[: FRAME.stat().st_size // 2]
    (tmp_path / "f.png").write_bytes(half)
    with pytest.raises(sk.InvalidImageError, match="truncated PNG"):
        BopDataset.load_rgb(tmp_path / "f.png")
    head = (
        "ply\nformat ascii 1.0\ncomment TextureFile f.png\nelement vertex 3\nproperty float x\n"
        "property float y\nproperty float z\nproperty float texture_u\nproperty float texture_v\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    (tmp_path / "t.ply").write_text(head + "0 0 0 0 0\n1 0 0 1 0\n0 1 0 0 1\n3 0 1 2\n")
    with pytest.raises(sk.DatasetError, match=r"t\.ply: cannot read texture: .*f\.png: truncated PNG"):
        load_mesh(tmp_path / "t.ply")
    assert capfd.readouterr().err == ""


def test_no_other_module_decodes_image_files():
    """One reader: cv2.imread/imdecode appear in files.py only."""
    package = Path(sk.__file__).parent
    users = sorted(
        str(p.relative_to(package))
        for p in package.rglob("*.py")
        if re.search(r"\bcv2\.(imread|imdecode)\b", p.read_text())
    )
    assert users == ["files.py"]
