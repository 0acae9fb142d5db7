"""Innovation gating: skip a measurement that the filter finds implausible.

For the measured elements with innovation ``nu = y - y_hat`` and innovation
covariance ``S = L L^T``, a consistent filter gives

    element i:   nu_i^2 / S_ii         ~ chi2(1)
    jointly:     nu^T S^-1 nu = NIS    ~ chi2(m)

(Bar-Shalom, Li & Kirubarajan, Estimation with Applications to Tracking and
Navigation, 2001, sec. 5.4 and 7.3: validation gate). An element (or, jointly, every
gated element of the sample) whose statistic exceeds the chi-square quantile
``chi2.isf(p, dof)`` is rejected: with a correct model a true measurement is
rejected with probability ``p``. The default ``p = 1e-9`` (a 6.1 sd gate for one
element) rejects only gross outliers (a sensor spike, a stuck value, a unit mix-up)
and leaves every plausible sample alone.

A gate must not lock a filter out: once the estimate has drifted, every measurement looks
like an outlier and the filter, updated by none, drifts on. So an output whose measurement
was rejected ``limit`` samples in a row (default :data:`DEFAULT_GATE_LIMIT`, 50: a burst of
bad samples shorter than that, a stuck sensor for a moment, stays gated whole; a lost track
lasts for ever) is taken ungated from the next sample on, until its innovation lies inside
the gate again; the filter warns when that starts (:meth:`InnovationGate.follow`). Single
outliers are rejected as before. Choose ``limit`` above the longest sensor fault to ride
out, in samples.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np

DEFAULT_GATE = 1e-9
"""Default false-rejection probability of the innovation gate."""

DEFAULT_GATE_LIMIT = 50
"""Consecutive rejections of one output after which the gate stops rejecting it (see
:meth:`InnovationGate.follow`)."""

GateMode = Literal["element", "joint"]
GateLike = float | bool | None | Sequence[float | bool | None] | Mapping[str, float | bool | None]
"""A gate probability for every output, one per output (list or ``{name: p}``), where
``False`` / ``None`` turns the gate off for that output."""

_KNOWN_THRESHOLDS = {(1, DEFAULT_GATE): 37.324893051362324}
"""``chi2.isf(p, dof)`` (SciPy's ``chdtri``) for the default gate's element test, so that a
run with the default gate does not import SciPy for it (0.1-0.3 s at start-up);
``tests/test_filters_online_step.py`` checks it against SciPy."""


def _probability(value, argument: str) -> float:
    """``value`` as a probability in (0, 1); NaN for "no gate"."""
    if value is None or value is False:
        return math.nan
    if value is True:
        return DEFAULT_GATE
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{argument} must be a probability in (0, 1) or false, got {value!r}")
    p = float(value)
    if not 0.0 < p < 1.0:
        raise ValueError(f"{argument} must be a probability in (0, 1) (the chance of "
                         f"rejecting a correct measurement; e.g. 1e-9) or false, got {value!r}")
    return p


class InnovationGate:
    """Per-output chi-square gates on the innovation (see the module docstring).

    ``gate`` is one probability for all outputs, a list of one per output, or a
    mapping ``{output: p}`` (outputs left out take :data:`DEFAULT_GATE`); ``False`` or
    ``None`` switch the gate off. ``mode`` ``"element"`` tests each measured element on
    its own; ``"joint"`` tests the NIS of the gated elements together, at the smallest
    of their probabilities, and rejects all of them when it fails.
    """

    def __init__(self, gate: GateLike, output_names: Sequence[str], mode: GateMode = "element",
                 limit: int = DEFAULT_GATE_LIMIT):
        names = tuple(output_names)
        if isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1:
            raise ValueError(f"gate_limit must be a whole number >= 1 (consecutive rejections "
                             f"of an output after which it is taken ungated), got {limit!r}")
        self.limit = int(limit)
        if mode not in ("element", "joint"):
            raise ValueError(f"gate_mode must be 'element' or 'joint', got {mode!r}")
        self.mode = mode
        if isinstance(gate, Mapping):
            unknown = [k for k in gate if k not in names]
            if unknown:
                raise ValueError(f"gate: unknown output(s) {unknown}; outputs are "
                                 f"{', '.join(names)}")
            probs = [_probability(gate.get(n, DEFAULT_GATE), f"gate[{n!r}]") for n in names]
        elif isinstance(gate, (list, tuple, np.ndarray)):
            if len(gate) != len(names):
                raise ValueError(f"gate must have {len(names)} entries, one per output "
                                 f"({', '.join(names)}), got {len(gate)}")
            probs = [_probability(g, f"gate[{n!r}]") for g, n in zip(gate, names)]
        else:
            probs = [_probability(gate, "gate")] * len(names)
        self.probabilities = np.array(probs, dtype=float)
        self.probabilities.flags.writeable = False
        self.active = bool(np.any(np.isfinite(self.probabilities)))
        self._thresholds: dict[tuple[int, float], float] = dict(_KNOWN_THRESHOLDS)
        # per-output chi2(1) limits (inf = no gate), so the element test is three array ops
        self._element_limits = np.array(
            [self.threshold(1, p) if np.isfinite(p) else np.inf for p in probs])

    def threshold(self, dof: int, p: float) -> float:
        """``chi2.isf(p, dof)``, cached."""
        key = (dof, p)
        if key not in self._thresholds:
            from scipy.special import chdtri

            self._thresholds[key] = float(chdtri(dof, p))
        return self._thresholds[key]

    def table(self) -> tuple[np.ndarray | None, bool]:
        """The gate as the compiled core and the exported estimator take it: ``(table,
        joint)``, ``table`` ``None`` where no output is gated.

        Element mode: the per-output chi2(1) limits. Joint mode: the probabilities
        ``p`` (NaN: no gate), then ``T[d - 1, j] = chi2.isf(p_j, d)`` for ``d = 1 .. ny``.
        """
        if not self.active:
            return None, False
        if self.mode == "element":
            return np.asarray(self._element_limits, dtype=float), False
        p = self.probabilities
        ny = p.shape[0]
        T = np.array([[self.threshold(d, float(pj)) if np.isfinite(pj) else np.nan
                       for pj in p] for d in range(1, ny + 1)])
        return np.concatenate([p, T.reshape(-1)]), True

    def follow(self, rejected: np.ndarray, measured: np.ndarray, run: np.ndarray,
               off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The recovery rule on one sample: ``(gated, lost)``, both boolean ``(ny,)``.

        ``rejected``: what :meth:`reject` says; ``run`` (int) and ``off`` (uint8) ``(ny,)``,
        updated in place, count each output's consecutive rejections and mark the outputs
        taken ungated. A measured output whose innovation passes is gated again (``run``
        0, ``off`` 0); one that is ``off`` is taken (not gated); any other rejected one is
        gated, and ``lost`` marks those whose run reached :attr:`limit` (``off`` from the
        next sample on). The compiled core applies the same rule (``fe_gate_follow``).
        """
        passed = measured & ~rejected
        run[passed] = 0
        off[passed] = 0
        gated = rejected & (off == 0)
        run[gated] += 1
        lost = gated & (run >= self.limit)
        off[lost] = 1
        run[lost] = 0
        return gated, lost

    def reject(self, nu: np.ndarray, innovation_chol: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Boolean ``(ny,)``: the measured elements (``mask``) to skip.

        ``nu`` and ``innovation_chol`` are over the measured elements only.
        """
        out = np.zeros(mask.shape[0], dtype=bool)
        if not self.active:
            return out
        if self.mode == "element":
            with np.errstate(over="ignore", invalid="ignore"):
                s_ii = np.einsum("ij,ij->i", innovation_chol, innovation_chol)
                if nu.shape[0] == mask.shape[0]:   # every element measured
                    return ~(nu * nu <= self._element_limits * s_ii)
                idx = np.flatnonzero(mask)
                out[idx] = ~(nu * nu <= self._element_limits[idx] * s_ii)
            return out
        idx = np.flatnonzero(mask)
        p = self.probabilities[idx]
        gated = np.isfinite(p)
        if not gated.any():
            return out
        with np.errstate(over="ignore", invalid="ignore"):
            sub = np.flatnonzero(gated)
            L = innovation_chol
            S_sub = (L @ L.T)[np.ix_(sub, sub)]
            try:
                w = np.linalg.solve(np.linalg.cholesky(S_sub), nu[sub])
                stat = float(w @ w)
            except np.linalg.LinAlgError:
                stat = math.inf
        if not stat <= self.threshold(sub.size, float(np.min(p[sub]))):
            out[idx[sub]] = True
        return out
