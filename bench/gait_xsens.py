"""Gait events on the real Xsens OpenSense walking trial (right tibia, ../shared/data/xsens).

The export has acceleration and the on-board orientation matrix, no gyroscope: the
angular rate is the finite difference of consecutive orientations (rad/s, sensor frame),
its sagittal component the axis of largest variance, signed so that the larger peaks
(mid-swing) are positive. There is no event reference with the trial: what is checked is
the consistency of the strides and the delay from each initial contact to the tibia's
acceleration peak (the foot-strike impact), for both initial-contact features.

Run: ``PYTHONPATH=src python bench/gait_xsens.py``
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

FILE = "MT_012005D6_009-001_00B4227D.txt"


def read_export(path):
    """PacketCounter, Acc (N, 3) and the orientation matrices (N, 3, 3) of an MT Manager export."""
    lines = [x for x in Path(path).read_text().splitlines() if not x.startswith("//")]
    col = {h: i for i, h in enumerate(lines[0].split("\t"))}
    rows = [x.split("\t") for x in lines[1:] if x.strip()]
    acc = np.array([[float(r[col[f"Acc_{a}"]]) for a in "XYZ"] for r in rows])
    R = np.array([[[float(r[col[f"Mat[{i}][{j}]"]]) for j in (1, 2, 3)] for i in (1, 2, 3)] for r in rows])
    return np.array([int(r[col["PacketCounter"]]) for r in rows]), acc, R


def main() -> int:
    from legtrack.kinematics.stance import GaitEventParams, detect_gait_events, gait_parameters
    from legtrack.rotations import matrix_to_quat, quat_conj, quat_mul, quat_to_rotvec
    root = Path(__file__).resolve().parents[2] / "shared" / "data" / "xsens"
    if not (root / FILE).is_file():
        root = Path("/work/shared/data/xsens")
    pc, acc, R = read_export(root / FILE)
    t = (pc - pc[0]) / 100.0
    q = matrix_to_quat(R)
    w = quat_to_rotvec(quat_mul(quat_conj(q[:-1]), q[1:])) * 100.0
    w = np.vstack([w, w[-1]])
    ax = int(np.argmax(w.var(axis=0)))
    ws = w[:, ax] * (1.0 if w[:, ax].max() > -w[:, ax].min() else -1.0)
    am = np.linalg.norm(acc, axis=1)
    print(f"{FILE}: {len(t)} rows, {t[-1]:.1f} s; sagittal axis {ax}, rate {ws.min():.2f}..{ws.max():.2f} rad/s")
    for feature in ("zero_crossing", "minimum"):
        ev = detect_gait_events(t, ws, GaitEventParams(ic_feature=feature))
        g = gait_parameters(ev)
        delay = []
        for ic in ev.initial_contact_s:
            m = (t >= ic - 0.1) & (t <= ic + 0.25)
            delay.append(t[np.flatnonzero(m)[np.argmax(am[m])]] - ic)
        d = 1e3 * np.array(delay)
        print(f"  IC at the {feature}: {g['initial_contacts']} IC, {g['toe_offs']} TO, {g['strides']} strides; "
              f"stride {g['stride_time_s']['mean']:.2f} +- {g['stride_time_s']['sd']:.2f} s, "
              f"stance {g['stance_percent']['mean']:.1f} +- {g['stance_percent']['sd']:.1f} %, "
              f"cadence {g['cadence_steps_min']['mean']:.1f} steps/min; "
              f"IC -> tibia |acc| peak median {np.median(d):+.0f} ms (range {d.min():+.0f}..{d.max():+.0f})")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
    sys.exit(main())
