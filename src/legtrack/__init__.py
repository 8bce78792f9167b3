"""legtrack: human leg motion tracking by fusing two IMUs and one RGB camera (EKF).

Pipeline, one folder per stage (data flows one way)::

    io -> camera, imu -> fusion -> kinematics -> evaluation -> report
    simulate (writes sessions), calibration (writes session.toml),
    orientation (one IMU, any method), pipeline (track a session), cli (the edge)

The import layers are in ``docs/architecture.md`` (enforced by ``tests/test_architecture.py``);
see ``docs/conventions.md`` for frames, quaternions and units.
"""
__version__ = "0.1.0"


def _default_numba_cache_dir() -> None:
    """Give numba one stable cache folder per environment unless ``NUMBA_CACHE_DIR`` is set.

    ``<sys.prefix>/var/cache/legtrack-numba`` (the virtual environment's own folder; the
    Makefile exports the same path), else ``~/.cache/legtrack/numba`` when the
    environment is read-only. Set before numba is first imported, so the kernels compiled
    once (``legtrack warmup``, run by ``make install``) are found by every later run.
    """
    import os
    import sys
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    for cand in (os.path.join(sys.prefix, "var", "cache", "legtrack-numba"),
                 os.path.join(os.path.expanduser("~"), ".cache", "legtrack", "numba")):
        try:
            os.makedirs(cand, exist_ok=True)
        except OSError:
            continue
        if os.access(cand, os.W_OK):
            os.environ["NUMBA_CACHE_DIR"] = cand
            return


_default_numba_cache_dir()
