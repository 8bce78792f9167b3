"""``legtrack demo [--out DIR] [--quick] [--realism clean|lab]``: the paper's two experiments, end to end.

Simulates a walking session and a running-in-place session (each with a static start),
tracks both in the three modes, evaluates them against the simulated optical reference,
writes a report per experiment and prints our tables beside the paper's Tables 1-10.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

EXPERIMENTS = (("walk", "first experiment: standing, then walking"), ("run", "second experiment: running in place"))


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo", help="simulate the paper's two experiments, track, evaluate, report, compare with the paper",
        description="Simulate a walking and a running-in-place session, track them (imu, camera, fusion), "
                    "evaluate against the simulated reference, write report.html per experiment and print "
                    "our numbers beside the paper's Tables 1-10.")
    p.add_argument("--out", default="demo_output", metavar="DIR", help="output folder (default: demo_output)")
    p.add_argument("--quick", action="store_true", help="short sessions (8 s) for a fast look")
    p.add_argument("--realism", default="clean", choices=("clean", "lab"),
                   help="simulator preset: clean (ideal sensors) or lab (noise, misalignment, skin motion)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="session length in seconds (default 22, or 8 with --quick)")
    p.add_argument("--preset", default="default", choices=("default", "paper"), help="camera and fusion settings (see legtrack track --help)")
    p.add_argument("--seed", type=int, default=1, help="simulation seed")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="experiments at once, each in its own process (default 2 on two cores or more, else 1)")
    p.set_defaults(func=run)


def run_demo(out, quick: bool = False, realism: str = "clean", duration_s: float | None = None,
             preset: str = "default", seed: int = 1, progress: bool = True, log=print,
             jobs: int | None = None) -> dict:
    """Run the demo; returns ``{experiment: {"session", "results", "report", "evaluation"}}``.

    ``jobs``: experiments run at once, each in its own process (default: 2 when the machine
    has two cores or more, else 1). Side by side, the progress bars are left out and each
    experiment prints its steps as lines of its own (``log`` is used with ``jobs=1``).
    """
    import os
    out = Path(out)
    duration = duration_s if duration_s is not None else (8.0 if quick else 22.0)
    if jobs is None:
        jobs = 2 if (os.cpu_count() or 1) >= 2 else 1
    args = [(out, k, exp, what, duration, realism, preset, seed) for k, (exp, what) in enumerate(EXPERIMENTS)]
    if jobs <= 1:
        return {a[2]: _experiment(*a, progress=progress, log=log) for a in args}
    from ..batch import process_pool
    with process_pool(min(jobs, len(args))) as pool:
        futures = [pool.submit(_experiment, *a, progress=False) for a in args]
        return {a[2]: f.result() for a, f in zip(args, futures)}


def _experiment(out: Path, k: int, exp: str, what: str, duration: float, realism: str, preset: str, seed: int,
                progress: bool = True, log=None) -> dict:
    """One experiment: simulate, track (three modes), evaluate, report."""
    from ..evaluation import evaluate
    from ..pipeline import track
    from ..report import write_report
    from ..simulate import simulate_session

    if log is None:
        def log(msg):
            print(msg, flush=True)
    t0 = time.perf_counter()
    log(f"[{exp}] {what}: simulating {duration:g} s ({realism})...")
    session = simulate_session(out / "sessions" / exp, scenario=exp, seed=seed + k, duration_s=duration,
                               realism=realism, render_video=True, progress=progress,
                               variety="fixed")
    t1 = time.perf_counter()
    log(f"[{exp}] tracking (imu, camera, fusion; preset {preset})...")
    results = out / "results" / exp
    track(session, results, modes=("imu", "camera", "fusion"), preset=preset, progress=progress)
    t2 = time.perf_counter()
    res = evaluate(session, results, experiment=exp)
    res.write(results)
    report = write_report(results, session, progress=progress)
    t3 = time.perf_counter()
    log(f"[{exp}] simulate {t1 - t0:.0f} s, track {t2 - t1:.0f} s, evaluate+report {t3 - t2:.0f} s")
    return {"session": Path(session), "results": results, "report": report, "evaluation": res}


def overall_table_markdown(done: dict) -> str:
    """One table: the Overall row of each of the paper's tables, ours beside the paper's, both experiments."""
    from ..evaluation.paper_tables import TABLES
    from ..evaluation.tables import f1, pct
    numbers = {"walk": (1, 2, 3, 4, 5), "run": (6, 7, 8, 9, 10)}
    rows = [("IMUs only, 3D sqrt(X²+Y²+Z²)", "imu", "norm", None, 0),
            ("Camera, 2D sqrt(X²+Z²)", "camera", "xz", None, 1),
            ("Camera, depth Y", "camera", "Y", None, 2),
            ("Fusion, 2D sqrt(X²+Z²)", "fusion", "xz", None, 3),
            ("Fusion 2D, change relative to IMU", "fusion", None, "fusion_xz_vs_imu", 3),
            ("Fusion, depth Y", "fusion", "Y", None, 4),
            ("Fusion depth, change relative to camera", "fusion", None, "fusion_depth_vs_camera", 4)]
    exps = [e for e in ("walk", "run") if e in done]
    header = ["Overall row (cm)"] + [f"{e}: {who}" for e in exps for who in ("ours", "paper")]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for label, mode, key, comp, k in rows:
        cells = [label]
        for e in exps:
            res = done[e]["evaluation"]
            n = numbers[e][k]
            prow = TABLES[n]["rows"]["overall"]
            if comp is None:
                ours = res.position["all"].get(mode, {}).get("overall", {}).get(key)
                paper_key = "norm" if key in ("norm", "xz") else key
                cells += [f1(ours), f"{f1(prow[paper_key])} (Table {n})"]
            else:
                ours = res.comparisons.get("all", {}).get(comp, {}).get("overall")
                pk = "change_vs_imu" if comp == "fusion_xz_vs_imu" else "change_vs_camera"
                cells += [pct(ours), f"{pct(prow[pk])} (Table {n})"]
        lines.append("| " + " | ".join(cells) + " |")
    cells = ["Camera: joint estimates missing"]
    for e in exps:
        c = done[e]["evaluation"].counts.get("camera")
        miss = sum(c["estimate_missing"].values()) if c else None
        cells += [f"{miss} of {3 * c['samples']}" if c else "-", "not given"]
    lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summary_markdown(done: dict, realism: str, duration_desc: str) -> str:
    from ..evaluation.tables import angles_markdown, paper_comparison_markdown
    lines = [f"# legtrack demo: our numbers beside the paper's\n",
             f"Simulated sessions ({realism} preset, {duration_desc}); RMSE in cm along the camera's axes "
             f"(X horizontal in the image, Z vertical, Y depth).\n",
             overall_table_markdown(done),
             "Every table in full, cells: ours (paper).\n"]
    for exp, d in done.items():
        res = d["evaluation"]
        lines.append(f"## {'First' if exp == 'walk' else 'Second'} experiment ({exp})\n")
        lines.append(f"Report: `{d['report']}`\n")
        lines.append(paper_comparison_markdown(res))
        lines.append(f"Joint angles, against {res.angle_reference}:\n")
        lines.append(angles_markdown(res, "all"))
    return "\n".join(lines)


def run(args) -> int:
    from ..errors import UsageError
    from ..io.csvio import atomic_write_text
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    if args.duration is not None and args.duration < 5.0:
        raise UsageError(f"--duration {args.duration:g}: expected at least 5 s (3 s of it are standing)")
    out.mkdir(parents=True, exist_ok=True)
    done = run_demo(out, quick=args.quick, realism=args.realism, duration_s=args.duration, preset=args.preset,
                    seed=args.seed, progress=not args.quiet, jobs=args.jobs)
    dur = args.duration if args.duration is not None else (8.0 if args.quick else 22.0)
    md = summary_markdown(done, args.realism, f"{dur:g} s each, static start included")
    atomic_write_text(out / "demo_summary.md", md)
    print()
    print(md)
    print(f"Summary: {out / 'demo_summary.md'}")
    for exp, d in done.items():
        print(f"Report ({exp}): {d['report']}")
    sys.stdout.flush()
    return 0
