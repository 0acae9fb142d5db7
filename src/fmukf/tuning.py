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

An estimated parameter's random-walk variance (``Q:m_load``, the ``Q`` of its
``[parameters."m_load"]`` table, physical units per filter period) is tuned like a
state's, converted to the filter's coordinate as the spec's ``Q`` is
(``Q / g'(zeta0)^2``, :mod:`fmukf.models.parameters`); ``Q`` alone means the states
only. A constant parameter's likelihood is largest at ``Q = 0``, which the log-space
search cannot reach: after the search each such entry is also run at exactly 0, and
when the optimum beats it by less than ``BOUNDARY_LOG_LIKELIHOOD`` (the
likelihood-ratio test of ``Q = 0``, a value on the boundary, whose statistic is
``0.5 chi2(0) + 0.5 chi2(1)`` under it: Self & Liang, JASA 82, 1987; 95 % threshold
``chi2(1)``'s 90 % quantile, halved), the data show no drift: ``Q = 0`` (a constant
parameter) is written and reported in :attr:`TuneResult.constant`, instead of
refusing a likelihood that is flat there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fmukf.errors import DataError, FmukfError, SpecError
from fmukf.spec import FilterSpec
from fmukf.toml_document import format_key

FLAT_LOG_LIKELIHOOD = 0.5 * 3.841458820694124
"""log-likelihood change below which a hundredfold change of an entry counts as none"""
FLAT_FACTOR = 100.0
"""how far (a factor either way) an entry is moved to test whether the data see it"""
SEARCH_DECADES = 8.0
"""the search keeps each entry within this many decades of its start value, either way"""
BOUNDARY_LOG_LIKELIHOOD = 0.5 * 2.705543454095404
"""log-likelihood gain over ``Q = 0`` below which a parameter's random walk is not seen:
half the 90 % quantile of chi2(1), the 95 % threshold of the boundary test (module)"""


@dataclass(frozen=True)
class TuneEntry:
    """One tuned diagonal entry: ``kind`` ``"Q"`` (a state, or an estimated parameter's
    random walk) or ``"R"`` (an output)."""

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
    optimum: dict[str, float] = field(default_factory=dict)
    """the optimizer's values, before rounding to four digits"""
    objective: float = math.nan
    """the (summed) log-likelihood, gate off, at ``optimum``"""
    constant: dict[str, float] = field(default_factory=dict)
    """estimated parameters' ``Q`` entries written as 0 (no drift seen), each with the
    log-likelihood gain of the search's optimum over ``Q = 0`` (below
    ``BOUNDARY_LOG_LIKELIHOOD``; 0 where ``Q = 0`` itself did better)"""
    settle_time: float | None = None
    """the mean NIS is over the samples after it (:mod:`fmukf.settling`); None: each
    dataset's default"""
    nis_dof: int = 0
    """degrees of freedom per sample of the mean NIS after tuning (their mean, rounded)"""


def parse_tune(text: str | Sequence[str] | None, spec: FilterSpec) -> tuple[TuneEntry, ...]:
    """Entries from ``"Q,R"``, ``"R"``, ``"R:s,Q:prismatic.v"`` (or a list of such items).

    ``Q`` alone means every state, ``R`` every output; ``Q:<parameter>`` names an
    estimated parameter's random-walk variance. Unknown names raise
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
        elif name in names or (kind == "Q" and name in spec.estimated_names):
            chosen = [name]
        else:
            estimated = (f"; estimated parameters: {', '.join(spec.estimated_names)}"
                         if kind == "Q" and spec.estimated else "")
            raise ValueError(f"--tune: {item!r}: {name!r} is not a {what} of the spec; valid "
                             f"{what}s: {', '.join(names)}{estimated}")
        for n in chosen:
            if TuneEntry(kind, n) not in entries:
                entries.append(TuneEntry(kind, n))
    for kind in ("Q", "R"):   # [matrices.Q] covers the states, not the parameters
        if any(e.kind == kind and not _is_parameter(spec, e) for e in entries) \
                and kind in spec.matrices:
            raise ValueError(f"--tune: the spec gives a full {kind} ([matrices.{kind}]); tuning "
                             f"works on diagonal entries only: remove [matrices.{kind}] or do "
                             f"not tune {kind}")
    return tuple(entries)


def _is_parameter(spec: FilterSpec, e: TuneEntry) -> bool:
    """Whether ``e`` is an estimated parameter's random-walk variance."""
    return e.kind == "Q" and e.name in spec.estimated_names


def _value(spec: FilterSpec, e: TuneEntry) -> float:
    if _is_parameter(spec, e):
        return spec.estimated_parameter(e.name).Q
    return spec.state(e.name).Q if e.kind == "Q" else spec.output(e.name).R


@dataclass(frozen=True)
class Prepared:
    """One dataset's arrays as the filter reads them (every ``sample_factor``-th row);
    ``after``: the samples after settling, over which the printed mean NIS is taken
    (:mod:`fmukf.settling`; None: all)."""

    time: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    Rk: np.ndarray | None
    after: np.ndarray | None = None
    settle_time: float = 0.0


@dataclass(frozen=True)
class Evaluation:
    """A filter run's figures: log-likelihood (NaN: the run failed), and the NIS sum,
    count and degrees of freedom of its finite NIS values."""

    log_likelihood: float
    nis_sum: float = 0.0
    nis_count: int = 0
    nis_dof: int = 0

    def __add__(self, other: Evaluation) -> Evaluation:
        return Evaluation(self.log_likelihood + other.log_likelihood,
                          self.nis_sum + other.nis_sum, self.nis_count + other.nis_count,
                          self.nis_dof + other.nis_dof)


def prepare(est, data: Mapping[str, Any], source: str,
            settle_time: float | None = None) -> Prepared:
    """``data``'s columns for ``est``'s filter; a time gap is refused (naming the rows).
    ``settle_time`` (default: the rule of :mod:`fmukf.settling`) marks the samples the
    mean NIS is taken over."""
    from fmukf.estimator_data import table_arrays
    from fmukf.estimator_gaps import segments
    from fmukf.settling import settled

    time, U, Y, Rk = table_arrays(est.spec, est.input_names, est.output_names, data, source)
    rows = np.arange(0, time.shape[0], est.spec.sample_factor)
    segments(est.spec, time[rows], source, allow_gaps=False)
    after, settle = settled(time[rows], settle_time)
    return Prepared(time[rows], U[rows], Y[rows], None if Rk is None else Rk[rows], after,
                    settle)


def evaluate(est, prepared: Prepared, entries: Sequence[TuneEntry], theta: np.ndarray,
             gate: bool) -> Evaluation:
    """One filter run over ``prepared`` with the entries at ``exp(theta)`` (the other
    noise entries as ``est`` has them); the gate off unless ``gate``. A failed search run
    (lost definiteness) gives a NaN log-likelihood; a failed gated run raises."""
    from fmukf.filters import run_filter

    Q0, R0 = est.Q, est.R
    Q, R = np.array(Q0, dtype=float), np.array(R0, dtype=float)
    for e, v in zip(entries, np.exp(theta)):
        M = Q if e.kind == "Q" else R
        i = (est.state_names if e.kind == "Q" else est.output_names).index(e.name)
        if e.kind == "Q" and e.name in est.parameter_names:   # physical -> filter coordinate
            j = est.parameter_names.index(e.name)
            n = len(est.state_names) - len(est.parameter_names)
            v = v / est.model.derivative(est.x0[n:])[j] ** 2
        if M.ndim == 1:
            M[i] = v
        else:
            M[i, i] = v
    est.Q, est.R = Q, R
    saved = est.gate
    if not gate:
        est.gate = {n: False for n in est.output_names}
    try:
        run = run_filter(est.new_filter(t0=float(prepared.time[0])), prepared.time, prepared.U,
                         prepared.Y, prepared.Rk)
    except FmukfError:
        if gate:
            raise
        return Evaluation(math.nan)
    finally:
        est.gate = saved
        est.Q, est.R = Q0, R0
    ok = np.isfinite(run.nis) & (run.nis_dof > 0)   # the rule of fmukf.settling.consistency
    if prepared.after is not None:
        ok &= prepared.after
    return Evaluation(float(run.log_likelihood), float(np.sum(run.nis[ok])), int(ok.sum()),
                      int(np.sum(run.nis_dof[ok])))


class SerialEvaluator:
    """The summed :class:`Evaluation` over datasets, one filter run after another in this
    process (``datasets``: ``(columns, source)`` pairs)."""

    parallel = False

    def __init__(self, est, datasets: Sequence[tuple[Mapping[str, Any], str]],
                 entries: Sequence[TuneEntry], settle_time: float | None = None):
        self.est, self.entries = est, tuple(entries)
        self.prepared = [prepare(est, data, source, settle_time) for data, source in datasets]
        self.runs = 0
        self.settle_time = (self.prepared[0].settle_time if len(self.prepared) == 1
                            else settle_time)

    def __call__(self, thetas: Sequence[np.ndarray], gate: bool) -> list[Evaluation]:
        out = []
        for theta in thetas:
            total = None
            for p in self.prepared:
                e = evaluate(self.est, p, self.entries, np.asarray(theta, dtype=float), gate)
                total = e if total is None else total + e
            out.append(total)
        self.runs += len(thetas) * len(self.prepared)
        return out


def checked_entries(spec: FilterSpec, tune: str | Sequence[str] | None) -> tuple[TuneEntry, ...]:
    """The entries of ``tune`` (see :func:`parse_tune`), each starting positive."""
    entries = parse_tune(tune, spec)
    for e in entries:
        if _is_parameter(spec, e) and not _value(spec, e) > 0:
            p = spec.estimated_parameter(e.name)
            raise SpecError(f"{spec.source or 'spec'}: [parameters.{format_key((e.name,))}] "
                            f"Q = {p.Q!r}: tuning {e} searches in log space and starts from a "
                            f"positive random-walk variance; give a rough guess there, e.g. "
                            f"Q = {_round(p.P0 * 1e-4):g} (its P0 / 1e4: the prior sd walked "
                            f"in 1e4 filter periods)")
        if not _value(spec, e) > 0:
            raise SpecError(f"{spec.source or 'spec'}: {e.kind} of {e.name!r} is "
                            f"{_value(spec, e)!r}; tuning starts from a positive value (it "
                            f"searches in log space): give a rough guess, e.g. 1e-6")
    return entries


def tune(spec: FilterSpec | str, data: Mapping[str, Any], tune: str | Sequence[str] | None = None,
         *, source: str = "data", max_evaluations: int = 400, estimator=None,
         settle_time: float | None = None) -> TuneResult:
    """Maximum-likelihood ``Q`` / ``R`` entries for ``spec`` on ``data`` (module docstring).

    ``spec``: a :class:`~fmukf.spec.FilterSpec` or a spec file; ``data``: columns by
    name, as :meth:`fmukf.Estimator.run` reads them; ``tune``: the entries (see
    :func:`parse_tune`; default every ``Q`` and ``R``). Returns a :class:`TuneResult`
    whose ``spec`` holds the tuned values (``result.spec.save(path)`` keeps the
    original file's comments and layout). Each entry must start positive. The mean NIS
    it reports is over the samples after ``settle_time`` (:mod:`fmukf.settling`, the rule
    of ``fmukf run``); the likelihood is over every sample.
    """
    from fmukf.estimator import Estimator

    if not isinstance(spec, FilterSpec):
        spec = FilterSpec.load(spec)
    entries = checked_entries(spec, tune)
    est = estimator if estimator is not None else Estimator(spec)
    return search(spec, entries, SerialEvaluator(est, [(data, source)], entries, settle_time),
                  source, max_evaluations)


def _cost(evaluation: Evaluation) -> float:
    ll = evaluation.log_likelihood
    return -ll if math.isfinite(ll) else 1e300   # a failed filter run: not this way


def search(spec: FilterSpec, entries: tuple[TuneEntry, ...], evaluator, source: str,
           max_evaluations: int = 400) -> TuneResult:
    """Maximize the summed log-likelihood ``evaluator`` gives (module docstring).

    ``evaluator(thetas, gate)`` returns one summed :class:`Evaluation` per parameter
    vector (log values of ``entries``) and counts its filter runs in ``.runs``. A
    ``parallel`` evaluator gets the forward-difference gradient's ``len(entries) + 1``
    vectors in one call (the same differences SciPy's L-BFGS-B takes by itself)."""
    from scipy.optimize import minimize

    start = np.log([_value(spec, e) for e in entries])
    first = evaluator([start], True)[0]
    bounds = [(s - SEARCH_DECADES * math.log(10), s + SEARCH_DECADES * math.log(10))
              for s in start]
    options = {"maxfun": max_evaluations, "eps": 1e-4, "ftol": 1e-6, "gtol": 0.1}
    if getattr(evaluator, "parallel", False):
        opt = minimize(lambda t: _cost_and_gradient(evaluator, t, bounds, options["eps"]),
                       start, method="L-BFGS-B", jac=True, bounds=bounds, options=options)
    else:
        opt = minimize(lambda t: _cost(evaluator([t], False)[0]), start, method="L-BFGS-B",
                       bounds=bounds, options=options)
    theta = opt.x
    h = math.log(FLAT_FACTOR)
    moves = []
    for j in range(len(entries)):
        for sign in (-1.0, 1.0):
            t = theta.copy()
            t[j] = t[j] + sign * h
            moves.append(t)
    walks = [j for j, e in enumerate(entries) if _is_parameter(spec, e)]
    for j in walks:   # each parameter's random walk at exactly 0 (module docstring)
        t = theta.copy()
        t[j] = -math.inf
        moves.append(t)
    costs = [_cost(e) for e in evaluator([theta, *moves], False)]
    best = -costs[0]
    constant = {}
    for j, c in zip(walks, costs[1 + 2 * len(entries):]):
        if best - (-c) < BOUNDARY_LOG_LIKELIHOOD:   # 0 where Q = 0 itself is better
            constant[str(entries[j])] = max(best - (-c), 0.0)
    flat = []
    for j, e in enumerate(entries):
        if str(e) in constant:
            continue
        moved = [best - (-c) for c in costs[1 + 2 * j:3 + 2 * j]]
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
    written = [0.0 if str(e) in constant else _round(v) for e, v in zip(entries, values)]
    new = spec
    q = {e.name: {"Q": v} for e, v in zip(entries, written)
         if e.kind == "Q" and not _is_parameter(spec, e)}
    p = {e.name: {"Q": v} for e, v in zip(entries, written) if _is_parameter(spec, e)}
    r = {e.name: {"R": v} for e, v in zip(entries, written) if e.kind == "R"}
    if q:
        new = new.with_states(**q)
    if p:
        new = new.with_estimated(**p)
    if r:
        new = new.with_outputs(**r)
    with np.errstate(divide="ignore"):   # log 0 = -inf: a constant parameter
        final_theta = np.log([_value(new, e) for e in entries])
    last = evaluator([final_theta], True)[0]
    from scipy.stats import chi2

    n, dof = last.nis_count, last.nis_dof
    bounds95 = ((float(chi2.ppf(0.025, dof) / n), float(chi2.ppf(0.975, dof) / n))
                if n and dof else (math.nan, math.nan))
    return TuneResult(
        spec=new, entries=entries,
        before={str(e): _value(spec, e) for e in entries},
        after={str(e): _value(new, e) for e in entries},
        log_likelihood_before=first.log_likelihood, log_likelihood_after=last.log_likelihood,
        mean_nis_before=_mean_nis(first), mean_nis_after=_mean_nis(last), nis_bounds=bounds95,
        evaluations=evaluator.runs, message=str(opt.message),
        optimum={str(e): float(v) for e, v in zip(entries, values)}, objective=best,
        constant=constant, settle_time=getattr(evaluator, "settle_time", None),
        nis_dof=int(round(dof / n)) if n else 0)


def _cost_and_gradient(evaluator, theta: np.ndarray, bounds, eps: float):
    """The cost and its forward-difference gradient (step ``eps``, backward where the
    forward step would leave ``bounds``), all ``len(theta) + 1`` runs in one batch."""
    points, steps = [theta], []
    for j in range(theta.size):
        t = theta.copy()
        step = eps if theta[j] + eps <= bounds[j][1] else -eps
        t[j] = theta[j] + step
        points.append(t)
        steps.append(t[j] - theta[j])
    costs = [_cost(e) for e in evaluator(points, False)]
    grad = np.array([(c - costs[0]) / s for c, s in zip(costs[1:], steps)])
    return costs[0], grad


def _round(x: float) -> float:
    """Four significant digits: what a spec file should say."""
    return float(f"{x:.4g}")


def _mean_nis(evaluation: Evaluation) -> float:
    n = evaluation.nis_count
    return evaluation.nis_sum / n if n else math.nan
