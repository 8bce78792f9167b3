"""Physical constants and the default world of a session, in SI units (one place for each).

``GRAVITY_M_S2`` is the gravity magnitude every default uses (``World.gravity_m_s2``, the
simulator's world, the filters' and detectors' default arguments); a session states its
own in ``session.toml`` (``world.gravity_m_s2``). ``STANDARD_GRAVITY_M_S2`` is the
conventional standard gravity (CGPM 1901), the factor between the unit g and m/s^2 where
a data set's readings are documented in g.

``EARTH_FIELD_NED_UT`` is the default earth magnetic field in the NED world frame: 20 uT
north, 44 uT down (dip 65.6 deg, central Europe-like; the session format's example). It is
a read-only array: take ``EARTH_FIELD_NED_UT.copy()`` for a value that may be changed.
"""
from __future__ import annotations

import numpy as np

__all__ = ["GRAVITY_M_S2", "STANDARD_GRAVITY_M_S2", "EARTH_FIELD_NED_UT"]

#: Gravity magnitude of the defaults, m/s^2.
GRAVITY_M_S2 = 9.81
#: Standard gravity (the unit g), m/s^2.
STANDARD_GRAVITY_M_S2 = 9.80665
#: Default earth field, NED world frame, uT (read-only).
EARTH_FIELD_NED_UT = np.array([20.0, 0.0, 44.0])
EARTH_FIELD_NED_UT.flags.writeable = False
