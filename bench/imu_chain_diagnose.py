"""Per-second diagnosis of one simulated session's IMU-only chain: ours (split) against VQF online.

Usage (from the repository root)::

    .venv/bin/python bench/imu_chain_diagnose.py 911 [--workdir DIR] [--segment thigh]

The session is drawn as ``bench/imu_chain.py`` draws it (random mountings; an existing
``--workdir`` of that bench is reused). Printed:

- the knee / ankle 3D RMSE of the chain driven by each method, split into the error of the
  chain driven by the true sensor orientations against the true joints (``floor``: the
  soft-tissue artefact), the method's own part (its chain against the truth-driven chain) and
  the cross term ``2 mean(e_own . e_floor)`` (cm^2): total^2 = floor^2 + own^2 + cross;
- per second, for ``--segment``: heading and inclination RMSE of both methods (deg), the
  fraction of samples each flags as rest and as magnetically disturbed, the mean error of each
  gyro-bias estimate against the simulator's (deg/s), the largest deviation of the true field
  at the sensor from the earth field (norm %, dip deg), its azimuth turn (deg), and the mean
  error of the heading that the magnetometer implies through the split filter's 6D estimate
  (deg).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import imu_chain as ic  # noqa: E402

from legtrack.fusion.chain import interp_quats, joint_positions, q_world_segment_from_sensor  # noqa: E402
from legtrack.imu.metrics import orientation_errors_rad  # noqa: E402
from legtrack.imu.split import split_orientation  # noqa: E402
from legtrack.rotations import quat_conj, quat_mul, quat_rotate  # noqa: E402


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=-1))))


def _wrap_deg(x):
    return np.degrees((x + np.pi) % (2 * np.pi) - np.pi)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("seed", type=int)
    ap.add_argument("--workdir", default=None, help="bench/imu_chain.py's --workdir (default: a temporary folder)")
    ap.add_argument("--segment", choices=ic.SEGMENTS, default="thigh")
    args = ap.parse_args(argv)
    import vqf
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    with tempfile.TemporaryDirectory(prefix="imu_diag_") as tmp:
        sdir = ic.simulate(Path(args.workdir or tmp), args.seed, None, "random", None)
        session, truth = read_session(sdir), read_truth(sdir)
        field = np.asarray(session.config.world.magnetic_field_uT, float)
        gravity = float(session.config.world.gravity_m_s2)
        t = session.imu["thigh"].time_s
        joints = truth.interp("p_world_joints_m", t)
        q_mount = {s: np.asarray(getattr(truth, f"q_segment_sensor_{s}"), float) for s in ic.SEGMENTS}
        runs = {}
        for s in ic.SEGMENTS:
            rec = session.imu[s]
            ts = float(np.median(np.diff(rec.time_s)))
            out = vqf.VQF(ts).updateBatch(*(np.ascontiguousarray(x, float) for x in
                                            (rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT)))
            runs[s] = {"true": truth.interp(f"q_world_sensor_{s}", rec.time_s),
                       "split": split_orientation(rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT, field),
                       "vqf": out, "q_vqf": ic.orientation("vqf", rec, field, gravity)}

        def chain(key):
            q = {}
            for s in ic.SEGMENTS:
                r = runs[s]
                qs = r["true"] if key == "true" else (r["split"].q_world_sensor if key == "split" else r["q_vqf"])
                qs = q_world_segment_from_sensor(qs, q_mount[s])
                rt = session.imu[s].time_s
                q[s] = qs if np.array_equal(rt, t) else interp_quats(rt, qs, t)
            return joint_positions(joints[:, 0], q["thigh"], q["shank"], truth.thigh_length_m, truth.shank_length_m)

        p_true = chain("true")
        p = {m: chain(m) for m in ("split", "vqf")}
        print(f"session {args.seed} ({truth.scenario} {truth.realism}), {t[-1] - t[0]:.0f} s")
        for j, name in ((1, "knee"), (2, "ankle")):
            e_floor = p_true[:, j] - joints[:, j]
            line = f"{name}: floor {100 * _rms(e_floor):.2f} cm"
            for m in ("split", "vqf"):
                e_own = p[m][:, j] - p_true[:, j]
                line += (f" | {m}: total {100 * _rms(e_own + e_floor):.2f}, own {100 * _rms(e_own):.2f}, "
                         f"cross {2e4 * np.mean(np.sum(e_own * e_floor, axis=-1)):+.2f} cm^2")
            print(line)
        seg = args.segment
        r, rec = runs[seg], session.imu[seg]
        ts_ = rec.time_s
        bias_true = truth.interp(f"gyr_bias_{seg}_rad_s", ts_)
        m_world = truth.interp(f"mag_world_{seg}_uT", ts_)
        fn, dip0 = np.linalg.norm(field), np.arcsin(field[2] / np.linalg.norm(field))
        az0 = np.arctan2(field[1], field[0])
        q6 = r["split"].q6_world_sensor
        m_e = quat_rotate(q6, rec.mag_uT)
        e_h = quat_mul(r["true"], quat_conj(q6))
        mag_heading_err = _wrap_deg(az0 - np.arctan2(m_e[:, 1], m_e[:, 0]) - 2 * np.arctan2(e_h[:, 3], e_h[:, 0]))
        print(f"\n{seg}, per second: heading / inclination RMSE split, vqf (deg) | rest split, vqf | disturbed split, "
              "vqf | bias error split, vqf (deg/s) | field norm %, dip deg, azimuth deg | magnetometer heading error "
              "(deg)")
        for k in range(int(ts_[-1]) + 1):
            w = (ts_ >= k) & (ts_ < k + 1)
            if not w.any():
                continue
            _, hs, is_ = orientation_errors_rad(r["split"].q_world_sensor[w], r["true"][w])
            _, hv, iv = orientation_errors_rad(r["q_vqf"][w], r["true"][w])
            d = lambda x: np.degrees(np.sqrt(np.mean(x * x)))  # noqa: E731
            be_s = np.degrees(np.linalg.norm(r["split"].bias_rad_s[w] - bias_true[w], axis=1).mean())
            be_v = np.degrees(np.linalg.norm(r["vqf"]["bias"][w] - bias_true[w], axis=1).mean())
            mw = m_world[w]
            mn = np.linalg.norm(mw, axis=1)
            print(f"{k:4d} | {d(hs):5.2f} {d(is_):5.2f}  {d(hv):5.2f} {d(iv):5.2f} | {r['split'].rest[w].mean():.1f} "
                  f"{r['vqf']['restDetected'][w].mean():.1f} | {r['split'].mag_disturbed[w].mean():.1f} "
                  f"{r['vqf']['magDistDetected'][w].mean():.1f} | {be_s:.3f} {be_v:.3f} | "
                  f"{100 * np.abs(mn / fn - 1).max():4.1f} {np.degrees(np.abs(np.arcsin(mw[:, 2] / mn) - dip0)).max():4.1f} "
                  f"{np.mean(_wrap_deg(np.arctan2(mw[:, 1], mw[:, 0]) - az0)):+5.1f} | {mag_heading_err[w].mean():+5.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
