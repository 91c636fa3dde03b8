"""A tiny generated BOP-format dataset with known poses: coloured discs at projected keypoints.

Each keypoint is drawn as a disc of its own colour, so a network can learn to find it in a few
steps; the poses, boxes and K are exact, so anything downstream can be checked against them.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from semkp_rs.camera import project
from semkp_rs.synthetic import random_rotation

WIDTH, HEIGHT = 160, 120
K = np.array([[150.0, 0.0, 80.0], [0.0, 150.0, 60.0], [0.0, 0.0, 1.0]])
OBJECTS = {1: 5, 2: 6}  # obj_id → number of keypoints


def write_bop_fixture(root: Path, frames: int = 24, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    kpts = {oid: rng.uniform(-30.0, 30.0, size=(n, 3)) for oid, n in OBJECTS.items()}
    colours = rng.integers(40, 255, size=(sum(OBJECTS.values()), 3))
    scene = root / "test" / "000001"
    (scene / "rgb").mkdir(parents=True)
    cams, gts, infos, targets = {}, {}, {}, []
    for im_id in range(frames):
        img = rng.integers(60, 120, size=(HEIGHT, WIDTH, 3)).astype(np.uint8)
        gts[str(im_id)], infos[str(im_id)] = [], []
        for k, (oid, pts) in enumerate(kpts.items()):
            R = random_rotation(rng)
            centre = np.array([-40.0 + 80.0 * k, 0.0]) + rng.uniform(-10, 10, size=2)
            t = np.array([*centre, 300.0 + rng.uniform(-20, 20)])
            uv = project(pts, R, t, K)
            offset = sum(list(OBJECTS.values())[:k])
            for j, (u, v) in enumerate(uv):
                # Pixel i covers [i, i+1): OpenCV draws in pixel-centre coordinates, hence the -½.
                c = tuple(int(x) for x in colours[offset + j])
                cv2.circle(
                    img, (int(round((u - 0.5) * 4)), int(round((v - 0.5) * 4))), 12, c, -1, cv2.LINE_AA, 2
                )
            lo, hi = uv.min(axis=0) - 4, uv.max(axis=0) + 4
            box = [
                int(np.floor(lo[0])),
                int(np.floor(lo[1])),
                int(np.ceil(hi[0] - lo[0])),
                int(np.ceil(hi[1] - lo[1])),
            ]
            gts[str(im_id)].append({"cam_R_m2c": R.ravel().tolist(), "cam_t_m2c": t.tolist(), "obj_id": oid})
            infos[str(im_id)].append({"bbox_obj": box, "bbox_visib": box, "visib_fract": 1.0})
            targets.append({"im_id": im_id, "inst_count": 1, "obj_id": oid, "scene_id": 1})
        cams[str(im_id)] = {"cam_K": K.ravel().tolist(), "depth_scale": 1.0}
        cv2.imwrite(str(scene / "rgb" / f"{im_id:06d}.png"), img[..., ::-1])
    for name, data in (("scene_camera", cams), ("scene_gt", gts), ("scene_gt_info", infos)):
        (scene / f"{name}.json").write_text(json.dumps(data))
    (root / "test_targets_bop19.json").write_text(json.dumps(targets))
    (root / "kpts3d.json").write_text(json.dumps({"fixture": {str(o): p.tolist() for o, p in kpts.items()}}))
    (root / "camera.json").write_text(
        json.dumps(
            {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "width": WIDTH, "height": HEIGHT}
        )
    )
    return root
