"""The fleet form of ``fmukf run``: arguments in, lines out, the exit status.

Exit status: 0 when every dataset was estimated; ``10 + n`` when ``n`` datasets
failed (at most 110; each is in the summary with its one-line error, the others
are complete); 130 when interrupted (what finished is kept: rerun with
``--resume``); 1 and 2 as for every command (the fleet could not start; a
command-line mistake).
"""

from __future__ import annotations

import sys
from pathlib import Path

from fmukf.fleet.cluster import DEFAULT_RETRIES
from fmukf.fleet.run import fleet_status, run_fleet

__all__ = ["run_fleet_command", "MAX_LISTED_FAILURES"]

MAX_LISTED_FAILURES = 10
"""Failed datasets named on stderr; the summary holds them all."""


def run_fleet_command(args, progress: bool = False) -> int:
    """Run ``fmukf run`` on a fleet from parsed arguments; print the outcome."""
    result = run_fleet(args.spec, args.data, args.output, workers=args.workers,
                       scheduler=args.scheduler,
                       retries=DEFAULT_RETRIES if args.retries is None else args.retries,
                       resume=args.resume, settle_time=args.settle_time,
                       allow_gaps=args.allow_gaps, smooth=args.smooth, lag=args.lag,
                       first=args.first, progress=progress,
                       call_timeout=getattr(args, "call_timeout", None))
    ok = sum(r["status"] == "ok" for r in result.rows)
    summary = Path(args.output) / "summary.csv"
    print(f"wrote {summary} and summary.parquet: {ok} of {len(result.rows)} "
          f"dataset(s) estimated ({result.skipped} skipped as complete), {result.failed} "
          f"failed")
    if result.outliers:
        print(f"NIS outliers (mean NIS far from the fleet's): {', '.join(result.outliers)}")
    failures = [r for r in result.rows if r["status"] != "ok"]
    for r in failures[:MAX_LISTED_FAILURES]:
        print(f"fmukf run: failed: {r['dataset']}: {r['error']}", file=sys.stderr)
    if len(failures) > MAX_LISTED_FAILURES:
        print(f"fmukf run: ... and {len(failures) - MAX_LISTED_FAILURES} more failed "
              f"(see the summary)", file=sys.stderr)
    if result.interrupted:
        print("fmukf run: interrupted; the finished datasets are kept: rerun with --resume "
              "for the rest", file=sys.stderr)
        return 130
    return fleet_status(result)
