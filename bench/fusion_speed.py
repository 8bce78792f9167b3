"""Where ``run_fusion``'s time goes, and the fusion's speed against another source tree.

The case is section 4 of ``bench/stages.py``: a 60 s simulated walk (two IMUs at 100 Hz,
the camera's joints synthesised from the truth at 30 Hz, no video), ``run_fusion`` in
fusion mode with the default parameters (24 states: the mounting states). Figures, each
the median of interleaved repeats, in wall time and in the process's CPU time (the CPU
time is what other users of a loaded machine do not inflate by taking the core away):

* ``run_fusion``; the driver (``fusion.driver.run_events``: the padded inputs, the output
  arrays and the kernel); the numba kernel ``fusion._kernel._run`` alone on the same
  records;
* the CPU time of each step of ``run_fusion`` (one run of every step timed separately),
  with its passes: the IMU-only run inside it (``_imu_only``, the chain of the chain
  depths; its own steps are counted in the steps' rows too), the chain depths'
  reprojection (``camera_with_chain_depths``) and the standing tilt.

``--against SRC`` (a ``src`` folder of another checkout, e.g. the main branch's) runs this
script on both source trees as child processes, alternately, and reports the medians of
both and their ratio: a before/after comparison under the same machine load.

``--second-pass`` times the second pass at the camera's return instead: a simulated lab run
(60 s; ``--quick`` 12 s) whose markers are hidden for 2 s late in it, the fused run's
driver (``_run_events``, CPU time, median of interleaved repeats) with one pass
(``camera_lost_return_offset=False``), with the second pass started at the loss (the
default) and with it rerun from the start (``run_events(restart_at_loss=False)``).

Run alone: ``.venv/bin/python bench/fusion_speed.py [--quick] [--against ../main/src | --second-pass]``.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import fmt, md_table, new_section  # noqa: E402

#: The steps of ``legtrack.fusion.batch.run_fusion`` timed one by one (names in that module).
STEPS = ("_imu_only", "camera_with_chain_depths", "standing_tilt_theta", "_setup", "screen_imu", "clean_recording", "_check_usable", "_measurements", "schedule_events",
         "_initial_state", "measurement1_inputs", "_run_events", "_output_rows", "_segment_orientations",
         "_camera_pose_corrected", "select_hip", "joint_positions", "refine_joints_with_camera", "_diagnostics",
         "fault_summary", "fault_messages")


def _problem(session_dir: Path):
    """The session, its camera joints, the driver's arguments and the kernel's records."""
    from stages import capture_fusion_problem, fusion_inputs, rerun_driver
    from legtrack.fusion import driver
    session, joints = fusion_inputs(session_dir)
    problem, _ = capture_fusion_problem(session, joints)
    K = driver._kernel()
    seen = {}
    original = K._run

    def spy(ev, st, inp, mdl, out, e):
        if "records" not in seen:
            seen["records"] = (ev, st._replace(**{k: v.copy() for k, v in st._asdict().items()}), inp, mdl, out)
        return original(ev, st, inp, mdl, out, e)

    K._run = spy
    try:
        rerun_driver(problem, "numba")
    finally:
        K._run = original
    return session, joints, problem, seen["records"]


def _timed(fns: dict, repeats: int) -> dict:
    """Each callable once untimed, then ``repeats`` rounds of all of them in turn:
    ``{name: {"wall_s": [...], "cpu_s": [...]}}``."""
    for fn in fns.values():
        fn()
    runs = {k: {"wall_s": [], "cpu_s": []} for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            runs[k]["cpu_s"].append(time.process_time() - c0)
            runs[k]["wall_s"].append(time.perf_counter() - t0)
    return runs


def measure(session_dir: Path, repeats: int) -> dict:
    """The timings of this source tree (JSON-able)."""
    from stages import rerun_driver
    from legtrack.fusion import batch, driver, run_fusion
    session, joints, problem, (ev, st0, inp, mdl, out) = _problem(session_dir)
    K = driver._kernel()

    def kernel():
        st = st0._replace(**{k: v.copy() for k, v in st0._asdict().items()})
        if K._run(ev, st, inp, mdl, out, 0) >= 0:
            raise RuntimeError("the kernel stopped for a health recovery: not the benchmark's case")

    fns = {"run_fusion": lambda: run_fusion(session, joints, "fusion", None),
           "driver": lambda: rerun_driver(problem, "numba"), "kernel": kernel}
    runs = _timed(fns, repeats)
    # the steps of run_fusion, CPU time of each (wrapped for a few runs, then restored)
    steps = {}
    originals = {name: getattr(batch, name) for name in STEPS if hasattr(batch, name)}

    def wrap(name, fn):
        def timed(*a, **kw):
            c0 = time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                steps[name] = steps.get(name, 0.0) + time.process_time() - c0
        return timed

    n_step_runs = max(3, repeats // 2)
    try:
        for name, fn in originals.items():
            setattr(batch, name, wrap(name, fn))
        c0 = time.process_time()
        for _ in range(n_step_runs):
            run_fusion(session, joints, "fusion", None)
        total = (time.process_time() - c0) / n_step_runs
    finally:
        for name, fn in originals.items():
            setattr(batch, name, fn)
    steps = {k: v / n_step_runs for k, v in steps.items()}
    return {"runs": runs, "steps_cpu_s": steps, "run_fusion_cpu_s": total,
            "samples": int(len(session.imu["thigh"])), "events": int(ev.t.shape[0]), "n_states": int(st0.x.shape[0]),
            "camera_frames": int(len(joints.time_s)), "src": str(Path(sys.modules["legtrack"].__file__).parents[1])}


def _median(v):
    return float(statistics.median(v))


def _section(res: dict, other: dict | None = None, other_src: str | None = None) -> dict:
    section = new_section("fusion_speed", "Fusion speed: run_fusion, the driver and the kernel")
    n = res["samples"]
    rows = []
    for k in ("run_fusion", "driver", "kernel"):
        w, c = _median(res["runs"][k]["wall_s"]), _median(res["runs"][k]["cpu_s"])
        row = [k, f"{w * 1e3:.1f} ms", f"{fmt(n / w)}", f"{c * 1e3:.1f} ms", f"{fmt(n / c)}"]
        if other is not None:
            wo, co = _median(other["runs"][k]["wall_s"]), _median(other["runs"][k]["cpu_s"])
            row += [f"{wo * 1e3:.1f} ms", f"{co * 1e3:.1f} ms", f"{wo / w:.2f}", f"{co / c:.2f}"]
        rows.append(row)
        section["figures"][f"{k}_sps"] = common.figure(n / w, "IMU samples/s", f"{k} (wall time)",
                                                       cpu_sps=n / c, repeats=len(res["runs"][k]["wall_s"]))
    head = ["call", "wall (median)", "samples/s (wall)", "CPU (median)", "samples/s (CPU)"]
    if other is not None:
        head += ["other: wall", "other: CPU", "speed-up (wall)", "speed-up (CPU)"]
    md = [md_table(head, rows), ""]
    tot = res["run_fusion_cpu_s"]
    kern = _median(res["runs"]["kernel"]["cpu_s"])
    steps = sorted(res["steps_cpu_s"].items(), key=lambda kv: -kv[1])
    srows = [[k, f"{v * 1e3:.2f} ms", f"{100 * v / tot:.0f} %"] for k, v in steps if v * 1e3 >= 0.05]
    srows.append(["(of _run_events) the kernel", f"{kern * 1e3:.2f} ms", f"{100 * kern / tot:.0f} %"])
    shead = ["step", "CPU", "share"]
    if other is not None:       # the other tree's profile beside this one's (same load, alternated)
        otot, okern = other["run_fusion_cpu_s"], _median(other["runs"]["kernel"]["cpu_s"])
        ov = [other["steps_cpu_s"].get(k) for k, v in steps if v * 1e3 >= 0.05] + [okern]
        for row, v in zip(srows, ov):
            row += ["-", "-"] if v is None else [f"{v * 1e3:.2f} ms", f"{100 * v / otot:.0f} %"]
        srows.append(["run_fusion (the steps' runs)", f"{tot * 1e3:.2f} ms", "100 %", f"{otot * 1e3:.2f} ms", "100 %"])
        shead += ["other: CPU", "other: share"]
    md += [f"run_fusion's steps, CPU time per call ({tot * 1e3:.1f} ms in all):", "",
           md_table(shead, srows)]
    section["markdown"] = "\n".join(md)
    section["notes"].append(f"{n} thigh samples (two IMUs), {res['camera_frames']} camera frames, {res['events']} "
                            f"events, {res['n_states']} states; this tree: {res['src']}"
                            + (f"; other: {other_src}" if other_src else ""))
    return section


def run(quick: bool, workdir: Path) -> dict:
    duration = 2.0 if quick else 60.0
    sd = common.simulate(workdir, "walk", duration, render_video=False)
    return _section(measure(sd, 3 if quick else 9))


def _child(src: str, session_dir: Path, repeats: int) -> dict:
    env = {**os.environ, "PYTHONPATH": src}
    env.setdefault("NUMBA_CACHE_DIR", str(Path(src).resolve().parent / ".numba_cache"))
    out = subprocess.run([sys.executable, __file__, "--child", str(session_dir), "--repeats", str(repeats)],
                         env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare(against: str, quick: bool, rounds: int) -> int:
    """This tree against ``against`` (a ``src`` folder), child processes alternately."""
    import tempfile
    here = str(Path(__file__).resolve().parents[1] / "src")
    with tempfile.TemporaryDirectory(prefix="legtrack-bench-") as tmp:
        sd = common.simulate(Path(tmp), "walk", 2.0 if quick else 60.0, render_video=False)
        per = 3 if quick else 5
        mine, theirs = [], []
        for _ in range(rounds):
            mine.append(_child(here, sd, per))
            theirs.append(_child(against, sd, per))

    def merged(results):
        out = dict(results[0])
        out["runs"] = {k: {m: sum((r["runs"][k][m] for r in results), []) for m in ("wall_s", "cpu_s")}
                       for k in results[0]["runs"]}
        out["run_fusion_cpu_s"] = _median([r["run_fusion_cpu_s"] for r in results])
        out["steps_cpu_s"] = {k: _median([r["steps_cpu_s"].get(k, 0.0) for r in results])
                              for k in results[0]["steps_cpu_s"]}
        return out

    section = _section(merged(mine), merged(theirs), against)
    section["notes"].append(f"{rounds} rounds of child processes, alternately this tree and the other, "
                            f"{per} repeats each; medians over all repeats")
    print(common.render_section(section))
    return 0


def second_pass(quick: bool, repeats: int = 5) -> int:
    """The second pass's cost (module doc, ``--second-pass``)."""
    import dataclasses
    import functools
    import tempfile
    import warnings
    from legtrack.fusion import FusionGeometry, FusionParams, batch, driver, run_fusion
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    duration = 12.0 if quick else 60.0
    loss = (duration - 14.0, duration - 12.0) if not quick else (6.0, 7.0)
    with tempfile.TemporaryDirectory(prefix="legtrack-bench-") as tmp:
        sd = common.simulate(Path(tmp), "run", duration, render_video=False, seed=4, realism="lab",
                             marker_loss_s=(loss,))
        truth, session = read_truth(sd), read_session(sd)
    joints = synthesize_camera_joints(truth, seed=4)
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=truth.camera.q_world_camera,
                              p_world_camera_m=truth.camera.p_world_camera_m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        imu = run_fusion(session, None, "imu", None, geometry=geo, hip="none")
    cases = {"one pass": (FusionParams(camera_lost_return_offset=False), driver.run_events),
             "second pass from the loss": (FusionParams(), driver.run_events),
             "second pass from the start": (FusionParams(), functools.partial(driver.run_events,
                                                                              restart_at_loss=False))}
    cpu = {k: [] for k in cases}
    for _ in range(repeats):
        for name, (params, fn) in cases.items():
            used = []

            def timed(*a, _fn=fn, **kw):
                c0 = time.process_time()
                out = _fn(*a, **kw)
                used.append(time.process_time() - c0)
                return out
            batch._run_events = timed
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    run_fusion(session, joints, "fusion", params, geometry=geo, imu=imu)
            finally:
                batch._run_events = driver.run_events
            cpu[name].append(used[-1])          # the fused run's driver (the last call)
    base = _median(cpu["one pass"])
    rows = [[k, f"{_median(v) * 1e3:.1f} ms", f"{_median(v) / base:.2f}"] for k, v in cpu.items()]
    print(f"lab run {duration:g} s, markers hidden {loss[0]:g}-{loss[1]:g} s, {repeats} interleaved repeats "
          f"(CPU time of the fused run's driver, median):\n")
    print(md_table(["driver", "CPU", "/ one pass"], rows))
    return 0


if __name__ == "__main__":
    if "--second-pass" in sys.argv:
        raise SystemExit(second_pass("--quick" in sys.argv))
    if "--child" in sys.argv:
        i = sys.argv.index("--child")
        reps = int(sys.argv[sys.argv.index("--repeats") + 1]) if "--repeats" in sys.argv else 5
        print(json.dumps(measure(Path(sys.argv[i + 1]), reps)))
        raise SystemExit(0)
    if "--against" in sys.argv:
        i = sys.argv.index("--against")
        rounds = int(sys.argv[sys.argv.index("--rounds") + 1]) if "--rounds" in sys.argv else 3
        raise SystemExit(compare(sys.argv[i + 1], "--quick" in sys.argv, rounds))
    raise SystemExit(common.script_main(run, "Fusion speed: run_fusion, the driver and the kernel"))
