"""Measurement 1 while the camera is lost: the split filter's orientation, re-referenced.

With the camera, measurement 1 is the paper's gradient-descent step (eq. 9), gated by
eq. 14, and the camera holds the segments' tilt and heading. Without it for seconds the
gradient-descent step is all that holds them, and it is a weak, biased anchor: its gate
(``| |a| - g | <= 0.2 m/s^2``) is open on 2-3 % of the samples while running and on those it
follows the specific force, which is not gravity then; the magnetometer's heading is the
floor-bent field's. Through 10 s of running in place (simulated ``lab``) the thigh and
the shank tilt away together by 7-9 deg (docs/model.md, "Without the camera").

The split filter (:mod:`legtrack.imu.split`, VQF's structure) low-passes the specific force
in an almost inertial frame, where running's accelerations average out and gravity does
not, and rejects a disturbed field: its orientation does not drift, but it carries a steady
offset of its own (the low-pass keeps the mean centripetal part of a swinging shank's
specific force, 2-4 deg of tilt while running; the floor field bends its heading by 1-2 deg).
While the camera was there the fused orientation was right: the offset between the two
over the last ``camera_lost_window_s`` with the camera is measured and carried into the loss

    q_target(t) = exp(r(t)) q_split(t),  r(t) = mean_window log(q_fused q_split^*) e^{-(t - t_loss)/tau}

(world-frame rotation vector ``r``, ``tau = camera_lost_offset_tau_s``), and the loss's
IMU samples reach the gradient-descent step as the specific force and field a resting
sensor at ``q_target`` would read (:func:`legtrack.fusion.screening.directions_of`): the
step then pulls the filter towards ``q_target`` (``|a| = g``: eq. 14's gate open), with the
paper's step size, rate gate and ``R_q``. The gyroscope, the knee constraint and the filter
are unchanged; the camera's return ends it.

The loss begins ``camera_lost_s`` after the last camera frame with a segment vector (when the
filter can know it: causal) and ends at the next such frame (or the recording's end).
"""
from __future__ import annotations

import numpy as np

from ..rotations import quat_conj, quat_exp, quat_log, quat_mul
from .chain import interp_quats
from .layout import EV_CAMERA, IQ, NS
from .screening import directions_of, split_of

__all__ = ["split_references", "camera_losses", "loss_offsets", "carry_orientation"]


def split_references(recs, field_world_uT) -> list:
    """Per screened recording (``time_s``, ``gyr_rad_s``, ``acc_m_s2``, ``mag_uT``) its
    split-filter ``q_world_sensor (N, 4)``, the session's earth field as heading and
    disturbance reference (as :func:`legtrack.fusion.screening.measurement1_inputs`)."""
    return [split_of(r, field_world_uT).q_world_sensor for r in recs]


def camera_losses(ev_t, ev_type, ev_idx, cam_kind, lost_s: float) -> list:
    """The losses of the camera in a scheduled event list.

    Parameters
    ----------
    ev_t, ev_type, ev_idx : ndarray (E,)
        The events' times (s), types (``layout.EV_*``) and indices into their inputs.
    cam_kind : ndarray (F,) int
        Per camera frame, which vectors it has (0: none).
    lost_s : float
        The camera is lost this long (s) after its last frame with a vector.

    Returns
    -------
    list of ``(event, t_last_s, t_start_s, t_end_s)``: ``event`` the first event at or after
    ``t_start_s = t_last_s + lost_s`` (the driver stops before it), ``t_last_s`` the last
    frame with a vector before the loss, ``t_end_s`` the next one (``inf``: none). Before the
    first frame with a vector there is nothing to carry: no loss.
    """
    ev_t = np.asarray(ev_t, float)
    ev_type = np.asarray(ev_type)
    kind = np.asarray(cam_kind)
    ce = np.flatnonzero(ev_type == EV_CAMERA)
    ce = ce[kind[np.asarray(ev_idx)[ce]] != 0]
    if ce.shape[0] == 0:
        return []
    t_frames = ev_t[ce]
    ends = np.append(t_frames[1:], np.inf)
    out = []
    for t_last, t_end in zip(t_frames, ends):
        t_start = t_last + lost_s
        if t_end - t_last < lost_s or t_start > ev_t[-1]:
            continue
        e = int(np.searchsorted(ev_t, t_start, side="left"))
        if e < ev_t.shape[0]:
            out.append((e, float(t_last), float(t_start), float(t_end)))
    return out


def loss_offsets(row_t_s, x_rows, t_last_s: float, window_s: float, imu_t, q_split, nseg: int,
                 min_rows: int = 10):
    """Per segment, the world-frame rotation vector from the split filter's orientation to the
    fused one, averaged over the rows in ``[t_last_s - window_s, t_last_s]`` (rad, ``(nseg, 3)``;
    a row of NaN where fewer than ``min_rows`` fused rows are there).

    ``row_t_s (R,)`` output row times (s, NaN: not yet run), ``x_rows (R, n)`` the filter states
    at them; ``imu_t`` per segment its sample times (s), ``q_split`` per segment its split-filter
    ``q_world_sensor (N_s, 4)`` at those times."""
    row_t_s = np.asarray(row_t_s, float)
    w = np.isfinite(row_t_s) & (row_t_s >= t_last_s - window_s) & (row_t_s <= t_last_s)
    off = np.full((nseg, 3), np.nan)
    for s in range(nseg):
        q = x_rows[w, s * NS + IQ:s * NS + IQ + 4]
        ok = np.all(np.isfinite(q), axis=1)
        if np.count_nonzero(ok) < min_rows:
            continue
        q = q[ok] / np.linalg.norm(q[ok], axis=1, keepdims=True)
        t = row_t_s[w][ok]
        # the split orientation at the row times (a segment's samples need not be on the rows' grid)
        q_ref = interp_quats(imu_t[s], q_split[s], t, backend="numpy")
        r = quat_log(quat_mul(q, quat_conj(q_ref)))
        off[s] = r.mean(axis=0)
    return off


def carry_orientation(acc, mag, imu_t, nsamp, q_split, offsets, t_start_s: float, t_end_s: float,
                      tau_s: float, field_world_uT, gravity_m_s2: float, every: int = 1,
                      offsets_end=None) -> int:
    """Replace, in place, the accelerometer and magnetometer rows of the samples in
    ``[t_start_s, t_end_s)`` by the directions of ``exp(r(t)) q_split`` (module docstring).

    ``acc, mag (nseg, nmax, 3)`` the kernel's inputs, ``imu_t (nseg, nmax)`` its sample times,
    ``nsamp (nseg,)``, ``q_split`` per segment ``(N_s, 4)``, ``offsets (nseg, 3)`` rad (a NaN row:
    that segment is left as it is), ``tau_s`` the offset's decay (``inf``: held), ``every``:
    only every this-many-th sample of the loss gets the target, the others a non-finite
    accelerometer (the gyro part of measurement 1 alone: the pull weighted ``1 / every``).
    ``offsets_end (nseg, 3)`` rad, optional: the offset measured after the camera's return (a
    second pass); a segment with a finite row moves linearly from ``offsets`` at ``t_start_s``
    to it at a finite ``t_end_s`` (``tau_s`` is then not used).
    Samples without a finite accelerometer stay without a quaternion update. Returns the number
    of samples given the target."""
    n = 0
    for s in range(acc.shape[0]):
        if not np.all(np.isfinite(offsets[s])):
            continue
        t = imu_t[s, :nsamp[s]]
        k = np.flatnonzero((t >= t_start_s) & (t < t_end_s) & np.all(np.isfinite(acc[s, :nsamp[s]]), axis=1))
        if k.shape[0] == 0:
            continue
        if every > 1:
            acc[s, k[np.arange(k.shape[0]) % every != 0]] = np.nan
            k = k[::every]
        if offsets_end is not None and np.all(np.isfinite(offsets_end[s])) and np.isfinite(t_end_s):
            f = np.clip((t[k] - t_start_s) / max(t_end_s - t_start_s, 1e-9), 0.0, 1.0)
            r = offsets[s][None, :] + f[:, None] * (np.asarray(offsets_end[s], float) - offsets[s])[None, :]
        else:
            decay = np.exp(-(t[k] - t_start_s) / tau_s) if np.isfinite(tau_s) else np.ones(k.shape[0])
            r = offsets[s][None, :] * decay[:, None]
        q = quat_mul(quat_exp(r), q_split[s][k])
        a, m = directions_of(q, field_world_uT, gravity_m_s2)
        acc[s, k], mag[s, k] = a, m
        n += k.shape[0]
    return n
