"""Noise tuning by maximum likelihood: diagonal ``Q`` / ``R`` entries from logged data.

The filter's innovations give the data's log-likelihood in prediction-error form
(Schweppe 1965; Särkkä, Bayesian Filtering and Smoothing, 2013, sec. 12.2.1)::

    log p(y_1..K | theta) = sum_k -0.5 (nu_k^T S_k^-1 nu_k + log det(2 pi S_k))

with ``nu_k``, ``S_k`` the innovations and their covariances of a filter run with
noise ``theta``. :func:`tune` maximizes it over the chosen diagonal entries of ``Q``
(per state, and an estimated parameter's random walk) and ``R`` (per measured output)
by Fisher scoring (:mod:`fmukf.tuning.scoring`), each entry positive or, for a ``Q``,
exactly 0. The innovation gate is off while tuning (a gate would make the likelihood
jump as measurements enter and leave it); the mean NIS reported before and after
comes from the spec's own filter, gate included.

An estimated parameter's random-walk variance (``Q:m_load``, the ``Q`` of its
``[parameters."m_load"]`` table, physical units per filter period) is tuned like a
state's, converted to the filter's coordinate as the spec's ``Q`` is
(``Q / g'(zeta0)^2``, :mod:`fmukf.models.parameters`); ``Q`` alone means the states
only.

The modules: :mod:`~fmukf.tuning.entries` (what is tuned, how messages spell the
caller's argument), :mod:`~fmukf.tuning.evaluation` (filter runs, score and Fisher
information) and :mod:`~fmukf.tuning.scoring` (the search and its conclusions).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from fmukf.errors import DataError
from fmukf.spec import FilterSpec
from fmukf.tuning.entries import Spelling, TuneEntry, checked_entries, is_parameter, \
    parse_tune, value
from fmukf.tuning.evaluation import Evaluation, Prepared, SerialEvaluator, derivatives, \
    evaluate, prepare
from fmukf.tuning.scoring import BOUNDARY_LOG_LIKELIHOOD, FLAT_FACTOR, FLAT_LOG_LIKELIHOOD, \
    SEARCH_DECADES, STEP_FACTOR, TOLERANCE, TuneResult, search

__all__ = ["tune", "TuneResult", "TuneEntry", "Spelling", "parse_tune", "checked_entries",
           "is_parameter", "value", "Evaluation", "Prepared", "SerialEvaluator", "evaluate",
           "derivatives", "prepare", "search", "TOLERANCE", "FLAT_LOG_LIKELIHOOD",
           "FLAT_FACTOR", "STEP_FACTOR", "SEARCH_DECADES", "BOUNDARY_LOG_LIKELIHOOD"]


def tune(spec, data: Mapping[str, Any], tune: str | Sequence[str] | None = None,
         *, source: str = "data", max_evaluations: int = 400, estimator=None,
         spelling: Spelling | str = "tune", settle_time: float | None = None) -> TuneResult:
    """Maximum-likelihood ``Q`` / ``R`` entries for ``spec`` on ``data`` (module docstring).

    ``spec``: a :class:`~fmukf.spec.FilterSpec`, a spec file, or an
    :class:`~fmukf.Estimator` (which brings its own model: a
    :class:`~fmukf.models.PythonModel` or :class:`~fmukf.models.LinearModel`, see
    :meth:`fmukf.Estimator.for_model`); ``data``: columns by name, as
    :meth:`fmukf.Estimator.run` reads them; ``tune``: the entries (see
    :func:`~fmukf.tuning.entries.parse_tune`; default every ``Q`` and every measured
    ``R``; an output with no finite value in ``data`` is left out, or refused where
    named). Returns a :class:`TuneResult` whose ``spec`` holds the tuned values
    (``result.spec.save(path)`` keeps the original file's comments and layout). Each
    entry must start positive. The mean NIS it reports is over the samples after
    ``settle_time`` (:mod:`fmukf.settling`, the rule of ``fmukf run``); the likelihood is
    over every sample. ``max_evaluations`` bounds the search's filter runs;
    ``spelling`` is how messages name the entries' argument (the command line passes
    ``"--tune"``). A search that does not raise the log-likelihood raises
    :class:`~fmukf.errors.DataError` saying why.
    """
    from fmukf.estimator import Estimator

    if isinstance(spec, Estimator):
        estimator, spec = spec, spec.spec
    elif not isinstance(spec, FilterSpec):
        spec = FilterSpec.load(spec)
    spelling = spelling if isinstance(spelling, Spelling) else Spelling(spelling)
    entries = checked_entries(spec, tune, spelling)
    est = estimator if estimator is not None else Estimator(spec)
    evaluator = SerialEvaluator(est, [(data, source)], entries, settle_time)
    entries = _measured_entries(entries, tune, est, evaluator, source, spelling)
    evaluator.entries = entries
    return search(spec, entries, evaluator, source, max_evaluations, spelling)


def _measured_entries(entries, text, est, evaluator: SerialEvaluator, source: str,
                      spelling: Spelling) -> tuple[TuneEntry, ...]:
    """``entries`` without the ``R`` of outputs that ``data`` never measure (refused where
    the caller named them)."""
    from fmukf.tuning.entries import entry_items

    seen = evaluator.measured()
    blank = {n for n, m in zip(est.output_names, seen) if not m}
    named = {item.replace(" ", "") for item in entry_items(text)}
    kept = []
    for e in entries:
        if e.kind == "R" and e.name in blank:
            if str(e) in named:
                column = est.spec.output(e.name).column
                raise DataError(f"{source}: {spelling.item(str(e))}: column {column!r} "
                                f"(output {e.name!r}) holds no finite value, so the data "
                                f"cannot tell its R; leave it out of {spelling.container}")
            continue
        kept.append(e)
    if not kept:
        raise DataError(f"{source}: nothing to tune: the outputs named hold no finite "
                        f"measurement ({', '.join(sorted(blank))})")
    return tuple(kept)
