"""``fmukf tune FILTER.toml DATA... -o TUNED.toml``: Q and R by maximum likelihood, on one
dataset, a fleet sharing them, or each dataset on its own (``--per-unit``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fmukf.cli.options import FLEET_GROUP, CommandLineError, ParentParsers, \
    add_cluster_options, add_settle_time, add_threads, data_file, names_a_fleet, output_file, \
    progress_wanted, spec_files, use_threads
from fmukf.errors import SpecError

SPELLING = "--tune"


def add_parser(sub: argparse._SubParsersAction, parents: ParentParsers) -> None:
    """The ``tune`` sub-command's parser."""
    p = sub.add_parser("tune", parents=[parents.supervised],
                       help="tune Q and R by maximum likelihood",
                       description="Maximize the filter's innovation log-likelihood on logged "
                                   "data (innovation gate off) over diagonal Q / R entries by "
                                   "Fisher scoring, each entry positive or, for a Q, 0 (no "
                                   "process noise seen), and write the spec with the tuned "
                                   "values, its comments and layout kept. An entry the "
                                   "likelihood is flat in is refused as unidentifiable, by "
                                   "name. Several datasets tune one shared Q / R (the summed "
                                   "log-likelihood), or each its own with --per-unit, in "
                                   "parallel on Dask. See the documentation's page \"Tuning Q "
                                   "and R\".",
                       epilog="Exit status: 0 when the tuned values raise the log-likelihood; "
                              "1, with nothing written, when they do not (the start is "
                              "already the maximum, no step raised it, or --max-runs ran "
                              "out) or an entry is unidentifiable. With --per-unit: 0 when "
                              "every dataset was tuned, 10 + N when N datasets failed (at "
                              "most 110; each is a row of the table with its error).")
    p.add_argument("spec", metavar="FILTER.toml", help="filter spec (the start values)")
    p.add_argument("data", metavar="DATA", nargs="+",
                   help="data: a CSV (or Parquet) file with the columns the spec names; "
                        "several files, globs or folders (or a Parquet dataset partitioned "
                        "by a 'unit' column) tune over a fleet")
    p.add_argument("-o", "--output", required=True, metavar="TUNED.toml|TABLE.csv",
                   help="spec file to write; with --per-unit, the CSV table to write (dataset, "
                        "each tuned entry, log-likelihood before / after, status, error)")
    p.add_argument("--tune", action="append", metavar="ENTRIES",
                   help="what to tune: Q (every state with Q > 0), R (every measured "
                        "output), Q:<state>, Q:<estimated parameter> (its random-walk "
                        "variance), R:<output>, comma-separated or repeated (default Q,R)")
    p.add_argument("--max-runs", type=int, default=400, metavar="N",
                   help="most filter runs the scoring search may take per dataset "
                        "(default: 400; the probes of its conclusions, about 2 per entry, "
                        "come on top)")
    add_settle_time(p)
    add_threads(p)
    fleet = p.add_argument_group(FLEET_GROUP)
    fleet.add_argument("--per-unit", action="store_true",
                       help="tune each dataset on its own and write a table, instead of one "
                            "Q / R shared by the fleet")
    add_cluster_options(fleet)
    p.set_defaults(func=command)


def fleet_wanted(args: argparse.Namespace) -> bool:
    """Whether ``tune`` works on a fleet: several DATA, a folder or glob, or a fleet option."""
    return bool(args.workers or args.scheduler or args.per_unit) or names_a_fleet(args.data)


def command(args: argparse.Namespace) -> int:
    """Tune, write the tuned spec; print the entries before and after."""
    if fleet_wanted(args):
        use_threads(None, args, fleet=True)
        return _tune_fleet(args)
    from fmukf.estimator import Estimator
    from fmukf.io import read_csv
    from fmukf.tuning import checked_entries, tune

    budget = _max_runs(args)
    args.data = args.data[0]
    out = output_file(args.output, [*spec_files(args.spec), args.data])
    data_path = data_file(args.data)
    estimator = Estimator.from_spec(args.spec)
    use_threads(estimator, args)
    checked_entries(estimator.spec, args.tune, SPELLING)   # before reading the data
    data = read_csv(data_path)
    res = tune(estimator, data, args.tune, source=str(args.data), spelling=SPELLING,
               max_evaluations=budget, settle_time=args.settle_time)
    res.spec.save(out)
    _print_tuned(out, res)
    return 0


def _tune_fleet(args: argparse.Namespace) -> int:
    from fmukf.fleet import FAILED_STATUS_BASE
    from fmukf.fleet.datasets import expand_inputs
    from fmukf.fleet.tune import tune_fleet, tune_per_unit

    if args.per_unit and Path(args.output).suffix.lower() != ".csv":
        raise CommandLineError(f"-o {args.output}: with --per-unit the output is the CSV table "
                               f"of the tuned values per dataset; give a .csv file name")
    out = output_file(args.output, [*spec_files(args.spec),
                                    *(d.path for d in expand_inputs(args.data))])
    options = {"workers": args.workers, "scheduler": args.scheduler,
               "max_evaluations": _max_runs(args),
               "progress": progress_wanted(), "call_timeout": getattr(args, "call_timeout", None),
               "settle_time": args.settle_time}
    try:
        if args.per_unit:
            table = tune_per_unit(args.spec, args.data, args.tune, spelling=SPELLING,
                                  **options)
        else:
            res = tune_fleet(args.spec, args.data, args.tune, spelling=SPELLING, **options)
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    if args.per_unit:
        table.write_csv(out)
        print(f"wrote {out}: {len(table.rows) - table.failed} of {len(table.rows)} dataset(s) "
              f"tuned, {table.failed} failed")
        for r in table.rows:
            if r["status"] != "ok":
                print(f"fmukf tune: failed: {r['dataset']}: {r['error']}", file=sys.stderr)
        return FAILED_STATUS_BASE + min(table.failed, 100) if table.failed else 0
    res.spec.save(out)
    _print_tuned(out, res)
    return 0


def _max_runs(args: argparse.Namespace) -> int:
    if args.max_runs < 1:
        raise CommandLineError(f"--max-runs {args.max_runs}: give a positive number of filter "
                               f"runs (default 400)")
    return args.max_runs


def _print_tuned(out: Path, res) -> None:
    from fmukf.settling import DEFAULT_SETTLE_FRACTION, describe, number
    from fmukf.tuning import BOUNDARY_LOG_LIKELIHOOD

    lo, hi = res.nis_bounds
    print(f"wrote {out}")
    print(f"log-likelihood {res.log_likelihood_before:.2f} -> {res.log_likelihood_after:.2f} "
          f"(innovation gate off; {res.evaluations} filter runs)")
    print(f"search: {res.message}")
    settled = (describe(res.settle_time) if res.settle_time is not None else
               f"after settling (the first {DEFAULT_SETTLE_FRACTION:.0%} of each dataset)")
    print(f"mean NIS {number(res.mean_nis_before)} -> {number(res.mean_nis_after)} (dof "
          f"{res.nis_dof}, {settled}; 95 % bounds of the mean [{number(lo)}, {number(hi)}])")
    width = max(len(k) for k in res.after)
    parameters = set(res.spec.estimated_names)
    for key in res.after:
        note = ""
        if key in res.constant:
            what = "no drift seen: a constant parameter" \
                if key.partition(":")[2] in parameters else "no process noise seen"
            gain = res.constant[key]
            note = (f"  ({what}; the best Q > 0 beats Q = 0 by {gain:.2g} in log-likelihood, "
                    f"below the boundary test's {BOUNDARY_LOG_LIKELIHOOD:.3g})" if gain > 0
                    else f"  ({what}; the likelihood is largest at Q = 0)")
        if key in res.at_bound:
            from fmukf.tuning import SEARCH_DECADES

            lower = res.at_bound[key] == "lower"
            note = (f"  (on the search's {res.at_bound[key]} bound, 1e{'-' if lower else ''}"
                    f"{SEARCH_DECADES:g} times the start: the likelihood does not fall "
                    f"{'below' if lower else 'above'} it)")
        print(f"  {key:<{width}}  {res.before[key]:.4g} -> {res.after[key]:.4g}{note}")
    if not res.converged:
        print(f"fmukf tune: warning: {res.message}", file=sys.stderr)
