"""``fmukf init PLANT.fmu -o FILTER.toml``: a filter spec for an FMU."""

from __future__ import annotations

import argparse

from fmukf.cli.options import FMU_HELP, ParentParsers, output_file, positive
from fmukf.errors import DataError


def add_parser(sub: argparse._SubParsersAction, parents: ParentParsers) -> None:
    """The ``init`` sub-command's parser; its options name the algorithms and integrators
    (:mod:`fmukf.spec`), so they are added when ``init`` is parsed or its help is shown
    (:meth:`~fmukf.cli.options.Parser.later`), not for every command line."""
    p = sub.add_parser("init", parents=[parents.supervised],
                       help="write a filter spec for an FMU",
                       description="Generate a filter spec (TOML) for any FMU, with defaults "
                                   "scaled by the FMU's nominal and start values.")
    p.later(_add_options)
    p.set_defaults(func=command)


def _add_options(p: argparse.ArgumentParser) -> None:
    from fmukf.spec import ALGORITHMS, integrator_names

    p.add_argument("fmu", metavar="PLANT.fmu", help=FMU_HELP)
    p.add_argument("-o", "--output", required=True, metavar="FILTER.toml",
                   help="spec file to write")
    p.add_argument("--algorithm", choices=ALGORITHMS, default="ukf",
                   help="filter algorithm (default: ukf)")
    p.add_argument("--sample-time", type=positive, metavar="DT",
                   help="clock period in s (default: the FMU's default-experiment step, "
                        "else 0.01)")
    p.add_argument("--integrator", metavar="NAME",
                   help=f"integrator: {', '.join(integrator_names()[:-1])}, or fmu (a "
                        f"Co-Simulation FMU's own solver) (default: rk4 for an FMU with "
                        f"Model Exchange, else fmu)")
    p.add_argument("--step", type=positive, metavar="H",
                   help="integrator step in s: the fixed step of every method but cvode, "
                        "or the communication step of fmu (default: sample time / 10; none "
                        "for cvode, which chooses its own steps)")
    p.add_argument("--estimate", action="append", metavar="PARAMETER",
                   help="estimate this FMU parameter with the states (repeatable): writes "
                        "[parameters.\"PARAMETER\"] with init = its start value, P0 from its "
                        "scale, Q = 0 and the FMU's declared min / max")
    p.add_argument("--force", action="store_true", help="overwrite an existing spec file")


def command(args: argparse.Namespace) -> int:
    """Write the spec; print what it holds and the next step."""
    from fmukf.spec import FilterSpec

    out = output_file(args.output, [] if args.fmu.startswith("fmukf:") else [args.fmu])
    if out.exists() and not args.force:
        raise DataError(f"{out} exists; pass --force to overwrite it")
    spec = FilterSpec.from_fmu(args.fmu, algorithm=args.algorithm, sample_time=args.sample_time,
                               integrator=args.integrator, step=args.step,
                               estimate=tuple(args.estimate or ()))
    spec.save(out)
    estimated = (f", estimated parameters: {', '.join(spec.estimated_names)}"
                 if spec.estimated else "")
    print(f"wrote {out}: {len(spec.states)} states ({', '.join(spec.state_names)}){estimated}, "
          f"inputs: {', '.join(spec.input_names) or 'none'}, "
          f"outputs: {', '.join(spec.output_names) or 'none'}; algorithm {spec.algorithm}, "
          f"sample time {spec.sample_time:g} s")
    for note in fixed_parameter_notes(spec):
        print(note)
    print(f"edit init / Q / P0 / R there, then: fmukf run {out} DATA.csv -o estimates.csv")
    return 0


def fixed_parameter_notes(spec) -> list[str]:
    """One line per estimated parameter the FMU declares fixed: what estimating it costs."""
    from fmukf.fmu.description import read_description

    if not spec.estimated:
        return []
    desc = read_description(spec.fmu_path)
    fixed = [n for n in spec.estimated_names if desc.variables[n].variability == "fixed"]
    discrete = desc.n_event_indicators > 0 or any(
        v.variability == "discrete" and v.causality in ("local", "output")
        for v in desc.variables.values())
    notes = []
    for name in fixed:
        tail = ("; on this FMU, which has events or discrete state, `fmukf run` refuses it "
                "(a re-initialized instance loses its modes)" if discrete else "")
        notes.append(f"note: {name} is a fixed parameter (variability=\"fixed\"): the FMU takes "
                     f"a new value only before initialization, so each value re-initializes "
                     f"the instance (once per distinct value per batch: up to 2n+1 per UKF "
                     f"step), which keeps `fmukf run` on the Python path instead of the "
                     f"compiled core, and `fmukf export` refuses it{tail}; a plant that "
                     f"declares it variability=\"tunable\" runs on the core and exports")
    return notes
