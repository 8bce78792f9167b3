"""Results shared by the passes of one run_fusion call (legtrack.fusion.memo): reused only
for inputs equal by value, only inside a scope, and run_fusion computes each IMU's split
filter once when both of its passes need it."""
from __future__ import annotations

import dataclasses

import numpy as np

from legtrack.fusion import FusionParams, memo, run_fusion


def _counting():
    calls = []

    def compute():
        calls.append(1)
        return object()
    return calls, compute


def test_reuse_inside_a_scope_only_for_equal_inputs():
    a = np.array([1.0, np.nan, 3.0])
    calls, compute = _counting()
    with memo.scope():
        r1 = memo.reuse("k", (a, 2.0), compute)
        assert memo.reuse("k", (a.copy(), 2.0), compute) is r1          # equal by value (NaN included)
        b = a.copy()
        b[0] = np.nextafter(1.0, 2.0)
        assert memo.reuse("k", (b, 2.0), compute) is not r1             # one ulp off: computed again
        assert memo.reuse("k", (a, 2.5), compute) is not r1
        assert memo.reuse("other", (a, 2.0), compute) is not r1         # another kind
        with memo.scope():                                              # a nested scope shares the outer one's
            assert memo.reuse("k", (a, 2.0), compute) is r1
        a[2] = 4.0                                                      # an input changed in place after the fact
        assert memo.reuse("k", (a, 2.0), compute) is not r1
    assert len(calls) == 5
    memo.reuse("k", (a, 2.0), compute)                                  # outside a scope: always computed
    memo.reuse("k", (a, 2.0), compute)
    assert len(calls) == 7



def test_an_input_by_identity_is_never_taken_for_a_later_object():
    calls, compute = _counting()
    with memo.scope():
        results = []
        for k in range(50):
            obj = type("Split", (), {})()                 # dropped after each round: CPython reuses ids
            results.append(memo.reuse("k", (memo.ByIdentity(obj), 1.0), compute))
            held = memo.ByIdentity(obj)
            assert memo.reuse("k", (held, 1.0), compute) is results[-1]   # the same object: reused
            del obj, held
        assert len({id(r) for r in results}) == 50 and len(calls) == 50
    assert memo.ByIdentity(1) != 1 and memo.ByIdentity(results) == memo.ByIdentity(results)

def test_run_fusion_runs_the_split_filter_once_per_imu(simulated, monkeypatch):
    """Fusion mode with the split filter in both passes (the IMU-only chain and the fused
    run): two split-filter runs (one per IMU), not four, and the same result as without
    sharing."""
    from legtrack.fusion import screening
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("run", duration_s=4.0, realism="clean", seed=3, render_video=False)
    truth, session = read_truth(path), read_session(path)
    session = dataclasses.replace(session, config=dataclasses.replace(session.config, camera=truth.camera))
    cam = synthesize_camera_joints(truth, sigma_px=0.5, sigma_depth_m=0.02, seed=1)
    params = FusionParams.default().with_(imu_orientation_fusion="split")
    original = screening.split_orientation
    runs = []

    def counted(*a, **kw):
        runs.append(1)
        return original(*a, **kw)

    monkeypatch.setattr(screening, "split_orientation", counted)
    shared = run_fusion(session, cam, "fusion", params)
    assert len(runs) == 2
    monkeypatch.setattr(memo, "scope", _no_scope)
    alone = run_fusion(session, cam, "fusion", params)
    assert len(runs) == 6
    np.testing.assert_array_equal(shared.x, alone.x)
    np.testing.assert_array_equal(shared.p_world_joints_m, alone.p_world_joints_m)


class _no_scope:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_the_memo_keeps_digests_not_copies_of_its_inputs():
    """Only a digest of each array input is kept (no array of the input's size), and arrays of
    the same bytes but another shape or dtype are other inputs."""
    a = np.arange(12.0)
    calls, compute = _counting()
    with memo.scope():
        r1 = memo.reuse("k", (a,), compute)
        kept = memo._SHARED.get()["k"][0][0]
        assert not any(isinstance(k, np.ndarray) for k in kept)
        assert sum(len(k[3]) for k in kept) == 32
        assert memo.reuse("k", (a.reshape(3, 4),), compute) is not r1
        assert memo.reuse("k", (a.view(np.int64),), compute) is not r1
        assert memo.reuse("k", (a[::2],), compute) is not r1
        assert memo.reuse("k", (np.arange(12.0)[::1],), compute) is r1
    assert len(calls) == 4


def test_run_fusion_shares_measurement1_inputs_and_initial_orientations(simulated, monkeypatch):
    """Fusion mode with the split filter in both passes: measurement 1's directions and the
    initial orientation are computed once per IMU (two each, not four), and the result is
    the one without sharing."""
    from legtrack.fusion import screening, state
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("run", duration_s=4.0, realism="clean", seed=3, render_video=False)
    truth, session = read_truth(path), read_session(path)
    session = dataclasses.replace(session, config=dataclasses.replace(session.config, camera=truth.camera))
    cam = synthesize_camera_joints(truth, sigma_px=0.5, sigma_depth_m=0.02, seed=1)
    params = FusionParams.default().with_(imu_orientation_fusion="split")
    counts = {"directions": 0, "initial": 0}

    def counting(name, fn):
        def counted(*a, **kw):
            counts[name] += 1
            return fn(*a, **kw)
        return counted

    monkeypatch.setattr(screening, "directions_of", counting("directions", screening.directions_of))
    monkeypatch.setattr(state, "initial_orientation", counting("initial", state.initial_orientation))
    shared = run_fusion(session, cam, "fusion", params)
    assert counts == {"directions": 2, "initial": 2}
    monkeypatch.setattr(memo, "scope", _no_scope)
    alone = run_fusion(session, cam, "fusion", params)
    assert counts == {"directions": 6, "initial": 6}
    np.testing.assert_array_equal(shared.x, alone.x)
    np.testing.assert_array_equal(shared.p_diag, alone.p_diag)
    np.testing.assert_array_equal(shared.p_world_joints_m, alone.p_world_joints_m)
