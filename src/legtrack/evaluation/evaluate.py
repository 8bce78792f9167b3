"""Compare a tracking run's results with the session's optical reference (paper Tables 1-10).

:func:`evaluate` reads ``joints_<mode>.csv`` (every mode present) from a results folder,
maps the reference into the world frame through ``[reference]`` of ``session.toml``,
interpolates it linearly to each result's times (never across a reference gap: such
samples are skipped and counted), rotates the errors into the camera's axes and builds
the paper's tables. See ``docs/evaluation.md`` for every definition.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..clocks import synchronise
from ..errors import InputError
from ..io import read_session
from ..io.csvio import atomic_write_text
from ..io.model import JOINTS, ORIENTATION_COLUMNS  # noqa: F401
from ..io.results import read_joints_csv, read_orientations_csv
from ..kinematics.angles import angles_from_joints, angles_from_orientations, read_angles_csv
from ..simulate import read_truth
from . import camera_split, metrics
from .tables import evaluation_csv_rows, evaluation_markdown
from .metrics import interp_gapped, relative_change, rmse_stats, world_to_camera_axes

#: Joints pooled into the "Overall" row per mode, as in the paper: the IMU-only mode takes
#: the hip from the reference and the paper's fusion tables list knee and ankle only.
OVERALL_JOINTS = {"imu": ("knee", "ankle"), "fusion": ("knee", "ankle"), "camera": ("hip", "knee", "ankle")}
MODE_ORDER = ("imu", "camera", "fusion")


@dataclass
class EvaluationResult:
    """Everything :func:`evaluate` measured; plain data (``to_dict`` is what ``evaluation.json`` holds).

    Attributes
    ----------
    session, results_dir : str
    axes : str
        ``"camera"`` (errors along the camera's X, Y, Z) or ``"world"`` (no camera in the session:
        X = north, Z = east, Y = down).
    modes : list of str
    hip_source : dict
        mode -> where the mode's hip comes from (``run.json``; ``"unknown"`` without it).
    position : dict
        part (``"all"``, ``"moving"``) -> mode -> ``{"joints": {joint: stats}, "overall": stats,
        "overall_joints": [...]}``; stats from :func:`legtrack.evaluation.metrics.rmse_stats` (cm).
    comparisons : dict
        part -> ``{"fusion_xz_vs_imu": {joint|"overall": fraction}, "fusion_depth_vs_camera": {...}}``.
    angles : dict
        part -> mode -> ``{"hip_flexion_deg": {"rmse", "n"}, "knee_flexion_deg": {...}}`` (degrees).
    angle_reference : str
        What the estimated angles were compared with.
    counts : dict
        mode -> ``{"samples", "estimate_missing": {joint: n}, "reference_missing": {joint: n}}``.
    moving_start_s : float or None
        Start of the "moving" part (None: no static start found, the part is not reported).
    moving_source : str
    experiment : str or None
        ``"walk"`` / ``"run"`` when known (selects the paper's tables for comparison).
    reference_clock : dict
        How the reference's times were put on the session clock
        (:meth:`legtrack.clocks.ClockEstimate.as_dict`); ``position`` uses them.
    position_unaligned : dict
        ``position`` computed with the reference's times as written, when an estimated
        clock correction was applied (empty otherwise): both are reported, side by side.
    camera_split : dict
        The evaluation split by what the camera saw (:mod:`legtrack.evaluation.camera_split`;
        empty when the results have neither fusion flags nor a camera mode): ``source`` (where
        the per-row camera flags came from), ``position``: part -> ``{"with_camera": {mode:
        {"joints", "overall", "overall_joints"}}, "without_camera": {...}}`` (as ``position``),
        ``stretches`` (:func:`~legtrack.evaluation.camera_split.camera_less_stretches`) and
        ``without_camera_s`` (their total duration).
    """

    session: str
    results_dir: str
    axes: str
    modes: list
    hip_source: dict
    position: dict
    comparisons: dict
    angles: dict
    angle_reference: str
    counts: dict
    moving_start_s: float | None
    moving_source: str
    experiment: str | None = None
    warnings: list = field(default_factory=list)
    reference_clock: dict = field(default_factory=dict)
    position_unaligned: dict = field(default_factory=dict)
    camera_split: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return _jsonable(asdict(self))

    def to_markdown(self) -> str:
        return evaluation_markdown(self)

    def write(self, out_dir) -> dict:
        """Write ``evaluation.md``, ``evaluation.csv``, ``evaluation.json`` atomically; returns their paths."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {"md": out / "evaluation.md", "csv": out / "evaluation.csv", "json": out / "evaluation.json"}
        atomic_write_text(paths["md"], self.to_markdown())
        atomic_write_text(paths["csv"], evaluation_csv_rows(self))
        atomic_write_text(paths["json"], json.dumps(self.to_dict(), indent=1, allow_nan=True) + "\n")
        return paths


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def result_modes(results_dir) -> list:
    """Modes with a ``joints_<mode>.csv`` in ``results_dir``, paper order first."""
    found = sorted(p.name[len("joints_"):-len(".csv")] for p in Path(results_dir).glob("joints_*.csv"))
    return [m for m in MODE_ORDER if m in found] + [m for m in found if m not in MODE_ORDER]


def read_run_json(results_dir) -> dict:
    p = Path(results_dir) / "run.json"
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(str(p), "", f"not valid JSON ({e})") from None


def load_truth(session_dir):
    """The simulator's ``truth.npz`` beside the session (None when absent), as an object with
    ``time_s``, ``q_world_thigh``, ``q_world_shank`` (and whatever else it has)."""
    root = Path(session_dir)
    if not (root / "truth.npz").is_file():
        return None
    try:
        return read_truth(root)
    except InputError:
        pass  # not the simulator's full layout: read the arrays it has (time_s, q_world_thigh, ...)
    z = np.load(root / "truth.npz", allow_pickle=False)
    return type("Truth", (), {k: z[k] for k in z.files})()


def _experiment(session, truth, run: dict) -> str | None:
    for src in (getattr(truth, "scenario", None), run.get("scenario"),
                session.config.extra.get("simulation", {}).get("scenario")
                if isinstance(session.config.extra.get("simulation"), dict) else None):
        if src is not None:
            s = str(np.asarray(src).item() if isinstance(src, np.ndarray) else src)
            if s in ("walk", "run"):
                return s
    name = session.config.name.lower()
    for s in ("walk", "run"):
        if name.startswith(s):
            return s
    return None


def _mode_angles(results_dir: Path, mode: str, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    pa = results_dir / f"angles_{mode}.csv"
    if pa.is_file():
        ta, a = read_angles_csv(pa)
        return interp_gapped(ta, a, t)
    po = results_dir / f"orientations_{mode}.csv"
    if po.is_file():
        to, qt, qs = read_orientations_csv(po)
        return interp_gapped(to, angles_from_orientations(qt, qs), t)
    return angles_from_joints(p)


def evaluate(session_dir, results_dir, experiment: str | None = None, align_reference: bool = True) \
        -> EvaluationResult:
    """Evaluate every mode in ``results_dir`` against the reference of ``session_dir``.

    Parameters
    ----------
    session_dir : path
        The session folder; it must have a ``[reference]``.
    results_dir : path
        A folder with ``joints_<mode>.csv`` files (and optionally ``angles_<mode>.csv``,
        ``orientations_<mode>.csv``, ``run.json``).
    experiment : {"walk", "run"}, optional
        Which of the paper's experiments to compare with; guessed from the truth / session
        name when omitted.
    align_reference : bool
        Put the reference's times on the session clock as ``tracking`` does
        (:func:`legtrack.clocks.synchronise`: declared, or estimated from the data). An
        estimated correction is reported beside the scores with the times as written.

    Raises
    ------
    InputError
        No reference in the session, or no joints file in ``results_dir``.
    """
    results_dir = Path(results_dir)
    session = read_session(session_dir)
    cfg = session.config
    if cfg.reference is None or session.reference is None:
        raise InputError(str(Path(session_dir) / "session.toml"), "key reference",
                         "the session has no [reference]: nothing to evaluate against")
    if not results_dir.is_dir():
        raise InputError(str(results_dir), "", "results folder not found")
    modes = result_modes(results_dir)
    if not modes:
        raise InputError(str(results_dir), "", "no joints_<mode>.csv in the results folder (run `legtrack track` first)")
    run = read_run_json(results_dir)
    warnings: list = []
    run_listed = run.get("modes") if isinstance(run.get("modes"), dict) else None
    if run_listed is not None:
        stale = [m for m in modes if m not in run_listed]
        if stale:
            warnings.append(f"joints_{stale[0]}.csv" + (f" (and {len(stale) - 1} more)" if len(stale) > 1 else "")
                            + " is not from the run recorded in run.json (an earlier run?)")

    ref = session.reference
    t_ref = ref.time_s
    bad = np.flatnonzero(~(np.diff(t_ref) > 0))
    if bad.size:
        raise InputError(str(Path(session_dir) / cfg.reference.file), f"sample {bad[0] + 2}",
                         "reference time must be strictly increasing")
    t_ref_written = t_ref
    reference_clock: dict = {}
    if align_reference:
        est = synchronise(session, "reference", t_ref, ref.points_m)
        reference_clock = est.as_dict()
        t_ref = est.to_session(t_ref)
        if est.source in ("estimated", "none") and not est.applied:
            warnings.append(est.message)
    p_ref_world = ref.to_world(cfg.reference)
    q_wc = cfg.camera.q_world_camera if cfg.camera is not None else None
    axes = "camera" if q_wc is not None else "world"
    if q_wc is None:
        warnings.append("the session has no camera: errors are given along world axes (X = north, Z = east, Y = down)")

    truth = load_truth(session_dir)
    if experiment is None:
        experiment = _experiment(session, truth, run)

    # the moving part: after the static start (from the truth if it says so, else from the reference)
    moving_start, moving_source = None, "no static start found"
    t_static = None
    if truth is not None:
        for key in ("static_end_s", "moving_start_s", "static_s"):
            if hasattr(truth, key):
                t_static = float(np.asarray(getattr(truth, key)).reshape(-1)[-1])
                moving_source = f"truth.npz {key}"
                break
    if t_static is None:
        t_static = metrics.moving_start_s(t_ref, p_ref_world)
        moving_source = "first reference joint speed > 0.15 m/s"
    if np.isfinite(t_static) and t_static > t_ref[0] + 0.5:
        moving_start = float(t_static)
    else:
        moving_source = "no static start found"

    # reference angles
    if truth is not None and hasattr(truth, "q_world_thigh") and hasattr(truth, "q_world_shank"):
        ang_ref_t = np.asarray(truth.time_s, float)
        ang_ref = angles_from_orientations(truth.q_world_thigh, truth.q_world_shank)
        angle_reference = "truth.npz segment orientations (simulated session)"
    else:
        ang_ref_t = t_ref
        ang_ref = angles_from_joints(p_ref_world)
        angle_reference = "angles computed from the reference joint centres (medio-lateral axis fitted per trial)"

    parts = ["all"] + (["moving"] if moving_start is not None else [])
    position = {part: {} for part in parts}
    angles = {part: {} for part in parts}
    counts, hip_source = {}, {}
    per_mode_err = {}
    run_modes = run.get("modes", {}) if isinstance(run.get("modes"), dict) else {}
    cam_rows = camera_split.camera_rows(results_dir)
    split = {"source": cam_rows[2], "position": {part: {"with_camera": {}, "without_camera": {}} for part in parts}} \
        if cam_rows is not None else {}
    hips = {}
    for mode in modes:
        t, p = read_joints_csv(results_dir / f"joints_{mode}.csv")
        hip_source[mode] = str(run_modes.get(mode, {}).get("hip_source", "unknown"))
        p_ref_t = interp_gapped(t_ref, p_ref_world, t)
        e_cam = world_to_camera_axes(p - p_ref_t, q_wc)
        per_mode_err[mode] = (t, e_cam)
        est_missing = ~np.all(np.isfinite(p), axis=-1)
        ref_missing = ~np.all(np.isfinite(p_ref_t), axis=-1)
        counts[mode] = {"samples": int(len(t)),
                        "estimate_missing": {j: int(est_missing[:, k].sum()) for k, j in enumerate(JOINTS)},
                        "reference_missing": {j: int((ref_missing[:, k] & ~est_missing[:, k]).sum())
                                              for k, j in enumerate(JOINTS)}}
        a_est = _mode_angles(results_dir, mode, t, p)
        a_ref = interp_gapped(ang_ref_t, ang_ref, t)
        overall_joints = OVERALL_JOINTS.get(mode, tuple(JOINTS) if hip_source[mode] != "reference"
                                            else ("knee", "ankle"))
        for part in parts:
            sel = np.ones(len(t), bool) if part == "all" else t >= moving_start
            joints = {j: rmse_stats(e_cam[sel, k]) for k, j in enumerate(JOINTS)}
            idx = [JOINTS.index(j) for j in overall_joints]
            overall = rmse_stats(e_cam[sel][:, idx].reshape(-1, 3))
            position[part][mode] = {"joints": joints, "overall": overall, "overall_joints": list(overall_joints)}
            if split:
                sp = camera_split.split_stats(e_cam, sel, camera_split.has_camera_at(t, cam_rows), overall_joints,
                                              JOINTS)
                for k in sp:
                    split["position"][part][k][mode] = sp[k]
            angles[part][mode] = {}
            for k, name in enumerate(("hip_flexion_deg", "knee_flexion_deg")):
                r, n = metrics.rmse_deg(a_est[sel, k], a_ref[sel, k])
                angles[part][mode][name] = {"rmse": r, "n": n}
        if mode != "imu" and hip_source[mode] != "reference":
            hips[mode] = (t, p[:, 0])
    if split:
        split["stretches"] = camera_split.camera_less_stretches(cam_rows, t_ref, p_ref_world[:, 0], hips)
        split["without_camera_s"] = float(sum(s["duration_s"] for s in split["stretches"]))

    position_unaligned: dict = {}
    if reference_clock.get("applied") and reference_clock.get("source") == "estimated":
        for part in parts:
            position_unaligned[part] = {}
        for mode in modes:
            t, p = read_joints_csv(results_dir / f"joints_{mode}.csv")
            e_cam = world_to_camera_axes(p - interp_gapped(t_ref_written, p_ref_world, t), q_wc)
            for part in parts:
                sel = np.ones(len(t), bool) if part == "all" else t >= moving_start
                idx = [JOINTS.index(j) for j in position[part][mode]["overall_joints"]]
                position_unaligned[part][mode] = {
                    "joints": {j: rmse_stats(e_cam[sel, k]) for k, j in enumerate(JOINTS)},
                    "overall": rmse_stats(e_cam[sel][:, idx].reshape(-1, 3)),
                    "overall_joints": position[part][mode]["overall_joints"]}

    comparisons = {}
    for part in parts:
        c = {}
        pos = position[part]
        if "fusion" in pos and "imu" in pos:
            c["fusion_xz_vs_imu"] = {j: relative_change(pos["fusion"]["joints"][j]["xz"], pos["imu"]["joints"][j]["xz"])
                                     for j in ("knee", "ankle")}
            c["fusion_xz_vs_imu"]["overall"] = relative_change(pos["fusion"]["overall"]["xz"],
                                                               pos["imu"]["overall"]["xz"])
        if "fusion" in pos and "camera" in pos:
            d = {j: relative_change(pos["fusion"]["joints"][j]["Y"], pos["camera"]["joints"][j]["Y"])
                 for j in ("knee", "ankle")}
            # the camera's depth RMSE pooled over the same joints as the fusion's overall row
            t_c, e_c = per_mode_err["camera"]
            sel = np.ones(len(t_c), bool) if part == "all" else t_c >= moving_start
            idx = [JOINTS.index(j) for j in pos["fusion"]["overall_joints"]]
            cam_same = rmse_stats(e_c[sel][:, idx].reshape(-1, 3))
            d["overall"] = relative_change(pos["fusion"]["overall"]["Y"], cam_same["Y"])
            c["fusion_depth_vs_camera"] = d
        comparisons[part] = c

    return EvaluationResult(session=str(Path(session_dir)), results_dir=str(results_dir), axes=axes, modes=modes,
                            hip_source=hip_source, position=position, comparisons=comparisons, angles=angles,
                            angle_reference=angle_reference, counts=counts, moving_start_s=moving_start,
                            moving_source=moving_source, experiment=experiment, warnings=warnings,
                            reference_clock=reference_clock, position_unaligned=position_unaligned,
                            camera_split=split)
