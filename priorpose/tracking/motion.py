"""The camera's motion between frames, from the tracked objects (``motion: scene``).

Objects on a table stay put while the camera moves, so the rigid motion that carries the
tracks' centres of the previous frame onto this frame's (``p_now = A p_before + b``, camera
frames, m) is the camera's motion, inverted. Model centres (pose translations), not observed
points: the median of a surface of revolution's points leans toward the camera and turns with
it. Each track's table normal enters as a second point :data:`NORMAL_LEVER_M` above its
centre, so that two objects fix the motion. An object that was moved does not fit: while a
centre is more than :data:`MAX_RESIDUAL_M` off the fit, the track whose removal leaves the
smallest largest residual is left out (while three or more remain; with two, no fit).
"""

from __future__ import annotations

import numpy as np

from priorpose.geometry.similarity import umeyama

__all__ = ["fit_motion", "NORMAL_LEVER_M", "MAX_RESIDUAL_M"]

#: A table normal enters the fit as a point this far (m) above its object's centre.
NORMAL_LEVER_M = 0.2
#: A track whose centre is further (m) off the fit of the others moved by itself.
MAX_RESIDUAL_M = 0.02


def _fit(before: np.ndarray, after: np.ndarray, n_before: list[np.ndarray | None],
         n_after: list[np.ndarray | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    src, dst = [before], [after]
    for c0, c1, a, b in zip(before, after, n_before, n_after):
        if a is not None and b is not None:
            src.append((c0 + NORMAL_LEVER_M * a)[None])
            dst.append((c1 + NORMAL_LEVER_M * b)[None])
    s, d = np.concatenate(src), np.concatenate(dst)
    if len(s) < 3 or np.linalg.svd(s - s.mean(0), compute_uv=False)[1] < 0.01:
        return None  # one line: the turn about it is not seen
    fit = umeyama(s, d, with_scale=False)
    return fit.R, fit.t, np.linalg.norm(before @ fit.R.T + fit.t - after, axis=1)


def fit_motion(before: np.ndarray, after: np.ndarray,
               normals_before: list[np.ndarray | None], normals_after: list[np.ndarray | None]
               ) -> tuple[np.ndarray, np.ndarray, list[int]] | None:
    """The rigid motion of the static objects between two frames (module docstring).

    Args:
        before, after: ``(N, 3)`` the same tracks' centres in the two frames (camera, m).
        normals_before, normals_after: per track, its table normal ``(3,)`` in each frame,
            or None.

    Returns:
        ``(A (3, 3), b (3,), inliers)`` with ``after ~ before @ A.T + b`` for the inlier
        tracks (indices into the inputs), or None when fewer than two consistent tracks
        remain or they lie on one line.

    >>> before = np.array([[0.0, 0, 1], [0.2, 0, 1], [0, 0.1, 1.2]])
    >>> A, b, inliers = fit_motion(before, before + [0.01, 0, 0], [None] * 3, [None] * 3)
    >>> np.round(b, 6).tolist(), inliers
    ([0.01, 0.0, 0.0], [0, 1, 2])
    """
    keep = list(range(len(before)))
    if len(keep) < 2:
        return None

    def fit_of(idx: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        return _fit(before[idx], after[idx], [normals_before[i] for i in idx],
                    [normals_after[i] for i in idx])

    fit = fit_of(keep)
    if fit is None:
        return None
    while float(fit[2].max()) > MAX_RESIDUAL_M:
        if len(keep) <= 2:
            return None
        best: tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
        for j in range(len(keep)):
            f = fit_of(keep[:j] + keep[j + 1:])
            if f is not None and (best is None or f[2].max() < best[1][2].max()):
                best = (j, f)
        if best is None:
            return None
        keep.pop(best[0])
        fit = best[1]
    return fit[0], fit[1], keep
