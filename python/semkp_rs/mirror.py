"""Mirror pairs of a class's keypoints, found from the geometry of its CAD models.

A horizontally flipped image of a laterally symmetric object (a car, a chair) shows the same
class with left and right exchanged, so a flip augmentation must also exchange the heatmap
channels of mirror-paired keypoints. The pairs come from the 3D keypoints, not the names: the
PASCAL3D+ car's rear keypoints are mirror-named (its ``left_back_trunk`` lies on the side of the
``right_*`` wheels), so name matching would teach the network the wrong side.
"""

from __future__ import annotations

import numpy as np

#: The lateral (left–right) axis of PASCAL3D+ CAD models: wheels, wings, armrests are paired in x.
LATERAL_AXIS = 0
#: A mirrored keypoint pairs with the nearest keypoint only within this share of the model's
#: RMS keypoint spread; beyond it the keypoint has no partner in that model.
PAIR_TOLERANCE = 0.25


def mirror_pairs(models, axis: int = LATERAL_AXIS, tolerance: float = PAIR_TOLERANCE) -> np.ndarray:
    """The mirror partner of each keypoint: ``pairs[j] = k`` when keypoint ``j`` mirrored across
    each model's lateral symmetry plane lands nearest to keypoint ``k`` in most of the models that
    have both, and the other way round; ``pairs[j] = j`` for keypoints on the plane or without a
    consistent partner.

    ``models`` are (p, 3) keypoint arrays of one class's CAD models (NaN rows for a keypoint a
    model lacks), in the class's common frame; the plane is ``axis`` = the keypoints' mean there.
    """
    arrays = [np.asarray(m, dtype=np.float64) for m in models]
    if not arrays or any(a.ndim != 2 or a.shape[1] != 3 or a.shape != arrays[0].shape for a in arrays):
        raise ValueError("mirror_pairs needs one or more (p, 3) keypoint arrays of one shape")
    p = arrays[0].shape[0]
    votes = np.zeros((p, p))
    present = np.zeros(p)
    for X in arrays:
        have = np.all(np.isfinite(X), axis=1)
        if have.sum() < 2:
            continue
        centred = X - np.nanmean(X[have], axis=0)
        spread = np.sqrt(np.mean(np.sum(centred[have] ** 2, axis=1)))
        if not spread > 0:
            continue
        mirrored = centred.copy()
        mirrored[:, axis] *= -1.0
        idx = np.flatnonzero(have)
        d = np.linalg.norm(mirrored[idx, None, :] - centred[None, idx, :], axis=2)
        nearest = idx[np.argmin(d, axis=1)]
        close = d.min(axis=1) <= tolerance * spread
        present[idx] += 1
        votes[idx[close], nearest[close]] += 1
    pairs = np.arange(p)
    for j in range(p):
        if present[j] == 0:
            continue
        k = int(np.argmax(votes[j]))
        if votes[j, k] > 0.5 * present[j]:
            pairs[j] = k
    mutual = pairs[pairs] == np.arange(p)
    return np.where(mutual, pairs, np.arange(p))


def check_pairs(pairs, p: int) -> np.ndarray:
    """``pairs`` as an int array that is a self-inverse permutation of ``range(p)``; else ValueError."""
    pairs = np.asarray(pairs)
    if pairs.shape != (p,) or not np.issubdtype(pairs.dtype, np.integer):
        raise ValueError(f"mirror pairs must be {p} integers, got shape {pairs.shape}")
    if sorted(pairs.tolist()) != list(range(p)) or not np.array_equal(pairs[pairs], np.arange(p)):
        raise ValueError("mirror pairs must exchange keypoints two by two (a self-inverse permutation)")
    return pairs.astype(np.int64)


def class_mirror_pairs(sets) -> dict[str, np.ndarray]:
    """The mirror pairs of each class of the class-render sets ``sets``
    (:class:`semkp_rs.render.class_renders.ClassRenderSet`) whose CAD models' keypoints have at
    least one pair; a class without any (not laterally symmetric) is left out, so it is never
    flipped: its mirror image is not an object of the class."""
    out = {}
    for cls in sorted({c for rs in sets for c in rs.classes}):
        models = [m for rs in sets if cls in rs.classes for m in rs.classes[cls]["models"].values()]
        pairs = mirror_pairs(models)
        if np.any(pairs != np.arange(len(pairs))):
            out[cls] = pairs
    return out
