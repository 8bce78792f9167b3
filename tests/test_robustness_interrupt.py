"""Nothing lost: ``legtrack track`` killed with SIGKILL at several moments
leaves, for every output file, either the previous complete version or a complete new one
(or none), never a truncated file; temporary files are hidden (``.staging-*`` folders and
``.<name>.*.tmp`` files, docs/robustness.md) and never look like outputs."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
LEGTRACK = [sys.executable, "-m", "legtrack.cli.main"]


def _cmd(session, out):
    return LEGTRACK + ["track", str(session), "--out", str(out), "--modes", "imu", "--quiet"]


def _env():
    env = dict(os.environ)
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    return env


def _check_complete(out: Path, n_rows: int) -> dict:
    """Every visible file parses completely; returns ``{name: bytes}``."""
    found = {}
    for p in sorted(out.iterdir()):
        if p.name.startswith("."):
            continue                                   # a temp file / staging folder: not an output
        assert p.is_file(), p
        data = p.read_bytes()
        found[p.name] = data
        if p.suffix == ".csv":
            lines = data.decode("utf-8").splitlines()
            assert data.endswith(b"\n"), p
            assert len(lines) == 1 + n_rows, (p, len(lines))
            ncol = lines[0].count(",") + 1
            arr = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
            assert arr.shape == (n_rows, ncol), (p, arr.shape)
        elif p.suffix == ".json":
            run = json.loads(data)
            assert run["format"] == "legtrack-run/1"
        elif p.suffix == ".npz":
            with np.load(p) as z:
                for k in z.files:
                    z[k]
        elif p.suffix == ".trc":
            lines = data.decode("utf-8").splitlines()
            n = int(lines[2].split("\t")[2])
            rows = [ln for ln in lines[5:] if ln.strip()]
            assert n == n_rows and len(rows) == n_rows, p
            assert len({len(r.split("\t")) for r in rows}) == 1, p
        elif p.suffix == ".mot":
            from legtrack.io.opensim import read_mot
            t, cols, head = read_mot(p)
            assert int(head["nRows"]) == n_rows and len(t) == n_rows and all(len(v) == n_rows for v in cols.values())
        elif p.suffix == ".sto":
            from legtrack.io.opensim import read_quaternion_sto
            t, q, _ = read_quaternion_sto(p)
            assert len(t) == n_rows and all(v.shape == (n_rows, 4) for v in q.values()), p
        elif p.suffix == ".c3d":
            from legtrack.io.c3d import read_c3d
            ref = read_c3d(p)  # resampled onto whole periods over the recording (a gap: NaN samples)
            assert len(ref.time_s) >= n_rows - 2 and np.isfinite(ref.points_m).any(), p
        else:
            raise AssertionError(f"unexpected output {p.name}")
    return found


def test_killed_track_leaves_complete_files(simulated, tmp_path):
    from legtrack.io import read_session
    session = simulated("walk", duration_s=4.0, realism="clean", seed=1, render_video=False)
    n_rows = read_session(session).imu["thigh"].time_s.shape[0]
    out = tmp_path / "out"
    # Complete runs: the "previous outputs" (the second, warm run times a run).
    subprocess.run(_cmd(session, out), check=True, env=_env(), capture_output=True, timeout=120)
    t0 = time.perf_counter()
    subprocess.run(_cmd(session, out), check=True, env=_env(), capture_output=True, timeout=120)
    t_run = time.perf_counter() - t0
    before = _check_complete(out, n_rows)
    assert {"joints_imu.csv", "orientations_imu.csv", "fusion_flags_imu.csv", "diagnostics_imu.npz",
            "run.json"} <= set(before)
    # Killed runs over the same folder, at moments spread over a run (python start-up,
    # computing, writing the staging folder, committing).
    killed = 0
    for frac in (0.2, 0.35, 0.5, 0.65, 0.8, 0.9, 0.97):
        p = subprocess.Popen(_cmd(session, out), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(frac * t_run)
        p.send_signal(signal.SIGKILL)
        killed += p.wait(timeout=60) == -signal.SIGKILL
        now = _check_complete(out, n_rows)
        assert set(now) == set(before)                 # nothing vanished
        for name, data in now.items():
            if name != "run.json":                     # deterministic outputs: old == new
                assert data == before[name], name
    assert killed >= 3                                  # the kills hit running processes
    # A killed first run into an empty folder: complete files or none.
    fresh = tmp_path / "fresh"
    p = subprocess.Popen(_cmd(session, fresh), env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(0.8 * t_run)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=60)
    if fresh.exists():
        _check_complete(fresh, n_rows)
    # Left-overs of the killed runs are hidden staging folders only ...
    hidden = [q.name for q in out.iterdir() if q.name.startswith(".")]
    assert all(h.startswith(".staging-") for h in hidden), hidden
    # ... which the next complete run removes (their processes are gone).
    subprocess.run(_cmd(session, out), check=True, env=_env(), capture_output=True, timeout=120)
    assert not [q.name for q in out.iterdir() if q.name.startswith(".")]
    assert set(_check_complete(out, n_rows)) == set(before)


def test_fusion_result_write_is_atomic(tmp_path, monkeypatch):
    """A failure while FusionResult.write saves the npz leaves no partial file under an output name."""
    from legtrack.fusion.results import FusionResult
    from legtrack.fusion import FusionParams
    n = 5
    res = FusionResult(mode="imu", time_s=np.arange(n) * 0.01, q_world_thigh=np.tile([1.0, 0, 0, 0], (n, 1)),
                       q_world_shank=np.tile([1.0, 0, 0, 0], (n, 1)), p_world_joints_m=np.zeros((n, 3, 3)),
                       hip_source="none", x=np.zeros((n, 20)), p_diag=np.zeros((n, 20)), diagnostics={},
                       params=FusionParams.default(), flags=np.zeros(n, np.uint32))
    res.write(tmp_path)
    good = (tmp_path / "diagnostics_imu.npz").read_bytes()

    def boom(path, **kw):
        Path(path).write_bytes(b"PK\x03\x04 partial")
        raise OSError("disk full")
    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(OSError):
        res.write(tmp_path)
    assert (tmp_path / "diagnostics_imu.npz").read_bytes() == good
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_track_on_faulty_session_files_reports_faults(simulated, tmp_path):
    """Faults injected into the session FILES (empty gyro fields, a 0.5 s gap, an empty
    magnetometer column): ``legtrack track`` completes, every row is output, the flags file is
    written and run.json carries the fusion's warnings."""
    import shutil
    from legtrack.io import read_session
    src = simulated("walk", duration_s=4.0, realism="clean", seed=1, render_video=False)
    sess = tmp_path / "session"
    shutil.copytree(src, sess)
    p = sess / "imu" / "thigh.csv"
    lines = p.read_text().splitlines()
    body = lines[1:]
    t = np.array([float(ln.split(",")[0]) for ln in body])
    out_lines = [lines[0]]
    n_blank = 0
    for i, ln in enumerate(body):
        if 2.0 <= t[i] < 2.5:
            continue                                         # a 0.5 s gap
        f = ln.split(",")
        if 100 <= i < 105:
            f[1:4] = ["", "", ""]                            # empty gyro fields: NaN
            n_blank += 1
        f[7:10] = ["", "", ""]                               # no magnetometer
        out_lines.append(",".join(f))
    p.write_text("\n".join(out_lines) + "\n")
    n_rows = read_session(sess).imu["thigh"].time_s.shape[0]
    out = tmp_path / "out"
    r = subprocess.run(_cmd(sess, out), env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    _check_complete(out, n_rows)
    run = json.loads((out / "run.json").read_text())
    w = " | ".join(run["warnings"])
    assert "thigh IMU: samples rejected (5 non-finite)" in w and "gap(s) in the samples" in w, w
    flags = np.loadtxt(out / "fusion_flags_imu.csv", delimiter=",", skiprows=1)
    assert flags.shape[0] == n_rows and np.sum(flags[:, 2]) == n_blank          # thigh_rejected column
    j = np.loadtxt(out / "joints_imu.csv", delimiter=",", skiprows=1)
    assert np.all(np.isfinite(j))
    assert run["modes"]["imu"]["diagnostics"]["faults/recording_gap"]["true"] == 1
