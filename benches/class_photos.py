"""The class network on real photos: the objects of PASCAL3D+'s classes in the bundled background
photos (../shared/data/backgrounds), with boxes and viewpoints read off the photos by eye.

The viewpoints are an eye's estimate (azimuth ±20°, elevation ±10°, PASCAL3D+'s convention:
azimuth 0 looks at the front, 90° at the model's +x side — the side a viewer facing the object's
front sees on the left; a body of revolution has no azimuth), so the numbers are a coarse check,
not a benchmark; the panel is the qualitative one. A network is checked on the same photos with

    python benches/class_photos.py --photos ../shared/data/backgrounds --out runs/class_photos \
        [--model NET.onnx]

which writes ``photos.png`` (one overlay per object: the crop's keypoints and the fitted class
shape) and ``photos.json`` (each object's estimate, the eye's viewpoint and the error).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

#: (photo, class, box x, y, w, h, eye's azimuth, elevation, what is seen). Boxes are the whole
#: object's, as the benchmark's; the pickup truck is cut by the photo's right edge.
OBJECTS = (
    ("motorcycle_left.png", "motorbike", (90, 95, 595, 355), 300.0, 10.0, "right side, some front"),
    ("sun_amyxaanrovbdsxnk.jpg", "chair", (32, 98, 85, 142), 170.0, 25.0, "office chair from behind"),
    ("sun_amyxaanrovbdsxnk.jpg", "chair", (122, 100, 87, 150), 185.0, 25.0, "office chair from behind"),
    ("sun_amyxaanrovbdsxnk.jpg", "tvmonitor", (77, 37, 54, 47), 5.0, 5.0, "monitor from the front"),
    ("sun_amyxaanrovbdsxnk.jpg", "tvmonitor", (175, 34, 64, 50), 355.0, 5.0, "monitor from the front"),
    ("sun_amyvdsxkokkyxnft.jpg", "chair", (282, 187, 93, 133), 30.0, 15.0, "slipper chair, front-left"),
    ("sun_aruegippndskcujm.jpg", "car", (285, 172, 65, 45), 50.0, 5.0, "pickup truck, front-left, cut off"),
)  # fmt: skip


#: The panel's scale (the overlays are 256 px a panel: 0.6 keeps the file under a megabyte).
PANEL_SCALE = 0.6


def azimuth_gap(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--photos", required=True, help="the background photos folder")
    ap.add_argument("--out", required=True, help="output folder (created; must be new or empty)")
    ap.add_argument("--model", default=None, help="class network .onnx (default: the shipped one)")
    args = ap.parse_args(argv)
    import semkp_rs as sk
    from semkp_rs import predict_outputs as po
    from semkp_rs.files import read_image
    from semkp_rs.viz import method_colour, overlay

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out} is not empty: give a new --out")
    out.mkdir(parents=True, exist_ok=True)
    est = sk.ClassPoseEstimator(args.model)
    rows, tiles = [], []
    for photo, cls, box, az, el, seen in OBJECTS:
        image = read_image(Path(args.photos) / photo, color="rgb")
        pose = est.estimate(image, list(box), cls, return_heatmaps=True)
        a, e, th = pose.viewpoint
        revolution = est.estimator.objects.resolve(cls).revolution
        rows.append({
            "photo": photo, "class": cls, "box": list(box), "seen": seen, "eye_azimuth": az,
            "eye_elevation": el,
            "azimuth": a, "elevation": e, "inplane": th, "status": str(pose.status),
            "azimuth_error": None if revolution else azimuth_gap(a, az), "elevation_error": abs(e - el),
        })  # fmt: skip
        drawn = po.draw_class_shape(image, est.classes[cls][1], pose, None, method_colour(pose.method))
        png = overlay(
            image, pose.crop, pose.keypoints, pose.confidences, pose.heatmaps,
            meshes=[(f"az {a:.0f} el {e:.0f} (eye: {az:.0f}, {el:.0f})", drawn)], title=f"{cls}: {seen}",
        )  # fmt: skip
        tiles.append(png)
    width = max(t.shape[1] for t in tiles)
    panel = np.vstack([np.pad(t, ((0, 0), (0, width - t.shape[1]), (0, 0))) for t in tiles])
    panel = cv2.resize(panel, None, fx=PANEL_SCALE, fy=PANEL_SCALE, interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(out / "photos.png"), cv2.cvtColor(panel, cv2.COLOR_RGB2BGR))
    (out / "photos.json").write_text(json.dumps(rows, indent=1))
    for r in rows:
        err = "–" if r["azimuth_error"] is None else f"{r['azimuth_error']:.0f}°"
        print(f"{r['photo'][:24]:24s} {r['class']:10s} az {r['azimuth']:6.1f} (eye {r['eye_azimuth']:5.1f}, "
              f"off {err})  el {r['elevation']:5.1f} (eye {r['eye_elevation']:4.1f})")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
