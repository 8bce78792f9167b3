"""Text forms of an :class:`~legtrack.evaluation.evaluate.EvaluationResult`: Markdown tables in
the paper's layout, a long CSV, and our numbers beside the paper's published ones."""
from __future__ import annotations

import io
import math

from .paper_tables import tables_for

ROW_ORDER = ("ankle", "knee", "hip")  # the paper lists ankle, knee, hip, overall
MODE_TITLES = {"imu": "IMUs only", "camera": "camera-marker only", "fusion": "fusion (EKF)"}
PAPER_TABLE_NUMBERS = {  # (experiment, mode, kind) -> table number
    ("walk", "imu", "3d"): 1, ("walk", "camera", "2d"): 2, ("walk", "camera", "depth"): 3,
    ("walk", "fusion", "2d"): 4, ("walk", "fusion", "depth"): 5,
    ("run", "imu", "3d"): 6, ("run", "camera", "2d"): 7, ("run", "camera", "depth"): 8,
    ("run", "fusion", "2d"): 9, ("run", "fusion", "depth"): 10}


def f1(v, digits: int = 1) -> str:
    """A number for a table: ``digits`` decimals, ``-`` when missing."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}"


def pct(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{100 * v:+.0f}%"


def _md_table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def shown_joints(res, mode: str) -> list:
    """Rows of a mode's tables: the Overall joints plus the hip when the mode estimates it."""
    pos = res.position["all"][mode]
    js = list(pos["overall_joints"])
    if "hip" not in js and res.hip_source.get(mode) not in ("reference", "unknown") and mode != "imu":
        js.append("hip")
    return [j for j in ROW_ORDER if j in js]


def _joint_label(res, mode, j):
    pos = res.position["all"][mode]
    return j.capitalize() + ("" if j in pos["overall_joints"] else " (not in Overall)")


def mode_tables_markdown(res, part: str = "all", unaligned: bool = False) -> str:
    """The 3D, 2D and depth tables of every mode for one part (``"all"`` / ``"moving"``);
    ``unaligned``: the scores against the reference's times as written (3D tables only)."""
    buf = io.StringIO()
    comp = {} if unaligned else res.comparisons.get(part, {})
    for mode in res.modes:
        pos = (res.position_unaligned if unaligned else res.position)[part][mode]
        rows_j = shown_joints(res, mode)
        title = MODE_TITLES.get(mode, mode)
        num = {k: PAPER_TABLE_NUMBERS.get((res.experiment, mode, k)) for k in ("3d", "2d", "depth")}

        def tag(k):
            return f" (paper Table {num[k]})" if num[k] else ""

        buf.write(f"### {mode}: {title}, hip from {res.hip_source.get(mode, 'unknown')}\n\n")
        buf.write(f"3D location RMSE (cm){tag('3d')}\n\n")
        rows = []
        for j in rows_j:
            s = pos["joints"][j]
            rows.append([_joint_label(res, mode, j), f1(s["X"]), f1(s["Y"]), f1(s["Z"]), f1(s["norm"]), s["n"]])
        s = pos["overall"]
        rows.append(["Overall", f1(s["X"]), f1(s["Y"]), f1(s["Z"]), f1(s["norm"]), s["n"]])
        buf.write(_md_table(["Joint", "X", "Y", "Z", "sqrt(X²+Y²+Z²)", "n"], rows) + "\n")
        if mode == "imu" or unaligned:
            continue
        ch = comp.get("fusion_xz_vs_imu") if mode == "fusion" else None
        buf.write(f"2D location RMSE (cm){tag('2d')}\n\n")
        header = ["Joint", "X", "Z", "sqrt(X²+Z²)"] + (["Error change relative to IMU"] if ch else [])
        rows = []
        for j in rows_j + ["overall"]:
            s = pos["joints"][j] if j != "overall" else pos["overall"]
            r = [_joint_label(res, mode, j) if j != "overall" else "Overall", f1(s["X"]), f1(s["Z"]), f1(s["xz"])]
            if ch:
                r.append(pct(ch.get(j)))
            rows.append(r)
        buf.write(_md_table(header, rows) + "\n")
        chd = comp.get("fusion_depth_vs_camera") if mode == "fusion" else None
        buf.write(f"Depth RMSE (cm){tag('depth')}\n\n")
        header = ["Joint"] + [j.capitalize() for j in rows_j] + ["Overall"] + \
                 (["Error change relative to camera"] if chd else [])
        r = ["Y"] + [f1(pos["joints"][j]["Y"]) for j in rows_j] + [f1(pos["overall"]["Y"])]
        if chd:
            r.append(pct(chd.get("overall")))
        buf.write(_md_table(header, [r]) + "\n")
    return buf.getvalue()


def angles_markdown(res, part: str = "all") -> str:
    rows = []
    for mode in res.modes:
        a = res.angles[part][mode]
        rows.append([mode, f1(a["hip_flexion_deg"]["rmse"]), f1(a["knee_flexion_deg"]["rmse"]),
                     a["knee_flexion_deg"]["n"]])
    return _md_table(["Mode", "Hip flexion RMSE (deg)", "Knee flexion RMSE (deg)", "n"], rows)


def counts_markdown(res) -> str:
    rows = []
    for mode in res.modes:
        c = res.counts[mode]
        rows.append([mode, c["samples"], "/".join(str(c["estimate_missing"][j]) for j in ("hip", "knee", "ankle")),
                     "/".join(str(c["reference_missing"][j]) for j in ("hip", "knee", "ankle"))])
    return _md_table(["Mode", "Samples", "No estimate (hip/knee/ankle)", "Reference gap (hip/knee/ankle)"], rows)


def paper_comparison_markdown(res) -> str:
    """Our numbers beside the paper's Tables 1-10 of the same experiment: cells ``ours (paper)``."""
    if res.experiment not in ("walk", "run"):
        return ""
    buf = io.StringIO()
    pos = res.position["all"]
    comp = res.comparisons.get("all", {})
    for n, tab in tables_for(res.experiment).items():
        mode, kind = tab["mode"], tab["kind"]
        buf.write(f"**Table {n}**: {tab['title']}. Cells: ours (paper).\n\n")
        if mode not in pos:
            buf.write(f"(no {mode} results)\n\n")
            continue
        if kind == "depth":
            joints = [j for j in tab["rows"] if j != "overall"]
            header = ["Joint"] + [j.capitalize() for j in joints] + ["Overall"]
            ours = [pos[mode]["joints"][j]["Y"] for j in joints] + [pos[mode]["overall"]["Y"]]
            paper = [tab["rows"][j]["Y"] for j in joints] + [tab["rows"]["overall"]["Y"]]
            r = ["Y"] + [f"{f1(o)} ({f1(p)})" for o, p in zip(ours, paper)]
            if "change_vs_camera" in tab["rows"]["overall"]:
                header.append("Error change relative to camera")
                o = comp.get("fusion_depth_vs_camera", {}).get("overall")
                r.append(f"{pct(o)} ({pct(tab['rows']['overall']['change_vs_camera'])})")
            buf.write(_md_table(header, [r]) + "\n")
            continue
        cols = ["X", "Y", "Z", "norm"] if kind == "3d" else ["X", "Z", "norm"]
        names = {"norm": "sqrt(X²+Y²+Z²)" if kind == "3d" else "sqrt(X²+Z²)"}
        header = ["Joint"] + [names.get(c, c) for c in cols]
        has_change = any("change_vs_imu" in r for r in tab["rows"].values())
        if has_change:
            header.append("Error change relative to IMU")
        rows = []
        for j, prow in tab["rows"].items():
            s = pos[mode]["overall"] if j == "overall" else pos[mode]["joints"][j]
            r = [j.capitalize()]
            for c in cols:
                key = "xz" if (c == "norm" and kind == "2d") else c
                r.append(f"{f1(s[key])} ({f1(prow[c])})")
            if has_change:
                o = comp.get("fusion_xz_vs_imu", {}).get(j)
                r.append(f"{pct(o)} ({pct(prow.get('change_vs_imu'))})")
            rows.append(r)
        buf.write(_md_table(header, rows) + "\n")
    return buf.getvalue()


def camera_split_markdown(res) -> str:
    """The tables of the evaluation split by what the camera saw (empty without a split):
    3D RMSE per mode and joint over the rows with and without the camera (moving part when
    known, else whole trial), then every stretch without the camera with its hip drift."""
    split = getattr(res, "camera_split", None) or {}
    if not split:
        return ""
    part = "moving" if "moving" in split["position"] else "all"
    buf = io.StringIO()
    where = f"moving part, t >= {res.moving_start_s:.2f} s" if part == "moving" else "whole trial"
    buf.write(f"Rows with and without the camera ({where}); which rows had the camera: {split['source']}. "
              "Cells: 3D RMSE in cm (n rows).\n\n")
    rows = []
    for mode in res.modes:
        w, wo = split["position"][part]["with_camera"].get(mode), split["position"][part]["without_camera"].get(mode)
        if w is None:
            continue
        for j in shown_joints(res, mode):
            a, b = w["joints"][j], wo["joints"][j]
            rows.append([mode, j, f"{f1(a['norm'], 2)} ({a['n']})", f"{f1(b['norm'], 2)} ({b['n']})",
                         f"{f1(res.position[part][mode]['joints'][j]['norm'], 2)}"])
    buf.write(_md_table(["Mode", "Joint", "with the camera", "without the camera", "whole (as above)"], rows) + "\n")
    st = split.get("stretches") or []
    if st:
        modes = [m for m in res.modes if any(m in s["drift"] for s in st)]
        header = ["Stretch without the camera (s)", "Duration (s)", "Distance walked (m)"] + \
            [f"{m} hip drift at the end / max, cm (% of distance)" for m in modes]
        rows = []
        for s in st:
            r = [f"{s['start_s']:.2f}-{s['end_s']:.2f}", f"{s['duration_s']:.2f}", f"{s['distance_m']:.2f}"]
            for m in modes:
                d = s["drift"].get(m)
                r.append("-" if d is None else f"{f1(100 * d['end_m'])} ({f1(d['end_percent'])} %) / "
                                               f"{f1(100 * d['max_m'])} ({f1(d['max_percent'])} %)")
            rows.append(r)
        buf.write(_md_table(header, rows) + "\n")
        buf.write("Drift: the hip's horizontal error against the reference; distance: the horizontal path length of "
                  "the reference hip over the stretch (no % below 0.5 m).\n\n")
    return buf.getvalue()


def evaluation_markdown(res) -> str:
    """The whole ``evaluation.md``."""
    buf = io.StringIO()
    buf.write("# Evaluation\n\n")
    buf.write(f"- Session: `{res.session}`\n- Results: `{res.results_dir}`\n")
    if res.axes == "camera":
        buf.write("- Axes: the camera's (X horizontal in the image = camera x, Z vertical in the image = camera y, "
                  "Y depth along the optical axis = camera z); RMSE in cm.\n")
    else:
        buf.write("- Axes: world (X = north, Z = east, Y = down): the session has no camera; RMSE in cm.\n")
    buf.write("- Reference: mapped into the world frame by `[reference]` of session.toml, interpolated linearly to "
              "each result's times; samples in a reference gap are skipped (counted below).\n")
    buf.write(f"- Overall rows pool the joints listed in each mode (paper: IMU and fusion tables over knee and ankle, "
              f"camera over hip, knee and ankle).\n")
    if res.moving_start_s is not None:
        buf.write(f"- Moving part: t >= {res.moving_start_s:.2f} s ({res.moving_source}).\n")
    else:
        buf.write(f"- Moving part: not reported ({res.moving_source}).\n")
    if res.experiment:
        buf.write(f"- Experiment: {res.experiment} (compared with the paper's "
                  f"{'first' if res.experiment == 'walk' else 'second'} experiment).\n")
    for w in res.warnings:
        buf.write(f"- Warning: {w}\n")
    clock = res.reference_clock
    if clock.get("message"):
        buf.write(f"- Reference clock: {clock['message']}\n")
    cmp_md = paper_comparison_markdown(res)
    if cmp_md:
        buf.write("\n## Beside the paper's published numbers (whole trial)\n\n" + cmp_md)
    buf.write("\n## Joint positions, whole trial\n\n")
    buf.write(mode_tables_markdown(res, "all"))
    if res.position_unaligned:
        buf.write("## Joint positions, whole trial, reference times as written (not aligned)\n\n")
        buf.write("The tables above use the reference aligned by the estimated clock offset and drift; these "
                  "use its times as recorded.\n\n")
        buf.write(mode_tables_markdown(res, "all", unaligned=True))
    split_md = camera_split_markdown(res)
    if split_md:
        buf.write("## With and without the camera\n\n" + split_md)
    buf.write("## Joint angles\n\n")
    buf.write(f"Against: {res.angle_reference}. Whole trial:\n\n")
    buf.write(angles_markdown(res, "all") + "\n")
    if "moving" in res.angles:
        buf.write(f"Moving part only (t >= {res.moving_start_s:.2f} s):\n\n" + angles_markdown(res, "moving") + "\n")
    buf.write("## Samples\n\n" + counts_markdown(res) + "\n")
    buf.write("Samples without an estimate or in a reference gap are left out of the RMSE (the paper's camera output set a lost "
              "marker's x and z to zero instead).\n\n")
    if "moving" in res.position:
        buf.write(f"## Joint positions, moving part only (t >= {res.moving_start_s:.2f} s)\n\n")
        buf.write(mode_tables_markdown(res, "moving"))
    return buf.getvalue()


CSV_COLUMNS = ("part", "mode", "joint", "n", "x_cm", "y_cm", "z_cm", "norm_cm", "xz_cm",
               "mean_x_cm", "mean_y_cm", "mean_z_cm")


def evaluation_csv_rows(res) -> str:
    """``evaluation.csv``: one row per part, mode and joint (plus ``overall``); RMSE and mean errors in cm."""
    lines = [",".join(CSV_COLUMNS)]

    def g(v):
        return "" if v is None or not math.isfinite(v) else f"{v:.6g}"

    for part, modes in res.position.items():
        for mode, pos in modes.items():
            items = [(j, pos["joints"][j]) for j in ("hip", "knee", "ankle")] + [("overall", pos["overall"])]
            for j, s in items:
                lines.append(",".join([part, mode, j, str(s["n"])] + [g(s[k]) for k in
                                       ("X", "Y", "Z", "norm", "xz", "mean_X", "mean_Y", "mean_Z")]))
    return "\n".join(lines) + "\n"
