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
    optimum: dict[str, float] = field(default_factory=dict)
    """the optimizer's values, before rounding to four digits"""
    objective: float = math.nan
    """the (summed) log-likelihood, gate off, at ``optimum``"""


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
            estimated = (f" ({name!r} is an estimated parameter: tune does not tune its Q; "
                         f"edit Q in [parameters.{name}])"
                         if kind == "Q" and name in spec.estimated_names else "")
            raise ValueError(f"--tune: {item!r}: {name!r} is not a {what} of the spec; valid "
                             f"{what}s: {', '.join(names)}{estimated}")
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


@dataclass(frozen=True)
class Prepared:
    """One dataset's arrays as the filter reads them (every ``sample_factor``-th row)."""

    time: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    Rk: np.ndarray | None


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


def prepare(est, data: Mapping[str, Any], source: str) -> Prepared:
    """``data``'s columns for ``est``'s filter; a time gap is refused (naming the rows)."""
    time, U, Y, Rk = est._arrays(data, source)
    rows = np.arange(0, time.shape[0], est.spec.sample_factor)
    est._segments(time[rows], source, allow_gaps=False)
    return Prepared(time[rows], U[rows], Y[rows], None if Rk is None else Rk[rows])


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
    ok = np.isfinite(run.nis)
    return Evaluation(float(run.log_likelihood), float(np.sum(run.nis[ok])), int(ok.sum()),
                      int(np.sum(run.nis_dof[ok])))


class SerialEvaluator:
    """The summed :class:`Evaluation` over datasets, one filter run after another in this
    process (``datasets``: ``(columns, source)`` pairs)."""

    parallel = False

    def __init__(self, est, datasets: Sequence[tuple[Mapping[str, Any], str]],
                 entries: Sequence[TuneEntry]):
        self.est, self.entries = est, tuple(entries)
        self.prepared = [prepare(est, data, source) for data, source in datasets]
        self.runs = 0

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
        if not _value(spec, e) > 0:
            raise SpecError(f"{spec.source or 'spec'}: {e.kind} of {e.name!r} is "
                            f"{_value(spec, e)!r}; tuning starts from a positive value (it "
                            f"searches in log space): give a rough guess, e.g. 1e-6")
    return entries


def tune(spec: FilterSpec | str, data: Mapping[str, Any], tune: str | Sequence[str] | None = None,
         *, source: str = "data", max_evaluations: int = 400, estimator=None) -> TuneResult:
    """Maximum-likelihood ``Q`` / ``R`` entries for ``spec`` on ``data`` (module docstring).

    ``spec``: a :class:`~fmukf.spec.FilterSpec` or a spec file; ``data``: columns by
    name, as :meth:`fmukf.Estimator.run` reads them; ``tune``: the entries (see
    :func:`parse_tune`; default every ``Q`` and ``R``). Returns a :class:`TuneResult`
    whose ``spec`` holds the tuned values (``result.spec.save(path)`` keeps the
    original file's comments and layout). Each entry must start positive.
    """
    from fmukf.estimator import Estimator

    if not isinstance(spec, FilterSpec):
        spec = FilterSpec.load(spec)
    entries = checked_entries(spec, tune)
    est = estimator if estimator is not None else Estimator(spec)
    return search(spec, entries, SerialEvaluator(est, [(data, source)], entries), source,
                  max_evaluations)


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
    costs = [_cost(e) for e in evaluator([theta, *moves], False)]
    best = -costs[0]
    flat = []
    for j, e in enumerate(entries):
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
    new = spec
    q = {e.name: {"Q": float(_round(v))} for e, v in zip(entries, values) if e.kind == "Q"}
    r = {e.name: {"R": float(_round(v))} for e, v in zip(entries, values) if e.kind == "R"}
    if q:
        new = new.with_states(**q)
    if r:
        new = new.with_outputs(**r)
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
        optimum={str(e): float(v) for e, v in zip(entries, values)}, objective=best)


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
