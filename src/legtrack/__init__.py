"""legtrack: human leg motion tracking by fusing two IMUs and one RGB camera (EKF).

Pipeline, one folder per stage (data flows one way)::

    io -> camera, imu -> fusion -> kinematics -> evaluation -> report
    simulate (writes sessions), calibration (writes session.toml),
    orientation (one IMU, any method), pipeline (track a session), cli (the edge)

The import layers are in ``docs/architecture.md`` (enforced by ``tests/test_architecture.py``);
see ``docs/conventions.md`` for frames, quaternions and units.
"""
__version__ = "0.1.0"
