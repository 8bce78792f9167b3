"""Accuracy on sessions no tuning touched: the *tuning* and the *validation* families.

    python bench/validation.py                 # full run: writes bench/validation_results.{md,json}
    python bench/validation.py --quick         # smoke: two short sessions (seconds, after a warm numba cache)

Two families of simulated sessions with disjoint seeds (every session's draws come from
its own seed, so the families are independent):

- *tuning*: seeds 100-149. Parameters (``bench/fusion_tuning.py``, the defaults of
  ``FusionParams`` and the camera) may be chosen on these. A figure from this family is
  not a result; it is shown beside the validation family to expose over-fitting.
- *validation*: seeds 900-923 (24 sessions). Nothing is chosen on them.

Seeds are dealt in turn to the four cells walk/clean, run/clean, walk/lab, run/lab (seed
900 walks clean, 901 runs clean, 902 walks lab, ...), so the validation family has 6
sessions per cell. Each lab session of the validation family is also simulated
*disturbed*: the same seed with a green distractor in the background
(``--distractor``) and ``q_world_camera`` in ``session.toml`` written
:data:`POSE_ERROR_DEG` wrong (about an axis drawn from the seed, in the camera frame),
to check that the fusion stays within 1.5x of the same session without them.

Every session has video. Each is simulated with ``legtrack simulate`` (``--variety`` when
the simulator has it, see ``--variety``), cached outside the repository (``--cache``,
default ``~/.cache/legtrack-bench/validation``) under a key of the legtrack version, the
simulator's source hash, the variety and the duration, so re-runs only track. Tracking
and evaluation are ``legtrack batch``'s task (:func:`legtrack.batch.run_session`: ``track``
in the three modes with the default preset, then ``evaluate``) on its process pool
(``--jobs``, default 2), into a scratch folder: the results are always of the current code.

Figures are RMSE (cm) over the moving part of each session (``evaluation.json``
``position.moving``: after the standing start), per joint (hip, knee, ankle) and mode:
3D (``norm``), and along the camera's axes the image-plane 2D (``xz``) and depth (``Y``).
Per family, preset and motion: the median and the worst over the sessions. The IMU-only
mode takes its hip from the reference (as the paper), so its hip figure is not an
estimate. The check list is the accuracy targets (:func:`targets`).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import BENCH_DIR, ROOT, md_table, new_section  # noqa: E402

import numpy as np  # noqa: E402

#: Seeds of each family (disjoint).
FAMILY_SEEDS = {"tuning": tuple(range(100, 150)), "validation": tuple(range(900, 924))}
#: (scenario, simulator preset) cells; a family's seeds are dealt to them in turn.
CELLS = (("walk", "clean"), ("run", "clean"), ("walk", "lab"), ("run", "lab"))
#: Session length (s), standing start included.
DURATION_S = 20.0
#: Error of the written ``q_world_camera`` in the disturbed variant (deg).
POSE_ERROR_DEG = 2.0
#: Tuning-family sessions reported by default (the first ones of its seeds; two per cell).
TUNING_SESSIONS = 8
MODES = ("imu", "camera", "fusion")
JOINTS = ("hip", "knee", "ankle")
#: Our metric name -> key of ``legtrack.evaluation.metrics.rmse_stats``.
METRICS = {"3d": "norm", "2d": "xz", "depth": "Y"}
#: Quick (smoke) mode: two short sessions of the validation family.
QUICK = {"seeds": (900, 903), "duration_s": 6.0}
DEFAULT_OUT = BENCH_DIR / "validation_results"


@dataclasses.dataclass(frozen=True)
class Spec:
    """One simulated session of a family.

    Attributes
    ----------
    family : {"tuning", "validation"}
    scenario : {"walk", "run"}
    realism : {"clean", "lab"}
    seed : int
    disturbed : bool
        Distractor in the video and ``q_world_camera`` written :data:`POSE_ERROR_DEG` wrong.
    duration_s : float
    """

    family: str
    scenario: str
    realism: str
    seed: int
    disturbed: bool = False
    duration_s: float = DURATION_S

    @property
    def name(self) -> str:
        return f"{self.scenario}-{self.realism}{'-disturbed' if self.disturbed else ''}-{self.seed}"

    @property
    def group(self) -> str:
        """``"<realism> <scenario>"`` plus ``" disturbed"``: the tables' rows."""
        return f"{self.realism} {self.scenario}{' disturbed' if self.disturbed else ''}"


def cell_of(family: str, seed: int) -> tuple:
    """The (scenario, realism) cell of a seed of a family (seeds dealt to :data:`CELLS` in turn)."""
    return CELLS[FAMILY_SEEDS[family].index(seed) % len(CELLS)]


def family_specs(family: str, seeds=None, duration_s: float = DURATION_S, disturbed: bool = False) -> list:
    """The sessions of ``family`` (all its seeds, or ``seeds``), plus the disturbed variant of
    each lab session when ``disturbed``."""
    seeds = FAMILY_SEEDS[family] if seeds is None else tuple(seeds)
    bad = [s for s in seeds if s not in FAMILY_SEEDS[family]]
    if bad:
        raise ValueError(f"seeds {bad} are not in the {family} family ({FAMILY_SEEDS[family][0]}-"
                         f"{FAMILY_SEEDS[family][-1]})")
    out = []
    for s in seeds:
        scn, real = cell_of(family, s)
        out.append(Spec(family, scn, real, s, False, duration_s))
        if disturbed and real == "lab":
            out.append(Spec(family, scn, real, s, True, duration_s))
    return out


# --------------------------------------------------------------------------- simulation

def _cli() -> list:
    return [sys.executable, "-m", "legtrack.cli.main"]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))


def simulator_variety(requested: str) -> str | None:
    """The ``--variety`` to pass to ``legtrack simulate``: ``requested`` (``"wide"`` /
    ``"fixed"``), or for ``"auto"`` ``"wide"`` when the simulator has the option, else None
    (a simulator without the option: its one, fixed, set of scenes)."""
    has = "--variety" in subprocess.run(_cli() + ["simulate", "--help"], capture_output=True, text=True,
                                        env=_env(), cwd=ROOT).stdout
    if requested == "auto":
        return "wide" if has else None
    if not has:
        raise SystemExit(f"--variety {requested}: this simulator has no --variety option")
    return requested


def default_cache() -> Path:
    """``$LEGTRACK_VALIDATION_CACHE``, else ``$XDG_CACHE_HOME`` (or ``~/.cache``)``/legtrack-bench/validation``."""
    env = os.environ.get("LEGTRACK_VALIDATION_CACHE")
    if env:
        return Path(env)
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "legtrack-bench" / "validation"


def cache_root(cache: Path, variety: str | None, duration_s: float) -> Path:
    """Folder of this simulator's sessions: keyed by the legtrack version, the simulator's
    source hash, the variety and the duration."""
    import legtrack
    return Path(cache) / f"v{legtrack.__version__}-sim{common._simulator_hash()}-{variety or 'plain'}-{duration_s:g}s"


def write_pose_error(session_dir: Path, seed: int, angle_deg: float = POSE_ERROR_DEG) -> dict:
    """Write ``q_world_camera`` of ``session.toml`` as the true camera pose (``truth.npz``)
    turned by ``angle_deg`` about a camera-frame axis drawn from ``seed``; returns the axis."""
    from legtrack.io.session_io import read_session_config, write_session_config
    from legtrack.rotations import quat_from_axis_angle, quat_mul, quat_angle_rad
    from legtrack.simulate import read_truth
    truth = read_truth(session_dir)
    cam = getattr(truth, "camera_true", truth.camera)   # the pose the video was rendered from
    q_true = np.asarray(cam.q_world_camera, float)
    axis = np.random.default_rng([int(seed), 2026]).normal(size=3)
    axis /= np.linalg.norm(axis)
    q_written = quat_mul(q_true, quat_from_axis_angle(axis, np.radians(angle_deg)))
    cfg = read_session_config(session_dir)
    write_session_config(session_dir, dataclasses.replace(
        cfg, camera=dataclasses.replace(cfg.camera, q_world_camera=q_written)))
    back = np.asarray(read_session_config(session_dir).camera.q_world_camera, float)
    err = float(np.degrees(quat_angle_rad(back, q_true)))
    assert abs(err - angle_deg) < 1e-6, err
    return {"axis_camera": axis.tolist(), "angle_deg": err}


def simulate_spec(spec: Spec, root: Path, variety: str | None, video: bool = True) -> Path:
    """The session folder of ``spec`` under ``root`` (simulated once, then reused).

    Simulated into a temporary sibling folder and renamed when complete, so a killed run
    never leaves a half-made session in the cache. ``video=False``: ``--no-video`` (the
    camera's truth only, for :func:`legtrack.simulate.synthesize_camera_joints`).
    """
    if spec.disturbed and not video:
        raise ValueError("a disturbed session needs its video")
    d = Path(root) / spec.family / (spec.name + ("" if video else "-novideo"))
    if (d / ".complete").is_file():
        return d
    d.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{spec.name}.", dir=d.parent))
    cmd = _cli() + ["simulate", spec.scenario, "--out", str(tmp), "--seed", str(spec.seed),
                    "--duration", f"{spec.duration_s:g}", "--realism", spec.realism]
    if spec.disturbed:
        cmd.append("--distractor")
    if not video:
        cmd.append("--no-video")
    if variety:
        cmd += ["--variety", variety]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=ROOT)
    if proc.returncode != 0:
        shutil.rmtree(tmp, ignore_errors=True)
        raise RuntimeError(f"{' '.join(cmd[2:])} failed: {proc.stderr.strip()[-800:]}")
    meta = {"spec": dataclasses.asdict(spec), "command": " ".join(["legtrack"] + cmd[3:]), "variety": variety,
            "simulate_s": time.perf_counter() - t0}
    if spec.disturbed:
        meta["pose_error"] = write_pose_error(tmp, spec.seed)
    (tmp / ".complete").write_text(json.dumps(meta, indent=1))
    os.chmod(tmp, 0o755)  # mkdtemp made it private
    if d.exists():  # made meanwhile by another run
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        os.replace(tmp, d)
    return d


def simulate_all(specs: list, root: Path, variety: str | None, jobs: int, video: bool = True,
                 failures: dict | None = None) -> dict:
    """Simulate every spec (``jobs`` at a time: each is a ``legtrack simulate`` process): spec -> folder.

    With ``failures`` (a dict), a spec that cannot be simulated is recorded there (spec ->
    message) and left out; without, its error is raised.
    """
    from concurrent.futures import ThreadPoolExecutor

    def one(s):
        try:
            return simulate_spec(s, root, variety, video)
        except Exception as e:  # noqa: BLE001 - reported as a failed session
            if failures is None:
                raise
            failures[s] = f"simulation failed: {type(e).__name__}: {e}"
            return None
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as ex:
        paths = list(ex.map(one, specs))
    return {s: p for s, p in zip(specs, paths) if p is not None}


# --------------------------------------------------------------------------- tracking

def track_all(sessions: dict, out: Path, jobs: int) -> dict:
    """``legtrack batch``'s task on every session (its process pool): spec -> summary row."""
    from legtrack.batch import BatchParams, _pool_results
    params = BatchParams(modes=MODES)
    by_key = {f"{s.family}/{s.name}": s for s in sessions}
    tasks = [(str(sessions[s]), str(out / key), key, params) for key, s in by_key.items()]
    rows = {}
    for row in _pool_results(tasks, max(1, min(jobs, len(tasks)))):
        rows[by_key[row["session"]]] = row
        print(f"[validation] {row['session']}: {row['status']} ({row['wall_s']:.0f} s)"
              + (f" {row['error']}" if row.get("error") else ""), file=sys.stderr, flush=True)
    return rows


def _num(x) -> float:
    return float(x) if isinstance(x, (int, float)) else float("nan")


def session_figures(evaluation: dict, part: str = "moving", view: str = "whole") -> dict:
    """``{mode: {joint: {metric: cm}}}`` from an ``evaluation.json`` (NaN where absent).

    ``view``: ``"whole"`` (every row, ``position``), ``"in_view"`` / ``"out_of_view"`` (the rows
    with / without the camera, ``camera_split``)."""
    if view == "whole":
        pos = (evaluation.get("position") or {}).get(part) or {}
    else:
        key = {"in_view": "with_camera", "out_of_view": "without_camera"}[view]
        pos = ((((evaluation.get("camera_split") or {}).get("position") or {}).get(part) or {}).get(key)) or {}
    out = {}
    for m in MODES:
        joints = (pos.get(m) or {}).get("joints") or {}
        out[m] = {j: {k: _num((joints.get(j) or {}).get(v)) for k, v in METRICS.items()} for j in JOINTS}
    return out


#: Stretches without the camera shorter than this (m walked) are not judged by the drift target
#: (in place a percentage of the distance means nothing; bench/gait_hip.py judges those gaps).
DRIFT_MIN_DISTANCE_M = 1.0
#: The target of the hip through marker loss (docs/gait.md): its drift without the camera, % of the distance walked in the stretch.
DRIFT_TARGET_PERCENT = 5.0


def session_stretches(evaluation: dict, moving_start_s=None) -> list:
    """The fusion's stretches without the camera of an ``evaluation.json`` (``camera_split.stretches``)
    that start in the moving part: ``[{"start_s", "duration_s", "distance_m", "end_percent",
    "max_percent", "end_cm", "max_cm"}]``."""
    out = []
    t0 = evaluation.get("moving_start_s") if moving_start_s is None else moving_start_s
    for st in ((evaluation.get("camera_split") or {}).get("stretches") or []):
        d = (st.get("drift") or {}).get("fusion")
        if d is None or (t0 is not None and st["end_s"] < t0):
            continue
        out.append({"start_s": st["start_s"], "duration_s": st["duration_s"], "distance_m": st["distance_m"],
                    "end_percent": _num(d.get("end_percent")), "max_percent": _num(d.get("max_percent")),
                    "end_cm": 100 * _num(d.get("end_m")), "max_cm": 100 * _num(d.get("max_m"))})
    return out


def walked_stretches(records: list) -> list:
    """``(record, stretch)`` of every stretch without the camera over at least :data:`DRIFT_MIN_DISTANCE_M`."""
    return [(r, st) for r in records for st in r.get("stretches") or [] if st["distance_m"] >= DRIFT_MIN_DISTANCE_M]


def stats(records: list, key: str = "figures") -> dict:
    """Median and worst over sessions: ``{mode: {joint: {metric: {"median", "worst", "n"}}}}``;
    ``key``: which figures of the records (``"figures"``: whole sessions, ``"figures_in_view"``,
    ``"figures_out_of_view"``)."""
    out = {}
    for m in MODES:
        out[m] = {}
        for j in JOINTS:
            out[m][j] = {}
            for k in METRICS:
                v = np.array([r[key][m][j][k] for r in records], float)
                v = v[np.isfinite(v)]
                out[m][j][k] = {"median": float(np.median(v)) if v.size else float("nan"),
                                "worst": float(np.max(v)) if v.size else float("nan"), "n": int(v.size)}
    return out


# --------------------------------------------------------------------------- targets

def _check(name: str, met: bool, measured: str) -> dict:
    return {"name": name, "met": bool(met), "verdict": ("met" if met else "missed") + f" ({measured})"}


def targets(records: list, key: str = "figures_in_view") -> list:
    """The accuracy targets, on the validation family: a list of ``{name, met, verdict}``.

    ``key``: the figures judged: ``"figures_in_view"`` (default: the rows with the camera,
    where the targets apply) or ``"figures"`` (whole sessions, shown beside them). With the
    in-view figures the hip's drift without the camera is judged by its own target (issue
    16): at most :data:`DRIFT_TARGET_PERCENT` % of the distance walked in every stretch of at
    least :data:`DRIFT_MIN_DISTANCE_M`.

    - clean (walk and run pooled): fusion knee and ankle 3D median <= 0.8 cm and worst
      <= 1.5 cm; camera-only 2D median <= 0.8 cm and depth median <= 1.5 cm at every joint;
    - every lab session: fusion 3D below the camera's at every joint and below the IMU-only
      mode's at the knee and ankle (the IMU-only hip is the reference's);
    - every disturbed lab session: fusion 3D at every joint within 1.5x of the same session
      undisturbed.
    A target with no session to check is "not measured" (and not met).
    """
    val = [r for r in records if r["family"] == "validation" and r["status"] != "failed"]
    out = []
    clean = [r for r in val if r["realism"] == "clean" and not r["disturbed"]]
    if clean:
        s = stats(clean, key)
        for j in ("knee", "ankle"):
            f = s["fusion"][j]["3d"]
            out.append(common.target(f"validation clean ({len(clean)} sessions): fusion {j} 3D median <= 0.8 cm",
                                     f["median"], 0.8, "cm", higher_is_better=False))
            out.append(common.target(f"validation clean ({len(clean)} sessions): fusion {j} 3D worst <= 1.5 cm",
                                     f["worst"], 1.5, "cm", higher_is_better=False))
        for j in JOINTS:
            c = s["camera"][j]
            out.append(common.target(f"validation clean: camera {j} 2D median <= 0.8 cm", c["2d"]["median"], 0.8,
                                     "cm", higher_is_better=False))
            out.append(common.target(f"validation clean: camera {j} depth median <= 1.5 cm", c["depth"]["median"],
                                     1.5, "cm", higher_is_better=False))
    else:
        out.append(_check("validation clean: fusion and camera targets", False, "not measured: no clean session"))
    lab = [r for r in val if r["realism"] == "lab" and not r["disturbed"]]
    losses = []
    for r in lab:
        f = r[key]
        for j in JOINTS:
            for other in ("camera", "imu"):
                if other == "imu" and j == "hip":
                    continue
                a, b = f["fusion"][j]["3d"], f[other][j]["3d"]
                if not (np.isfinite(a) and np.isfinite(b) and a < b):
                    losses.append(f"{r['name']} {j} {a:.2f} vs {other} {b:.2f}")
    n_cmp = 5 * len(lab)
    out.append(_check(f"validation lab, every session ({len(lab)}): fusion 3D below camera (hip, knee, ankle) "
                      "and IMU-only (knee, ankle)", bool(lab) and not losses,
                      (f"{n_cmp - len(losses)} of {n_cmp} comparisons won" if lab else "not measured")
                      + (f"; lost: {', '.join(losses)}" if losses else "")))
    base = {(r["scenario"], r["seed"]): r for r in lab}
    ratios, worst = [], None
    for r in val:
        if not r["disturbed"] or (r["scenario"], r["seed"]) not in base:
            continue
        b = base[(r["scenario"], r["seed"])]
        for j in JOINTS:
            q = r[key]["fusion"][j]["3d"] / b[key]["fusion"][j]["3d"]
            ratios.append(q)
            if worst is None or not q <= worst[0]:
                worst = (q, f"{r['name']} {j}")
    if ratios:
        t = common.target(f"validation lab with distractor and {POSE_ERROR_DEG:g} deg camera pose error "
                          f"({len(ratios) // 3} sessions): fusion 3D within 1.5x of the same session without, "
                          "every joint (worst ratio)", max(ratios), 1.5, "x", higher_is_better=False)
        t["verdict"] += f", worst: {worst[1]}; median ratio {np.median(ratios):.2f}"
        out.append(t)
    else:
        out.append(_check("validation lab disturbed: fusion within 1.5x", False, "not measured: no disturbed session"))
    if key == "figures_in_view":
        walked = walked_stretches([r for r in val if not r["disturbed"]])
        if walked:
            mx = [st["max_percent"] for _, st in walked]
            worst = max(walked, key=lambda x: x[1]["max_percent"])
            t = common.target(f"validation, without the camera ({len(walked)} stretches of >= "
                              f"{DRIFT_MIN_DISTANCE_M:g} m, undisturbed): fusion hip drift (max over the stretch) "
                              f"<= {DRIFT_TARGET_PERCENT:g} % of the distance walked", max(mx), DRIFT_TARGET_PERCENT,
                              "%", higher_is_better=False)
            t["verdict"] += f", worst: {worst[0]['name']}; median {np.median(mx):.2f} %"
            out.append(t)
        else:
            out.append(_check("validation: hip drift without the camera", False, "not measured: no walked stretch"))
    return out


# --------------------------------------------------------------------------- report

def _cell(s: dict) -> str:
    if not s["n"]:
        return "-"
    return f"{s['median']:.2f} / {s['worst']:.2f}"


def group_table(st: dict) -> str:
    """Rows mode + metric, columns hip, knee, ankle; cells ``median / worst`` (cm)."""
    rows = []
    for m in MODES:
        for k in (("3d",) if m == "imu" else ("3d", "2d", "depth")):
            label = {"3d": "3D", "2d": "2D", "depth": "depth"}[k]
            cells = [_cell(st[m][j][k]) for j in JOINTS]
            if m == "imu":
                cells[0] = "(reference)"
            rows.append([f"{m} {label}"] + cells)
    return md_table(["mode, RMSE", "hip", "knee", "ankle"], rows)


def summary_table(groups: dict) -> str:
    """One row per group of a family: 3D RMSE median / worst (cm) of the fusion, the camera and
    the IMU-only mode at the knee and the ankle, and the fusion's hip (the README's table)."""
    cols = [("fusion", "knee"), ("fusion", "ankle"), ("fusion", "hip"), ("camera", "knee"), ("camera", "ankle"),
            ("imu", "knee"), ("imu", "ankle")]
    rows = []
    for g, st in groups.items():
        n = max(st["fusion"][j]["3d"]["n"] for j in JOINTS)
        rows.append([f"{g} ({n})"] + [_cell(st[m][j]["3d"]) for m, j in cols])
    return md_table(["sessions"] + [f"{m} {j}" for m, j in cols], rows)


def drift_table(records: list) -> str:
    """One row per stretch without the camera of at least :data:`DRIFT_MIN_DISTANCE_M`: session,
    start, duration, distance, the fusion hip's horizontal drift at the end and at its largest."""
    rows = [[r["name"], f"{st['start_s']:.1f}", f"{st['duration_s']:.1f}", f"{st['distance_m']:.1f}",
             f"{st['end_cm']:.1f} ({st['end_percent']:.2f} %)", f"{st['max_cm']:.1f} ({st['max_percent']:.2f} %)"]
            for r, st in walked_stretches(records)]
    return md_table(["session", "start (s)", "duration (s)", "walked (m)", "hip drift at the end, cm (%)",
                     "hip drift max, cm (%)"], rows)


def render_markdown(doc: dict) -> str:
    lines = [f"Command: `{doc['command']}` ({doc['wall_s']:.0f} s on this machine: simulate "
             f"{doc['simulate_s']:.0f} s, track + evaluate {doc['track_s']:.0f} s). Commit {doc['git_commit']}, "
             f"{doc['date_utc']}.", "",
             f"Simulator: {doc['simulator']}. Sessions of {doc['duration_s']:g} s with video (a 3 s standing start); "
             f"RMSE in cm over the moving part (after the standing start); cells are **median / worst** over the "
             f"sessions of the row's group; 2D is the image plane (camera X, Z), depth the camera's Y. The IMU-only "
             f"mode's hip is the reference's. Tracking: `legtrack track` (default preset, three modes) and "
             f"`legtrack evaluate`, through `legtrack batch`'s task.", "",
             "A figure from the tuning family is not a result: parameters may have been chosen on it. "
             "The results are the validation family's.", "",
             "### Targets (validation family)", "",
             "The 3D targets are judged on the rows **with the camera** (an accepted camera frame within 0.1 s: "
             "`fusion_flags_fusion.csv` `camera_less` = 0, see docs/evaluation.md); the rows without it, where the "
             "hip is dead-reckoned from the stance leg, are judged by the drift target (the hip through marker loss, docs/gait.md: <= 5 % of the "
             "distance walked). Without an external position reference no method keeps cm-level position over "
             "14 m of walking out of view, and the paper's own trials are in place. The whole-session figures "
             "follow, judged by the same targets, and every table below has them.", "",
             md_table(["target (rows with the camera; drift: rows without)", "verdict"],
                      [[t["name"], t["verdict"]] for t in doc["targets"]]), ""]
    if doc.get("targets_whole"):
        lines += ["The same 3D targets over whole sessions (with and without the camera):", "",
                  md_table(["target (whole sessions)", "verdict"],
                           [[t["name"], t["verdict"]] for t in doc["targets_whole"]]), ""]
    if doc["groups"].get("validation"):
        lines += ["### Summary: validation family, 3D RMSE median / worst (cm), whole sessions", "",
                  summary_table(doc["groups"]["validation"]), ""]
    if (doc.get("groups_in_view") or {}).get("validation"):
        lines += ["### Summary: validation family, 3D RMSE median / worst (cm), rows with the camera", "",
                  summary_table(doc["groups_in_view"]["validation"]), ""]
    for fam in ("validation", "tuning"):
        recs = [r for r in doc["sessions"] if r["family"] == fam and r["status"] != "failed"]
        if walked_stretches(recs):
            summary = []
            for label, sel in (("undisturbed", [r for r in recs if not r["disturbed"]]),
                               ("disturbed", [r for r in recs if r["disturbed"]])):
                w = walked_stretches(sel)
                if w:
                    mx = [st["max_percent"] for _, st in w]
                    en = [st["end_percent"] for _, st in w]
                    summary.append(f"{label} ({len(w)}): max over the stretch median {np.median(mx):.2f} / worst "
                                   f"{np.max(mx):.2f}, at its end median {np.median(en):.2f} / worst {np.max(en):.2f}")
            lines += [f"### {fam.capitalize()} family: the hip without the camera (stretches of >= "
                      f"{DRIFT_MIN_DISTANCE_M:g} m walked)", "",
                      "Fusion hip drift, % of the distance walked, " + "; ".join(summary) + ". A stretch that runs to "
                      "the end of the recording ends at its drift; one that meets the camera again ends near zero "
                      "(offline, the bridge closes on the camera).", "",
                      drift_table(recs), ""]
    for fam in ("validation", "tuning"):
        groups = doc["groups"].get(fam) or {}
        if not groups:
            continue
        seeds = sorted({r["seed"] for r in doc["sessions"] if r["family"] == fam})
        lines += [f"### {fam.capitalize()} family (seeds {seeds[0]}-{seeds[-1]}, {len(seeds)} seeds)", ""]
        for g, st in groups.items():
            n = max(st["fusion"][j]["3d"]["n"] for j in JOINTS)
            lines += [f"**{g}** ({n} session{'' if n == 1 else 's'}), whole sessions", "", group_table(st), ""]
            siv = (doc.get("groups_in_view") or {}).get(fam, {}).get(g)
            if siv is not None:
                lines += [f"**{g}**, rows with the camera", "", group_table(siv), ""]
    failed = [r for r in doc["sessions"] if r["status"] == "failed"]
    if failed:
        lines += ["Failed sessions:", ""] + [f"- {r['family']}/{r['name']}: {r['error']}" for r in failed] + [""]
    dist = [r for r in doc["sessions"] if r["disturbed"] and r["status"] != "failed"]
    if dist:
        base = {(r["family"], r["scenario"], r["seed"]): r for r in doc["sessions"]
                if not r["disturbed"] and r["realism"] == "lab"}
        rows = []
        for r in dist:
            b = base.get((r["family"], r["scenario"], r["seed"]))
            if b is None:
                continue
            rows.append([r["name"]] + [f"{b['figures']['fusion'][j]['3d']:.2f} -> {r['figures']['fusion'][j]['3d']:.2f}"
                                       for j in JOINTS]
                        + [f"{b['figures']['camera']['knee']['3d']:.2f} -> {r['figures']['camera']['knee']['3d']:.2f}"])
        lines += [f"### Disturbed lab sessions: fusion 3D RMSE without -> with the distractor and the "
                  f"{POSE_ERROR_DEG:g} deg camera pose error (cm)", "",
                  md_table(["session", "fusion hip", "fusion knee", "fusion ankle", "camera knee"], rows), ""]
    return "\n".join(lines)


def run_validation(specs: list, workdir: Path, cache: Path | None, variety: str, jobs: int, part: str = "moving",
                   command: str = "python bench/validation.py") -> dict:
    """Simulate (cached), track and evaluate ``specs``; return the results document."""
    t0 = time.perf_counter()
    var = simulator_variety(variety)
    duration = specs[0].duration_s
    root = cache_root(cache, var, duration) if cache is not None else Path(workdir) / "sessions"
    failures: dict = {}
    sessions = simulate_all(specs, root, var, jobs, failures=failures)
    t_sim = time.perf_counter() - t0
    out = Path(workdir) / "results"
    shutil.rmtree(out, ignore_errors=True)
    rows = track_all(sessions, out, jobs) if sessions else {}
    rows.update({s: {"status": "failed", "error": msg, "wall_s": None} for s, msg in failures.items()})
    t_track = time.perf_counter() - t0 - t_sim
    records = []
    for s in specs:
        row = rows[s]
        ev_path = out / s.family / s.name / "evaluation.json"
        ev = json.loads(ev_path.read_text()) if ev_path.is_file() else {}
        records.append({**dataclasses.asdict(s), "name": s.name, "status": row["status"], "error": row.get("error"),
                        "wall_s": row.get("wall_s"), "figures": session_figures(ev, part),
                        "figures_in_view": session_figures(ev, part, "in_view"),
                        "figures_out_of_view": session_figures(ev, part, "out_of_view"),
                        "stretches": session_stretches(ev), "session_dir": str(sessions.get(s))})
    groups: dict = {}
    groups_in_view: dict = {}
    for fam in FAMILY_SEEDS:
        fam_rec = [r for r in records if r["family"] == fam and r["status"] != "failed"]
        for real in ("clean", "lab"):
            for scn in ("walk", "run"):
                for dist in (False, True):
                    sel = [r for r in fam_rec if r["realism"] == real and r["scenario"] == scn and r["disturbed"] == dist]
                    if sel:
                        g = f"{real} {scn}{' disturbed' if dist else ''}"
                        groups.setdefault(fam, {})[g] = stats(sel)
                        groups_in_view.setdefault(fam, {})[g] = stats(sel, "figures_in_view")
    machine = common.machine_info()
    doc = {"command": command, "date_utc": machine["date_utc"], "git_commit": machine["git_commit"],
           "loadavg": machine["loadavg"], "simulator": (f"`legtrack simulate --variety {var}`" if var else
                                                        "the simulator's fixed scenes (it has no --variety option)"),
           "variety": var, "duration_s": duration, "part": part, "session_cache": str(root),
           "pose_error_deg": POSE_ERROR_DEG, "sessions": records, "groups": groups, "groups_in_view": groups_in_view,
           "targets": targets(records), "targets_whole": targets(records, "figures"),
           "simulate_s": t_sim, "track_s": t_track, "wall_s": time.perf_counter() - t0}
    doc["markdown"] = render_markdown(doc)
    return doc


def section_from(doc: dict, quick: bool) -> dict:
    """The ``run_all`` section of a results document."""
    sec = new_section("validation", "6. Accuracy on the validation family (bench/validation.py)")
    figs = sec["figures"]
    for view, all_groups in (("", doc["groups"]), ("in_view/", doc.get("groups_in_view") or {})):
        for fam, groups in all_groups.items():
            for g, st in groups.items():
                for m in MODES:
                    for j in JOINTS:
                        for k in METRICS:
                            for q in ("median", "worst"):
                                v = st[m][j][k][q]
                                if np.isfinite(v):
                                    figs[f"{view}{fam}/{g.replace(' ', '_')}/{m}/{j}/{k}_{q}"] = common.figure(
                                        v, "cm", f"{fam} {g}: {m} {j} {k} RMSE, {q} over sessions"
                                        + (", rows with the camera" if view else ""))
    for fam in FAMILY_SEEDS:
        walked = walked_stretches([r for r in doc["sessions"] if r["family"] == fam and not r["disturbed"]
                                   and r["status"] != "failed"])
        if walked:
            mx = [st["max_percent"] for _, st in walked]
            figs[f"{fam}/drift_max_percent_median"] = common.figure(
                float(np.median(mx)), "%", f"{fam}: fusion hip drift without the camera, median over stretches")
            figs[f"{fam}/drift_max_percent_worst"] = common.figure(
                float(np.max(mx)), "%", f"{fam}: fusion hip drift without the camera, worst stretch")
    figs["wall_s"] = common.figure(doc["wall_s"], "s", "bench/validation.py wall time")
    sec["targets"] = [] if quick else doc["targets"]
    failed = [r for r in doc["sessions"] if r["status"] == "failed"]
    for r in failed:
        common.note_missing(sec, f"{r['family']}/{r['name']}: {r['error']}")
    if quick:
        sec["notes"].append("quick mode: two short sessions, not the validation family; no target is checked")
    sec["markdown"] = doc["markdown"]
    return sec


def run(quick: bool, workdir: Path, jobs: int = 2, variety: str = "auto", cache: Path | None = None,
        tuning_sessions: int = TUNING_SESSIONS, duration_s: float = DURATION_S, out: Path | None = None,
        families=tuple(FAMILY_SEEDS), tuning_seeds=None) -> dict:
    """Build the specs, run them, write ``out``.{md,json} (full runs: :data:`DEFAULT_OUT`); the section."""
    if quick:
        specs = family_specs("validation", QUICK["seeds"], QUICK["duration_s"])
        command = "python bench/validation.py --quick"
        # the smoke run checks the tables' shape: the preset's fixed scene, where every mode
        # has every figure (a short wide overground walk may leave the camera-only mode none)
        doc = run_validation(specs, workdir, None, "fixed" if variety == "auto" else variety, jobs, command=command)
    else:
        specs = ((family_specs("validation", None, duration_s, disturbed=True) if "validation" in families else [])
                 + (family_specs("tuning", tuning_seeds or FAMILY_SEEDS["tuning"][:tuning_sessions], duration_s)
                    if "tuning" in families else []))
        command = "python bench/validation.py" + ("" if variety == "auto" else f" --variety {variety}") + \
            ("" if tuning_sessions == TUNING_SESSIONS else f" --tuning-sessions {tuning_sessions}") + \
            ("" if duration_s == DURATION_S else f" --duration {duration_s:g}") + \
            ("" if set(families) == set(FAMILY_SEEDS) else f" --families {' '.join(families)}") + \
            (f" --tuning-seeds {' '.join(str(x) for x in tuning_seeds)}" if tuning_seeds else "")
        doc = run_validation(specs, workdir, cache if cache is not None else default_cache(), variety, jobs,
                             command=command)
        out = DEFAULT_OUT if out is None else out
    if out is not None:
        write_results(out, doc)
    return section_from(doc, quick)


def write_results(out: Path, doc: dict) -> None:
    """``out``.md and ``out``.json, atomically."""
    from legtrack.io.csvio import atomic_write_text
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(Path(str(out) + ".md"), "# Validation family: accuracy on sessions no tuning touched\n\n"
                      + doc["markdown"] + "\n")
    atomic_write_text(Path(str(out) + ".json"), json.dumps(doc, indent=1, default=common._json_default) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="two short sessions (smoke mode); no results files")
    p.add_argument("--json", type=Path, help="write the run_all section (JSON) here")
    p.add_argument("--workdir", type=Path, help="scratch folder for the results (default: temporary)")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--variety", choices=("auto", "wide", "fixed"), default="auto",
                   help="`legtrack simulate --variety`; auto (default): wide when the simulator has it")
    p.add_argument("--cache", type=Path, default=None, help=f"session cache (default {default_cache()})")
    p.add_argument("--tuning-sessions", type=int, default=TUNING_SESSIONS,
                   help=f"tuning-family sessions shown beside the validation family (default {TUNING_SESSIONS})")
    p.add_argument("--duration", type=float, default=DURATION_S, help=f"session length, s (default {DURATION_S:g})")
    p.add_argument("--out", type=Path, default=None,
                   help="results prefix (default bench/validation_results; --quick: none unless given)")
    p.add_argument("--families", nargs="+", choices=tuple(FAMILY_SEEDS), default=list(FAMILY_SEEDS),
                   help="which families to run (default both; choosing a parameter: tuning alone)")
    p.add_argument("--tuning-seeds", type=int, nargs="+", default=None,
                   help="these seeds of the tuning family instead of its first --tuning-sessions (e.g. its "
                        "overground walks)")
    p.add_argument("--render", type=Path, default=None, metavar="JSON",
                   help="only rewrite the .md of a results .json (no run)")
    a = p.parse_args(argv)
    if a.render is not None:
        doc = json.loads(a.render.read_text())
        doc["markdown"] = render_markdown(doc)
        write_results(a.render.with_suffix(""), doc)
        print(doc["markdown"])
        return 0
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="legtrack-validation-") as tmp:
        workdir = a.workdir or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        sec = run(a.quick, workdir, a.jobs, a.variety, a.cache, a.tuning_sessions, a.duration, a.out,
                  tuple(a.families), a.tuning_seeds)
    sec["elapsed_s"] = time.perf_counter() - t0
    sec["quick"] = a.quick
    print(common.render_section(sec))
    if a.json:
        a.json.write_text(json.dumps(sec, indent=1, default=common._json_default))
    return 0 if sec["status"] != "error" else 1


if __name__ == "__main__":
    raise SystemExit(main())
