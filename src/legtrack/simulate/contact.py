"""True gait events of the simulated instrumented leg: initial contact and toe-off times.

The simulated leg has no floor contact model, so contact is defined from its kinematics,
as motion-capture labs do without force plates (docs/simulator.md, "Gait events"):

- walking (in place and overground): the coordinate method of Zeni et al. (2008):
  initial contact at each maximum of the ankle's position ahead of the hip along the
  heading, toe-off at each minimum (the foot furthest behind the hip);
- running in place (the foot lands under the hip): the foot is in contact while the
  lowest point of the shoe (the outline the video draws, :func:`.render.foot_points`) is
  within ``RUN_CONTACT_M`` of the floor (world z = 0); contacts less than
  ``RUN_MERGE_S`` apart are one stance (the shoe rocks on the floor). Initial contact where
  the shoe comes down into that band, toe-off where it leaves it.

Only events after the amplitude ramp (``static_s + ramp_s``) are listed.
"""
from __future__ import annotations

import numpy as np

from ..rotations import quat_rotate
from .render import foot_points

#: Running: ankle height band above its lowest height that counts as contact (m).
RUN_CONTACT_M = 0.01
#: Running: contacts closer than this (s) are merged into one stance.
RUN_MERGE_S = 0.1
EVENT_RATE_HZ = 1000.0


def true_gait_events(model, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Initial-contact and toe-off times (s, session clock) of the instrumented leg.

    Parameters
    ----------
    model : legtrack.simulate.leg.LegModel
    duration_s : float
        Session length (s).

    Returns
    -------
    ic_s, to_s : ndarray (K,), ndarray (L,)
        Sorted event times (empty for standing).
    """
    if model.scenario == "static":
        return np.zeros(0), np.zeros(0)
    t_full = model.p.static_s + model.p.ramp_s
    t = np.arange(int(np.floor(duration_s * EVENT_RATE_HZ)) + 1) / EVENT_RATE_HZ
    joints = model.positions(t)[0]
    ic, to = [], []
    if model.scenario == "walk":
        fwd = quat_rotate(model.q_world_body, np.array([1.0, 0.0, 0.0]))
        x = (joints[:, 2] - joints[:, 0]) @ fwd
        ic, to = _maxima(x), _maxima(-x)
    else:
        _, q, _, _, ang, _, _ = model.positions(t)
        low = -foot_points(joints[:, 2], q["shank"], ang["ankle_angle"][0])[..., 2].max(axis=1)
        contact = np.concatenate([[False], low < RUN_CONTACT_M, [False]])
        edge = np.diff(contact.astype(np.int8))
        ic, to = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1)
        short = np.flatnonzero((ic[1:] - to[:-1]) < RUN_MERGE_S * EVENT_RATE_HZ)
        ic, to = np.delete(ic, short + 1), np.delete(to, short)
        ic, to = ic[ic > 0], to[to < len(t)]
    ic_s, to_s = t[np.asarray(ic, int)], t[np.asarray(to, int)]
    keep = lambda e: e[(e >= t_full) & (e <= t[-1] - 0.05)]  # noqa: E731
    return keep(ic_s), keep(to_s)


def _maxima(x) -> np.ndarray:
    """Indices of the local maxima of ``x`` that stand out by 5 cm (one per stride)."""
    from scipy.signal import find_peaks
    pk, _ = find_peaks(x, prominence=0.05)
    return pk
