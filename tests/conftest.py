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
