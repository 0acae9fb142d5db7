"""FMU code in a supervised worker process, so that its crash is an error, not the end.

- :mod:`~fmukf.isolation.breadcrumb`: the FMI call (and simulation time) a process is
  in, in a buffer its supervisor reads after a crash;
- :mod:`~fmukf.isolation.tempdirs`: per-process extraction folders and the removal of
  those of dead processes;
- :mod:`~fmukf.isolation.process`: starting a ``spawn`` worker, naming its death;
- :mod:`~fmukf.isolation.command`: a whole command-line command in a worker.

The package knows no model: :class:`~fmukf.models.isolated.IsolatedModel` (the model
contract with the FMU in a worker, ``load_fmu_model(..., isolate=True)``) is built on it.
"""
