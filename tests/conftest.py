"""Shared fixtures: paths, and simulated sessions cached for the whole test run.

Simulated sessions are expensive (rendering); ask for them through ``simulated`` so a
session with the same parameters is made once per test run and shared.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"

os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """``../shared``; tests that need it skip cleanly when it is absent."""
    if not SHARED.is_dir():
        pytest.skip(f"../shared not found at {SHARED}: tests on shared data are skipped")
    return SHARED


@pytest.fixture(scope="session")
def simulated(tmp_path_factory):
    """Factory ``simulated(scenario, duration_s=..., realism=..., seed=..., **kw) -> Path``.

    Calls :func:`legtrack.simulate.simulate_session` once per distinct argument set and
    returns the session folder (its ``truth.npz`` beside the session files).
    """
    cache: dict = {}

    def make(scenario: str = "walk", duration_s: float = 8.0, realism: str = "clean", seed: int = 1, **kw) -> Path:
        key = (scenario, duration_s, realism, seed, tuple(sorted(kw.items())))
        if key not in cache:
            from legtrack.simulate import simulate_session
            if scenario == "walk":
                from legtrack.simulate.motion import default_gait_file
                if not default_gait_file().is_file():
                    pytest.skip(f"walking is driven by ../shared/data/gait, not found at {default_gait_file()}")
            out = tmp_path_factory.mktemp(f"sim_{scenario}_{realism}_{seed}")
            cache[key] = simulate_session(out, scenario=scenario, seed=seed, duration_s=duration_s,
                                          realism=realism, **{"variety": "fixed", **kw})
        return cache[key]

    return make


def random_ekf_state(rng, n, *, extra_sd=None, p_scale=0.05, p_floor=1e-4):
    """A random EKF state ``x (n,)`` of the two segment blocks (rates N(0, 1) rad/s, biases
    N(0, 0.02), unit quaternions), the states after them N(0, ``extra_sd``) (zero when None),
    and a symmetric positive-definite ``P = A A^T + p_floor I`` with ``A`` N(0, 1) times
    ``p_scale``: a number, or ``"decades"`` for column scales spread over 1e-4..1e-1 (a badly
    scaled P)."""
    import numpy as np

    from legtrack.fusion import model as M
    x = np.zeros(n)
    for s in range(2):
        o = M.NS * s
        x[o:o + 3] = rng.normal(0.0, 1.0, 3)
        x[o + 3:o + 6] = rng.normal(0.0, 0.02, 3)
        q = rng.normal(size=4)
        x[o + 6:o + 10] = q / np.linalg.norm(q)
    if extra_sd is not None:
        x[2 * M.NS:] = rng.normal(0.0, extra_sd, n - 2 * M.NS)
    A = rng.normal(size=(n, n))
    A = A * (rng.uniform(1e-4, 1e-1, n) if p_scale == "decades" else p_scale)
    return x, A @ A.T + p_floor * np.eye(n)
