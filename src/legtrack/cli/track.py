"""``legtrack track SESSION --out DIR [--modes imu,camera,fusion] [--preset paper|default]``."""
from __future__ import annotations

import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track", help="track a session: camera, IMU-only and fusion modes -> joints, angles, TRC, run.json",
        description="Track the leg in a session folder and write the results folder "
                    "(joints_<mode>.csv, orientations_<mode>.csv, angles_<mode>.csv, run.json, and for OpenSim "
                    "joints_<mode>.trc, joints_<mode>.c3d, angles_<mode>.mot, orientations_<mode>.sto).")
    p.add_argument("session", metavar="SESSION", help="session folder (with session.toml)")
    p.add_argument("--out", required=True, metavar="DIR", help="results folder (created)")
    p.add_argument("--modes", default=None, metavar="LIST",
                   help="comma-separated modes among imu, camera, fusion (default: all the session allows)")
    p.add_argument("--preset", default="default", metavar="NAME",
                   help="camera and fusion settings: default (ours) or paper (thresholded marker area; "
                        "the paper's Q and R, eqs 28-31)")
    add_opensim_arguments(p)
    p.add_argument("--no-sync", action="store_true",
                   help="use the camera's and reference's times as written (default: put them on the IMU clock "
                        "as session.toml declares, or estimate offset and drift from the data)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def add_opensim_arguments(p) -> None:
    """``--trc-units`` and ``--opensim-model`` (shared with ``legtrack batch``)."""
    p.add_argument("--trc-units", choices=("mm", "m"), default="mm",
                   help="units of joints_<mode>.trc (OpenSim lab frame; default mm)")
    p.add_argument("--opensim-model", choices=("gait2392", "rajagopal2015"), default="gait2392",
                   help="sign convention of knee_angle in angles_<mode>.mot: gait2392 (negative in flexion, "
                        "the default) or rajagopal2015 (positive in flexion)")


def opensim_params(args):
    """The :class:`~legtrack.io.opensim.OpenSimParams` of the command line."""
    from ..io.opensim import OpenSimParams
    return OpenSimParams(trc_units=args.trc_units, model=args.opensim_model)


def run(args) -> int:
    from ..pipeline import check_preset, parse_modes, track
    modes = parse_modes(args.modes)
    check_preset(args.preset)
    info = track(args.session, args.out, modes=modes, preset=args.preset, progress=not args.quiet,
                 opensim=opensim_params(args), sync=not args.no_sync)
    for dev, c in info.get("clocks", {}).items():
        print(c["message"])
    for mode, m in info["modes"].items():
        print(f"{mode}: {m.get('samples', 0)} samples, hip from {m.get('hip_source', 'unknown')}")
    print(f"results in {args.out} ({info['timings_s'].get('total_s', 0.0):.1f} s)")
    if info["warnings"]:
        for w in info["warnings"]:
            print(f"warning: {w}", file=sys.stderr)
        print(f"{len(info['warnings'])} warning(s), also listed in run.json", file=sys.stderr)
    return 0
