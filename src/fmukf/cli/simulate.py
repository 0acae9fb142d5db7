"""``fmukf simulate PLANT.fmu --stop T --sample-time DT -o MEASUREMENTS.csv``: noisy
measurements of a simulated plant."""

from __future__ import annotations

import argparse

from fmukf.cli.options import FMU_HELP, ParentParsers, assignment, finite, output_file, pairs, \
    positive, progress_wanted


def add_parser(sub: argparse._SubParsersAction, parents: ParentParsers) -> None:
    """The ``simulate`` sub-command's parser; its epilog lists the signals
    (:mod:`fmukf.signals`, which needs NumPy), so it is written when ``simulate`` is parsed
    or its help is shown (:meth:`~fmukf.cli.options.Parser.later`)."""
    p = sub.add_parser("simulate", parents=[parents.supervised],
                       help="simulate an FMU and write noisy measurements",
                       description="Simulate the plant with sampled inputs held over each "
                                   "sample interval (zero-order hold) and write time, inputs, "
                                   "measured outputs (with noise) and the true value of every "
                                   "state and output as '<name>:true'.")
    p.later(_add_epilog)
    p.add_argument("fmu", metavar="PLANT.fmu", help=FMU_HELP)
    p.add_argument("--stop", type=finite, required=True, metavar="T", help="stop time in s")
    p.add_argument("--sample-time", type=positive, required=True, metavar="DT",
                   help="sample period in s")
    p.add_argument("--start", type=finite, default=0.0, metavar="T0",
                   help="start time in s (default 0)")
    p.add_argument("--input", type=assignment, action="append", metavar="NAME=SIGNAL",
                   help="input signal, e.g. u='sine(amplitude=2, frequency=0.5)' (repeatable; "
                        "inputs not given hold their start value)")
    p.add_argument("--noise", type=assignment, action="append", metavar="OUTPUT=SD",
                   help="standard deviation of Gaussian noise on a measured output "
                        "(repeatable)")
    p.add_argument("--process-noise", type=assignment, action="append", metavar="STATE=SD",
                   help="standard deviation of Gaussian noise added to a state at every sample "
                        "(the discrete-time disturbance a filter's Q = SD^2 models; repeatable)")
    p.add_argument("--seed", type=int, default=None, metavar="N",
                   help="seed of the measurement and process noise: the same N gives the "
                        "same noise (default: none, so every run draws new noise)")
    p.add_argument("--initial", type=assignment, action="append", metavar="STATE=VALUE",
                   help="override a state's start value (repeatable)")
    p.add_argument("--parameter", type=assignment, action="append", metavar="NAME=VALUE",
                   help="override a plant parameter (repeatable)")
    p.add_argument("--integrator", metavar="NAME",
                   help="truth integrator (default: cvode with rtol 1e-11, atol 1e-13 x "
                        "nominal; fmu for a Co-Simulation-only FMU)")
    p.add_argument("--step", type=positive, metavar="H",
                   help="integrator step in s for an --integrator other than cvode: the "
                        "fixed step (default: sample time / 10), or the communication step "
                        "of fmu (default: one per sample); cvode, the default, chooses its "
                        "own steps and ignores it")
    p.add_argument("--rtol", type=positive, help="relative tolerance (cvode)")
    p.add_argument("--atol", type=positive, help="absolute tolerance (cvode)")
    p.add_argument("-o", "--output", required=True, metavar="MEASUREMENTS.csv",
                   help="CSV file to write")
    p.set_defaults(func=command)


def _add_epilog(p: argparse.ArgumentParser) -> None:
    from fmukf.signals import signal_help

    p.epilog = ("Signals (keyword arguments only; times in s, frequencies in Hz): "
                + "; ".join(signal_help().splitlines()) + ". A bare number is a constant.")


def command(args: argparse.Namespace) -> int:
    """Simulate, write the table; print its size and time span."""
    from fmukf.examples import resolve_fmu
    from fmukf.io import write_csv
    from fmukf.signals import CsvSignal, parse_signal
    from fmukf.simulate import simulate

    fmu = resolve_fmu(args.fmu)
    inputs = pairs(args.input, "--input", numeric=False)
    signal_files = [sig.file for sig in map(parse_signal, inputs.values())
                    if isinstance(sig, CsvSignal)]
    out = output_file(args.output, [fmu, *signal_files])
    noise = pairs(args.noise, "--noise", numeric=True)
    process_noise = pairs(args.process_noise, "--process-noise", numeric=True)
    table = simulate(fmu, stop=args.stop, sample_time=args.sample_time, start=args.start,
                     inputs=inputs, noise=noise, process_noise=process_noise, seed=args.seed,
                     x0=pairs(args.initial, "--initial", numeric=True) or None,
                     integrator=args.integrator, step=args.step, rtol=args.rtol, atol=args.atol,
                     parameters=pairs(args.parameter, "--parameter", numeric=True),
                     progress=progress_wanted())
    write_csv(out, table)
    n = table["time"].size
    print(f"wrote {out}: {n} samples, t = {table['time'][0]:g} .. {table['time'][-1]:g} s, "
          f"{len(table)} columns")
    return 0
