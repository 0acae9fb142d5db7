"""The maximum-likelihood search over diagonal noise entries, and what it concludes.

**Scoring.** Each iteration takes the score ``g`` and the Fisher information ``F`` of the
log-likelihood in the logs of the positive entries (:func:`fmukf.tuning.derivatives`,
one filter run per entry) and the damped scoring step ``d = (F + lambda diag F)^-1 g``
(Levenberg-Marquardt: ``lambda`` grows tenfold while a step fails to raise the
likelihood, and shrinks tenfold after one that does). ``F`` carries the likelihood's own
scale, so a step is as long as the data say, whatever the number of samples or the
entries' units: the search is scale-free from any start. (A quasi-Newton search
whose first step is the raw gradient, on a log-likelihood of thousands, leaps to its
bounds, where the filter fails, and stops there having changed nothing.) ``d`` is the
scoring step in the variances themselves, relative to each: the entry becomes
``v (1 + d)`` (exact in one step for a variance that alone sets the innovations'
spread), the factor clipped to ``[1/100, 100]``. Where an accepted step's parabola
(through the two log-likelihoods and the slope) peaks further along the same line in
the variances, the search goes there too (up to ``EXTRAPOLATION`` steps).

**Zero.** Variances live on ``[0, inf)``, and a ``Q`` of 0 (no process noise on that
state, a constant parameter) is often the maximum: a ``Q`` whose step reaches
``1/100`` of it or below is tried at exactly 0. An entry at 0 stays in the search:
its score there comes from a run with it at ``ZERO_PROBE`` times its last positive
value, in its own units; while that score is not positive the bound holds it (the
projected step of a bound-constrained Newton method), once positive the scoring step
gives it that variance again. The search ends when the undamped step's expected gain
``0.5 g^T F^-1 g`` (the Newton decrement, over the entries the bound does not hold),
or an accepted step's gain, is below :data:`TOLERANCE` in log-likelihood.

**Conclusions.** At the optimum each entry is moved to probe the likelihood: an ``R``
to a hundredth of its optimum, a ``Q`` to 0, and either to a hundredfold of the larger
of its optimum and its start. Where neither probe moves the log-likelihood by
``FLAT_LOG_LIKELIHOOD`` (half the 95 % chi-square(1) quantile, the likelihood-ratio
test's threshold for one parameter) the data cannot tell the entry's value: that
raises :class:`~fmukf.errors.DataError` naming it. A positive ``Q`` that beats 0 by
less than ``BOUNDARY_LOG_LIKELIHOOD`` (the likelihood-ratio test of a variance on its
boundary, whose statistic is ``0.5 chi2(0) + 0.5 chi2(1)`` under it: Self & Liang,
JASA 82, 1987; 95 % threshold ``chi2(1)``'s 90 % quantile, halved) is written as 0,
one entry after another from the least loss, each tested against the point with the
earlier ones at 0, and the search then runs again over the others with those held at 0.
A search whose written values do not raise the log-likelihood by
:data:`TOLERANCE` over the start raises :class:`~fmukf.errors.DataError` saying why
(the start is already the maximum; no step raised it; the run budget ran out):
it never reports a success with nothing changed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fmukf.errors import DataError
from fmukf.spec import FilterSpec
from fmukf.tuning.entries import Spelling, TuneEntry, is_parameter, value

__all__ = ["TuneResult", "search", "TOLERANCE", "FLAT_LOG_LIKELIHOOD", "FLAT_FACTOR",
           "STEP_FACTOR", "SEARCH_DECADES", "BOUNDARY_LOG_LIKELIHOOD"]

TOLERANCE = 1e-3
"""log-likelihood gain below which the search ends (and a search counts as no improvement)"""
FLAT_LOG_LIKELIHOOD = 0.5 * 3.841458820694124
"""log-likelihood change below which the probes of an entry count as none"""
FLAT_FACTOR = 100.0
"""how far (a factor) an entry is moved to probe whether the data see it"""
STEP_FACTOR = 100.0
"""the most one scoring step changes an entry, a factor either way"""
SEARCH_DECADES = 8.0
"""the search keeps each entry within this many decades of its start value, either way
(a ``Q`` may also reach 0)"""
BOUNDARY_LOG_LIKELIHOOD = 0.5 * 2.705543454095404
"""log-likelihood gain over ``Q = 0`` below which an entry's noise is not seen: half the
90 % quantile of chi2(1), the 95 % threshold of the boundary test (module)"""
DAMPING = (1e-3, 1e-6, 1e8)
"""the Levenberg-Marquardt damping: start, least, most (beyond it no step is left)"""
EXTRAPOLATION = 4.0
"""the longest extrapolated step, in accepted steps (module docstring)"""
ZERO_PROBE = 1e-3
"""the forward-difference step of an entry at 0, relative to its last positive value"""


@dataclass(frozen=True, eq=False)
class TuneResult:
    """What :func:`fmukf.tune` found: the ``spec`` with the tuned values written in, the
    entries with their ``before`` / ``after`` values, the log-likelihood the search
    maximizes (gate off) at the start and at the written values, the mean NIS of the
    spec's own filter (gate included) before and after (``nis_bounds``: the two-sided
    95 % bounds of that mean), the number of filter runs the search took, and how it
    ended (``message``; ``converged`` False where the run budget ran out first)."""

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
    """the search's values, before rounding to four digits (0: an entry at 0)"""
    objective: float = math.nan
    """the (summed) log-likelihood, gate off, at ``optimum``"""
    constant: dict[str, float] = field(default_factory=dict)
    """``Q`` entries written as 0 (no process noise, or no drift of a parameter, seen),
    each with the log-likelihood gain of the best positive value over 0 (below
    ``BOUNDARY_LOG_LIKELIHOOD``; 0 where 0 itself did better)"""
    converged: bool = True
    settle_time: float | None = None
    """the mean NIS is over the samples after it (:mod:`fmukf.settling`); None: each
    dataset's default"""
    nis_dof: int = 0
    """degrees of freedom per sample of the mean NIS after tuning (their mean, rounded)"""
    iterations: int = 0
    at_bound: dict[str, str] = field(default_factory=dict)
    """entries whose optimum lies on a bound of the search (``SEARCH_DECADES`` from the
    start), each with ``"lower"`` or ``"upper"``: the likelihood does not fall beyond it"""


@dataclass
class _Path:
    """Where the scoring iterations got to."""

    theta: np.ndarray
    log_likelihood: float
    start_log_likelihood: float
    reason: str
    iterations: int
    last_failure: str = ""


def _finite(e) -> bool:
    return math.isfinite(e.log_likelihood)


def _used(evaluator) -> int:
    """The filter runs taken so far per dataset (what ``max_evaluations`` bounds)."""
    return evaluator.runs // max(getattr(evaluator, "datasets", 1), 1)


def _scoring(evaluator, start: np.ndarray, zero_ok: np.ndarray, budget: int,
             source: str, theta: np.ndarray | None = None) -> _Path:
    """The damped, projected scoring iterations from ``theta`` (default ``start``, which
    sets the search's bounds; module docstring). Entries at 0 in a given ``theta`` stay
    there."""
    from fmukf.tuning.evaluation import DIFFERENCE_STEP as h

    n = start.size
    lo = start - SEARCH_DECADES * math.log(10.0)
    hi = start + SEARCH_DECADES * math.log(10.0)
    held = set() if theta is None else {j for j in range(n) if not math.isfinite(theta[j])}
    theta = start.copy() if theta is None else theta.copy()
    ll, ll0 = math.nan, math.nan
    damping, iterations, failure = DAMPING[0], 0, ""
    scale = np.exp(start)   # per entry its last positive value: the scale of a probe from 0
    while True:
        free = [j for j in range(n) if math.isfinite(theta[j])]
        moves = [(j, theta[j] + h, h) for j in free] + \
                [(j, math.log(ZERO_PROBE * scale[j]), ZERO_PROBE * scale[j])
                 for j in range(n) if not math.isfinite(theta[j]) and j not in held]
        if iterations and _used(evaluator) + len(moves) + 2 > budget:
            return _Path(theta, ll, ll0, "budget", iterations, failure)
        d = evaluator.derivatives(theta, moves)
        if not _finite(d):
            if iterations == 0:
                raise DataError(f"{source}: the filter fails at the start values with the "
                                f"innovation gate off (as the search runs it): {d.failure}")
            return _Path(theta, ll, ll0, "failed", iterations, d.failure)
        ll = d.log_likelihood
        if iterations == 0:
            ll0 = ll
        # an entry at 0 whose score there is not positive stays at 0: the bound is active
        keep = [k for k in range(len(moves)) if k < len(free) or d.score[k] > 0]
        g, F = d.score[keep], d.fisher[np.ix_(keep, keep)]
        diag = np.diag(F)
        floor = max(float(diag.max(initial=0.0)), 1e-300) * 1e-12
        D = np.maximum(diag, floor)
        newton = np.linalg.lstsq(F + floor * np.eye(len(keep)), g, rcond=None)[0] \
            if keep else g
        if not keep or 0.5 * float(g @ newton) < TOLERANCE:
            return _Path(theta, ll, ll0, "converged", iterations, failure)
        accepted = None
        while damping <= DAMPING[2]:
            if _used(evaluator) + 1 > budget:
                return _Path(theta, ll, ll0, "budget", iterations, failure)
            step = np.linalg.solve(F + damping * np.diag(D), g)
            trial = _moved(theta, [moves[k][0] for k in keep], step,
                           [k < len(free) for k in keep], zero_ok, lo, hi, scale)
            e = evaluator([trial], False)[0]
            if _finite(e) and e.log_likelihood > ll:
                accepted = e
                damping = max(damping / 10.0, DAMPING[1])
                break
            failure = e.failure or failure
            damping *= 10.0
        if accepted is None:
            return _Path(theta, ll, ll0, "stalled", iterations, failure)
        further = _extrapolated(theta, trial, g, [moves[k][0] for k in keep], ll,
                                accepted.log_likelihood, lo, hi)
        if further is not None and _used(evaluator) + 1 <= budget:
            e = evaluator([further], False)[0]
            if _finite(e) and e.log_likelihood > accepted.log_likelihood:
                trial, accepted = further, e
        for j in free:
            if not math.isfinite(trial[j]):
                scale[j] = math.exp(theta[j])
        gain = accepted.log_likelihood - ll
        theta, ll, iterations = trial, accepted.log_likelihood, iterations + 1
        if gain < TOLERANCE:
            return _Path(theta, ll, ll0, "converged", iterations, failure)


def _extrapolated(theta: np.ndarray, trial: np.ndarray, g: np.ndarray, which: list[int],
                  ll: float, ll_trial: float, lo: np.ndarray,
                  hi: np.ndarray) -> np.ndarray | None:
    """A longer step along an accepted one ``theta -> trial``, on the line through both
    in the variances (``v (1 + a (r - 1))``, ``r`` the trial's factors): to the peak of
    the parabola through the log-likelihood at ``theta`` (``ll``), its slope there (the
    score ``g`` of the entries ``which``, in their logs) and the trial's ``ll_trial``,
    where that lies beyond ``a = 1.5`` (at most ``EXTRAPOLATION``); None where it does
    not, or where an entry went to or left 0."""
    if not np.array_equal(np.isfinite(theta), np.isfinite(trial)):
        return None
    at = np.isfinite(theta)
    r = np.where(at, np.exp(np.where(at, trial - np.where(at, theta, 0.0), 0.0)), 1.0)
    slope = float(sum(g[k] * (r[j] - 1.0) for k, j in enumerate(which)))
    gain = ll_trial - ll
    if not (slope > 0 and gain > 0):
        return None
    curvature = 2.0 * (slope - gain)   # LL(a) = ll + a slope - a^2 curvature / 2
    alpha = EXTRAPOLATION if curvature <= slope / EXTRAPOLATION else slope / curvature
    if alpha < 1.5:
        return None
    factor = np.maximum(1.0 + alpha * (r - 1.0), 1.0 / STEP_FACTOR)
    return np.where(at, np.clip(theta + np.log(factor), lo, hi), theta)


def _moved(theta: np.ndarray, which: list[int], step: np.ndarray, positive: list[bool],
           zero_ok: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           scale: np.ndarray) -> np.ndarray:
    """``theta`` after the scoring ``step`` on the entries ``which`` (module docstring):
    for a positive entry a log step taken as the factor ``1 + step``, for one at 0 a
    variance."""
    t = theta.copy()
    for s, j, pos in zip(step, which, positive):
        if not pos:   # from 0: the step is the variance itself
            if s > 0 and math.log(s) >= lo[j]:
                t[j] = min(math.log(s), math.log(STEP_FACTOR * scale[j]), hi[j])
            continue
        ratio = 1.0 + s
        moved = theta[j] + math.log(min(max(ratio, 1.0 / STEP_FACTOR), STEP_FACTOR))
        if zero_ok[j] and (ratio <= 1.0 / STEP_FACTOR or moved < lo[j]):
            t[j] = -math.inf
        else:
            t[j] = min(max(moved, lo[j]), hi[j])
    return t


def _ll(e) -> float:
    return e.log_likelihood if _finite(e) else -math.inf


def search(spec: FilterSpec, entries: tuple[TuneEntry, ...], evaluator, source: str,
           max_evaluations: int = 400, spelling: Spelling | str = "tune") -> TuneResult:
    """Maximize the summed log-likelihood ``evaluator`` gives (module docstring).

    ``evaluator(thetas, gate)`` returns one summed :class:`~fmukf.tuning.Evaluation` per
    parameter vector (log values of ``entries``; ``-inf``: 0),
    ``evaluator.derivatives(theta, moves)`` the summed run at ``theta`` with its score and
    Fisher information for the difference ``moves`` (:func:`fmukf.tuning.derivatives`),
    ``evaluator.runs`` counts the filter runs and ``evaluator.datasets`` the datasets.
    ``max_evaluations`` bounds the search's runs per dataset; ``spelling`` names the
    caller's argument in messages."""
    spelling = spelling if isinstance(spelling, Spelling) else Spelling(spelling)
    start = np.log([value(spec, e) for e in entries])
    first = evaluator([start], True)[0]   # the spec's own filter, gate included
    zero_ok = np.array([e.kind == "Q" for e in entries])
    path = _scoring(evaluator, start, zero_ok, max_evaluations, source)
    theta, best = path.theta, path.log_likelihood
    reach = SEARCH_DECADES * math.log(10.0) * (1 - 1e-9)
    at_bound = {str(e): ("lower" if theta[j] < start[j] else "upper")
                for j, e in enumerate(entries)
                if math.isfinite(theta[j]) and abs(theta[j] - start[j]) >= reach}
    probes, where = _probes(spec, entries, start, theta)
    lls = [_ll(e) for e in evaluator(probes, False)] if probes else []
    moved = {}
    for (j, kind), ll in zip(where, lls):
        moved.setdefault(j, {})[kind] = ll
    flat = []
    for j, e in enumerate(entries):
        change = max(abs(best - moved[j].get(k, best)) for k in ("down", "up"))
        if change < FLAT_LOG_LIKELIHOOD:
            flat.append((e, change))
    if flat:
        raise DataError(_flat_message(source, flat, spelling))
    zeros = int(np.sum(~np.isfinite(theta)))
    theta, best, constant = _zeroed(evaluator, entries, theta, best, moved)
    if np.sum(~np.isfinite(theta)) > zeros and np.isfinite(theta).any():
        # the others again, with the entries the boundary test set to 0 held there
        again = _scoring(evaluator, start, zero_ok, max_evaluations, source, theta)
        if again.log_likelihood > best:
            theta, best = again.theta, again.log_likelihood
            path.iterations += again.iterations
    values = np.exp(theta)
    written = [0.0 if not math.isfinite(t) else _round(v) for t, v in zip(theta, values)]
    new = _with_values(spec, entries, written)
    with np.errstate(divide="ignore"):   # log 0 = -inf: an entry at 0
        final_theta = np.log([value(new, e) for e in entries])
    after = evaluator([final_theta], False)[0]
    if not _finite(after) or after.log_likelihood - path.start_log_likelihood < TOLERANCE:
        raise DataError(_no_gain_message(source, path, after, entries, evaluator.runs,
                                         _budget(max_evaluations, evaluator), spelling))
    last = evaluator([final_theta], True)[0]
    n, dof = last.nis_count, last.nis_dof
    if n and dof:
        from fmukf.chi2 import ppf

        bounds95 = (float(ppf(0.025, dof) / n), float(ppf(0.975, dof) / n))
    else:
        bounds95 = (math.nan, math.nan)
    return TuneResult(
        spec=new, entries=entries,
        before={str(e): value(spec, e) for e in entries},
        after={str(e): value(new, e) for e in entries},
        log_likelihood_before=path.start_log_likelihood,
        log_likelihood_after=after.log_likelihood,
        mean_nis_before=_mean_nis(first), mean_nis_after=_mean_nis(last), nis_bounds=bounds95,
        evaluations=evaluator.runs, message=_end_message(path, _budget(max_evaluations, evaluator)),
        optimum={str(e): float(v) for e, v in zip(entries, values)}, objective=best,
        constant=constant, converged=path.reason == "converged", iterations=path.iterations,
        at_bound={k: v for k, v in at_bound.items() if k not in constant},
        settle_time=getattr(evaluator, "settle_time", None),
        nis_dof=int(round(dof / n)) if n else 0)


def _probes(spec: FilterSpec, entries, start: np.ndarray, theta: np.ndarray):
    """The probe vectors at the optimum ``theta`` (module docstring) and, per vector, its
    ``(entry index, "down" | "up")``."""
    probes, where = [], []
    h = math.log(FLAT_FACTOR)
    for j, e in enumerate(entries):
        at = theta[j]
        if e.kind == "R":
            moves = {"down": at - h, "up": max(at, start[j]) + h}
        else:
            moves = {"up": max(at, start[j]) + h}
            if math.isfinite(at):
                moves["down"] = -math.inf
        for kind, t_j in moves.items():
            t = theta.copy()
            t[j] = t_j
            probes.append(t)
            where.append((j, kind))
    return probes, where


def _zeroed(evaluator, entries, theta: np.ndarray, best: float, moved):
    """``theta`` with the positive ``Q`` entries that beat 0 by less than
    ``BOUNDARY_LOG_LIKELIHOOD`` set to 0, one after another from the least loss, each
    tested against the point with the earlier ones at 0; the log-likelihood there and
    the entries at 0 with their gains (module docstring)."""
    constant = {str(e): 0.0 for j, e in enumerate(entries)
                if e.kind == "Q" and not math.isfinite(theta[j])}
    candidates = sorted((best - moved[j]["down"], j) for j, e in enumerate(entries)
                        if e.kind == "Q" and math.isfinite(theta[j])
                        and best - moved[j]["down"] < BOUNDARY_LOG_LIKELIHOOD)
    for k, (loss, j) in enumerate(candidates):
        t = theta.copy()
        t[j] = -math.inf
        if k == 0:
            ll = moved[j]["down"]   # probed already, from the optimum itself
        else:
            ll = _ll(evaluator([t], False)[0])
        if best - ll < BOUNDARY_LOG_LIKELIHOOD:
            constant[str(entries[j])] = max(best - ll, 0.0)
            theta, best = t, ll
    return theta, best, constant


def _with_values(spec: FilterSpec, entries, written) -> FilterSpec:
    new = spec
    q = {e.name: {"Q": v} for e, v in zip(entries, written)
         if e.kind == "Q" and not is_parameter(spec, e)}
    p = {e.name: {"Q": v} for e, v in zip(entries, written) if is_parameter(spec, e)}
    r = {e.name: {"R": v} for e, v in zip(entries, written) if e.kind == "R"}
    if q:
        new = new.with_states(**q)
    if p:
        new = new.with_estimated(**p)
    if r:
        new = new.with_outputs(**r)
    return new


def _flat_message(source: str, flat, spelling: Spelling) -> str:
    one = len(flat) == 1
    names = ", ".join(f"{e} (log-likelihood moves by {d:.2g})" for e, d in flat)
    return (f"{source}: the likelihood is flat in {names} when "
            f"{'it changes' if one else 'they change'} {FLAT_FACTOR:g}-fold (a Q also to 0): "
            f"the data do not identify "
            f"{'this entry' if one else 'these entries'}; keep "
            f"{'its value' if one else 'their values'} fixed (leave {'it' if one else 'them'} "
            f"out of {spelling.container}) or use data that excite {'it' if one else 'them'}")


def _budget(max_evaluations: int, evaluator) -> str:
    """``400 filter runs``, with ``per dataset`` for several."""
    several = getattr(evaluator, "datasets", 1) > 1
    return f"{max_evaluations} filter runs{' per dataset' if several else ''}"


def _no_gain_message(source: str, path: _Path, after, entries, runs: int, budget: str,
                     spelling: Spelling) -> str:
    names = ", ".join(map(str, entries))
    at = (f"{path.start_log_likelihood:.6g} at the start, {after.log_likelihood:.6g} at the "
          f"best values found" if _finite(after) else
          f"{path.start_log_likelihood:.6g} at the start; the filter fails at the best "
          f"values found: {after.failure}")
    if path.reason == "converged":
        why = (f"the start values are already its maximum over {names} (another scoring "
               f"step would gain less than {TOLERANCE:g})")
    elif path.reason == "budget":
        why = (f"the budget of {budget} ran out first; raise "
               f"{spelling.budget_option}")
    else:
        why = ("no step from there raised it, however short (the last trial's filter run: "
               f"{path.last_failure})" if path.last_failure else
               "no step from there raised it, however short")
    return (f"{source}: tuning {names} did not raise the log-likelihood ({at}; {runs} filter "
            f"runs): {why}; the spec is left as it is")


def _end_message(path: _Path, budget: str) -> str:
    if path.reason == "converged":
        return (f"converged after {path.iterations} scoring step(s): another would gain less "
                f"than {TOLERANCE:g} in log-likelihood")
    if path.reason == "budget":
        return (f"stopped after {path.iterations} scoring step(s): the budget of {budget} "
                f"ran out before the search converged")
    return (f"stopped after {path.iterations} scoring step(s): no further step raised the "
            f"log-likelihood")


def _round(x: float) -> float:
    """Four significant digits: what a spec file should say."""
    return float(f"{x:.4g}")


def _mean_nis(evaluation) -> float:
    n = evaluation.nis_count
    return evaluation.nis_sum / n if n else math.nan
