"""The offline pass's result: the filter runner's result plus NEES where the truth is known."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from fmukf.columns import SD, estimate_columns
from fmukf.filters import FilterRun
from fmukf.settling import ConsistencyStat, consistency, settled

__all__ = ["EstimatorRun"]


@dataclass(frozen=True, eq=False)
class EstimatorRun:
    """The offline pass: the filter runner's result plus NEES where the truth is known.

    ``rows`` are the data rows the filter used (every ``sample_factor``-th).
    With the true states ``x_k`` known,

        NEES_k = (x_k - m_k)^T P_k^-1 (x_k - m_k)   ~ chi2(nx) for a consistent filter

    (Bar-Shalom, Li & Kirubarajan, Estimation with Applications to Tracking and
    Navigation, 2001, sec. 5.4).
    """

    result: FilterRun
    state_names: tuple[str, ...]
    output_names: tuple[str, ...]
    rows: np.ndarray
    truth: np.ndarray | None
    algorithm: str
    output_stds: np.ndarray | None = None
    """``(K, ny)`` standard deviations of the estimated outputs (first order, ``H P H^T``)."""
    truth_names: tuple[str, ...] = ()
    """The states whose truth the columns of :attr:`truth` hold, in their order: every
    plant state and the estimated parameters with a known truth (empty: the first
    ``truth.shape[1]`` states)."""
    parameter_names: tuple[str, ...] = ()
    """The estimated parameters among :attr:`state_names` (after the plant states)."""

    @property
    def path(self) -> str:
        """Which path ran the filter: ``"compiled core"`` or ``"python"`` (:class:`FilterRun`)."""
        return self.result.path

    @property
    def path_reason(self) -> str | None:
        """Why the Python path ran, or which steps the core handed back; ``None``: none."""
        return self.result.path_reason

    def path_line(self) -> str:
        """One line naming the path taken, and why where it is the Python path."""
        if self.path == "python":
            return f"path: Python (slower): {self.path_reason}"
        return "path: compiled core" + (f" ({self.path_reason})" if self.path_reason else "")

    @cached_property
    def known(self) -> tuple[str, ...]:
        """The states with a known truth (NEES over them, ``chi2(len(known))``)."""
        if self.truth is None:
            return ()
        return self.truth_names or self.state_names[:self.truth.shape[1]]

    @cached_property
    def nees(self) -> np.ndarray | None:
        """``NEES_k`` per sample (None without the truth) over the states with a known
        truth (:attr:`known`; the marginal of ``N(m_k, P_k)`` on them); computed once, on
        first use."""
        if self.truth is None:
            return None
        idx = [self.state_names.index(n) for n in self.known]
        means, covs = self.result.means[:, idx], self.result.covs[:, idx][:, :, idx]
        err = self.truth - means
        out = np.empty(err.shape[0])
        for k in range(err.shape[0]):
            L = np.linalg.cholesky(covs[k])
            w = np.linalg.solve(L, err[k])
            out[k] = w @ w
        return out

    def to_table(self) -> dict[str, np.ndarray]:
        """Columns ``time``, states, ``<state>:sd``, outputs, ``<output>:sd`` (with
        :attr:`output_stds`), ``<output>:innovation``, ``nis`` and, with the truth known,
        ``nees`` and ``nees_dof`` (the states it is over); names as
        :func:`fmukf.columns.estimate_columns` gives them (docs/outputs.md)."""
        table = dict(self.result.to_table(self.parameter_names))
        if self.output_stds is not None:
            _, columns = estimate_columns(self.state_names, self.output_names,
                                          self.parameter_names)
            ordered: dict[str, np.ndarray] = {}
            for key, values in table.items():
                ordered[key] = values
                if key in columns:
                    ordered[key + SD] = self.output_stds[:, columns.index(key)]
            table = ordered
        nees = self.nees
        if nees is not None:
            table["nees"] = nees
            table["nees_dof"] = np.full(nees.shape, float(len(self.known)))
        return table

    def consistency(self, settle_time: float | None = None
                    ) -> tuple[ConsistencyStat | None, ConsistencyStat | None]:
        """``(NIS, NEES)`` after settling (:func:`fmukf.settling.consistency`; NEES None
        without the truth), the figures every command prints."""
        times = self.result.times
        nis = consistency("NIS", self.result.nis, self.result.nis_dof, times, settle_time)
        nees = self.nees
        return nis, (None if nees is None else
                     consistency("NEES", nees, len(self.known), times, settle_time))

    def summary(self, settle_time: float | None = None) -> dict[str, Any]:
        """Figures of the run, after settling (:mod:`fmukf.settling`; ``settle_time`` in the
        result) where they are means: ``samples``, ``path`` and ``path_reason``, ``mean_nis``
        over ``nis_samples`` (``nis_dof`` per sample, 95 % bounds of the mean ``nis_low`` / ``nis_high``,
        ``nis_in_95`` the share of samples inside their own 95 % interval),
        ``log_likelihood`` (all samples), ``gated`` (measurements the innovation gate
        skipped; with ``gated_rows``, the first data rows), ``parameter:<p>`` and
        ``parameter_sd:<p>`` (each estimated parameter at the last sample) and, with the
        truth known, ``mean_nees`` (likewise with ``nees_dof`` = the states with a known
        truth, ``nees_samples``, ``nees_low`` / ``nees_high``, ``nees_in_95``),
        ``rmse:<state>`` and, for a smoothed run, ``rmse_smoothed:<state>``."""
        table = self.result.to_table(self.parameter_names)
        out: dict[str, Any] = {"algorithm": self.algorithm, "samples": int(len(table["time"])),
                               "path": self.path, "path_reason": self.path_reason}
        after, out["settle_time"] = settled(self.result.times, settle_time)
        nis, nees = self.consistency(out["settle_time"])
        out["mean_nis"] = nis.mean if nis else math.nan
        out["nis_dof"] = nis.dof if nis else 0
        out["nis_samples"] = nis.samples if nis else 0
        out["nis_low"], out["nis_high"] = nis.mean_bounds if nis else (math.nan, math.nan)
        if nis:
            out["nis_in_95"] = nis.inside_fraction
        out["log_likelihood"] = self.result.log_likelihood
        gated = self.result.gated
        out["gated"] = int(gated.sum())
        if out["gated"]:
            first = self.result.gated_rows[:5]
            names = ["/".join(self.output_names[j] for j in np.flatnonzero(gated[k]))
                     for k in first]
            out["gated_rows"] = ", ".join(f"{int(self.rows[k]) + 1} ({n})"
                                          for k, n in zip(first, names)) + (" ..." if self.result.gated_rows.size > 5 else "")
        for name in self.parameter_names:
            j = self.state_names.index(name)
            out[f"parameter:{name}"] = float(self.result.means[-1, j])
            out[f"parameter_sd:{name}"] = float(self.result.stds[-1, j])
        if nees is not None:
            out["mean_nees"] = nees.mean
            out["nees_dof"] = nees.dof
            out["nees_samples"] = nees.samples
            out["nees_low"], out["nees_high"] = nees.mean_bounds
            out["nees_in_95"] = nees.inside_fraction
            for i, name in enumerate(self.known):
                j = self.state_names.index(name)
                err = self.result.means[after, j] - self.truth[after, i]
                out[f"rmse:{name}"] = float(np.sqrt(np.mean(err ** 2)))
            smoothed = self.result.smoothed
            for i, name in enumerate(self.known if smoothed is not None else ()):
                j = self.state_names.index(name)
                err = smoothed.means[after, j] - self.truth[after, i]
                out[f"rmse_smoothed:{name}"] = float(np.sqrt(np.mean(err ** 2)))
        return out
