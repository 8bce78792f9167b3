"""The reprojection hips' depth scale from the camera's own hip depths: variants on the tuning family.

    python bench/hip_scale_tuning.py --variety fixed            # the 8 cached tuning sessions of bench/validation.py
    python bench/hip_scale_tuning.py --variety wide --names walk-lab-102 run-lab-103

Each tuning session (``bench/validation.py``'s cache) is tracked once by
:func:`legtrack.camera.track_camera` (default preset; the camera joints kept in ``--work``), then
:func:`legtrack.fusion.run_fusion` runs every variant of :data:`VARIANTS` (``FusionParams``
``hip_depth_scale_sigma`` / ``hip_camera_depth_scale_sigma``, docs/model.md section 7e) on
the same camera joints, and the IMU-only mode once. Figures: 3D RMSE (cm) against
``truth.npz`` over the moving part's rows within 0.1 s of an accepted camera frame (the
validation's "rows with the camera"); the camera-only mode's joints at its frames of the
moving part. Per session the lab comparisons as ``bench/validation.py`` counts them (fusion
below camera-only on hip, knee, ankle and below IMU-only on knee, ankle). Per reprojection
hip set of markers, the depth bias (camera z) of the reprojection hips through the fused
chain and of the camera's own hip depth against the truth. Tuning family only.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validation as V  # noqa: E402
from clean_fusion_budget import CAMERA_NEAR_S  # noqa: E402
from common import md_table  # noqa: E402
from reprojection_tuning import camera_joints  # noqa: E402

#: name -> FusionParams fields changed from the default.
VARIANTS = {
    "off (default)": {},
    "sigma_r 0.02, sigma_a 0.001": {"hip_depth_scale_sigma": 0.02, "hip_camera_depth_scale_sigma": 0.001},
    "sigma_r 0.02, sigma_a 0.005": {"hip_depth_scale_sigma": 0.02, "hip_camera_depth_scale_sigma": 0.005},
    "sigma_r 0.02, sigma_a 0.01": {"hip_depth_scale_sigma": 0.02, "hip_camera_depth_scale_sigma": 0.01},
    "sigma_r 0.02, sigma_a 0.02": {"hip_depth_scale_sigma": 0.02, "hip_camera_depth_scale_sigma": 0.02},
}
JOINTS = ("hip", "knee", "ankle")


def _rows_with_camera(r, t_from):
    cd = r.diagnostics["camera"]
    t_acc = np.sort(np.asarray(cd["time_s"], float)[np.asarray(cd["gate_open"], bool)])
    t = r.time_s
    ok = (t >= t_from) & np.all(np.isfinite(r.p_world_joints_m[:, 2]), axis=1)
    if not t_acc.shape[0]:
        return ok & False
    k = np.clip(np.searchsorted(t_acc, t), 1, t_acc.shape[0]) - 1
    d = np.minimum(np.abs(t - t_acc[k]), np.abs(t - t_acc[np.minimum(k + 1, t_acc.shape[0] - 1)]))
    return ok & (d <= CAMERA_NEAR_S)


def _rms3(e):
    """3D RMSE (cm) over the finite rows of ``e (n, 3)`` m (a reference hip has gaps)."""
    e = e[np.all(np.isfinite(e), axis=1)]
    return float(100 * np.sqrt(np.mean(np.sum(e ** 2, axis=-1)))) if e.shape[0] else float("nan")


def evaluate(session_dir: Path, cam, variants: dict) -> dict:
    """``{variant: {joint: cm}}``, ``"camera"`` and ``"imu"`` figures, and the depth biases."""
    from legtrack.fusion import run_fusion
    from legtrack.fusion.params import FusionGeometry, FusionParams
    from legtrack.io import read_session
    from legtrack.rotations import quat_to_matrix
    from legtrack.simulate import read_truth
    truth = read_truth(session_dir)
    session = read_session(session_dir)
    geo = FusionGeometry.from_session(session)
    t_from = float(truth.static_s) + float(truth.params.get("ramp_s", 0.0))
    out = {}
    rows = None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        imu = run_fusion(session, None, "imu", FusionParams.default())
        for name, ov in variants.items():
            r = run_fusion(session, cam, "fusion", dataclasses.replace(FusionParams.default(), **ov), imu=imu)
            P = truth.interp("p_world_joints_m", r.time_s)
            if rows is None:
                rows = _rows_with_camera(r, t_from)
            out[name] = {j: _rms3(r.p_world_joints_m[rows, k] - P[rows, k]) for k, j in enumerate(JOINTS)}
    P = truth.interp("p_world_joints_m", imu.time_s)
    out["imu"] = {j: _rms3(imu.p_world_joints_m[rows, k] - P[rows, k]) for k, j in enumerate(JOINTS)}
    tf = np.asarray(cam.time_s, float)
    R_wc, p_wc = quat_to_matrix(geo.q_world_camera), np.asarray(geo.p_world_camera_m, float)
    pc = np.asarray(cam.p_camera_joints_m, float) @ R_wc.T + p_wc
    Pf = truth.interp("p_world_joints_m", tf)
    out["camera"] = {}
    for k, j in enumerate(JOINTS):
        m = (tf >= t_from) & np.all(np.isfinite(pc[:, k]), axis=1)
        out["camera"][j] = _rms3(pc[m, k] - Pf[m, k])
    return out


def lab_losses(fig: dict, variant: str) -> list:
    """The lost comparisons of a session's figures for ``variant``."""
    f = fig[variant]
    lost = [f"{j} vs camera" for j in JOINTS if not f[j] < fig["camera"][j]]
    return lost + [f"{j} vs imu" for j in ("knee", "ankle") if not f[j] < fig["imu"][j]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, default=V.default_cache(), help="bench/validation.py's session cache")
    ap.add_argument("--variety", choices=("wide", "fixed"), default="wide")
    ap.add_argument("--work", type=Path, default=Path("/tmp/legtrack-hip-scale"),
                    help="where the camera joints are kept between runs (per variety)")
    ap.add_argument("--names", nargs="+", default=None, help="these tuning sessions (default: the first 8)")
    a = ap.parse_args(argv)
    root = V.cache_root(a.cache, a.variety, V.DURATION_S) / "tuning"
    names = a.names or [s.name for s in V.family_specs("tuning", V.FAMILY_SEEDS["tuning"][:V.TUNING_SESSIONS])]
    figs = {}
    for name in names:
        figs[name] = evaluate(root / name, camera_joints(root / name, a.work / a.variety), VARIANTS)
        print(name, {k: {j: round(v, 2) for j, v in f.items()} for k, f in figs[name].items()}, flush=True)
    head = ["variant"] + list(names) + ["clean knee / ankle median", "lab comparisons won"]
    body = []
    for v in list(VARIANTS) + ["camera", "imu"]:
        cells = [" / ".join(f"{figs[n][v][j]:.2f}" for j in JOINTS) for n in names]
        clean = [n for n in names if "-clean-" in n]
        lab = [n for n in names if "-lab-" in n]
        med = " / ".join(f"{np.median([figs[n][v][j] for n in clean]):.2f}" for j in ("knee", "ankle")) if clean else "-"
        won = (f"{5 * len(lab) - sum(len(lab_losses(figs[n], v)) for n in lab)} of {5 * len(lab)}"
               if v in VARIANTS else "-")
        body.append([v] + cells + [med, won])
    print(f"\n{a.variety} tuning sessions, hip / knee / ankle 3D RMSE (cm), rows with the camera\n")
    print(md_table(head, body))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
