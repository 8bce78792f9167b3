"""``legtrack simulate SCENARIO --out DIR``: write a synthetic session with exact ground truth."""
from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="write a simulated session (IMUs, video, reference) with its ground truth",
        description="Simulate a session folder (legtrack-session/1) plus truth.npz. "
                    "See docs/simulator.md for the model and every error magnitude.")
    p.add_argument("scenario", choices=("walk", "run", "static"), help="walk in place, run in place, or stand")
    p.add_argument("--out", required=True, help="session folder to write")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed -> identical CSV files; default 0)")
    p.add_argument("--duration", type=float, default=None, help="seconds (default: walk 20, run 25, static 10)")
    p.add_argument("--realism", choices=("clean", "lab"), default="clean", help="error preset (default clean)")
    p.add_argument("--variety", choices=("wide", "fixed"), default="wide",
                   help="wide (default): the scene (subject, 3-D motion, speed, camera placement and lens, codec, "
                        "markers, magnetic surroundings, in lab the camera pose's calibration error) is drawn from "
                        "the seed; fixed: the one scene of the preset (docs/simulator.md, Scene variety)")
    p.add_argument("--reference-format", choices=("csv", "c3d"), default="csv", help="reference file format")
    p.add_argument("--no-video", action="store_true", help="IMU + reference only (fast; camera truth in truth.npz)")
    p.add_argument("--distractor", action="store_true", help="add a green object in the background")
    p.add_argument("--background", choices=("plain", "textured"), default=None,
                   help="plain wall and floor (default) or a cluttered, textured lab drawn per seed")
    p.add_argument("--no-dropouts", action="store_true", help="no marker dropout bursts")
    p.add_argument("--thigh-length", type=float, default=None, metavar="M", help="true thigh length (m)")
    p.add_argument("--shank-length", type=float, default=None, metavar="M", help="true shank length (m)")
    p.add_argument("--heading-deg", type=float, default=None, metavar="D", help="subject heading from north (deg)")
    p.add_argument("--side", choices=("right", "left"), default=None, help="instrumented leg (default right)")
    p.add_argument("--static-s", type=float, default=None, metavar="S", help="standing time at the start (s)")
    p.add_argument("--mounting", choices=("nominal", "random"), default=None,
                   help="IMU mountings: nominal (near the written identity; default) or random (drawn over all "
                        "rotations; session.toml still says the identity)")
    for dev in ("camera", "reference"):
        p.add_argument(f"--{dev}-clock-offset-s", type=float, default=None, metavar="S",
                       help=f"the {dev}'s own clock reads this at session time 0 (s; default 0)")
        p.add_argument(f"--{dev}-clock-drift-ppm", type=float, default=None, metavar="PPM",
                       help=f"the {dev}'s own clock runs this much fast (ppm; default 0)")
    p.add_argument("--clock-declared", action="store_true",
                   help="write clock = \"own\" with the true offsets and drifts (default: \"unknown\" when "
                        "a clock is offset or drifting, \"session\" otherwise)")
    p.add_argument("--marker-loss", action="append", default=None, metavar="START:END",
                   help="hide every marker from START to END seconds (video and truth); repeatable")
    p.add_argument("--overground", default=None, metavar="M_S",
                   help="walk overground at this speed (m/s), or 'random' (0.8-1.6 m/s from the seed)")
    p.add_argument("--camera-look-ahead", type=float, default=None, metavar="M",
                   help="aim the camera this far ahead of the standing hip along the heading (m)")
    p.add_argument("--export-vendor", metavar="DIR",
                   help="also write the recording in the vendors' formats (Xsens .txt, Vicon Nexus CSV, webcam "
                        "video + frames on its own clock, a lab-notes template without mountings) into DIR; the "
                        "webcam's clock is the simulated one (--camera-clock-*), or 0.137 s late and 80 ppm fast "
                        "when that is the session clock")
    p.set_defaults(func=run)


def run(args) -> int:
    from pathlib import Path

    from ..errors import UsageError
    from ..simulate import simulate_session

    kw = {}
    if args.distractor:
        kw["distractor"] = True
    if args.background is not None:
        kw["background"] = args.background
    if args.no_dropouts:
        kw["dropouts"] = False
    for name, key in (("thigh_length", "thigh_length_m"), ("shank_length", "shank_length_m"),
                      ("heading_deg", "heading_deg"), ("side", "side"), ("static_s", "static_s")):
        v = getattr(args, name)
        if v is not None:
            kw[key] = v
    for key in ("mounting", "camera_clock_offset_s", "camera_clock_drift_ppm", "reference_clock_offset_s",
                "reference_clock_drift_ppm"):
        v = getattr(args, key)
        if v is not None:
            kw[key] = v
    for key in ("camera_clock_drift_ppm", "reference_clock_drift_ppm"):
        if key in kw and not abs(kw[key]) < 1e4:
            raise UsageError(f"--{key[:-4].replace('_', '-')}-ppm must be within +-1e4 ppm, got {kw[key]}")
    if args.clock_declared:
        kw["clock_declared"] = True
    if args.marker_loss:
        loss = []
        for text in args.marker_loss:
            try:
                a, b = (float(x) for x in text.split(":"))
            except ValueError:
                raise UsageError(f"--marker-loss {text!r}: expected START:END in seconds, e.g. 12:22") from None
            if not b > a:
                raise UsageError(f"--marker-loss {text!r}: END must be after START")
            loss.append((a, b))
        kw["marker_loss_s"] = tuple(loss)
    if args.overground is not None:
        if args.scenario != "walk":
            raise UsageError("--overground applies to the walk scenario")
        if args.overground == "random":
            import numpy as np
            kw["overground_speed_m_s"] = float(np.random.default_rng([args.seed, 1]).uniform(0.8, 1.6))
        else:
            try:
                kw["overground_speed_m_s"] = float(args.overground)
            except ValueError:
                raise UsageError(f"--overground {args.overground!r}: expected a speed in m/s or 'random'") from None
            if not 0.3 <= kw["overground_speed_m_s"] <= 3.0:
                raise UsageError(f"--overground must be between 0.3 and 3.0 m/s, got {args.overground}")
    if args.camera_look_ahead is not None:
        kw["camera_look_ahead_m"] = args.camera_look_ahead
    for key in ("thigh_length_m", "shank_length_m"):
        if key in kw and not 0.1 <= kw[key] <= 1.0:
            raise UsageError(f"--{key[:-2].replace('_', '-')} must be between 0.1 and 1.0 m, got {kw[key]}")
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be positive, got {args.duration}")
    out = simulate_session(Path(args.out), scenario=args.scenario, seed=args.seed, duration_s=args.duration,
                           realism=args.realism, render_video=not args.no_video,
                           reference_format=args.reference_format, progress=True, variety=args.variety, **kw)
    print(f"wrote {out} (ground truth: {out / 'truth.npz'})")
    if args.export_vendor:
        from ..simulate.vendor import export_vendor
        w = export_vendor(out, Path(args.export_vendor))
        print(f"vendor files in {args.export_vendor}: {', '.join(Path(p).name for p in w['xsens'].values())}, "
              f"{Path(w['nexus']).name} (labels {w['labels']})" + (", webcam video + frames.csv" if "video" in w else "")
              + ", lab_notes.toml, export.json")
    return 0
