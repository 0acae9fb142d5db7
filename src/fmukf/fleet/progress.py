"""Progress bars of fleet commands, on a terminal only (tqdm).

:class:`DatasetProgress`: one bar over the datasets (done / failed / running, ETA), for
``fmukf run`` and ``fmukf tune --per-unit`` over a fleet. :class:`RunProgress`: the
filter runs of a shared fleet tuning, whose number the search decides as it goes (a
count and rate, and the best summed log-likelihood so far, instead of an ETA).
"""

from __future__ import annotations

import math


class DatasetProgress:
    """One bar over ``total`` datasets run by ``threads`` worker threads."""

    def __init__(self, total: int, threads: int, enabled: bool):
        self.bar = None
        self.threads = threads
        if enabled and total:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc="datasets", unit="dataset", leave=True)
        self.done = self.failed = 0

    def update(self, status: str | None, in_flight: int) -> None:
        """A dataset finished with ``status`` (``"ok"`` or failed; None: none finished);
        ``in_flight`` tasks are submitted and not finished."""
        if status is not None:
            if status == "ok":
                self.done += 1
            else:
                self.failed += 1
        if self.bar is not None:
            self.bar.set_postfix(done=self.done, failed=self.failed,
                                 running=min(in_flight, self.threads), refresh=False)
            self.bar.update(0 if status is None else 1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


class RunProgress:
    """The filter runs of a shared tuning over ``datasets`` datasets."""

    def __init__(self, datasets: int, enabled: bool):
        self.bar = None
        self.best = -math.inf
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=None, desc=f"tuning over {datasets} datasets",
                            unit="run", leave=True)

    def update(self, runs: int) -> None:
        """``runs`` filter runs finished (one dataset's task of a round)."""
        if self.bar is not None:
            self.bar.update(runs)

    def round_done(self, log_likelihoods) -> None:
        """A round of the search ended with these summed log-likelihoods."""
        finite = [v for v in log_likelihoods if math.isfinite(v)]
        if finite:
            self.best = max(self.best, *finite)
        if self.bar is not None and math.isfinite(self.best):
            self.bar.set_postfix(log_likelihood=f"{self.best:.6g}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
