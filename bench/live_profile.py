"""Where a live IMU sample's time goes: a simulated walk (camera joints synthesised at
30 Hz, no video) streamed through :class:`~legtrack.live.LiveFusion` as fast as possible
(``bench/latency.py``'s long stream), with the engine's own per-step timers
(``time.perf_counter`` and ``time.thread_time`` around each step) and, with ``--profile``,
under cProfile (which slows every Python call: its times are shares, not latencies).

Run alone: ``.venv/bin/python bench/live_profile.py [--minutes 1] [--backend numba|numpy] [--profile]``.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
import latency  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=1.0)
    p.add_argument("--backend", default="numba", choices=("numba", "numpy"))
    p.add_argument("--profile", action="store_true", help="run under cProfile and print the top functions")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--workdir", type=Path)
    a = p.parse_args()
    common.pin_threads()
    wd = a.workdir or Path(tempfile.mkdtemp(prefix="legtrack_profile_"))
    wd.mkdir(parents=True, exist_ok=True)
    latency.long_stream(wd, 0.05, a.backend)          # compile / load every kernel first
    prof = cProfile.Profile() if a.profile else None
    if prof is not None:
        prof.enable()
    r = latency.long_stream(wd, a.minutes, a.backend)
    if prof is not None:
        prof.disable()
    n_rows = r["rows"]
    print(f"{a.minutes:g} min stream, backend {a.backend}: {n_rows} rows, {r['all']['n']} IMU samples, "
          f"{r['wall_s']:.1f} s wall{' (under cProfile)' if prof else ''}")
    print(f"per IMU sample (push + poll): CPU p50 {r['all_cpu']['p50_ms']} ms, p99 {r['all_cpu']['p99_ms']} ms, "
          f"mean {r['all_cpu']['mean_ms']} ms; wall p50 {r['all']['p50_ms']} ms, p99 {r['all']['p99_ms']} ms")
    imu_steps = ("push_imu", "imu_update", "knee_inputs", "knee_update", "row", "hip_row")
    rows = []
    total = 0.0
    for k, v in r["steps_cpu"].items():
        per_row = v["mean_ms"] * v["n"] / n_rows if v["n"] else 0.0
        if k in imu_steps:
            total += per_row
        rows.append([k, v["n"], v["p50_ms"], v["p99_ms"], v["mean_ms"], round(per_row, 4)])
    print(common.md_table(["step (CPU)", "n", "p50 ms", "p99 ms", "mean ms", "ms per thigh row"], rows))
    print(f"the IMU steps ({', '.join(imu_steps)}) take {total:.4f} ms per thigh row of "
          f"{2 * r['all_cpu']['mean_ms']:.4f} ms (push + poll of a thigh and a shank sample); the rest is the "
          "event loop itself and the camera events the polls run (camera_update, hip_camera: per frame)")
    if prof is not None:
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(a.top)
        print(out.getvalue())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
