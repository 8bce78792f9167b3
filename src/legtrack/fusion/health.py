"""Filter health: the checks after every event and the recovery, in one place.

The policy (docs/model.md, "Faults and filter health"):

* after every prediction and after every event, the cheap checks of
  :func:`legtrack.fusion.model.health_check` (finite state, unit quaternions, a
  non-negative diagonal); every ``health_chol_every`` events also a Cholesky test of ``P``;
* at a segment's first sample after a gap longer than ``imu_gap_reset_s`` the segment is
  re-initialised from that sample (reason ``H_GAP``);
* after each measurement-1 update the NIS per degree of freedom enters a sliding window of
  ``health_nis_window`` samples per segment; a full window whose mean exceeds
  ``health_nis_max`` is a failure (``H_NIS``);
* a failing segment is re-initialised from its latest usable accelerometer (and
  magnetometer) sample (:func:`legtrack.fusion.state.reinitialize_segment`), its NIS window
  restarts, and the recovery is logged as ``(t, segment, reasons)``.

:class:`HealthMonitor` holds the policy's state (the NIS windows, the event count, the
log). The streaming :class:`~legtrack.fusion.HybridEKF` (``health=True``) runs it at every
event, and so does the batch NumPy backend through that class; the numba kernel runs the
same checks (its twin, :func:`legtrack.fusion._kernel._health`) on the monitor's window
arrays and returns to :meth:`HealthMonitor.recover` for the recovery.
"""
from __future__ import annotations

import numpy as np

from . import model as M
from .layout import H_COV_NOT_PD, H_GAP, H_NIS, NC, NM, NS, camera_pose_offset, mount_offset
from .params import FusionParams
from .state import reinitialize_segment

__all__ = ["HealthMonitor", "recover", "recover_segments", "latest_usable_sample"]


class HealthMonitor:
    """The filter-health policy's state for ``nseg`` segments (see the module docstring).

    Attributes
    ----------
    nis_buf : ndarray (nseg, W)
        The measurement-1 NIS per dof of the last ``W = health_nis_window`` samples.
    wcnt, wpos : ndarray (nseg,) int64
        How many entries of each window are filled, and where the next one goes.
    n_events : int
        Events checked so far (the Cholesky test runs after every ``health_chol_every``-th).
    log : list of (t, segment, reasons)
        Every recovery (segment -1: the covariances between the segments were zeroed).
    """

    def __init__(self, params: FusionParams, nseg: int):
        self.params = params
        self.nseg = int(nseg)
        self.window = int(params.health_nis_window)
        self.chol_every = int(params.health_chol_every)
        self.nis_buf = np.zeros((self.nseg, self.window))
        self.wcnt = np.zeros(self.nseg, np.int64)
        self.wpos = np.zeros(self.nseg, np.int64)
        self.n_events = 0
        self.log: list = []

    def gap_reset_due(self, t, t_last) -> bool:
        """Whether a segment's sample at ``t`` (s) after its previous one at ``t_last`` (s,
        None: none yet) comes after a gap longer than ``imu_gap_reset_s``."""
        return t_last is not None and t - t_last > self.params.imu_gap_reset_s

    def record_nis(self, segment: int, nis: float, m: int) -> None:
        """A measurement-1 NIS of ``m`` dof into the segment's window (NaN: not an update)."""
        if not np.isnan(nis):
            s = segment
            self.nis_buf[s, self.wpos[s]] = nis / m
            self.wpos[s] = (self.wpos[s] + 1) % self.window
            self.wcnt[s] = min(self.wcnt[s] + 1, self.window)

    def after_event(self, x, P, segment=None) -> np.ndarray:
        """The checks after an event (``segment``: the IMU segment whose sample it was, or
        None); counts the event. Returns the reason bits per segment (0 = healthy)."""
        self.n_events += 1
        fail = M.health_check(x, P, self.chol_every > 0 and self.n_events % self.chol_every == 0)
        s = segment
        if s is not None and self.wcnt[s] >= self.window and not np.any(fail) and \
                np.sum(self.nis_buf[s]) / self.window > self.params.health_nis_max:
            fail[s] |= H_NIS
        return fail

    def recover(self, x, P, fail, t, sample_for, field_world_uT) -> None:
        """Recover ``x, P`` in place from the failure ``fail`` at time ``t``
        (:func:`recover_segments`); a re-initialised segment's NIS window restarts."""
        n_log = len(self.log)
        recover_segments(x, P, fail, sample_for, self.params, field_world_uT, self.log, t)
        for _, s, _ in self.log[n_log:]:
            if s >= 0:
                self.wcnt[s], self.wpos[s], self.nis_buf[s] = 0, 0, 0.0


def latest_usable_sample(imu_s, nxt_s: int, gap: bool):
    """``(acc, mag)`` of a segment's latest processed sample with a finite accelerometer;
    after a gap (``gap``) the new sample itself counts. ``imu_s = (gyr, acc, mag)`` the
    segment's samples, ``nxt_s`` the index of its next unprocessed sample. Without such a
    sample, the segment's first one with a finite accelerometer (NaN if none)."""
    _, a, m = imu_s
    j = min(int(nxt_s) - (0 if gap else 1), a.shape[0] - 1)
    ok = np.flatnonzero(np.all(np.isfinite(a[:j + 1]), axis=1)) if j >= 0 else np.zeros(0, np.int64)
    if ok.shape[0] == 0:
        ok = np.flatnonzero(np.all(np.isfinite(a), axis=1))[:1]
    acc = a[ok[-1]] if ok.shape[0] else np.full(3, np.nan)
    mag = m[ok[-1]] if ok.shape[0] else np.full(3, np.nan)
    return acc, mag


def recover_segments(x, P, fail, sample_for, params: FusionParams, field_world_uT, log, t) -> None:
    """Filter-health recovery after an event: ``fail`` reason bits per segment;
    ``sample_for(s, gap) -> (acc, mag)`` the sample segment ``s`` is re-initialised from.

    A full-covariance Cholesky failure (``H_COV_NOT_PD``) is narrowed down: segments whose
    own block (with its mounting states, when the state has them) fails are
    re-initialised; if none does, the covariances between the segments' groups (and the
    camera-pose states', when the state has them) are zeroed.
    Every action is appended to ``log`` as ``(t, segment, reasons)`` (segment -1 = cross).
    """
    nseg = fail.shape[0]
    mo = mount_offset(x.shape[0])

    def group(s):        # the state indices a segment owns
        idx = np.arange(NS * s, NS * (s + 1))
        return idx if mo < 0 else np.r_[idx, mo + NM * s:mo + NM * (s + 1)]

    reset = [s for s in range(nseg) if fail[s] & ~H_COV_NOT_PD]
    if any(fail[s] & H_COV_NOT_PD for s in range(nseg)) and not reset:
        for s in range(nseg):
            g = group(s)
            try:
                np.linalg.cholesky(P[np.ix_(g, g)] + 1e-9 * np.eye(g.shape[0]))
            except np.linalg.LinAlgError:
                reset.append(s)
        if not reset:
            co = camera_pose_offset(x.shape[0])
            groups = [group(s) for s in range(nseg)] + ([np.arange(co, co + NC)] if co >= 0 else [])
            for a, ga in enumerate(groups):
                for b, gb in enumerate(groups):
                    if a != b:
                        P[np.ix_(ga, gb)] = 0.0
            log.append((float(t), -1, int(H_COV_NOT_PD)))
            return
    for s in reset:
        acc, mag = sample_for(s, bool(fail[s] & H_GAP))
        reinitialize_segment(x, P, s, params, acc, mag, field_world_uT)
        log.append((float(t), s, int(fail[s])))


def recover(x, P, fail, nxt, imu, params: FusionParams, geometry, log, t) -> None:
    """:func:`recover_segments` from recorded samples: ``imu`` per segment ``(gyr, acc,
    mag)``, ``nxt`` each segment's next sample index (:func:`latest_usable_sample`)."""
    recover_segments(x, P, fail, lambda s, gap: latest_usable_sample(imu[s], nxt[s], gap), params,
                     geometry.field_world_uT, log, t)
