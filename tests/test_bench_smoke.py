"""Smoke test of the benchmarks: every bench script's ``--quick`` mode, through run_all.

``make bench`` is not part of CI; this keeps it from rotting. It runs
``bench/run_all.py --quick`` (tiny sizes) into a temporary folder and checks that every
section ran, that every figure is a finite number with the right sign, and that every
piece whose code exists was actually measured (a missing piece is reported, never
silently skipped).
"""
from __future__ import annotations

import importlib
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"

sys.path.insert(0, str(BENCH))


def _has(module: str, *names: str) -> bool:
    try:
        m = importlib.import_module(module)
    except ImportError:
        return False
    return all(hasattr(m, n) for n in names)


@pytest.fixture(scope="module")
def quick_results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench")
    env = {**os.environ, "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))}
    proc = subprocess.run([sys.executable, str(BENCH / "run_all.py"), "--quick", "--budget-s", "360",
                           "--out", str(tmp / "results"), "--workdir", str(tmp / "work")],
                          cwd=ROOT, capture_output=True, text=True, timeout=540, env=env)
    assert (tmp / "results.json").is_file(), proc.stdout[-3000:] + proc.stderr[-3000:]
    data = json.loads((tmp / "results.json").read_text())
    md = (tmp / "results.md").read_text()
    return proc, data, md


def test_run_all_quick_writes_every_section(quick_results):
    proc, data, md = quick_results
    names = [s["name"] for s in data["sections"]]
    assert names == ["stages", "scaling", "peers", "accuracy", "broad", "batch", "latency", "validation"]
    for s in data["sections"]:
        assert s["status"] in ("ok", "partial", "missing"), (s["name"], s["status"], s.get("missing"),
                                                             s.get("tracebacks"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert data["machine"]["cpu_count"] >= 1
    assert data["machine"]["versions"]["numpy"]
    assert "## Targets" in md and "# legtrack benchmarks" in md


def test_figures_are_finite_and_positive(quick_results):
    _, data, _ = quick_results
    n = 0
    for s in data["sections"]:
        for key, fig in s["figures"].items():
            v = fig["value"]
            assert math.isfinite(v), (s["name"], key, v)
            if not key.endswith("_exponent"):
                assert v >= 0, (s["name"], key, v)
            if "timing" in fig:
                t = fig["timing"]
                assert t["min_s"] <= t["median_s"] <= t["max_s"] and t["repeats"] == len(t["runs_s"])
            n += 1
    assert n > 0


def test_existing_pieces_are_measured(quick_results):
    """Each piece whose code exists must appear as a figure (not only as 'not measured')."""
    _, data, _ = quick_results
    sec = {s["name"]: s for s in data["sections"]}
    peers = sec["peers"]["figures"]
    assert any(k.startswith("orientation/vqf.VQF.updateBatch") for k in peers)
    assert any(k.startswith("orientation/imufusion") for k in peers)
    if _has("legtrack.imu.gradient_descent", "gradient_descent_orientation"):
        assert any("gradient_descent_orientation" in k for k in peers)
    have_sim = _has("legtrack.simulate", "simulate_session")
    stages = sec["stages"]["figures"]
    if have_sim:
        assert "decode_fps" in stages, sec["stages"]["missing"]
    if have_sim and _has("legtrack.camera", "CameraTracker"):
        assert "detection_fps" in stages, sec["stages"]["missing"]
    have_fusion = have_sim and _has("legtrack.simulate", "synthesize_camera_joints") and \
        _has("legtrack.fusion", "run_fusion")
    if have_fusion:
        assert "fusion_sps" in stages, sec["stages"]["missing"]
        assert "time_exponent" in sec["scaling"]["figures"], sec["scaling"]["missing"]
        assert any(k.startswith("ekf/") for k in peers), sec["peers"]["missing"]
        # bench/filterpy_ekf.py is the same model as legtrack.fusion: same output
        import peers as peers_mod
        assert peers["ekf/agreement_filterpy_max_angle_deg"]["value"] <= peers_mod.AGREE_MAX_ANGLE_DEG
        assert peers["ekf/agreement_numpy_max_angle_deg"]["value"] <= peers_mod.AGREE_MAX_ANGLE_DEG
    if have_sim and _has("legtrack.batch", "run_batch"):
        assert "sessions_per_minute_2_jobs" in sec["batch"]["figures"], sec["batch"]["missing"]
    if have_sim and _has("legtrack.pipeline", "track"):
        assert "e2e_rtf" in stages, sec["stages"]["missing"]
        if _has("legtrack.evaluation", "evaluate") and _has("legtrack.fusion.chain"):
            assert any(k.startswith("walk/fusion") for k in sec["accuracy"]["figures"]), sec["accuracy"]["missing"]
    if have_sim and _has("legtrack.batch", "run_session"):
        _validation_table_is_plausible(sec["validation"])


def _validation_table_is_plausible(sec):
    """The quick validation run (a clean walk and a lab run): every mode, joint and metric has a
    median and a worst, finite, worst >= median, and within what any working tracker gives on
    a simulated session (an RMSE of 0 or of metres is a broken pipeline, not an accuracy)."""
    import validation
    figs = sec["figures"]
    assert not sec["missing"], sec["missing"]
    for g in ("clean_walk", "lab_run"):
        for m in validation.MODES:
            for j in validation.JOINTS:
                for k in validation.METRICS:
                    if m == "imu" and j == "hip":  # the reference's hip: zero error by construction
                        continue
                    med = figs[f"validation/{g}/{m}/{j}/{k}_median"]["value"]
                    worst = figs[f"validation/{g}/{m}/{j}/{k}_worst"]["value"]
                    assert 0.01 < med <= worst < 30.0, (g, m, j, k, med, worst)
    assert "### Targets (validation family)" in sec["markdown"] and "**clean walk** (1 session)" in sec["markdown"]


def test_helpers_against_known_answers():
    import common
    assert abs(common.ratio({"a": {"runs_s": [2.0, 4.0, 6.0]}, "b": {"runs_s": [1.0, 1.0, 2.0]}}, "a", "b") - 3.0) < 1e-12
    import scaling
    assert abs(scaling.loglog_slope([1, 10, 100], [3, 30, 300]) - 1.0) < 1e-12
    assert abs(scaling.loglog_slope([1, 10, 100], [1, 100, 10000]) - 2.0) < 1e-12
    t = common.target("x", 50.0, 100.0, "u")
    assert not t["met"] and "missed by 50%" in t["verdict"]
    assert common.target("x", 150.0, 100.0, "u")["met"]


class _FakeClock:
    """A clock that a fake call advances by exactly its duration: timing without the machine's load."""

    def __init__(self):
        self.now = 0.0

    def perf_counter(self):
        return self.now

    def call(self, duration_s):
        def fn():
            self.now += duration_s
        return fn


def test_time_call_loops_fast_calls_and_reports_time_per_call(monkeypatch):
    import common
    clock = _FakeClock()
    monkeypatch.setattr(common.time, "perf_counter", clock.perf_counter)
    tm = common.time_call(clock.call(0.01), repeats=3, warmup=1)
    # a 10 ms call is looped to one repeat of at least MIN_REPEAT_S (50 ms): 5 calls
    assert tm["number"] == 5 and abs(tm["median_s"] - 0.01) < 1e-12 and tm["repeats"] == 3
    tm = common.time_call(clock.call(0.06), repeats=3, warmup=1)
    assert tm["number"] == 1 and abs(tm["median_s"] - 0.06) < 1e-12
    tm = common.time_call(clock.call(0.01), repeats=2, warmup=0)
    assert tm["number"] == 1 and abs(tm["median_s"] - 0.01) < 1e-12


def test_filterpy_ekf_jacobians_match_finite_differences():
    """bench/filterpy_ekf.py's hand-written Jacobians against central differences, and its
    rotation against scipy: the FilterPy peer is a correct EKF in its own right."""
    import numpy as np
    from scipy.spatial.transform import Rotation
    import filterpy_ekf as F
    from legtrack.fusion import FusionParams

    rng = np.random.default_rng(7)
    x = rng.normal(size=20)
    for o in (6, 16):
        x[o:o + 4] /= np.linalg.norm(x[o:o + 4])
    q = x[6:10]
    R_scipy = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    assert np.allclose(F.rot_matrix(q), R_scipy, atol=1e-12)

    def fd(f, x0, eps=1e-6):
        cols = []
        for k in range(x0.shape[0]):
            d = np.zeros_like(x0)
            d[k] = eps
            cols.append((f(x0 + d) - f(x0 - d)) / (2 * eps))
        return np.column_stack(cols)

    p = FusionParams.default()
    gyr_next = rng.normal(size=(2, 3))
    frac = np.array([0.3, 0.0])
    _, Fm, Q = F.process_model(x, 0.01, p, gyr_next, frac)
    assert np.allclose(Fm, fd(lambda z: F.process_model(z, 0.01, p, gyr_next, frac)[0], x), atol=1e-7)
    assert np.allclose(Q, Q.T) and np.all(np.linalg.eigvalsh(Q) > -1e-15)
    f, dw, lever = rng.normal(size=(2, 3)), rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    assert np.allclose(F.H_knee(x, f, dw, lever), fd(lambda z: F.h_knee(z, f, dw, lever), x), atol=1e-7)
    Rcw = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    A = rng.normal(size=(2, 3, 3))
    x24 = np.concatenate([x, 0.05 * rng.normal(size=4)])     # with the four mounting states
    for kind in (1, 2, 3, 4):
        for xx in (x, x24):
            assert np.allclose(F.H_camera(xx, kind, Rcw, A), fd(lambda z: F.h_camera(z, kind, Rcw, A), xx), atol=1e-7)
    lead = np.array([0.002, 0.0])
    _, F24, Q24 = F.process_model(x24, 0.01, p, gyr_next, frac, lead)
    assert np.allclose(F24, fd(lambda z: F.process_model(z, 0.01, p, gyr_next, frac, lead)[0], x24), atol=1e-7)
    assert np.allclose(Q24, Q24.T) and np.all(np.linalg.eigvalsh(Q24) > -1e-15)
    for use_q in (True, False):
        assert np.allclose(F.H_imu(x, 1, use_q), fd(lambda z: F.h_imu(z, 1, use_q), x), atol=1e-7)
    # the exact quaternion increment is the rotation vector's quaternion
    w = rng.normal(size=3)
    delta, D = F.quat_increment(w, 0.05)
    rv = Rotation.from_rotvec(w * 0.05).as_quat()
    assert np.allclose(delta, [rv[3], rv[0], rv[1], rv[2]], atol=1e-12)
    assert np.allclose(D, fd(lambda z: F.quat_increment(z, 0.05)[0], w), atol=1e-8)


def test_a_cold_session_cache_is_told_from_a_warm_one(tmp_path):
    run_all = importlib.import_module("run_all")
    tag = importlib.import_module("common")._simulator_hash()
    assert run_all.cold_session_cache(None) is False                  # no cache: nothing to warm
    assert run_all.cold_session_cache(tmp_path / "absent")
    (tmp_path / "walk_20s_clean_video_1_0123456789").mkdir()          # another simulator's session
    assert run_all.cold_session_cache(tmp_path)
    (tmp_path / f"walk_20s_clean_video_1_{tag}").mkdir()
    assert not run_all.cold_session_cache(tmp_path)
