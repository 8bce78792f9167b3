"""Synthetic sessions with exact ground truth (see ``docs/simulator.md``).

``simulate_session(out_dir, scenario, seed, duration_s, realism, ...) -> Path`` writes a
session folder (``legtrack-session/1``) plus ``truth.npz``; ``read_truth(dir) -> Truth``
reads it back; ``synthesize_camera_joints`` gives camera measurements without rendering;
``export_vendor(session_dir, out_dir)`` writes a simulated session in the vendors' formats
(Xsens MT Manager, Vicon Nexus CSV, a webcam on its own clock).
"""
from .camjoints import synthesize_camera_joints
from .params import REALISMS, SCENARIOS, SimParams, preset
from .session import simulate_session
from .truth import REASON_NAMES, Truth, read_truth
from .vendor import export_vendor

__all__ = ["simulate_session", "export_vendor", "read_truth", "Truth", "SimParams", "synthesize_camera_joints",
           "preset", "SCENARIOS", "REALISMS", "REASON_NAMES"]
