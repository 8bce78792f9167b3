"""OpenSim-ready outputs of a run: the lab frame's forward direction and every file per mode.

Where "forward" comes from
--------------------------
OpenSim's lab frame (x forward, y up, z right; :class:`legtrack.io.opensim.LabFrame`)
needs the subject's forward direction in our NED world, whose heading is arbitrary.
One direction is chosen per run, so that every mode's files share one frame:

1. ``heading_deg`` of ``[opensim]`` in ``session.toml`` when given (degrees from north
   towards east);
2. otherwise the subject's anterior direction measured by the run: the medio-lateral
   axis of the thigh (segment ``z``, towards the subject's left), averaged over the
   trial and made horizontal, turned into forward as ``down x left`` (the forward
   direction of our hip flexion angle). It comes from the thigh orientations of the
   ``fusion`` mode, else the ``imu`` mode; without either (camera only) from the
   medio-lateral axis fitted to the camera's joint centres
   (:func:`legtrack.kinematics.angles.mediolateral_axis_from_joints`);
3. north, with a warning, when none of these is defined (no thigh orientation, and camera
   joint centres of a leg that neither bends nor swings: their plane is undefined).

For walking or running (in place or over ground) the direction in 2 is the direction of
progression; the sagittal plane of the leg is the lab's x-y plane.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.c3d import write_c3d
from ..io.model import Reference
from ..io.opensim import (LabFrame, OpenSimParams, coordinate_names, coordinates_deg, imu_names, write_mot,
                          write_quaternion_sto)
from ..io.trc import write_trc
from ..rotations import quat_to_matrix
from .angles import mediolateral_axis_from_joints
from .resample import interp_gapped, uniform_times

DOWN_WORLD = np.array([0.0, 0.0, 1.0])
#: Order in which the modes' data are asked for the forward direction.
SOURCE_ORDER = ("fusion", "imu", "camera")


def forward_from_left(left_world: np.ndarray) -> np.ndarray | None:
    """Horizontal forward ``down x left`` from a medio-lateral axis (towards the left); None if vertical."""
    v = np.asarray(left_world, float).copy()
    v[2] = 0.0
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 0.2:
        return None
    f = np.cross(DOWN_WORLD, v / n)
    return f / np.linalg.norm(f)


def mean_left_axis(q_world_thigh: np.ndarray) -> np.ndarray:
    """Mean thigh medio-lateral axis (segment ``z``, world) over the rows without NaN; NaN if none."""
    q = np.asarray(q_world_thigh, float)
    ok = np.all(np.isfinite(q), axis=-1)
    if not ok.any():
        return np.full(3, np.nan)
    z = quat_to_matrix(q[ok])[..., :, 2]
    return z.mean(axis=0)


#: The thigh and shank directions must spread by at least this much (ratio of the second to
#: the first singular value, about the RMS angle in rad) for their plane to define an axis.
MIN_PLANE_SPREAD = 0.05


def sagittal_plane_defined(p_world_joints_m: np.ndarray) -> bool:
    """Whether the thigh and shank directions span a plane (a leg that bends or swings), so
    that :func:`mediolateral_axis_from_joints` is a measured axis and not noise."""
    p = np.asarray(p_world_joints_m, float)
    ok = np.all(np.isfinite(p.reshape(len(p), -1)), axis=1)
    if ok.sum() < 3:
        return False
    d = np.vstack([p[ok, 1] - p[ok, 0], p[ok, 2] - p[ok, 1]])
    n = np.linalg.norm(d, axis=1)
    d = d[n > 1e-9] / n[n > 1e-9, None]
    if len(d) < 3:
        return False
    sv = np.linalg.svd(d, compute_uv=False)
    return bool(sv[1] >= MIN_PLANE_SPREAD * sv[0])


def lab_frame_for_run(data: dict, params: OpenSimParams = OpenSimParams()) -> tuple[LabFrame, list]:
    """The run's lab frame (rules in the module docstring) and the warnings it gave.

    Parameters
    ----------
    data : dict
        mode -> dict with ``"p_world_joints_m"`` (N, 3, 3) and, for imu and fusion,
        ``"q_world_thigh"`` (N, 4).
    params : OpenSimParams
    """
    if params.heading_deg is not None:
        return LabFrame.from_heading_deg(params.heading_deg, "session.toml opensim.heading_deg"), []
    for mode in SOURCE_ORDER:
        d = data.get(mode)
        if not d:
            continue
        if d.get("q_world_thigh") is not None:
            f = forward_from_left(mean_left_axis(d["q_world_thigh"]))
            if f is not None:
                return LabFrame(f, f"the {mode} mode's mean thigh medio-lateral axis"), []
        elif sagittal_plane_defined(d["p_world_joints_m"]):
            f = forward_from_left(mediolateral_axis_from_joints(d["p_world_joints_m"]))
            if f is not None:
                return LabFrame(f, f"the medio-lateral axis fitted to the {mode} mode's joint centres"), []
    return LabFrame(np.array([1.0, 0.0, 0.0]), "north: no forward direction found"), [
        "OpenSim files: the subject's forward direction could not be found (no thigh orientation, and the joint "
        "centres do not span a plane): x forward is north; set opensim.heading_deg in session.toml"]


def resample_no_gaps(time_s: np.ndarray, x: np.ndarray, t_new: np.ndarray, rate_hz: float) -> np.ndarray:
    """:func:`interp_gapped` of ``x`` (N, ...) at ``t_new``, and NaN where the two samples
    around a new time are more than 1.5 periods apart (a gap in the recording is not bridged)."""
    t = np.asarray(time_s, float)
    out = interp_gapped(t, x, t_new)
    i = np.clip(np.searchsorted(t, t_new, side="right"), 1, len(t) - 1)
    exact = np.isin(t_new, t)
    gap = (t[i] - t[i - 1]) > 1.5 / rate_hz
    out[gap & ~exact] = np.nan
    return out


def write_opensim_outputs(out_dir, data: dict, side: str, params: OpenSimParams = OpenSimParams()) -> dict:
    """Write every mode's OpenSim-ready files into ``out_dir``; returns what ``run.json`` records.

    Per mode: ``joints_<mode>.trc`` (lab frame, ``params.trc_units``, the samples of
    ``joints_<mode>.csv``), ``joints_<mode>.c3d`` (lab frame, ``params.c3d_units``; C3D
    stores a rate, so the joints are interpolated at whole multiples of the median sample
    period, never across a missing sample or a gap in the recording), ``angles_<mode>.mot``, and for imu and fusion
    ``orientations_<mode>.sto``.

    Parameters
    ----------
    out_dir : path
    data : dict
        mode -> ``{"time_s": (N,), "p_world_joints_m": (N, 3, 3), "angles_deg": (N, 2)}``
        plus ``"q_world_thigh"``, ``"q_world_shank"`` (N, 4) for imu and fusion.
    side : {"right", "left"}
    params : OpenSimParams

    Returns
    -------
    dict
        ``{"frame": LabFrame.to_dict(), "model": ..., "trc_units": ..., "c3d_units": ...,
        "coordinates": [...], "imus": [...], "warnings": [...]}``.
    """
    out = Path(out_dir)
    frame, warnings = lab_frame_for_run(data, params)
    line = frame.describe()
    femur, tibia = imu_names(side)
    for mode, d in data.items():
        t = np.asarray(d["time_s"], float)
        p_lab = frame.points(d["p_world_joints_m"])
        write_trc(out / f"joints_{mode}.trc", t, p_lab, ("hip", "knee", "ankle"), units=params.trc_units,
                  missing="NaN", comment="# " + line)
        write_mot(out / f"angles_{mode}.mot", t, coordinates_deg(d["angles_deg"], side, params.model),
                  comments=[f"# legtrack {mode} mode: knee_angle signs of the OpenSim model {params.model}",
                            "# " + line])
        if d.get("q_world_thigh") is not None:
            write_quaternion_sto(out / f"orientations_{mode}.sto", t,
                                 {femur: frame.body_quaternions(d["q_world_thigh"]),
                                  tibia: frame.body_quaternions(d["q_world_shank"])},
                                 comments=["# legtrack " + mode + " mode: virtual IMUs aligned with the OpenSim "
                                           "body axes (x anterior, y proximal, z right), in OpenSim's ground frame",
                                           "# " + line])
        try:
            t_c3d, rate = uniform_times(t)
            write_c3d(out / f"joints_{mode}.c3d", Reference(t_c3d, resample_no_gaps(t, p_lab, t_c3d, rate)),
                      units=params.c3d_units,
                      parameters={("MANUFACTURER", "COMPANY"): "legtrack",
                                  ("LEGTRACK", "FRAME"): line[:255],
                                  ("LEGTRACK", "R_LAB_WORLD"): [float(x) for x in frame.R_lab_world.ravel()],
                                  ("LEGTRACK", "TIMES"): f"joints_{mode}.csv interpolated linearly at whole "
                                                         f"multiples of 1 / {rate:.6g} s (no interpolation "
                                                         f"across a missing sample)"})
        except ValueError as e:
            warnings.append(f"joints_{mode}.c3d not written: {e}")
    return {"frame": frame.to_dict(), "model": params.model, "trc_units": params.trc_units,
            "c3d_units": params.c3d_units, "coordinates": list(coordinate_names(side)),
            "imus": [femur, tibia], "warnings": warnings}
