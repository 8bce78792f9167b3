"""Long recordings: run the fusion on a long simulated session and report
peak memory and output completeness. Run manually:

    NUMBA_CACHE_DIR=.numba_cache .venv/bin/python tests/long_recording_check.py --duration 3600

Each stage runs in its own child process, and its peak RSS is that process's own high-water mark
(``VmHWM`` in ``/proc/self/status``). Not ``getrusage(RUSAGE_SELF).ru_maxrss``: Linux carries the
high-water mark across ``exec``, so a child started by a large parent (a test runner deep in a
suite) reports at least the parent's size. The stages: ``simulate`` (the simulator, not ours), ``camera`` (truth ->
synthetic camera joints, without rendering), ``fusion`` (read_session + run_fusion in fusion
mode + FusionResult.write: what ``legtrack track`` does after the camera stage; its figure
``peak_rss_mb_before_truth`` is taken before the truth is read for the error). Prints one
JSON object; ``tests/test_robustness_long.py`` runs it on a 5-minute session.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _peak_rss_mb() -> float:
    """This process's own peak resident set (MB): ``VmHWM``, or ``ru_maxrss`` without ``/proc``."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _stage(name: str, work: str, duration: float) -> dict:

    import numpy as np
    t0 = time.perf_counter()
    out: dict = {}
    if name == "simulate":
        from legtrack.simulate import simulate_session
        simulate_session(Path(work) / "session", scenario="walk", seed=1, duration_s=duration, realism="lab",
                         render_video=False, variety="fixed")
    elif name == "camera":
        from legtrack.simulate import read_truth, synthesize_camera_joints
        truth = read_truth(Path(work) / "session")
        cam = synthesize_camera_joints(truth, sigma_depth_m=0.04, seed=0)
        np.savez(Path(work) / "camera.npz", time_s=cam.time_s, p=cam.p_camera_joints_m, m=cam.p_camera_markers_m,
                 c=cam.cov_camera_joints_m2, uv=cam.uv_px, q=truth.camera.q_world_camera,
                 pc=truth.camera.p_world_camera_m)
        out["frames"] = int(cam.time_s.shape[0])
    elif name == "fusion":
        import dataclasses
        import warnings

        from legtrack.fusion import FusionGeometry, run_fusion
        from legtrack.io import read_session
        from legtrack.types import CameraJoints
        session = read_session(Path(work) / "session")
        z = np.load(Path(work) / "camera.npz")
        cam = CameraJoints(z["time_s"], z["p"], z["m"], z["c"], z["uv"])
        geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=z["q"],
                                  p_world_camera_m=z["pc"])
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            t1 = time.perf_counter()
            res = run_fusion(session, cam, "fusion", geometry=geo)
            out["run_fusion_s"] = time.perf_counter() - t1
        res.write(Path(work) / "results")
        rows_nan = ~np.all(np.isfinite(res.p_world_joints_m.reshape(len(res.time_s), -1)), axis=1)
        out.update(rows=int(res.time_s.shape[0]), thigh_samples=int(session.imu["thigh"].time_s.shape[0]),
                   nan_rows=int(rows_nan.sum()), nan_rows_unflagged=int((rows_nan & (res.flags == 0)).sum()),
                   fault_counts={k: v for k, v in res.fault_counts.items() if v},
                   warnings=[str(x.message) for x in w])
        out["peak_rss_mb_before_truth"] = _peak_rss_mb()
        out["files"] = sorted(p.name for p in (Path(work) / "results").iterdir())
        if duration > 600:          # the 1 kHz truth of a long session is large: no error figure
            out["wall_s"] = time.perf_counter() - t0
            out["peak_rss_mb"] = out["peak_rss_mb_before_truth"]
            return out
        from legtrack.simulate import read_truth
        del session
        truth = read_truth(Path(work) / "session")
        e = np.linalg.norm(res.p_world_joints_m - truth.interp("p_world_joints_m", res.time_s), axis=-1)
        m = res.time_s > 5.0
        out["rmse_cm"] = dict(zip(("hip", "knee", "ankle"), (100 * np.sqrt(np.nanmean(e[m] ** 2, axis=0))).round(2).tolist()))
    out["wall_s"] = time.perf_counter() - t0
    out["peak_rss_mb"] = _peak_rss_mb()
    return out


def check(duration_s: float, work: str | None = None) -> dict:
    """Run the three stages in child processes; returns ``{stage: figures}``."""
    env = dict(os.environ)
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    own = work is None
    tmp = tempfile.TemporaryDirectory() if own else None
    work = tmp.name if own else work
    report = {"duration_s": duration_s}
    try:
        # "fusion" twice: the first child fills numba's cache if anything was not compiled yet, so
        # the second's peak memory is the fusion's own, not the compiler's
        for stage in ("simulate", "camera", "fusion", "fusion"):
            r = subprocess.run([sys.executable, __file__, "--stage", stage, "--work", work, "--duration",
                                str(duration_s)], env=env, capture_output=True, text=True, check=True)
            report[stage] = json.loads(r.stdout.strip().splitlines()[-1])
    finally:
        if tmp is not None:
            tmp.cleanup()
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0, help="session length, s")
    ap.add_argument("--stage", choices=("simulate", "camera", "fusion"), help="(internal) run one stage")
    ap.add_argument("--work", help="(internal) work folder")
    a = ap.parse_args(argv)
    if a.stage:
        print(json.dumps(_stage(a.stage, a.work, a.duration)))
        return 0
    print(json.dumps(check(a.duration), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
