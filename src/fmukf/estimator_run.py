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

__all__ = ["EstimatorRun", "figures", "nees_of", "path_line"]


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
        return path_line(self.path, self.path_reason)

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
        return nees_of(self.truth, self.result.means[:, idx],
                       self.result.covs[:, idx][:, :, idx])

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
        times = self.result.times
        after, settle = settled(times, settle_time)
        gated = self.result.gated
        first = self.result.gated_rows[:5]
        gated_rows = ", ".join(f"{int(self.rows[k]) + 1} ({gated_names(self.output_names, gated[k])})"
                               for k in first) + (" ..." if self.result.gated_rows.size > 5 else "")
        parameters = {}
        for name in self.parameter_names:
            j = self.state_names.index(name)
            parameters[name] = (float(self.result.means[-1, j]), float(self.result.stds[-1, j]))
        rmse, rmse_smoothed = {}, {}
        if self.truth is not None:
            smoothed = self.result.smoothed
            for i, name in enumerate(self.known):
                j = self.state_names.index(name)
                err = self.result.means[after, j] - self.truth[after, i]
                rmse[name] = float(np.sqrt(np.mean(err ** 2)))
                if smoothed is not None:
                    err = smoothed.means[after, j] - self.truth[after, i]
                    rmse_smoothed[name] = float(np.sqrt(np.mean(err ** 2)))
        return figures(self.algorithm, self.path, self.path_reason, times, self.result.nis,
                       self.result.nis_dof, self.result.log_likelihood, int(gated.sum()),
                       gated_rows, parameters, self.nees, len(self.known), rmse, rmse_smoothed,
                       settle)


def path_line(path: str, reason: str | None) -> str:
    """One line naming the path a run took (:attr:`EstimatorRun.path`), and why where it is
    the Python path."""
    if path == "python":
        return f"path: Python (slower): {reason}"
    return "path: compiled core" + (f" ({reason})" if reason else "")


def nees_of(truth: np.ndarray, means: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """``NEES_k = (x_k - m_k)^T P_k^-1 (x_k - m_k)`` per sample, through the Cholesky
    factor ``P_k = L L^T`` (``w = L^-1 (x_k - m_k)``, ``NEES_k = w^T w``), for all samples
    at once."""
    err = truth - means
    L = np.linalg.cholesky(covs)
    w = np.linalg.solve(L, err[..., None])[..., 0]
    return (w[:, None, :] @ w[:, :, None])[:, 0, 0]   # per row as w @ w, bit for bit


def gated_names(output_names, gated_row) -> str:
    """The outputs the gate skipped at one sample, ``s/phi``."""
    return "/".join(output_names[j] for j in np.flatnonzero(gated_row))


def figures(algorithm: str, path: str, path_reason: str | None, times: np.ndarray,
            nis: np.ndarray, nis_dof: np.ndarray, log_likelihood: float, gated: int,
            gated_rows: str, parameters: dict[str, tuple[float, float]],
            nees: np.ndarray | None, nees_dof: int, rmse: dict[str, float],
            rmse_smoothed: dict[str, float], settle: float) -> dict[str, Any]:
    """The summary of a run (:meth:`EstimatorRun.summary`, whose keys it gives) from its
    per-sample NIS (and NEES), the gate's count and first rows, the estimated parameters
    ``(value, sd)`` at the last sample and the RMSE after settling (``settle`` s)."""
    out: dict[str, Any] = {"algorithm": algorithm, "samples": int(len(times)),
                           "path": path, "path_reason": path_reason, "settle_time": settle}
    nis_stat = consistency("NIS", nis, nis_dof, times, settle)
    nees_stat = None if nees is None else consistency("NEES", nees, nees_dof, times, settle)
    out["mean_nis"] = nis_stat.mean if nis_stat else math.nan
    out["nis_dof"] = nis_stat.dof if nis_stat else 0
    out["nis_samples"] = nis_stat.samples if nis_stat else 0
    out["nis_low"], out["nis_high"] = nis_stat.mean_bounds if nis_stat else (math.nan, math.nan)
    if nis_stat:
        out["nis_in_95"] = nis_stat.inside_fraction
    out["log_likelihood"] = log_likelihood
    out["gated"] = gated
    if gated:
        out["gated_rows"] = gated_rows
    for name, (value, sd) in parameters.items():
        out[f"parameter:{name}"] = value
        out[f"parameter_sd:{name}"] = sd
    if nees_stat is not None:
        out["mean_nees"] = nees_stat.mean
        out["nees_dof"] = nees_stat.dof
        out["nees_samples"] = nees_stat.samples
        out["nees_low"], out["nees_high"] = nees_stat.mean_bounds
        out["nees_in_95"] = nees_stat.inside_fraction
        for name, value in rmse.items():
            out[f"rmse:{name}"] = value
        for name, value in rmse_smoothed.items():
            out[f"rmse_smoothed:{name}"] = value
    return out
