"""Camera-pose states (docs/model.md, section 6b): the fusion with the camera orientation
written as simulated and written 2 deg off, with and without the states.

``python bench/camera_pose.py [--scenario walk] [--realism clean] [--seeds 100,101,102,103]
[--workdir DIR]``: simulates each seed (no video; camera joints synthesised from the truth
with 0.5 px and 1.5 cm of depth noise), writes the camera orientation 2 deg off about an
axis drawn from the seed (the camera joints unchanged), runs :func:`legtrack.fusion.run_fusion`
per variant and prints the hip / knee / ankle 3D RMSE after the static start + 1 s (cm)
and the final ``delta`` against the written error (deg, world: north, east, down). Use
tuning seeds (100-149).
"""
from __future__ import annotations

import argparse
import dataclasses
import tempfile
import warnings
from pathlib import Path

import numpy as np

VARIANTS = {
    "off": {},
    "on": {"camera_tilt_sigma0_rad": 0.02},
    "on, no mounting states": {"camera_tilt_sigma0_rad": 0.02, "mount_sigma0_rad": 0.0},
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/camera_pose.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="walk", choices=("walk", "run"))
    ap.add_argument("--realism", default="clean", choices=("clean", "lab"))
    ap.add_argument("--seeds", default="100,101,102,103")
    ap.add_argument("--workdir", default=None)
    a = ap.parse_args(argv)
    from legtrack.fusion import FusionGeometry, FusionParams, run_fusion
    from legtrack.io import read_session
    from legtrack.rotations import quat_from_rotvec, quat_mul
    from legtrack.simulate import read_truth, simulate_session, synthesize_camera_joints
    warnings.simplefilter("ignore")
    work = Path(a.workdir or tempfile.mkdtemp(prefix="camera_pose_"))
    print("seed | variant | pose | hip / knee / ankle cm | delta deg | written error deg")
    for seed in (int(s) for s in a.seeds.split(",")):
        out = work / f"{a.scenario}_{a.realism}_{seed}"
        if not (out / "session.toml").exists():
            simulate_session(out, scenario=a.scenario, seed=seed, realism=a.realism, render_video=False, variety="fixed")
        truth, session = read_truth(out), read_session(out)
        cam = synthesize_camera_joints(truth, sigma_depth_m=0.015, sigma_px=0.5, seed=seed)
        c = truth.camera
        exact = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=c.q_world_camera,
                                    p_world_camera_m=c.p_world_camera_m)
        ax = np.random.default_rng(seed).normal(size=3)
        err = np.radians(2.0) * ax / np.linalg.norm(ax)
        off2 = dataclasses.replace(exact, q_world_camera=quat_mul(quat_from_rotvec(-err), c.q_world_camera))
        t0 = float(truth.static_s) + 1.0
        for name, kw in VARIANTS.items():
            for pose, geo, e in (("exact", exact, np.zeros(3)), ("2 deg off", off2, err)):
                r = run_fusion(session, cam, "fusion", FusionParams.default().with_(**kw), geometry=geo)
                m = (r.time_s >= t0) & np.all(np.isfinite(r.p_world_joints_m.reshape(len(r.time_s), -1)), axis=1)
                d = r.p_world_joints_m[m] - truth.interp("p_world_joints_m", r.time_s[m])
                rms = 100 * np.sqrt(np.mean(np.sum(d ** 2, axis=-1), axis=0))
                delta = r.diagnostics["camera_pose"]["delta_rad"][-1] if "camera_pose" in r.diagnostics else np.zeros(3)
                print(f"{seed} | {name} | {pose} | {' / '.join(f'{v:.2f}' for v in rms)} | "
                      f"{np.round(np.degrees(delta), 2)} | {np.round(np.degrees(e), 2)}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
