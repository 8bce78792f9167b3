"""``legtrack batch ROOT --out OUT [--jobs N] [--scheduler ADDRESS]``: every session under ROOT."""
from __future__ import annotations

import sys


def register(subparsers) -> None:
    from .track import add_opensim_arguments
    p = subparsers.add_parser(
        "batch", help="track every session folder under ROOT (process pool or Dask), resumable, with summaries",
        description="Track (and, with a reference, evaluate) every session folder under ROOT into "
                    "OUT/<session>/, one task per session on a local process pool or a Dask cluster. "
                    "Sessions whose results are current (same session_sha256 and parameters_sha256 in "
                    "run.json) are skipped. Writes OUT/summary.csv and OUT/summary.md. Exit status 1 when "
                    "any session failed (each is reported with its one-line error).")
    p.add_argument("root", metavar="ROOT", help="folder holding session folders (at any depth)")
    p.add_argument("--out", required=True, metavar="OUT", help="results root (created)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes of the local pool (default: the number of cores)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler (tcp://host:8786) instead of the local pool; "
                        "needs pip install 'legtrack[dask]'")
    p.add_argument("--modes", default=None, metavar="LIST",
                   help="comma-separated modes among imu, camera, fusion (default: all each session allows)")
    p.add_argument("--preset", default="default", metavar="NAME", help="default or paper (as legtrack track)")
    add_opensim_arguments(p)
    p.add_argument("--no-sync", action="store_true",
                   help="use the camera's and reference's times as written (as legtrack track --no-sync)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..batch import BatchParams, overall, run_batch
    from ..pipeline import check_preset, parse_modes
    from .track import opensim_params
    check_preset(args.preset)
    params = BatchParams(preset=args.preset, modes=parse_modes(args.modes), opensim=opensim_params(args),
                         sync=not args.no_sync)
    rows = run_batch(args.root, args.out, params, jobs=args.jobs, scheduler=args.scheduler,
                     progress=not args.quiet)
    tot = overall(rows)
    for r in rows:
        if r["status"] == "failed":
            print(f"legtrack batch: {r['session']}: {r['error']}", file=sys.stderr)
    print(f"{tot['sessions']} session(s): {tot['done']} done, {tot['skipped']} skipped (current), "
          f"{tot['failed']} failed; summary in {args.out}/summary.csv and summary.md")
    return 1 if tot["failed"] else 0
