"""The offline pass's result: the filter runner's result plus NEES where the truth is known."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from fmukf import chi2
from fmukf.filters import FilterRun
from fmukf.settling import settled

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
        ``nees``."""
        table = dict(self.result.to_table())
        if self.output_stds is not None:
            taken = {"time", "nis", *self.state_names}
            columns = [f"{n}:output" if n in taken else n for n in self.output_names]
            ordered: dict[str, np.ndarray] = {}
            for key, values in table.items():
                ordered[key] = values
                if key in columns:
                    ordered[f"{key}:sd"] = self.output_stds[:, columns.index(key)]
            table = ordered
        nees = self.nees
        if nees is not None:
            table["nees"] = nees
        return table

    def summary(self, settle_time: float | None = None) -> dict[str, Any]:
        """Figures of the run: ``samples``, ``path`` and ``path_reason``, ``mean_nis`` (``nis_dof`` = most outputs measured
        at once), ``nis_in_95`` (share of samples inside the two-sided 95 % chi-square
        interval of their measured count), ``log_likelihood``, ``gated`` (measurements the
        innovation gate skipped; with ``gated_rows``, the first data rows) and, with the
        truth known, ``mean_nees``, ``nees_in_95`` and ``rmse:<state>`` after settling
        (:mod:`fmukf.settling`; ``settle_time`` in the result), and ``rmse_smoothed:<state>``
        over the same samples for a smoothed run."""
        table = self.result.to_table()
        out: dict[str, Any] = {"algorithm": self.algorithm, "samples": int(len(table["time"])),
                               "path": self.path, "path_reason": self.path_reason}
        nis = np.asarray(table["nis"], dtype=float)
        ok = np.isfinite(nis)
        dof = int(np.max(self.result.nis_dof[ok])) if ok.any() else 0
        out["mean_nis"] = float(np.mean(nis[ok])) if ok.any() else math.nan
        out["nis_dof"] = dof
        if ok.any() and dof:
            dofs = self.result.nis_dof[ok]
            lo, hi = chi2.ppf(0.025, dofs), chi2.ppf(0.975, dofs)
            out["nis_in_95"] = float(np.mean((nis[ok] >= lo) & (nis[ok] <= hi)))
        out["log_likelihood"] = self.result.log_likelihood
        gated = self.result.gated
        out["gated"] = int(gated.sum())
        if out["gated"]:
            first = self.result.gated_rows[:5]
            names = ["/".join(self.output_names[j] for j in np.flatnonzero(gated[k]))
                     for k in first]
            out["gated_rows"] = ", ".join(f"{int(self.rows[k]) + 1} ({n})"
                                          for k, n in zip(first, names)) + (" ..." if self.result.gated_rows.size > 5 else "")
        nees = self.nees
        if nees is not None:
            known = self.known
            lo, hi = chi2.ppf([0.025, 0.975], len(known))
            out["mean_nees"] = float(np.mean(nees))
            out["nees_in_95"] = float(np.mean((nees >= lo) & (nees <= hi)))
            after, out["settle_time"] = settled(self.result.times, settle_time)
            for i, name in enumerate(known):
                err = np.asarray(table[name])[after] - self.truth[after, i]
                out[f"rmse:{name}"] = float(np.sqrt(np.mean(err ** 2)))
            smoothed = self.result.smoothed
            for i, name in enumerate(known if smoothed is not None else ()):
                j = self.state_names.index(name)
                err = smoothed.means[after, j] - self.truth[after, i]
                out[f"rmse_smoothed:{name}"] = float(np.sqrt(np.mean(err ** 2)))
        return out
