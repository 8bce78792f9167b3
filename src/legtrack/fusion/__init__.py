"""The hybrid EKF of the paper's section 5: two IMUs (+ one camera) -> segment orientations.

- :class:`FusionParams` (tuning presets ``default()`` and ``paper()``), :class:`FusionGeometry`;
- :class:`HybridEKF` (streaming, NumPy reference), :class:`OrientationEKF` (one IMU);
- :func:`run_fusion` (a session -> :class:`FusionResult`), :func:`orientation_ekf` (one IMU).

Modules, in the order the data flows: ``params`` (tuning and geometry), ``layout`` (state,
parameter-vector, event and health-bit layouts), ``model`` (the maths, NumPy) and
``_kernel`` (its numba twin), ``state`` (eq. 21, re-initialisation), ``health`` (the
filter-health policy), ``ekf`` (the streaming filter and the camera measurement vectors),
``screening`` (which samples and frames enter), ``events`` (scheduling), ``reacquire`` and
``lost_camera`` (the camera's return and measurement 1 while it is lost), ``driver`` (the
event loop of both backends), ``chain`` and ``hip`` (joints and hip from the fused
orientations), ``faults`` (flags, counts, messages), ``results`` (the result record and its
files), ``batch`` (:func:`run_fusion`, :func:`orientation_ekf`).

The model, every derivation and every deviation from the paper: ``docs/model.md``; sensor
faults, filter health and the per-row flags: ``docs/model.md`` section 11, ``docs/robustness.md``.
"""
from .params import FusionGeometry, FusionParams
from .ekf import HybridEKF, OrientationEKF, camera_measurement
from .faults import FLAG, FLAG_NAMES, FusionWarning
from .results import FusionResult
from .batch import MODES, orientation_ekf, run_fusion

__all__ = ["FusionParams", "FusionGeometry", "HybridEKF", "OrientationEKF", "camera_measurement",
           "run_fusion", "orientation_ekf", "FusionResult", "MODES", "FLAG_NAMES", "FLAG", "FusionWarning"]
