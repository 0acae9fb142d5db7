"""Noise tuning by maximum likelihood: diagonal ``Q`` / ``R`` entries from logged data.

The filter's innovations give the data's log-likelihood in prediction-error form
(Schweppe 1965; Särkkä, Bayesian Filtering and Smoothing, 2013, sec. 12.2.1)::

    log p(y_1..K | theta) = sum_k -0.5 (nu_k^T S_k^-1 nu_k + log det(2 pi S_k))

with ``nu_k``, ``S_k`` the innovations and their covariances of a filter run with
noise ``theta``. :func:`tune` maximizes it over the chosen diagonal entries of
``Q`` (per state) and ``R`` (per output), in ``log`` space so that every entry stays
positive and the search is scale-free, with SciPy's L-BFGS-B (finite-difference
gradients: one filter run per evaluation). The innovation gate is off while
tuning (a gate would make the likelihood jump as measurements enter and leave it);
the reported before / after figures come from the spec's own filter, gate included.

An entry is unidentifiable when the likelihood at the optimum hardly moves as it
changes a hundredfold either way: the log-likelihood ratio stays below
``FLAT_LOG_LIKELIHOOD`` (half the 95 % chi-square(1) quantile, the likelihood-ratio
test's threshold for one parameter), so the data cannot tell its value. That
raises :class:`~fmukf.errors.DataError` naming the entry.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fmukf.errors import DataError, FmukfError, SpecError
from fmukf.spec import FilterSpec

FLAT_LOG_LIKELIHOOD = 0.5 * 3.841458820694124
"""log-likelihood change below which a hundredfold change of an entry counts as none"""
FLAT_FACTOR = 100.0
"""how far (a factor either way) an entry is moved to test whether the data see it"""
SEARCH_DECADES = 8.0
"""the search keeps each entry within this many decades of its start value, either way"""


@dataclass(frozen=True)
class TuneEntry:
    """One tuned diagonal entry: ``kind`` ``"Q"`` (a state) or ``"R"`` (an output)."""

    kind: str
    name: str

    def __str__(self) -> str:
        return f"{self.kind}:{self.name}"


@dataclass(frozen=True, eq=False)
class TuneResult:
    """What :func:`tune` found: the ``spec`` with the tuned values written in, the entries
    with their ``before`` / ``after`` values, log-likelihood and mean NIS of the spec's
    filter before and after (``nis_bounds``: the two-sided 95 % bounds of that mean), and
    the number of filter runs the search took."""

    spec: FilterSpec
    entries: tuple[TuneEntry, ...]
    before: dict[str, float]
    after: dict[str, float]
    log_likelihood_before: float
    log_likelihood_after: float
    mean_nis_before: float
    mean_nis_after: float
    nis_bounds: tuple[float, float]
    evaluations: int
    message: str = field(default="")


def parse_tune(text: str | Sequence[str] | None, spec: FilterSpec) -> tuple[TuneEntry, ...]:
    """Entries from ``"Q,R"``, ``"R"``, ``"R:s,Q:prismatic.v"`` (or a list of such items).

    ``Q`` alone means every state, ``R`` every output. Unknown names raise
    :class:`ValueError` listing the valid ones.
    """
    items: list[str] = []
    for part in ([text] if isinstance(text, str) else list(text or ["Q,R"])):
        items += [p.strip() for p in part.split(",") if p.strip()]
    if not items:
        raise ValueError("--tune: name at least one entry, e.g. Q,R or R:s,Q:prismatic.v")
    entries: list[TuneEntry] = []
    for item in items:
        kind, _, name = item.partition(":")
        kind = kind.strip()
        if kind not in ("Q", "R"):
            raise ValueError(f"--tune: {item!r}: entries are Q, R, Q:<state> or R:<output>")
        names = spec.state_names if kind == "Q" else spec.output_names
        what = "state" if kind == "Q" else "output"
        if not name:
            chosen = list(names)
        elif name in names:
            chosen = [name]
        else:
            raise ValueError(f"--tune: {item!r}: {name!r} is not a {what} of the spec; valid "
                             f"{what}s: {', '.join(names)}")
        for n in chosen:
            if TuneEntry(kind, n) not in entries:
                entries.append(TuneEntry(kind, n))
    for kind in ("Q", "R"):
        if kind in {e.kind for e in entries} and kind in spec.matrices:
            raise ValueError(f"--tune: the spec gives a full {kind} ([matrices.{kind}]); tuning "
                             f"works on diagonal entries only: remove [matrices.{kind}] or do "
                             f"not tune {kind}")
    return tuple(entries)


def _value(spec: FilterSpec, e: TuneEntry) -> float:
    return spec.state(e.name).Q if e.kind == "Q" else spec.output(e.name).R


def tune(spec: FilterSpec | str, data: Mapping[str, Any], tune: str | Sequence[str] | None = None,
         *, source: str = "data", max_evaluations: int = 400, estimator=None) -> TuneResult:
    """Maximum-likelihood ``Q`` / ``R`` entries for ``spec`` on ``data`` (module docstring).

    ``spec``: a :class:`~fmukf.spec.FilterSpec` or a spec file; ``data``: columns by
    name, as :meth:`fmukf.Estimator.run` reads them; ``tune``: the entries (see
    :func:`parse_tune`; default every ``Q`` and ``R``). Returns a :class:`TuneResult`
    whose ``spec`` holds the tuned values (``result.spec.save(path)`` keeps the
    original file's comments and layout). Each entry must start positive.
    """
    from scipy.optimize import minimize

    from fmukf.estimator import Estimator
    from fmukf.filters import run_filter

    if not isinstance(spec, FilterSpec):
        spec = FilterSpec.load(spec)
    entries = parse_tune(tune, spec)
    for e in entries:
        if not _value(spec, e) > 0:
            raise SpecError(f"{spec.source or 'spec'}: {e.kind} of {e.name!r} is "
                            f"{_value(spec, e)!r}; tuning starts from a positive value (it "
                            f"searches in log space): give a rough guess, e.g. 1e-6")
    est = estimator if estimator is not None else Estimator(spec)
    time, U, Y, Rk = est._arrays(data, source)
    rows = np.arange(0, time.shape[0], spec.sample_factor)
    est._segments(time[rows], source, allow_gaps=False)
    time, U, Y = time[rows], U[rows], Y[rows]
    Rk = None if Rk is None else Rk[rows]
    Q0, R0 = np.array(est.Q, dtype=float), np.array(est.R, dtype=float)
    index = [(est.state_names if e.kind == "Q" else est.output_names).index(e.name)
             for e in entries]
    start = np.log([_value(spec, e) for e in entries])
    evaluations = 0

    def noise(theta):
        Q, R = Q0.copy(), R0.copy()
        for e, i, v in zip(entries, index, np.exp(theta)):
            M = Q if e.kind == "Q" else R
            if M.ndim == 1:
                M[i] = v
            else:
                M[i, i] = v
        return Q, R

    def run(theta, gate: bool):
        nonlocal evaluations
        evaluations += 1
        est.Q, est.R = noise(theta)
        saved = est.gate
        if not gate:
            est.gate = {n: False for n in est.output_names}
        try:
            return run_filter(est.new_filter(t0=float(time[0])), time, U, Y, Rk)
        finally:
            est.gate = saved
            est.Q, est.R = Q0, R0

    def cost(theta):
        try:
            ll = run(theta, gate=False).log_likelihood
        except FmukfError:
            return 1e300        # a failed filter run (lost definiteness): not this way
        return -ll if math.isfinite(ll) else 1e300

    first = run(start, gate=True)
    bounds = [(s - SEARCH_DECADES * math.log(10), s + SEARCH_DECADES * math.log(10))
              for s in start]
    opt = minimize(cost, start, method="L-BFGS-B", bounds=bounds,
                   options={"maxfun": max_evaluations, "eps": 1e-4, "ftol": 1e-6,
                            "gtol": 0.1})
    theta = opt.x
    best = -cost(theta)
    h = math.log(FLAT_FACTOR)
    flat = []
    for j, e in enumerate(entries):
        moved = []
        for sign in (-1.0, 1.0):
            t = theta.copy()
            t[j] = t[j] + sign * h
            moved.append(best - (-cost(t)))
        if max(abs(m) for m in moved) < FLAT_LOG_LIKELIHOOD:
            flat.append((e, max(abs(m) for m in moved)))
    if flat:
        names = ", ".join(f"{e} (log-likelihood moves by {d:.2g})" for e, d in flat)
        raise DataError(f"{source}: the likelihood is flat in {names} when "
                        f"{'it changes' if len(flat) == 1 else 'they change'} {FLAT_FACTOR:g}-fold "
                        f"either way: the data do not identify "
                        f"{'this entry' if len(flat) == 1 else 'these entries'}; keep "
                        f"{'its' if len(flat) == 1 else 'their'} value(s) fixed (leave "
                        f"{'it' if len(flat) == 1 else 'them'} out of --tune) or use data "
                        f"that excite {'it' if len(flat) == 1 else 'them'}")
    values = np.exp(theta)
    new = spec
    q = {e.name: {"Q": float(_round(v))} for e, v in zip(entries, values) if e.kind == "Q"}
    r = {e.name: {"R": float(_round(v))} for e, v in zip(entries, values) if e.kind == "R"}
    if q:
        new = new.with_states(**q)
    if r:
        new = new.with_outputs(**r)
    final_theta = np.log([_value(new, e) for e in entries])
    last = run(final_theta, gate=True)
    from scipy.stats import chi2

    ok = np.isfinite(last.nis)
    dof = int(np.sum(last.nis_dof[ok]))
    n = int(ok.sum())
    bounds95 = ((float(chi2.ppf(0.025, dof) / n), float(chi2.ppf(0.975, dof) / n))
                if n and dof else (math.nan, math.nan))
    return TuneResult(
        spec=new, entries=entries,
        before={str(e): _value(spec, e) for e in entries},
        after={str(e): _value(new, e) for e in entries},
        log_likelihood_before=first.log_likelihood, log_likelihood_after=last.log_likelihood,
        mean_nis_before=_mean_nis(first), mean_nis_after=_mean_nis(last), nis_bounds=bounds95,
        evaluations=evaluations, message=str(opt.message))


def _round(x: float) -> float:
    """Four significant digits: what a spec file should say."""
    return float(f"{x:.4g}")


def _mean_nis(run) -> float:
    ok = np.isfinite(run.nis)
    return float(np.mean(run.nis[ok])) if ok.any() else math.nan
