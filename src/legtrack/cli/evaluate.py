"""``legtrack evaluate SESSION RESULTS_DIR``: the paper's error tables, then the HTML report."""
from __future__ import annotations

import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate", help="RMSE tables against the session's reference (paper Tables 1-10), then the report",
        description="Compare every joints_<mode>.csv of RESULTS_DIR with the reference of SESSION; write "
                    "evaluation.md, evaluation.csv, evaluation.json and report.html into RESULTS_DIR.")
    p.add_argument("session", metavar="SESSION", help="session folder with a [reference]")
    p.add_argument("results", metavar="RESULTS_DIR", help="results folder of `legtrack track`")
    p.add_argument("--experiment", choices=("walk", "run"), default=None,
                   help="which of the paper's experiments to print beside ours (default: from the session)")
    p.add_argument("--no-report", action="store_true", help="do not write report.html")
    p.add_argument("--no-align", action="store_true",
                   help="use the reference's times as written (default: as session.toml declares its clock, or "
                        "aligned by the estimated offset and drift, with the unaligned scores shown too)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..evaluation import evaluate
    res = evaluate(args.session, args.results, experiment=args.experiment, align_reference=not args.no_align)
    paths = res.write(args.results)
    from ..evaluation.tables import angles_markdown, mode_tables_markdown
    if res.reference_clock.get("message"):
        print(res.reference_clock["message"] + "\n")
    print(mode_tables_markdown(res, "all"))
    if res.position_unaligned:
        print("Reference times as written (not aligned):\n")
        print(mode_tables_markdown(res, "all", unaligned=True))
    print("Joint angles (whole trial), against " + res.angle_reference + ":\n")
    print(angles_markdown(res, "all"))
    print(f"wrote {paths['md']}, {paths['csv'].name}, {paths['json'].name}")
    if not args.no_report:
        from ..report import write_report
        print(f"report: {write_report(args.results, args.session, progress=sys.stderr.isatty())}")
    return 0
