"""Numerical core of the evaluation: gap-aware interpolation, camera axes, RMSE.

Axis naming (the paper's): errors are rotated from the world (NED) into the camera frame
(OpenCV: x right in the image, y down, z along the optical axis) with ``q_world_camera``;
then ``X = camera x`` (horizontal in the image), ``Z = camera y`` (vertical in the
image, positive down), ``Y = camera z`` (depth, positive away from the camera). RMSE does
not depend on the signs; mean errors (biases) use these signs.
"""
from __future__ import annotations

import numpy as np

from ..kinematics.resample import interp_gapped  # noqa: F401 - part of this module's API
from ..rotations import quat_to_matrix

#: Paper axis name -> index in the camera frame (OpenCV x, y, z).
PAPER_AXES = {"X": 0, "Y": 2, "Z": 1}
AXIS_LABELS = {"X": "X (image horizontal, camera x)", "Y": "Y (depth, camera z)",
               "Z": "Z (image vertical, camera y, down +)"}


def world_to_camera_axes(v_world: np.ndarray, q_world_camera: np.ndarray | None) -> np.ndarray:
    """Rotate world vectors ``(..., 3)`` into the camera frame: ``R_world_camera^T v``.

    ``q_world_camera`` None keeps world axes (a session without a camera).
    """
    v = np.asarray(v_world, float)
    if q_world_camera is None:
        return v.copy()
    R = quat_to_matrix(np.asarray(q_world_camera, float))
    return v @ R  # row vectors: (R^T v)^T = v^T R


def rmse_stats(e_cam_m: np.ndarray) -> dict:
    """RMSE statistics (cm) of camera-frame errors ``(N, 3)`` (m); rows with NaN are skipped.

    Returns
    -------
    dict
        ``n``, ``X``, ``Y``, ``Z`` (RMSE per paper axis), ``norm`` = sqrt(X^2+Y^2+Z^2) (the RMS
        of the 3D error length), ``xz`` = sqrt(X^2+Z^2) (2D, image plane), and the mean
        errors ``mean_X``, ``mean_Y``, ``mean_Z``, all in cm; NaN when ``n == 0``.
    """
    e = np.asarray(e_cam_m, float).reshape(-1, 3)
    ok = np.all(np.isfinite(e), axis=1)
    e = e[ok] * 100.0
    n = int(ok.sum())
    out: dict = {"n": n}
    if n == 0:
        for k in ("X", "Y", "Z", "norm", "xz", "mean_X", "mean_Y", "mean_Z"):
            out[k] = float("nan")
        return out
    ms = np.mean(e ** 2, axis=0)
    mean = np.mean(e, axis=0)
    for name, j in PAPER_AXES.items():
        out[name] = float(np.sqrt(ms[j]))
        out[f"mean_{name}"] = float(mean[j])
    out["norm"] = float(np.sqrt(ms.sum()))
    out["xz"] = float(np.sqrt(ms[PAPER_AXES["X"]] + ms[PAPER_AXES["Z"]]))
    return out


def rmse_deg(est: np.ndarray, ref: np.ndarray) -> tuple[float, int]:
    """RMSE (same unit) of ``est - ref`` over the samples where both are finite; ``(rmse, n)``."""
    d = np.asarray(est, float) - np.asarray(ref, float)
    ok = np.isfinite(d)
    n = int(ok.sum())
    return (float(np.sqrt(np.mean(d[ok] ** 2))) if n else float("nan")), n


def relative_change(new: float, old: float) -> float:
    """``(new - old) / old`` (a fraction; -0.3 = 30 % smaller); NaN when undefined."""
    if not (np.isfinite(new) and np.isfinite(old)) or old == 0:
        return float("nan")
    return float((new - old) / old)


def moving_start_s(t_ref: np.ndarray, p_ref_m: np.ndarray, speed_m_s: float = 0.15,
                   window_s: float = 0.1) -> float:
    """First time any reference joint moves faster than ``speed_m_s`` (a static start ends).

    Speeds are finite differences averaged over a centred ``window_s`` (so the start is
    found up to ``window_s / 2`` early). Returns ``t_ref[0]`` when the
    trial moves from the start and NaN when it never moves.
    """
    t = np.asarray(t_ref, float)
    p = np.asarray(p_ref_m, float)
    if len(t) < 3:
        return float("nan")
    v = np.linalg.norm(np.diff(p, axis=0), axis=-1) / np.diff(t)[:, None]  # (M-1, J)
    v = np.nanmax(np.where(np.isfinite(v), v, -np.inf), axis=1)
    dt = float(np.median(np.diff(t)))
    k = max(1, int(round(window_s / dt)))
    vs = np.convolve(np.where(np.isfinite(v), v, 0.0), np.ones(k) / k, mode="same")
    idx = np.flatnonzero(vs > speed_m_s)
    if idx.size == 0:
        return float("nan")
    return float(t[idx[0]])
