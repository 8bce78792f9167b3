"""Single-IMU orientation: the split filter, gyro integration, the paper's gradient descent, Madgwick's filter.

All orientations are ``q_world_sensor`` (Hamilton, scalar first, NED world) unless a
function says otherwise. :func:`legtrack.orientation.estimate_orientation` (above this
package and the fusion package) dispatches to the split filter (:mod:`.split`, the default),
the EKF, GD or Madgwick (these after the causal gyro-bias (:mod:`.rest`) and
magnetic-disturbance (:mod:`.magnetic`) steps).
"""
from .gyro import integrate_gyro
from .gradient_descent import (GradientDescent, GradientDescentParams, gd_step,
                               gradient_descent_orientation, initial_orientation)
from .madgwick import Madgwick, MadgwickParams, madgwick_orientation
from .magnetic import DEFAULT_FIELD_NED_UT, MagGateParams, estimate_field_ned, gate_magnetometer, magnetic_disturbance
from .metrics import Q_ENU_NED, ned_to_enu, orientation_errors_rad, orientation_rmse_deg
from .rest import RestParams, rest_gyro_bias
from .split import SplitParams, SplitResult, split_orientation

__all__ = ["integrate_gyro", "GradientDescent", "GradientDescentParams", "gd_step",
           "gradient_descent_orientation", "initial_orientation", "Madgwick", "MadgwickParams",
           "madgwick_orientation", "MagGateParams", "gate_magnetometer", "magnetic_disturbance",
           "Q_ENU_NED", "ned_to_enu", "orientation_errors_rad", "orientation_rmse_deg",
           "DEFAULT_FIELD_NED_UT", "estimate_field_ned",
           "RestParams", "rest_gyro_bias", "SplitParams", "SplitResult", "split_orientation"]
