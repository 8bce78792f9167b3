"""One self-contained HTML report per results folder (images embedded as base64 PNG).

:func:`write_report` gathers the session summary, the evaluation tables (``evaluation.md``,
computed when missing and the session has a reference), the figures of
:mod:`legtrack.report.plots` and the run's parameters (``run.json``) into ``report.html``.
"""
from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..evaluation import evaluate
from ..evaluation.evaluate import read_run_json, result_modes
from ..io import read_session
from ..io.csvio import atomic_write_text
from .plots import load_plot_data, make_all_plots

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;
color:#222;line-height:1.4}
table{border-collapse:collapse;margin:0.5em 0 1.2em 0;font-size:0.92em}
th,td{border:1px solid #bbb;padding:3px 9px;text-align:right}
th{background:#eef}
td:first-child,th:first-child{text-align:left}
h1{border-bottom:2px solid #446}
h2{border-bottom:1px solid #99a;margin-top:1.6em}
img{max-width:100%;border:1px solid #ddd;margin:0.4em 0}
code,pre{background:#f4f4f4;font-size:0.88em}
pre{padding:0.6em;overflow-x:auto;max-height:30em}
.small{color:#555;font-size:0.9em}
"""


def _inline(s: str) -> str:
    s = html.escape(s)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)
    return s


def markdown_to_html(md: str, shift: int = 1) -> str:
    """The small Markdown subset of ``evaluation.md``: headings, lists, pipe tables, paragraphs.

    Headings move down ``shift`` levels (the report has its own ``<h1>``).
    """
    out, lines, i = [], md.splitlines(), 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            level = min(6, len(line) - len(line.lstrip("#")) + shift)
            out.append(f"<h{level}>{_inline(line.lstrip('#').strip())}</h{level}>")
            i += 1
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            body = [r for r in rows[1:] if not all(set(c) <= {"-", ":"} for c in r)]
            t = ["<table><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in rows[0]) + "</tr>"]
            t += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body]
            out.append("\n".join(t) + "</table>")
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
        elif line.strip():
            para = []
            while i < len(lines) and lines[i].strip() and not lines[i].startswith(("#", "|", "- ")):
                para.append(lines[i])
                i += 1
            out.append(f"<p>{_inline(' '.join(para))}</p>")
        else:
            i += 1
    return "\n".join(out)


def _img(path: Path, alt: str) -> str:
    b64 = base64.b64encode(Path(path).read_bytes()).decode("ascii")
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">'


def _session_summary(session, run: dict) -> str:
    cfg = session.config
    rows = [("Name", cfg.name or "-"), ("Folder", str(session.root)),
            ("Leg", f"{cfg.subject.side}; thigh {cfg.subject.thigh_length_m:.3f} m, "
                    f"shank {cfg.subject.shank_length_m:.3f} m")]
    for seg, rec in session.imu.items():
        t = rec.time_s
        rate = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else float("nan")
        rows.append((f"IMU {seg}", f"{len(t)} samples, {t[0]:.2f}-{t[-1]:.2f} s, {rate:.0f} Hz"
                                   + ("" if rec.has_mag else ", no magnetometer")))
    if cfg.camera is not None:
        c = cfg.camera
        nf = run.get("counts", {}).get("camera", {}).get("frames")
        rows.append(("Camera", f"{c.width_px}x{c.height_px} px, {c.fps:g} fps"
                               + (f", {nf} frames" if nf is not None else "")))
    else:
        rows.append(("Camera", "none"))
    if session.reference is not None:
        rt = session.reference.time_s
        rows.append(("Reference", f"{cfg.reference.file}: {len(rt)} samples, {rt[0]:.2f}-{rt[-1]:.2f} s"))
    else:
        rows.append(("Reference", "none"))
    if run:
        rows.append(("Session sha256", run.get("session_sha256") or "-"))
        rows.append(("Preset", run.get("preset", "-")))
        rows.append(("Run", run.get("created_utc", "-")))
        for m, info in run.get("modes", {}).items():
            rows.append((f"Mode {m}", f"{info.get('samples', '-')} samples, hip from {info.get('hip_source', '-')}"))
            mc = info.get("mounting_correction_deg")
            if isinstance(mc, dict) and mc:
                rows.append((f"IMU mounting learnt ({m})", "; ".join(
                    f"{seg}: {d.get('t_y', float('nan')):+.1f} deg about y, {d.get('t_z', float('nan')):+.1f} deg "
                    f"about z (sd {max(d.get('sd_deg', [float('nan')])):.1f})" for seg, d in mc.items()
                    if isinstance(d, dict))))
            cp = info.get("camera_pose_correction_deg")
            if isinstance(cp, dict) and "north_deg" in cp:
                rows.append((f"Camera pose learnt ({m})", "rotation of the written q_world_camera "
                             + ", ".join(f"{cp.get(k, float('nan')):+.2f} deg about {k[:-4]}"
                                         for k in ("north_deg", "east_deg", "down_deg"))
                             + f" (sd {max(cp.get('sd_deg', [float('nan')])):.2f})"))
            ie = cp.get("image_estimate") if isinstance(cp, dict) else None
            if isinstance(ie, dict) and ie.get("pitch_heading_roll_deg"):
                rows.append((f"Camera pose from the image ({m})", "estimated error of the written q_world_camera "
                             + ", ".join(f"{v:+.2f} deg {k}" for k, v in zip(("pitch", "heading", "roll"),
                                                                          ie["pitch_heading_roll_deg"]))
                             + f" (sd {max(ie.get('sd_deg', [float('nan')])):.2f}; applied about "
                             + f"{ie.get('applied_about', 'none')}: a diagnostic, it carries the IMU chain's own error)"))
        tm = run.get("timings_s", {})
        if tm:
            rows.append(("Timings", ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in tm.items()
                                              if isinstance(v, (int, float)))))
        v = run.get("versions", {})
        rows.append(("Versions", ", ".join(f"{k} {val}" for k, val in v.items())))
        if run.get("warnings"):
            rows.append(("Warnings", "; ".join(run["warnings"])))
    return "<table>" + "".join(f"<tr><td>{html.escape(str(a))}</td><td style='text-align:left'>"
                               f"{html.escape(str(b))}</td></tr>" for a, b in rows) + "</table>"


def _gait_table(run: dict) -> str:
    """The fusion's gait parameters (``run.json`` modes.fusion.gait) and camera gaps as HTML; "" without them."""
    info = (run or {}).get("modes", {}).get("fusion", {}) if isinstance((run or {}).get("modes"), dict) else {}
    g = info.get("gait") if isinstance(info, dict) else None
    if not isinstance(g, dict):
        return ""
    names = (("stride_time_s", "Stride time (s)"), ("stance_time_s", "Stance time (s)"),
             ("swing_time_s", "Swing time (s)"), ("stance_percent", "Stance (% of stride)"),
             ("cadence_steps_min", "Cadence (steps/min)"))
    rows = ["<table><tr><th>Parameter</th><th>mean</th><th>sd</th><th>CV (%)</th></tr>"]
    for key, label in names:
        v = g.get(key)
        if isinstance(v, dict):
            cv = v.get("cv_percent")
            rows.append(f"<tr><td>{label}</td><td>{v['mean']:.3f}</td><td>{v['sd']:.3f}</td>"
                        f"<td>{'-' if cv is None else f'{cv:.1f}'}</td></tr>")
    rows.append("</table>")
    txt = (f"<p class='small'>Instrumented leg, from the shank gyroscope (gait_events.csv): "
           f"{g.get('strides', 0)} strides, {g.get('initial_contacts', 0)} initial contacts, "
           f"{g.get('toe_offs', 0)} toe-offs. Cadence counts two steps per stride.</p>")
    gaps = info.get("camera_gaps") or []
    if gaps:
        txt += "<p class='small'>Estimated without the camera (shaded in the joint plots): " + html.escape("; ".join(
            f"{d['start_s']:.2f}-{d['end_s']:.2f} s ({d['method']})" for d in gaps if isinstance(d, dict))) + "</p>"
    return txt + "".join(rows)


def write_report(results_dir, session_dir=None, evaluate_if_missing: bool = True, progress: bool = False) -> Path:
    """Write ``report.html`` (and ``plots/*.png``) into ``results_dir``.

    Parameters
    ----------
    results_dir : path
        A results folder of ``legtrack track``.
    session_dir : path, optional
        The session; default: the ``session`` recorded in ``run.json``.
    evaluate_if_missing : bool
        Run :func:`legtrack.evaluation.evaluate` when ``evaluation.md`` is missing and the
        session has a reference.
    progress : bool
        A tqdm bar over the figures (stderr).

    Returns
    -------
    Path
        The report file.
    """

    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise InputError(str(results_dir), "", "results folder not found")
    if not result_modes(results_dir):
        raise InputError(str(results_dir), "", "no joints_<mode>.csv in the results folder (run `legtrack track` first)")
    run = read_run_json(results_dir)
    if session_dir is None:
        session_dir = run.get("session")
        if not session_dir:
            raise InputError(str(results_dir / "run.json"), "key session",
                             "the results folder does not say which session it came from: pass --session")
    session = read_session(session_dir)
    eval_md_path = results_dir / "evaluation.md"
    if not eval_md_path.is_file() and evaluate_if_missing and session.reference is not None:
        evaluate(session_dir, results_dir).write(results_dir)
    data = load_plot_data(session, results_dir, run)
    figs = make_all_plots(data, results_dir / "plots", progress=progress)

    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>legtrack report: "
             f"{html.escape(session.config.name or str(session.root))}</title><style>{CSS}</style></head><body>"]
    parts.append(f"<h1>legtrack report: {html.escape(session.config.name or session.root.name)}</h1>")
    parts.append("<h2>Session and run</h2>" + _session_summary(session, run))
    if eval_md_path.is_file():
        md = eval_md_path.read_text(encoding="utf-8")
        md = re.sub(r"^# Evaluation\s*\n", "", md)
        parts.append("<h2>Evaluation against the reference</h2>" + markdown_to_html(md, shift=1))
    else:
        parts.append("<h2>Evaluation</h2><p>No reference in the session: no error tables.</p>")
    gait = _gait_table(run)
    if gait:
        parts.append("<h2>Gait events and spatio-temporal parameters</h2>" + gait)
    captions = {
        "acceleration": "IMU acceleration magnitude and the gate band in which the accelerometer corrects the "
                        "orientation (paper Figures 5 and 9).",
        "errors": "3D error length of each joint against the reference, every mode.",
        "sticks": "The leg in the image plane at a few instants: reference (thick, grey) and each mode.",
    }
    parts.append("<h2>Figures</h2>")
    for name, path in figs.items():
        cap = captions.get(name) or (f"Mode {name[len('joints_'):]}: joint centres (camera frame) against the "
                                     f"reference (paper Figures 6-8, 10-12).")
        heading = {"acceleration": "IMU acceleration and the accelerometer gate", "errors": "Errors over time",
                   "sticks": "The leg at a few instants"}.get(name) or f"Joint centres: {name[len('joints_'):]} mode"
        parts.append(f"<h3>{html.escape(heading)}</h3><p class='small'>{html.escape(cap)}</p>" + _img(path, name))
    if run:
        parts.append("<h2>Run parameters</h2><pre>" + html.escape(json.dumps(run.get("parameters", {}), indent=1))
                     + "</pre>")
    parts.append("</body></html>\n")
    out = results_dir / "report.html"
    atomic_write_text(out, "\n".join(parts))
    return out
