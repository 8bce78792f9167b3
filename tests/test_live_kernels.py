"""The live engine's scalar numba kernels against their NumPy references, row by row:
screening, the knee constraint's inputs, the segment orientations, the hip input, the
joints and angles (``legtrack.live._kernels``) and the causal hip step
(``legtrack.fusion._hip_step.HipStepFilter`` against ``HipFilter``)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry
from legtrack.fusion import model as M
from legtrack.fusion._hip_step import HipStepFilter
from legtrack.fusion.hip import HipFilter
from legtrack.live import LiveFusion, live_params
from legtrack.live import _kernels as K
from legtrack.live.engine import _make_row, _RowGeometry, _segment_orientations
from legtrack.pipeline import _fusion_params
from legtrack.rotations import quat_normalize

RNG_SEED = 20


def _geometry(rng):
    return FusionGeometry(q_segment_sensor=quat_normalize(rng.normal(size=(2, 4))),
                          p_sensor_knee_m=rng.normal(scale=0.1, size=(2, 3)), length_m=np.array([0.41, 0.44]),
                          q_world_camera=quat_normalize(rng.normal(size=4)), p_world_camera_m=np.array([3.0, 0, -1]))


def _engines(geo, imu_configs=None):
    params = live_params(_fusion_params("default"), "fusion")
    return {b: LiveFusion(params, geo, imu_configs, backend=b) for b in ("numpy", "numba")}


def _state(rng, n):
    x = rng.normal(size=n)
    x[M.IW:M.IW + 3] *= 3.0
    for s in range(2):       # unnormalised quaternions, either sign of w (the state's own)
        o = M.NS * s + M.IQ
        x[o:o + 4] = rng.normal(size=4) * rng.uniform(0.9, 1.1)
    mo = M.mount_offset(n)
    if mo >= 0:
        x[mo:mo + 4] = rng.normal(scale=0.1, size=4)
    return x


def test_screening_kernel_equals_screen_imu():
    """Every outcome of the screening (gyro/accelerometer non-finite or saturated, the
    magnetometer absent, off the field's norm or its dip) decided as ``screen_imu`` does."""
    rng = np.random.default_rng(RNG_SEED)
    geo = _geometry(rng)
    cfg = SimpleNamespace(gyr_range_rad_s=20.0, acc_range_m_s2=80.0)
    eng = _engines(geo, {"thigh": cfg, "shank": None})
    F = geo.field_world_uT
    n = 600
    seen = set()
    for k in range(n):
        up = quat_normalize(rng.normal(size=4))
        R = M._rotmat(up)
        g = rng.normal(scale=0.02 if k % 3 else 2.0, size=3)
        a = R.T @ np.array([0.0, 0.0, -geo.gravity_m_s2]) + rng.normal(scale=0.05 if k % 4 else 3.0, size=3)
        m = R.T @ F * rng.uniform(0.8, 1.2) + rng.normal(scale=2.0 if k % 5 else 20.0, size=3)
        fault = k % 9
        if fault == 1:
            g[rng.integers(3)] = np.nan
        elif fault == 2:
            g[rng.integers(3)] = 20.0
        elif fault == 3:
            a[rng.integers(3)] = np.inf
        elif fault == 4:
            a[rng.integers(3)] = -80.0
        elif fault == 5:
            m[:] = np.nan
        seg = k % 2
        outs = []
        for b in ("numpy", "numba"):
            e = eng[b]
            e._push_imu(seg, float(k), g, a, m)
            sg = e.seg[seg]
            kept = sg.n() > 0 and sg.time(sg.n() - 1) == float(k)
            outs.append((kept, sg.get(sg.n() - 1)[2:] if kept else None))
        assert outs[0][0] == outs[1][0], k
        if outs[0][0]:
            for u, v in zip(outs[0][1], outs[1][1]):
                np.testing.assert_array_equal(u, v)
            seen.add(("kept", bool(np.isfinite(outs[0][1][0]).all()), bool(np.isfinite(outs[0][1][1]).all())))
        else:
            seen.add(("dropped",))
    # the test is not vacuous: samples dropped, kept with and without accelerometer and magnetometer
    assert seen >= {("dropped",), ("kept", True, True), ("kept", True, False), ("kept", False, False)}


@pytest.mark.parametrize("uniform", [False, True])
def test_knee_kernel_equals_knee_inputs(uniform):
    """The knee inputs of every thigh row (windows clipped at both ends, a gap, rejected
    accelerometer samples, the shank at other times) as ``knee_masked`` + ``knee_inputs``."""
    rng = np.random.default_rng(RNG_SEED + int(uniform))
    eng = _engines(_geometry(rng))
    n = 80
    if uniform:
        t_th = np.arange(n) / 128.0 + 1.0                                 # exactly uniform intervals
        t_sh = t_th - 1.0 / 256.0
        t_sh[::7] = t_th[::7]                                             # some equal to thigh times
    else:
        t_th = np.cumsum(rng.uniform(0.005, 0.015, n))
        t_th[40:] += 0.3                                                  # a gap
        t_sh = np.cumsum(rng.uniform(0.005, 0.015, n)) - 0.02
        t_sh[:20] = np.sort(np.concatenate([t_th[:10], t_sh[:10]]))      # some equal to thigh times
    valid_seen = set()
    for e in eng.values():
        for s, ts in enumerate((t_th, t_sh)):
            r = np.random.default_rng(s)
            for i, t in enumerate(ts):
                a = r.normal(size=3)
                if i % 11 == 3:
                    a[0] = np.nan
                e.seg[s].append(t, r.normal(size=3), a, np.full(3, np.nan))
            e.seg[s].ended = True
            e.seg[s].trim(3)                    # the window starts after the first samples
    for k in range(3, n):
        got = {}
        for b, e in eng.items():
            e.knee_next, e.knee = k, None
            assert e._decide_knee()
            got[b] = e.knee
        (f0, dw0, v0), (f1, dw1, v1) = got["numpy"], got["numba"]
        assert v0 == v1, k
        valid_seen.add(v0)
        if v0:
            np.testing.assert_allclose(f1, f0, rtol=0, atol=1e-12)
            np.testing.assert_allclose(dw1, dw0, rtol=1e-13, atol=1e-12)
    assert valid_seen == {True, False}


@pytest.mark.parametrize("n", [20, 24, 27])
def test_row_kernels_equal_numpy(n):
    """Orientations (with and without mounting states), the hip input, the joints and the
    angles of random states as the NumPy row of ``backend="numpy"``."""
    rng = np.random.default_rng(RNG_SEED + n)
    geo = _geometry(rng)
    eng = _engines(geo)
    rg = _RowGeometry(geo)
    times = np.cumsum(rng.uniform(0.005, 0.015, 30))
    for e in eng.values():
        for t in times:
            e.seg[0].append(t, 5 * np.sin(np.arange(3) + 7 * t), np.cos(np.arange(3) + 5 * t) * 9, np.zeros(3))
    for k in range(30):
        x = _state(rng, n)
        q_th, q_sh = _segment_orientations(x, geo)
        q = np.empty((2, 4))
        K.segment_orientations(x, rg.mo(x), rg.q_segment_sensor, q, rg.s4a, rg.s4b, np.empty(3))
        np.testing.assert_allclose(q, np.stack([q_th, q_sh]), rtol=0, atol=1e-14)
        assert q[0, 0] >= 0 and q[1, 0] >= 0
        i = k % 30
        a_np = eng["numpy"]._hip_input(0.0, i, x)
        a_nb = eng["numba"]._hip_input(0.0, i, x)
        np.testing.assert_allclose(a_nb, a_np, rtol=1e-13, atol=1e-12)
        hip = rng.normal(size=3) if k % 5 else np.full(3, np.nan)
        r0 = _make_row(1.0, x, q_th, q_sh, hip, geo, 0)
        r1 = _make_row(1.0, x, q[0], q[1], hip, geo, 0, rg)
        np.testing.assert_allclose(r1.p_world_joints_m, r0.p_world_joints_m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(r1.angles_deg, r0.angles_deg, rtol=0, atol=1e-11)
        assert r1.flags == r0.flags
    assert np.isnan(eng["numba"]._hip_input(0.0, -1, x)).all()


def test_hip_input_beyond_the_limit_is_missing():
    """An absurd gyro makes the hip input NaN (the zero input of the filter), as the reference."""
    rng = np.random.default_rng(RNG_SEED)
    eng = _engines(_geometry(rng))
    for e in eng.values():
        for i in range(3):
            e.seg[0].append(0.01 * i, np.full(3, 1e4 * i), np.ones(3), np.zeros(3))
    x = _state(rng, 20)
    assert np.isnan(eng["numpy"]._hip_input(0.0, 1, x)).all()
    assert np.isnan(eng["numba"]._hip_input(0.0, 1, x)).all()


def test_hip_step_filter_equals_hip_filter():
    """Predictions, inputs (NaN: zero), camera hips accepted and rejected by the NIS gate
    with the re-anchoring after ``max_rejects``: the same states as ``HipFilter``."""
    rng = np.random.default_rng(RNG_SEED)
    args = (np.array([0.1, -0.2, 0.9]), 0.0, 2.0, 1e-4, 11.34, 3)
    ref, fast = HipFilter(*args), HipStepFilter(*args)
    t = 0.0
    accepted = []
    for k in range(400):
        t += rng.uniform(0.002, 0.012)
        ref.predict(t)
        fast.predict(t)
        if k % 3:
            a = rng.normal(size=3) if k % 17 else np.array([np.nan, 0.0, 0.0])
            ref.set_input(a)
            fast.set_input(a)
        else:
            p = ref.x[:3] + rng.normal(scale=0.01 if k % 40 > 12 else 0.5, size=3)
            C = np.diag(rng.uniform(1e-5, 1e-3, 3))
            C[0, 1] = C[1, 0] = np.nan if k % 7 == 0 else 0.0
            accepted.append(ref.update(p, C))
            assert fast.update(p, C) == accepted[-1]
        np.testing.assert_allclose(fast.x, ref.x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(fast.P, ref.P, rtol=1e-10, atol=1e-15)
        assert fast.t == ref.t and fast.n_rej == ref.n_rej
        np.testing.assert_array_equal(fast.u, ref.u)
    assert any(accepted) and not all(accepted)


_WARM_UP_CHECK = """
import numpy as np
from legtrack.fusion import FusionGeometry, _hip_step
from legtrack.live import LiveFusion, live_params, _kernels as K
from legtrack.pipeline import _fusion_params
geo = FusionGeometry(q_world_camera=np.array([0.5, 0.5, 0.5, 0.5]), p_world_camera_m=np.array([3.0, 0.0, -1.0]))
eng = LiveFusion(live_params(_fusion_params("default"), "fusion"), geo)
warm = eng.warm_up()
kernels = [f for m in (K, _hip_step) for f in vars(m).values() if hasattr(f, "signatures")]
before = {f.__name__: list(f.signatures) for f in kernels}
rng = np.random.default_rng(0)
acc = np.array([0.0, 0.0, -geo.gravity_m_s2])
rows = []
for k in range(150):
    t = 0.01 * k
    for s in range(2):
        g = rng.normal(scale=0.01, size=3) if k != 40 else np.full(3, np.nan)
        eng.push_imu(s, t, g.tolist(), acc + rng.normal(scale=0.01, size=3), np.full(3, np.nan))
    if k % 3 == 1:
        p = np.array([[0.0, 0.0, 2.0], [0.0, 0.4, 2.0], [0.0, 0.8, 2.0]]) + rng.normal(scale=1e-3, size=(3, 3))
        eng.push_camera(t, p, np.tile(1e-4 * np.eye(3), (3, 1, 1)))
    rows += eng.poll()
eng.end()
rows += eng.poll()
new = {f.__name__: [s for s in f.signatures if s not in before[f.__name__]] for f in kernels}
assert not any(new.values()), new
assert warm._hip.filter is not None and np.isfinite(rows[-1].p_world_joints_m).all(), "no hip"
print("warm", len(rows))
"""


def test_warm_up_compiles_every_kernel_the_stream_calls():
    """In a fresh process (the kernels' signatures are per process): after ``warm_up`` a
    stream with camera frames (the hip filter running) and a rejected sample calls no
    kernel with a new signature, so nothing is compiled or loaded mid-stream."""
    import os
    import subprocess
    import sys
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    r = subprocess.run([sys.executable, "-c", _WARM_UP_CHECK], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.startswith("warm ")
