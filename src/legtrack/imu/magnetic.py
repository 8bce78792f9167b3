"""Magnetic disturbance gate: drop magnetometer samples that cannot be the earth field.

A sample is *disturbed* when its norm differs from the reference field's norm by more than
``norm_tol`` (relative), or, while the accelerometer reads about ``g`` (so that it shows the
vertical), when its dip angle (the angle below the plane perpendicular to the measured
"up") differs from the reference dip by more than ``dip_tol_deg``. Both tests need only the
sample itself (no orientation estimate), so the gate is causal. Disturbed samples become
NaN, which every orientation method treats as "no magnetometer" (the heading is then carried
by the gyroscope). The reference is the earth field ``field_world_uT`` (NED) given to the
method: for a bare IMU file, the field estimated from its resting start
(:func:`estimate_field_ned`), which also absorbs the sensor's
magnetometer scale.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2

__all__ = ["MagGateParams", "magnetic_disturbance", "gate_magnetometer", "estimate_field_ned", "DEFAULT_FIELD_NED_UT"]

#: The session format's example earth field (NED, uT; dip 65.6 deg): used when nothing better is known.
DEFAULT_FIELD_NED_UT = EARTH_FIELD_NED_UT


@dataclass(frozen=True)
class MagGateParams:
    """Thresholds of the magnetic disturbance gate.

    Attributes
    ----------
    norm_tol : float
        Maximum relative deviation ``| |m| / |field| - 1 |``. Default 0.05 (5 %): the best of
        0.03-0.15 on BROAD's tuning half (docs/orientation.md). ``inf`` disables the test.
    dip_tol_deg : float
        Maximum deviation of the dip angle from the reference dip, deg, tested only when
        ``| |acc| - g | < acc_tol_m_s2``. Default ``inf`` (off; it did not help on BROAD).
    acc_tol_m_s2 : float
        Accelerometer tolerance for the dip test, m/s^2. Default 1.0.
    """

    norm_tol: float = 0.05
    dip_tol_deg: float = float("inf")
    acc_tol_m_s2: float = 1.0

    def __post_init__(self):
        for name in ("norm_tol", "dip_tol_deg", "acc_tol_m_s2"):
            v = getattr(self, name)
            if np.isnan(v) or v <= 0:
                raise ValueError(f"MagGateParams.{name} must be > 0 (inf = off), got {v}")


def magnetic_disturbance(acc_m_s2, mag_uT, field_world_uT, gravity_m_s2: float = GRAVITY_M_S2,
                         params: MagGateParams | None = None) -> np.ndarray:
    """Which magnetometer samples are disturbed (see the module notes).

    Parameters
    ----------
    acc_m_s2, mag_uT : array_like, shape (N, 3)
        Sensor-frame accelerometer (m/s^2) and magnetometer (same unit as the field).
    field_world_uT : array_like, shape (3,)
        Reference earth field, NED.
    gravity_m_s2 : float
    params : MagGateParams, optional

    Returns
    -------
    disturbed : ndarray of bool, shape (N,)
        ``False`` for non-finite samples too (they are missing, not disturbed).
    """
    p = params or MagGateParams()
    a = np.asarray(acc_m_s2, float)
    m = np.asarray(mag_uT, float)
    f = np.asarray(field_world_uT, float).reshape(3)
    fn = float(np.linalg.norm(f))
    if not np.isfinite(fn) or fn == 0:
        raise ValueError("magnetic_disturbance needs a finite, non-zero reference field")
    mn = np.linalg.norm(m, axis=-1)
    ok = np.isfinite(mn)
    bad = np.zeros(mn.shape, bool)
    if np.isfinite(p.norm_tol):
        bad |= ok & (np.abs(mn / fn - 1.0) > p.norm_tol)
    if np.isfinite(p.dip_tol_deg):
        an = np.linalg.norm(a, axis=-1)
        use = ok & np.isfinite(an) & (np.abs(an - gravity_m_s2) < p.acc_tol_m_s2) & (mn > 0)
        dip_ref = np.degrees(np.arctan2(f[2], np.hypot(f[0], f[1])))
        with np.errstate(invalid="ignore", divide="ignore"):
            s = -np.sum(m * a, axis=-1) / (mn * an)   # acc reads "up": field below the horizon -> s > 0
        dip = np.degrees(np.arcsin(np.clip(s, -1.0, 1.0)))
        bad |= use & (np.abs(dip - dip_ref) > p.dip_tol_deg)
    return bad


def gate_magnetometer(acc_m_s2, mag_uT, field_world_uT, gravity_m_s2: float = GRAVITY_M_S2,
                      params: MagGateParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(mag with disturbed samples set to NaN, disturbed)``."""
    m = np.array(mag_uT, dtype=float, copy=True)
    bad = magnetic_disturbance(acc_m_s2, m, field_world_uT, gravity_m_s2, params)
    m[bad] = np.nan
    return m, bad


def estimate_field_ned(acc_m_s2, mag_uT) -> np.ndarray:
    """Earth field in NED (magnetic north) from static samples: ``[H, 0, Z]`` (uT).

    With magnetic north as the world ``x`` axis only the dip angle is unknown; it is the
    angle between the measured field and the horizontal plane that gravity defines:
    ``Z = -m . u`` (``u`` = accelerometer direction, "up"), ``H = |m - (m . u) u|``.

    Parameters
    ----------
    acc_m_s2, mag_uT : array_like, shape (M, 3) or (3,)
        Samples of a sensor at rest (averaged; non-finite rows dropped).

    Returns
    -------
    field_ned_uT : ndarray, shape (3,)
        :data:`DEFAULT_FIELD_NED_UT` when there is no finite magnetometer sample.

    Raises
    ------
    ValueError
        No finite non-zero accelerometer sample.
    """
    a = np.atleast_2d(np.asarray(acc_m_s2, float))
    m = np.atleast_2d(np.asarray(mag_uT, float))
    a = a[np.all(np.isfinite(a), axis=1)]
    if a.shape[0] == 0 or np.linalg.norm(a.mean(axis=0)) == 0:
        raise ValueError("estimate_field_ned needs a finite, non-zero accelerometer sample")
    u = a.mean(axis=0)
    u = u / np.linalg.norm(u)
    m = m[np.all(np.isfinite(m), axis=1)]
    if m.shape[0] == 0 or np.linalg.norm(m.mean(axis=0)) == 0:
        return DEFAULT_FIELD_NED_UT.copy()
    mm = m.mean(axis=0)
    z = -float(np.dot(mm, u))
    h = float(np.linalg.norm(mm - np.dot(mm, u) * u))
    return np.array([h, 0.0, z])
