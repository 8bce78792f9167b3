"""The simulator's output before and after a change: the same bytes, and the CPU it took.

``run OUT``: simulates six sessions into ``OUT`` (the demo's walk and run as ``legtrack demo``
makes them, the warm-up's 2 s lab run, a 5 s lab run with lighting drift, the occluding arm and
dropouts, a 5 s textured lab walk with the distractor, a 4 s clean walk in FFV1) and writes
``OUT/hashes.json``: per session the CPU seconds of ``simulate_session``, the sha256 of every
rendered frame (through ``frame_callback``, before the encoder) and of every file.
``compare A B``: says per session whether the frames, the files and the arrays of
``truth.npz`` are identical (the ``.npz`` and ``.mkv`` files themselves differ between two runs
of the same code: zip timestamps, the muxer's date; their contents are compared instead).

Usage: ``PYTHONPATH=OLD_SRC python bench/render_identity.py run OUT_OLD``, the same with the new
sources into ``OUT_NEW``, then ``python bench/render_identity.py compare OUT_OLD OUT_NEW``;
``--cases demo_walk,demo_run`` for a subset (alternate old and new runs for CPU figures).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

CASES = {
    "demo_walk": dict(scenario="walk", seed=1, duration_s=22.0, realism="clean", variety="fixed"),
    "demo_run": dict(scenario="run", seed=2, duration_s=22.0, realism="clean", variety="fixed"),
    "warmup": dict(scenario="run", seed=0, duration_s=2.0, realism="lab", static_s=1.0, variety="fixed"),
    "lab_run": dict(scenario="run", seed=3, duration_s=5.0, realism="lab", variety="wide"),
    "lab_walk_textured": dict(scenario="walk", seed=4, duration_s=5.0, realism="lab", variety="wide",
                              background="textured", distractor=True),
    "clean_walk_wide_ffv1": dict(scenario="walk", seed=5, duration_s=4.0, realism="clean", variety="wide",
                                 video_codec="FFV1"),
}
#: Files whose bytes differ between two runs of the same code (their contents are compared).
VOLATILE = ("truth.npz", "video.mkv")


def run(out: Path, cases) -> dict:
    from legtrack.simulate import simulate_session
    res = {}
    for name in cases:
        frames = []
        t0 = time.process_time()
        d = simulate_session(out / name, render_video=True, progress=False,
                             frame_callback=lambda i, img: frames.append(hashlib.sha256(img.tobytes()).hexdigest()),
                             **CASES[name])
        cpu = time.process_time() - t0
        files = {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
                 for p in sorted(Path(d).rglob("*")) if p.is_file()}
        res[name] = {"cpu_s": round(cpu, 2), "n_frames": len(frames), "frames": frames, "files": files}
        print(f"{name}: {len(frames)} frames, {cpu:.2f} s CPU", flush=True)
    (out / "hashes.json").write_text(json.dumps(res, indent=1) + "\n")
    return res


def compare(a_dir: Path, b_dir: Path) -> bool:
    import numpy as np
    a = json.loads((a_dir / "hashes.json").read_text())
    b = json.loads((b_dir / "hashes.json").read_text())
    same = True
    for name in [n for n in a if n in b]:
        x, y = a[name], b[name]
        frames = x["frames"] == y["frames"]
        files = sorted(f for f in set(x["files"]) | set(y["files"])
                       if Path(f).name not in VOLATILE and x["files"].get(f) != y["files"].get(f))
        za, zb = np.load(a_dir / name / "truth.npz"), np.load(b_dir / name / "truth.npz")
        arrays = sorted(set(za.files) ^ set(zb.files)) + [
            k for k in za.files if k in zb.files and not (za[k].dtype == zb[k].dtype and za[k].shape == zb[k].shape
                                                          and za[k].tobytes() == zb[k].tobytes())]
        ok = frames and not files and not arrays
        same &= ok
        print(f"{name}: CPU {x['cpu_s']} -> {y['cpu_s']} s; {y['n_frames']} frames "
              f"{'identical' if frames else 'DIFFER'}; files {'identical' if not files else 'DIFFER: ' + ', '.join(files)}; "
              f"truth.npz arrays {'identical' if not arrays else 'DIFFER: ' + ', '.join(arrays)}")
    return same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("out", type=Path)
    r.add_argument("--cases", default=",".join(CASES), help="comma-separated, of: " + ", ".join(CASES))
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    if args.cmd == "run":
        cases = [n for n in args.cases.split(",") if n]
        unknown = [n for n in cases if n not in CASES]
        if unknown:
            ap.error(f"--cases: unknown {', '.join(unknown)}; expected some of {', '.join(CASES)}")
        run(args.out, cases)
        return 0
    return 0 if compare(args.a, args.b) else 1


if __name__ == "__main__":
    sys.exit(main())
