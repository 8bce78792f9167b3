"""Clocks: the camera's and the reference's times against the IMU (session) clock.

:func:`synchronise` returns a :class:`ClockEstimate` (offset, drift, confidence) for a
device, from its declaration in ``session.toml`` (spec, section Clocks) or estimated from
the data (:func:`estimate_clock`: segment rates about the knee axis seen by the gyroscopes
and by the device, cross-correlated over windows). Layer: above ``io``, ``camera`` and
``imu``, below ``fusion``; it imports none of fusion, kinematics, evaluation, report, cli.
"""
from .sync import (ClockEstimate, ClockWarning, SyncParams, device_hinge_rates, estimate_clock, imu_hinge_rates,
                   synchronise, warn_if_low, with_reference_clock)

__all__ = ["ClockEstimate", "ClockWarning", "SyncParams", "device_hinge_rates", "estimate_clock", "imu_hinge_rates",
           "synchronise", "warn_if_low", "with_reference_clock"]
