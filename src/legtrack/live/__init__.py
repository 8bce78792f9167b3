"""Live tracking: a webcam and two IMU streams in, joint centres out as they happen.

Modules, in the order the data flows: ``sources`` (IMU sources: Lab Streaming Layer
inlets, a session folder replayed at real speed; camera sources: an OpenCV device, a
video file at its frame rate), ``engine`` (:class:`LiveFusion`: the streaming
:class:`~legtrack.fusion.HybridEKF` on the batch filter's events, with the causal hip),
``runner`` (:func:`run_live`: the loop that feeds the engine, the camera tracker and the
outputs, and reports stalls), ``outputs`` (``joints_live.csv`` appended and flushed, an
LSL outlet), ``view`` (the optional window). docs/live.md.
"""
from .engine import ROW_FLAGS, LiveFusion, LiveRow, live_params

__all__ = ["LiveFusion", "LiveRow", "live_params", "ROW_FLAGS"]
