"""Fleets: one filter spec over many datasets, in parallel on a Dask cluster.

* :mod:`fmukf.fleet.datasets`: the command line's DATA operands (files, globs,
  folders, a Parquet dataset partitioned by ``unit``) as named datasets;
* :mod:`fmukf.fleet.cluster`: a Dask client on a local cluster or a running scheduler;
* :mod:`fmukf.fleet.task`: what a Dask worker does for one dataset (FMU shipped with
  the task, the Estimator kept alive across tasks);
* :mod:`fmukf.fleet.deaths`: the workers' hang watch, and why a worker died, for the
  row of its dataset;
* :mod:`fmukf.fleet.summary`: the one-row-per-dataset summary, NIS outliers, resume;
* :mod:`fmukf.fleet.folder`: the output folder, made or adopted with its marker file,
  refused without one;
* :mod:`fmukf.fleet.run`: :func:`run_fleet`, the orchestration behind
  ``fmukf run FILTER.toml DATA... -o OUT_DIR``;
* :mod:`fmukf.fleet.tune`: ``fmukf tune FILTER.toml DATA...``, one ``Q`` / ``R`` shared
  by the fleet or one per dataset (``--per-unit``);
* :mod:`fmukf.fleet.progress`: their progress bars on a terminal.
"""

from fmukf.fleet.run import FAILED_STATUS_BASE, FleetResult, fleet_status, run_fleet

__all__ = ["FAILED_STATUS_BASE", "FleetResult", "fleet_status", "run_fleet"]
