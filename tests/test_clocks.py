"""Clock synchronisation (``legtrack.clocks``) and the ``clock`` keys of ``[camera]``/``[reference]``."""
from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legtrack.errors import InputError
from legtrack.io.model import ClockConfig
from legtrack.simulate.params import SimParams

CAM = dict(camera_clock_offset_s=0.137, camera_clock_drift_ppm=80.0)
REF = dict(reference_clock_offset_s=-0.42, reference_clock_drift_ppm=-170.0)


@given(off=st.floats(-5, 5), drift=st.floats(-500, 500), t=st.floats(0, 3600))
@settings(max_examples=50, deadline=None)
def test_declared_clock_inverts_the_simulators_clock(off, drift, t):
    """The reader's conversion (spec: (t - offset) / (1 + 1e-6 drift)) undoes the simulator's device clock."""
    p = SimParams(camera_clock_offset_s=off, camera_clock_drift_ppm=drift)
    t_dev = off + t * (1 + 1e-6 * drift)
    assert p.camera_session_time_s(t_dev) == pytest.approx(t, abs=1e-9)
    assert ClockConfig("own", off, drift).to_session(t_dev) == pytest.approx(t, abs=1e-9)
    assert ClockConfig("session", None, None).to_session(t_dev) == t_dev


def _toml(simulated):
    from legtrack.io.session_io import parse_session_toml
    d = simulated("walk", duration_s=8.0, seed=2, render_video=False)
    return parse_session_toml, (d / "session.toml").read_text()


@pytest.mark.parametrize("extra, message", [
    ('clock = "ours"', "expected one of session, own, unknown"),
    ('clock = "session"\ntime_offset_s = 0.2', "only meaningful with reference.clock"),
    ('clock = "own"\nclock_drift_ppm = "fast"', "expected a number"),
])
def test_bad_clock_keys_are_named(simulated, extra, message):
    parse, text = _toml(simulated)
    text = text.replace('clock = "session"\n', "").replace("[reference]\n", "[reference]\n" + extra + "\n", 1)
    with pytest.raises(InputError) as e:
        parse(text, "session.toml")
    assert message in str(e.value) and "key reference." in str(e.value)


@pytest.fixture(scope="module")
def offset_session(simulated):
    """25 s of walking, IMU-only on disk, camera and reference clocks offset and drifting."""
    return simulated("walk", duration_s=25.0, seed=4, render_video=False, **CAM, **REF)


def test_simulator_writes_device_clocks(offset_session):
    import tomllib

    from legtrack.io import read_session
    from legtrack.io.validate import validate_session
    from legtrack.simulate import read_truth
    doc = tomllib.loads((offset_session / "session.toml").read_text())
    assert doc["reference"]["clock"] == "unknown"
    tr = read_truth(offset_session)
    assert float(tr.reference_clock_offset_s) == REF["reference_clock_offset_s"]
    s = read_session(offset_session)
    assert s.reference.time_s[0] == pytest.approx(-0.42, abs=0.011)       # whole periods of its own clock
    assert np.allclose(np.diff(s.reference.time_s), 0.01, atol=1e-7)
    # the frames' camera-clock times map to the session times the camera saw
    assert np.allclose(SimParams(**CAM).camera_session_time_s(tr.frame_time_s), tr.frame_true_time_s, atol=1e-9)
    assert validate_session(offset_session).ok


def test_reference_and_camera_clock_estimated(offset_session):
    from legtrack.clocks import synchronise
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    s, tr = read_session(offset_session), read_truth(offset_session)
    er = synchronise(s, "reference", s.reference.time_s, s.reference.points_m)
    assert er.source == "estimated" and er.applied and er.confidence > 0.8
    assert abs(er.offset_s - REF["reference_clock_offset_s"]) < 0.003
    assert abs(er.drift_ppm - REF["reference_clock_drift_ppm"]) < 40
    cj = synthesize_camera_joints(tr)
    ec = synchronise(s, "camera", cj.time_s, cj.p_camera_joints_m)
    assert ec.applied and abs(ec.offset_s - CAM["camera_clock_offset_s"]) < 0.003, ec.message
    assert abs(ec.drift_fit_ppm - CAM["camera_clock_drift_ppm"]) < 60, ec.message
    # the drift is applied exactly when it is 2 standard errors from 0, else taken as 0
    assert ec.drift_applied == (abs(ec.drift_fit_ppm) >= 2 * ec.drift_sd_ppm), ec.message
    assert ec.drift_ppm == (ec.drift_fit_ppm if ec.drift_applied else 0.0)
    # the corrected frame times land on the true ones
    assert np.max(np.abs(ec.to_session(cj.time_s) - tr.frame_true_time_s)) < 0.004


def test_declared_and_session_clocks_are_not_estimated(simulated):
    from legtrack.clocks import synchronise
    from legtrack.io import read_session
    d = simulated("walk", duration_s=8.0, seed=4, render_video=False, clock_declared=True, **REF)
    s = read_session(d)
    e = synchronise(s, "reference", s.reference.time_s, s.reference.points_m)
    assert e.source == "declared" and e.applied
    assert e.to_session(s.reference.time_s)[0] == pytest.approx(
        SimParams(**REF).reference_session_time_s(s.reference.time_s[0]))
    d = simulated("walk", duration_s=8.0, seed=4, render_video=False)
    s = read_session(d)
    e = synchronise(s, "reference", s.reference.time_s, s.reference.points_m)
    assert e.source == "session" and not e.applied


def test_no_knee_flexion_gives_no_estimate(simulated):
    from legtrack.clocks import synchronise
    from legtrack.io import read_session
    d = simulated("static", duration_s=6.0, seed=1, render_video=False, **REF)
    s = read_session(d)
    e = synchronise(s, "reference", s.reference.time_s, s.reference.points_m)
    assert e.source == "none" and not e.applied and "cannot estimate" in e.message


def test_track_and_evaluate_align_the_reference(offset_session, tmp_path):
    """IMU-only mode takes the hip from the reference: track aligns it (run.json says how), and evaluate
    reports the scores against the aligned and against the written reference times, both."""
    from legtrack.evaluation import evaluate
    from legtrack.pipeline import track
    out = tmp_path / "res"
    run = track(offset_session, out, modes=("imu",), progress=False)
    rc = json.loads((out / "run.json").read_text())["clocks"]["reference"]
    assert rc["applied"] and abs(rc["offset_s"] - REF["reference_clock_offset_s"]) < 0.003
    assert run["clocks"]["reference"] == rc
    res = evaluate(offset_session, out)
    aligned = res.position["moving"]["imu"]["overall"]["norm"]
    unaligned = res.position_unaligned["moving"]["imu"]["overall"]["norm"]
    assert aligned < 6.0 and unaligned > 2 * aligned
    assert "not aligned" in res.to_markdown()
    out2 = tmp_path / "res_nosync"
    track(offset_session, out2, modes=("imu",), progress=False, sync=False)
    raw = evaluate(offset_session, out2, align_reference=False)
    assert raw.position["moving"]["imu"]["overall"]["norm"] > 2 * aligned
    assert not raw.position_unaligned


def _synthetic_rates(duration_s, offset_s, drift_ppm, noise, seed):
    """A smooth random 'hinge rate' seen by a 100 Hz IMU (session clock) and a noisy 30 fps device whose clock
    is ``t_dev = offset + (1 + e) t``; both segments the same signal (shank scaled)."""
    from scipy.ndimage import gaussian_filter1d
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 0.01)
    r = gaussian_filter1d(rng.normal(size=t.size), 12.0) * 30.0
    imu = [(t, r), (t, -1.7 * r)]
    t_dev = np.arange(0.05, duration_s - 0.05, 1 / 30) * (1 + 1e-6 * drift_ppm) + offset_s
    t_true = (t_dev - offset_s) / (1 + 1e-6 * drift_ppm)
    dev = [(t_dev, np.interp(t_true, t, k * r) + noise * rng.normal(size=t_dev.size)) for k in (1.0, -1.7)]
    return imu, dev, t_dev, t_true


def test_drift_standard_error_is_honest_and_gates_the_drift():
    """Over independent noise draws, the drift's errors scatter like its standard error (not several times
    more); a drift the recording cannot show is reported but not applied, and the mean lag is then the offset."""
    from legtrack.clocks.sync import estimate_clock
    z = []
    for seed in range(6):
        imu, dev, t_dev, t_true = _synthetic_rates(40.0, 0.21, -150.0, 0.6, seed)
        e = estimate_clock(imu, dev)
        assert e.applied and e.drift_applied, e.message
        assert abs(e.offset_s - 0.21) < 0.002 and e.drift_ppm == e.drift_fit_ppm
        z.append((e.drift_fit_ppm + 150.0) / e.drift_sd_ppm)
    assert 0.3 < np.sqrt(np.mean(np.square(z))) < 2.0, z
    # 16 s with a 5 ppm drift: 0.08 ms over the recording, well below what the lags show
    imu, dev, t_dev, t_true = _synthetic_rates(16.0, -0.33, 5.0, 0.6, 1)
    e = estimate_clock(imu, dev)
    assert e.applied and not e.drift_applied and e.drift_ppm == 0.0, e.message
    assert np.isfinite(e.drift_fit_ppm) and abs(e.drift_fit_ppm) < 2 * e.drift_sd_ppm
    assert "not significant" in e.message and e.as_dict()["drift_applied"] is False
    assert np.max(np.abs(e.to_session(t_dev) - t_true)) < 0.002
    # the same with the gate off applies whatever was fitted
    from legtrack.clocks import SyncParams
    e0 = estimate_clock(imu, dev, params=SyncParams(min_drift_significance=0.0))
    assert e0.drift_applied and e0.drift_ppm == e0.drift_fit_ppm


def _synthetic_angles(duration_s, offset_s, drift_ppm, noise_rad, seed):
    """A smooth random segment angle: its exact rate seen by a 100 Hz IMU (session clock); the angle seen by a
    noisy 30 fps device whose clock is ``t_dev = offset + (1 + e) t``, differenced over the neighbouring frames as
    the device's rates are (:func:`legtrack.clocks.sync.device_hinge_rate_samples`)."""
    from scipy.ndimage import gaussian_filter1d
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 0.001)
    angle = gaussian_filter1d(rng.normal(size=t.size), 120.0) * 60.0
    rate = np.gradient(angle, t)
    imu = [(t[::10], k * rate[::10]) for k in (1.0, -1.7)]
    t_dev = np.arange(0.05, duration_s - 0.05, 1 / 30) * (1 + 1e-6 * drift_ppm) + offset_s
    t_true = (t_dev - offset_s) / (1 + 1e-6 * drift_ppm)
    full = []
    for k in (1.0, -1.7):
        a = np.interp(t_true, t, k * angle) + noise_rad * rng.normal(size=t_dev.size)
        full.append((t_dev[1:-1], (a[2:] - a[:-2]) / (t_dev[2:] - t_dev[:-2]), t_dev[:-2], t_dev[2:]))
    return imu, full


def test_matched_operator_sharpens_the_drift():
    """The device's rates are central differences of its angles: against the IMUs' angle put through the same
    differences and smoothing ("matched") the drift's standard error is at most 0.8 of the one against the
    IMUs' rates ("rate") in every draw, and the errors still scatter like the standard errors."""
    from legtrack.clocks import SyncParams
    from legtrack.clocks.sync import estimate_clock
    z, ratio = [], []
    for seed in range(6):
        imu, full = _synthetic_angles(40.0, 0.21, -150.0, 0.003, seed)
        dev = [(t, r) for t, r, _, _ in full]
        er = estimate_clock(imu, dev, params=SyncParams(window_signal="rate"))
        em = estimate_clock(imu, dev, params=SyncParams(window_signal="matched"), device_full=full)
        assert em.applied and em.drift_applied and abs(em.offset_s - 0.21) < 0.0005, em.message
        z.append((em.drift_fit_ppm + 150.0) / em.drift_sd_ppm)
        ratio.append(em.drift_sd_ppm / er.drift_sd_ppm)
    assert max(ratio) < 0.8, ratio
    assert 0.2 < np.sqrt(np.mean(np.square(z))) < 2.0, z
