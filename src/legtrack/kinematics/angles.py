"""Hip and knee flexion angles (degrees) from segment orientations or joint centres.

Conventions (see ``docs/evaluation.md``)
----------------------------------------
Segment frames follow the session spec: ``x`` along the long axis from the distal to the
proximal joint, ``y`` anterior, ``z = x cross y`` (towards the subject's left, for either
leg). The world is NED (``z`` down).

Hip flexion (no pelvis sensor)
    The angle of the thigh against the **world vertical**, measured in the sagittal plane:
    the vertical plane perpendicular to the thigh's medio-lateral axis ``z_thigh``. It is the
    signed angle from "straight down" to the hip->knee direction (``-x_thigh``), positive
    when the knee moves anterior (flexion), negative behind the vertical (extension).
    Without a pelvis sensor this is the thigh's inclination, not the anatomical
    pelvis-thigh angle: a pelvic tilt shows up in it.

Knee flexion
    The angle of the shank relative to the thigh about the thigh's medio-lateral axis:
    the signed angle, in the thigh's x-y (sagittal) plane, from the thigh's distal
    direction ``-x_thigh`` to the knee->ankle direction ``-x_shank``; positive when the
    ankle moves posterior (the knee flexes), negative in hyperextension. 0 with a straight leg.

From joint centres alone (camera, reference) the medio-lateral axis is not measured. It
is then taken once per trial as the normal of the plane that best contains all thigh and
shank directions (an SVD fit; leg motion is mostly sagittal), signed so that the knee
flexes (the sum of ``(knee - hip) x (ankle - knee)`` projected on it is positive). With
these axes both routes give the same numbers for a leg that moves in a plane.
"""
from __future__ import annotations

import numpy as np

from ..io.csvio import read_numeric_csv, write_numeric_csv
from ..rotations import quat_to_matrix

#: Unit "down" in the world (NED) frame.
WORLD_DOWN = np.array([0.0, 0.0, 1.0])

ANGLE_NAMES = ("hip_flexion_deg", "knee_flexion_deg")


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def _signed_angle_deg(a: np.ndarray, b: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed angle (deg) from ``a`` to ``b`` about ``axis`` (right hand), after projecting
    both on the plane perpendicular to ``axis``. Shapes ``(N, 3)``; returns ``(N,)``."""
    axis = _unit(axis)
    a = a - np.sum(a * axis, -1, keepdims=True) * axis
    b = b - np.sum(b * axis, -1, keepdims=True) * axis
    s = np.sum(np.cross(a, b) * axis, -1)
    c = np.sum(a * b, -1)
    return np.degrees(np.arctan2(s, c))


def hip_flexion_deg(d_world_thigh_distal: np.ndarray, z_world_thigh: np.ndarray) -> np.ndarray:
    """Hip flexion (deg) from the hip->knee direction and the thigh medio-lateral axis (both world, ``(N, 3)``).

    The sagittal plane is the vertical plane perpendicular to the horizontal part of
    ``z_world_thigh``; the angle goes from world down to the hip->knee direction, positive
    anterior. Anterior is ``down x z_h``, i.e. "down" turned by +90 deg about ``-z_h``, so the
    signed angle is taken about ``-z_h``.
    """
    z_h = np.asarray(z_world_thigh, float).copy()
    z_h[..., 2] = 0.0  # horizontal medio-lateral axis: the sagittal plane is vertical
    down = np.broadcast_to(WORLD_DOWN, z_h.shape)
    # about axis -z_h, rotating `down` by +90 deg gives (-z_h) x down = down x z_h = anterior.
    return _signed_angle_deg(down, np.asarray(d_world_thigh_distal, float), -z_h)


def knee_flexion_deg(d_world_thigh_distal: np.ndarray, d_world_shank_distal: np.ndarray,
                     z_world_thigh: np.ndarray) -> np.ndarray:
    """Knee flexion (deg): from the thigh's distal direction to the shank's, about the thigh's ``z``.

    In the thigh frame, thigh distal = ``-x``; a 90 deg flexed shank points to ``-y``
    (posterior); ``(-x) x (-y) = +z``, so flexion is positive about ``+z_thigh``.
    """
    return _signed_angle_deg(np.asarray(d_world_thigh_distal, float), np.asarray(d_world_shank_distal, float),
                             np.asarray(z_world_thigh, float))


def angles_from_orientations(q_world_thigh: np.ndarray, q_world_shank: np.ndarray) -> np.ndarray:
    """Hip and knee flexion (deg) from segment orientations.

    Parameters
    ----------
    q_world_thigh, q_world_shank : ndarray (N, 4)
        Segment -> world (NED) unit quaternions ``[w, x, y, z]``; NaN rows give NaN angles.

    Returns
    -------
    ndarray (N, 2)
        ``[hip_flexion_deg, knee_flexion_deg]``.
    """
    Rt = quat_to_matrix(np.asarray(q_world_thigh, float))
    Rs = quat_to_matrix(np.asarray(q_world_shank, float))
    d_thigh = -Rt[..., :, 0]
    d_shank = -Rs[..., :, 0]
    z_thigh = Rt[..., :, 2]
    return np.column_stack([hip_flexion_deg(d_thigh, z_thigh), knee_flexion_deg(d_thigh, d_shank, z_thigh)])


def mediolateral_axis_from_joints(p_world_joints_m: np.ndarray) -> np.ndarray:
    """The trial's medio-lateral axis (world, unit, towards the subject's left) from joint centres.

    The normal of the plane that best contains every thigh (hip->knee) and shank
    (knee->ankle) direction, signed so that the knee flexes positive.

    Parameters
    ----------
    p_world_joints_m : ndarray (N, 3, 3)
        Hip, knee, ankle centres (m); rows with NaN are ignored.

    Returns
    -------
    ndarray (3,)
        NaN when fewer than 3 complete rows exist.
    """
    p = np.asarray(p_world_joints_m, float)
    ok = np.all(np.isfinite(p.reshape(len(p), -1)), axis=1)
    if ok.sum() < 3:
        return np.full(3, np.nan)
    u = _unit(p[ok, 1] - p[ok, 0])
    v = _unit(p[ok, 2] - p[ok, 1])
    d = np.vstack([u, v])
    # normal of the best plane through the origin: least singular vector of the directions
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    n = vt[-1]
    if np.sum(np.cross(u, v) @ n) < 0:
        n = -n
    return n / np.linalg.norm(n)


def angles_from_joints(p_world_joints_m: np.ndarray, z_world_ml: np.ndarray | None = None) -> np.ndarray:
    """Hip and knee flexion (deg) from joint centres.

    Parameters
    ----------
    p_world_joints_m : ndarray (N, 3, 3)
        Hip, knee, ankle centres in the world frame (m).
    z_world_ml : ndarray (3,) or (N, 3), optional
        Medio-lateral axis (towards the left). Default: :func:`mediolateral_axis_from_joints`
        of these joints (one axis for the whole trial).

    Returns
    -------
    ndarray (N, 2)
        ``[hip_flexion_deg, knee_flexion_deg]``; NaN where a joint is missing.
    """
    p = np.asarray(p_world_joints_m, float)
    if z_world_ml is None:
        z_world_ml = mediolateral_axis_from_joints(p)
    z = np.broadcast_to(np.asarray(z_world_ml, float), (len(p), 3))
    d_thigh = _unit(p[:, 1] - p[:, 0])
    d_shank = _unit(p[:, 2] - p[:, 1])
    return np.column_stack([hip_flexion_deg(d_thigh, z), knee_flexion_deg(d_thigh, d_shank, z)])


ANGLES_COLUMNS = ("time_s",) + ANGLE_NAMES


def write_angles_csv(path, time_s: np.ndarray, angles_deg: np.ndarray) -> None:
    """Write ``angles_<mode>.csv``: ``time_s,hip_flexion_deg,knee_flexion_deg`` (atomic; NaN as ``nan``)."""
    a = np.asarray(angles_deg, float)
    if a.shape != (len(time_s), 2):
        raise ValueError(f"angles must be (N, 2), got {a.shape}")
    write_numeric_csv(path, ANGLES_COLUMNS, np.column_stack([time_s, a]))


def read_angles_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Read ``angles_<mode>.csv``; returns ``(time_s (N,), angles_deg (N, 2))``."""
    a = read_numeric_csv(path, ANGLES_COLUMNS, allow_empty=ANGLE_NAMES)
    return a[:, 0].copy(), a[:, 1:].copy()
