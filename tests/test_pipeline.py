"""The pipeline's structure (files, run.json, atomic writes) with stand-in camera and fusion stages.

The stand-ins follow the documented API (``track_camera`` -> CameraTrack, ``run_fusion`` ->
FusionResult) and are put in the place of the pipeline's stage functions; the real stages
are exercised by tests/test_end_to_end.py.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from legtrack import pipeline
from legtrack.io.results import read_joints_csv, write_joints_csv, write_orientations_csv
from legtrack.io.trc import read_trc
from legtrack.kinematics.angles import read_angles_csv
from legtrack.pipeline import _Staging, track
from legtrack.rotations import matrix_to_quat, quat_from_axis_angle, quat_mul

from test_evaluation import leg_motion, make_session

Q0 = matrix_to_quat(np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, -1.0, 0]]))  # standing, facing north


@dataclass(frozen=True)
class FakeParams:
    acc_gate_m_s2: float = 1.96
    name: str = "default"

    @classmethod
    def default(cls):
        return cls()

    @classmethod
    def paper(cls):
        return cls(name="paper")


def fake_modules(fail_mode=None):
    calls = []

    class CameraTrack:
        def __init__(self, t, p):
            self.frame_times_s, self.p_world_joints_m = t, p
            self.p_camera_joints_m = p  # the stand-in's camera frame is the world

        def to_camera_joints(self):
            return ("camera-joints", len(self.frame_times_s))

        def write(self, out_dir):
            write_joints_csv(out_dir / "joints_camera.csv", self.frame_times_s, self.p_world_joints_m)
            (out_dir / "camera_detections.csv").write_text("frame,marker\n")

    def track_camera(session, params=None, progress=False):
        calls.append(("camera", params))
        t = session.frame_times_s if session.frame_times_s is not None else np.arange(0, 3, 1 / 30)
        p, _, _ = leg_motion(t)
        return CameraTrack(t, p)

    class FusionResult:
        def __init__(self, t, th, kn, p, mode):
            self.time_s = t
            self.q_world_thigh = quat_mul(quat_from_axis_angle([0, 1.0, 0], np.radians(th)), np.broadcast_to(Q0, (len(t), 4)))
            self.q_world_shank = quat_mul(quat_from_axis_angle([0, 1.0, 0], np.radians(th - kn)),
                                          np.broadcast_to(Q0, (len(t), 4)))
            self.p_world_joints_m = p
            self.hip_source = "reference" if mode == "imu" else "camera"
            self.diagnostics = {"gate_open": np.ones((len(t), 2), bool)}
            self.timings_s = {"filter_s": 0.0}
            self.flags = None
            self.fault_counts = {}

        def write(self, out_dir, mode, extra_flag_columns=None):
            write_joints_csv(out_dir / f"joints_{mode}.csv", self.time_s, self.p_world_joints_m)
            write_orientations_csv(out_dir / f"orientations_{mode}.csv", self.time_s, self.q_world_thigh,
                                   self.q_world_shank)
            np.savez(out_dir / f"diagnostics_{mode}.npz", **self.diagnostics)

    made = {}

    def run_fusion(session, camera, mode="fusion", params=None, imu=None):
        calls.append((mode, camera, params, imu))
        if mode == fail_mode:
            raise KeyboardInterrupt
        t = session.imu["thigh"].time_s
        p, th, kn = leg_motion(t)
        made[mode] = FusionResult(t, th, kn, p, mode)
        return made[mode]

    cam = types.SimpleNamespace(track_camera=track_camera, CameraParams=FakeParams)
    fus = types.SimpleNamespace(run_fusion=run_fusion, FusionParams=FakeParams, made=made)
    return cam, fus, calls


def stand_in(monkeypatch, cam, fus):
    """Put the stand-in camera and fusion stages in the pipeline's place of the real ones."""
    for name in ("track_camera", "CameraParams"):
        monkeypatch.setattr(pipeline, name, getattr(cam, name))
    for name in ("run_fusion", "FusionParams"):
        monkeypatch.setattr(pipeline, name, getattr(fus, name))


@pytest.fixture
def session(tmp_path):
    t = np.arange(0, 3.0 + 1e-9, 0.01)
    p, _, _ = leg_motion(t)
    return make_session(tmp_path / "s", t, p)


def test_track_writes_every_output(session, tmp_path, monkeypatch):
    cam, fus, calls = fake_modules()
    stand_in(monkeypatch, cam, fus)
    out = tmp_path / "out"
    info = track(session, out, preset="paper", progress=False)
    names = sorted(p.name for p in out.iterdir())
    for mode in ("imu", "camera", "fusion"):
        for f in (f"joints_{mode}.csv", f"angles_{mode}.csv", f"joints_{mode}.trc"):
            assert f in names
    assert "orientations_imu.csv" in names and "orientations_fusion.csv" in names
    assert "camera_detections.csv" in names and "run.json" in names
    assert not any(n.startswith(".") for n in names)  # no staging folder or temp file left
    # the fusion got the camera's joints, the imu mode none; the paper preset reached the fusion
    assert [c[0] for c in calls] == ["camera", "imu", "fusion"]
    assert calls[1][1] is None and calls[2][1][0] == "camera-joints" and calls[2][2].name == "paper"
    # fusion's chain depths get the IMU-only mode's result instead of running that mode again
    assert calls[1][3] is None and calls[2][3] is fus.made["imu"]
    assert calls[0][1].name == "paper"  # the camera's paper preset too
    run = json.loads((out / "run.json").read_text())
    assert run["modes"]["imu"]["hip_source"] == "reference" and run["modes"]["fusion"]["hip_source"] == "camera"
    assert len(run["session_sha256"]) == 64 and run["preset"] == "paper"
    assert set(run["versions"]) >= {"legtrack", "numpy", "opencv", "numba"}
    assert run["modes"]["fusion"]["diagnostics"]["gate_open"]["true"] == 2 * run["modes"]["fusion"]["samples"]
    assert all(k in run["timings_s"] for k in ("read_session_s", "camera_s", "imu_s", "fusion_s", "total_s"))
    assert info["session_sha256"] == run["session_sha256"]
    # angles: from the orientations (imu) and from the joints (camera) agree with the constructed motion
    t, a = read_angles_csv(out / "angles_imu.csv")
    _, th, kn = leg_motion(t)
    np.testing.assert_allclose(a[:, 0], th, atol=1e-6)
    np.testing.assert_allclose(a[:, 1], kn, atol=1e-6)
    t, a = read_angles_csv(out / "angles_camera.csv")
    _, th, kn = leg_motion(t)
    moving = t > 1.2
    np.testing.assert_allclose(a[moving, 0], th[moving], atol=1e-6)
    # TRC round trip equals the joints file, turned into OpenSim's lab frame (run.json states it)
    ref = read_trc(out / "joints_fusion.trc")
    tj, pj = read_joints_csv(out / "joints_fusion.csv")
    R_lab_world = np.array(run["opensim"]["frame"]["R_lab_world"])
    np.testing.assert_allclose(ref.points_m, pj @ R_lab_world.T, atol=1e-7)


def test_interrupted_run_leaves_no_partial_files(session, tmp_path, monkeypatch):
    cam, fus, _ = fake_modules(fail_mode="fusion")
    stand_in(monkeypatch, cam, fus)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        track(session, out, progress=False)
    assert list(out.iterdir()) == []  # nothing committed, staging removed


def test_imu_only_default_for_session_without_camera(tmp_path, monkeypatch):
    cam, fus, calls = fake_modules()
    stand_in(monkeypatch, cam, fus)
    t = np.arange(0, 2.0 + 1e-9, 0.01)
    p, _, _ = leg_motion(t)
    s = make_session(tmp_path / "s", t, p, with_camera=False)
    info = track(s, tmp_path / "o", modes=None, progress=False)
    assert list(info["modes"]) == ["imu"] and [c[0] for c in calls] == ["imu"]


def test_stale_staging_of_a_killed_run_is_removed(session, tmp_path, monkeypatch):
    cam, fus, _ = fake_modules()
    stand_in(monkeypatch, cam, fus)
    out = tmp_path / "out"
    stale = out / ".staging-999999999-1"  # no such process
    stale.mkdir(parents=True)
    (stale / "joints_imu.csv").write_text("partial")
    track(session, out, modes=("imu",), progress=False)
    assert not stale.exists() and (out / "joints_imu.csv").is_file()


def _locking_child(lock: Path):
    """A child process that takes ``lock``'s flock the way a staging run does, then sleeps."""
    code = ("import fcntl, sys, time\n"
            "f = open(sys.argv[1], 'w'); fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)\n"
            "print('locked', flush=True); time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(lock)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="flock and /proc/<pid>/stat (zombie state) are Linux's")
def test_staging_of_a_killed_unreaped_run_is_removed_and_a_live_one_kept(tmp_path):
    # A SIGKILLed run whose parent has not reaped it is a zombie: its pid still answers
    # kill(pid, 0), but its lock is gone, so its folder is stale.
    out = tmp_path / "out"
    dead, live = out / ".staging-1-1", out / ".staging-2-2"
    procs = []
    for d in (dead, live):
        d.mkdir(parents=True)
        (d / "joints_imu.csv").write_text("partial")
        procs.append(_locking_child(d / ".lock"))
    dead.rename(out / f".staging-{procs[0].pid}-1")
    live.rename(out / f".staging-{procs[1].pid}-2")
    dead, live = out / f".staging-{procs[0].pid}-1", out / f".staging-{procs[1].pid}-2"
    try:
        procs[0].kill()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # wait for the zombie state without reaping it
            with open(f"/proc/{procs[0].pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    break
            time.sleep(0.01)
        os.kill(procs[0].pid, 0)  # the zombie's pid still exists
        _Staging.remove_stale(out)
        assert not dead.exists()
        assert live.exists()
    finally:
        for p in procs:
            p.kill()
            p.wait()
