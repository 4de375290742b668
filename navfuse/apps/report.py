"""``navfuse report RUN_DIR --out DIR``: the accuracy report (HTML + JSON) of a run directory."""
from __future__ import annotations

from pathlib import Path

from navfuse.console import UsageError, examples
from navfuse.extras import require
from navfuse.report.build import build_report
from navfuse.report.campaign import CampaignReportError, build_campaign_report
from navfuse.report.runio import RunError


def command(args) -> int:
    if args.campaign:
        if args.run_dir or args.vs or args.truth:
            raise UsageError("report --campaign DIR takes no RUN_DIR, --vs or --truth")
        require("duckdb", "report --campaign")
        try:
            fig = build_campaign_report(args.campaign, args.out)
        except CampaignReportError as e:
            raise UsageError(str(e)) from None
        print(f"{sum(s['runs'] for s in fig['per_settings'])} runs, {len(fig['failures'])} failed; written: "
              f"{Path(args.out) / 'campaign.html'}, {Path(args.out) / 'campaign.json'}")
        return 0
    if not args.run_dir:
        raise UsageError("report needs RUN_DIR (or --campaign DIR)")
    try:
        result = build_report(args.run_dir, args.out, args.truth, tuple(args.vs or ()))
    except RunError as e:
        raise UsageError(str(e)) from None
    print(f"reference: {result['reference']}")
    for r in result["runs"]:
        h = r.get("h_rmse")
        print(f"  {r['run']:<24} {r['estimator']:<8} horizontal RMSE "
              + (f"{h:.2f} m, CEP95 {r['cep95']:.2f} m" if h is not None else "-"))
    print(f"written: {Path(args.out) / 'report.html'}, {Path(args.out) / 'report.json'}")
    return 0


def add_parser(sub) -> None:
    sp = sub.add_parser("report", help="accuracy report (HTML + JSON) of a run directory",
                        **examples('navfuse report out/px4 --out out/px4/report', 'navfuse report out/ramp --out out/cmp --vs out/ekf --truth truth.csv',
                                 'navfuse report --campaign out/quick --out out/quick/report'))
    sp.add_argument("run_dir", nargs="?", help="a run directory of navfuse replay")
    sp.add_argument("--out", required=True)
    sp.add_argument("--truth", help="truth CSV (t,lat,lon,alt,...); default: the log's truth or onboard estimate")
    sp.add_argument("--vs", action="append", metavar="RUN_DIR", help="another run to compare (repeatable)")
    sp.add_argument("--campaign", metavar="DIR", help="instead of a run: the fleet page of a campaign's --out")
    sp.set_defaults(func=command)
