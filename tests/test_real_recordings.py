"""The walk-through of docs/real-recordings.md on a session exported in the vendors' formats.

A simulated session is written as a lab would bring it (two Xsens MT Manager exports, a
Vicon Nexus CSV with Vicon labels, z up, mm, a webcam video with its frame times on its
own clock, hand-measured notes without the sensors' mountings), imported with
``legtrack import xsens``, tracked and evaluated; its accuracy must match the same
session tracked directly.

- ``test_import_round_trip_tracks_like_the_session``: clocks declared on import, the
  mountings nominal: every file of the import equals the simulator's up to rounding, and
  the scores match to ``TOLERANCE_CM``.
- ``test_walk_through``: the whole walk-through with nothing declared: random mountings
  found by ``calibrate mounting``, the webcam's and Vicon's offsets and drifts estimated
  by ``track``; the fusion scores within ``FUSION_TOLERANCE`` of the same session tracked
  with its true mountings and clocks.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from legtrack.cli.main import main
from legtrack.evaluation import evaluate
from legtrack.io import read_session
from legtrack.io.validate import validate_session
from legtrack.pipeline import track
from legtrack.simulate.vendor import export_vendor

#: Fusion and IMU-only 3D RMSE (cm) of the imported session against the direct one: the
#: files round the samples (6 decimals, 0.1 ms sample times, 1e-5 mm) and shift the clock
#: by under 5 ms, nothing else.
TOLERANCE_CM = 0.15


def import_command(lab, w, out):
    """The import of the walk-through, with the clocks declared (from export.json)."""
    return ["import", "xsens", *w["xsens"].values(), "--thigh", w["device_ids"][0], "--shank", w["device_ids"][1],
            "--template", w["lab_notes"], "--video", w["video"], "--frames", w["frames"],
            "--camera-clock", "own", "--camera-offset-s", repr(w["camera_offset_s"]),
            "--camera-drift-ppm", repr(w["camera_drift_ppm"]),
            "--reference", w["nexus"], "--labels", w["labels"], "--reference-up", "z",
            "--reference-heading-deg", repr(w["reference_heading_deg"]),
            "--reference-clock", "own", "--reference-offset-s", repr(w["reference_offset_s"]),
            "--reference-drift-ppm", repr(w["reference_drift_ppm"]), "--apply-clocks", "--out", str(out)]


#: Walk-through against the direct run with the true mountings and clocks: the final
#: (fusion) knee and ankle 3D RMSE within this fraction, plus 0.05 cm. (The IMU-only mode
#: integrates the mounting found, a degree or two from the true one, and is printed only.)
FUSION_TOLERANCE = 0.10


def _rmse(session, results):
    r = evaluate(session, results)
    return {m: {j: r.position["all"][m]["joints"][j]["norm"] for j in ("knee", "ankle")} for m in ("imu", "fusion")}


def test_import_round_trip_tracks_like_the_session(simulated, shared_dir, tmp_path, capsys):
    sim = simulated("walk", duration_s=10.0, realism="clean", seed=7)
    lab = tmp_path / "lab"
    w = export_vendor(sim, lab)
    assert json.loads((lab / "export.json").read_text())["labels"] == "hip=RHJC,knee=RKNE+RKNM,ankle=RANK+RMED"
    notes = (lab / "lab_notes.toml").read_text()
    assert "q_segment_sensor" not in notes and "clock" not in notes       # mountings and clocks unknown
    text = (lab / "xsens" / "MT_walk-000_00B4A001.txt").read_text()
    assert "\n00000\t" in text and "\n65535\t" in text                    # the packet counter wraps

    out = tmp_path / "imported"
    assert main(import_command(lab, w, out)) == 0
    printed = capsys.readouterr().out
    assert "legtrack validate: valid" in printed and "Vicon Nexus CSV" in printed
    assert not validate_session(out).problems
    import subprocess
    import sys
    r = subprocess.run([sys.executable, str(shared_dir / "tools" / "spec_check.py"), str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout
    a, b = read_session(sim), read_session(out)
    for seg in ("thigh", "shank"):
        np.testing.assert_allclose(b.imu[seg].time_s, a.imu[seg].time_s - w["session_shift_s"], atol=6e-5)
        np.testing.assert_allclose(b.imu[seg].gyr_rad_s, a.imu[seg].gyr_rad_s, atol=6e-7)
        np.testing.assert_allclose(b.imu[seg].mag_uT, a.imu[seg].mag_uT, atol=5e-5)
    ra = a.reference.to_world(a.config.reference)
    rb = b.reference.to_world(b.config.reference)
    np.testing.assert_allclose(b.reference.time_s, a.reference.time_s - w["session_shift_s"], atol=1e-9)
    np.testing.assert_allclose(rb, ra, atol=1e-7, equal_nan=True)          # Z-up mm -> NED m, knee = mean
    frames_sim = a.frame_times_s if a.config.camera is None or not hasattr(a.config.camera, "clock") else \
        a.config.camera.clock.to_session(a.frame_times_s)
    np.testing.assert_allclose(b.frame_times_s, frames_sim - w["session_shift_s"], atol=1e-6)

    modes = ("imu", "fusion")
    track(sim, tmp_path / "res_direct", modes=modes, progress=False)
    track(out, tmp_path / "res_imported", modes=modes, progress=False)
    direct, imported = _rmse(sim, tmp_path / "res_direct"), _rmse(out, tmp_path / "res_imported")
    print(f"direct {direct}\nimported {imported}")
    for m in modes:
        for j in ("knee", "ankle"):
            assert abs(imported[m][j] - direct[m][j]) < TOLERANCE_CM, (m, j, direct, imported)


def _with_true_setup(src, dst):
    """A copy of a simulated session with its true mountings written (its clocks are declared)."""
    import shutil
    from dataclasses import replace

    from legtrack.io import read_session_config, write_session_config
    from legtrack.simulate import read_truth
    shutil.copytree(src, dst)
    cfg, truth = read_session_config(dst), read_truth(dst)
    imus = {s: replace(cfg.imus[s], q_segment_sensor=getattr(truth, f"q_segment_sensor_{s}")) for s in cfg.imus}
    write_session_config(dst, replace(cfg, imus=imus))
    return dst


@pytest.mark.slow
def test_walk_through(simulated, tmp_path, capsys):
    sim = simulated("walk", duration_s=16.0, realism="clean", seed=7, mounting="random",
                    camera_clock_offset_s=0.137, camera_clock_drift_ppm=80.0,
                    reference_clock_offset_s=0.25, reference_clock_drift_ppm=-40.0, clock_declared=True)
    w = export_vendor(sim, tmp_path / "lab")
    out = tmp_path / "walk01"
    assert main(["import", "xsens", *w["xsens"].values(), "--thigh", w["device_ids"][0], "--shank",
                 w["device_ids"][1], "--template", w["lab_notes"], "--video", w["video"], "--frames", w["frames"],
                 "--reference", w["nexus"], "--labels", w["labels"], "--reference-up", "z",
                 "--reference-heading-deg", repr(w["reference_heading_deg"]), "--out", str(out)]) == 0
    assert "clock unknown" in capsys.readouterr().out
    assert main(["calibrate", "mounting", str(out)]) == 0
    assert "quality" in capsys.readouterr().out
    modes = ("imu", "fusion")
    info = track(out, tmp_path / "res_walk", modes=modes, progress=False)
    track(_with_true_setup(sim, tmp_path / "direct"), tmp_path / "res_direct", modes=modes, progress=False)
    run = json.loads((tmp_path / "res_walk" / "run.json").read_text())
    print(json.dumps({k: v for k, v in run.items() if "clock" in k}, default=str)[:600])
    direct, walk = _rmse(tmp_path / "direct", tmp_path / "res_direct"), _rmse(out, tmp_path / "res_walk")
    print(f"direct {direct}\nwalk-through {walk}")
    for j in ("knee", "ankle"):
        assert walk["fusion"][j] <= (1 + FUSION_TOLERANCE) * direct["fusion"][j] + 0.05, (j, direct, walk)
    assert info["modes"]["fusion"]["samples"] > 0


def test_overlay_draws_results_at_the_frames_session_times(tmp_path):
    """The overlay matches frames to joints on the session clock: the run's camera clock, else the declared one."""
    from types import SimpleNamespace

    from legtrack.camera.overlay import _session_frame_times
    from legtrack.io.model import ClockConfig
    cam = SimpleNamespace(clock=ClockConfig("own", 0.5, 100.0))
    t = np.array([0.5, 1.5001])
    np.testing.assert_allclose(_session_frame_times(cam, t, tmp_path), [0.0, 1.0], atol=1e-12)
    (tmp_path / "run.json").write_text(json.dumps({"clocks": {"camera": {"applied": True, "offset_s": 0.25,
                                                                         "drift_ppm": 0.0}}}))
    np.testing.assert_allclose(_session_frame_times(cam, t, tmp_path), [0.25, 1.2501], atol=1e-12)
    cam = SimpleNamespace(clock=ClockConfig("unknown"))
    (tmp_path / "run.json").unlink()
    np.testing.assert_array_equal(_session_frame_times(cam, t, tmp_path), t)
