"""The compiled core: whole filter steps on a Model Exchange FMU, in C.

A UKF, SR-UKF, EKF or SR-EKF step (predict or update) on an FMU in Model
Exchange with a fixed-step explicit Runge-Kutta integrator and no discrete
state runs in C (this package's units, ``engine.h`` their header: ``ukf.c`` and
``ekf.c`` the steps, ``run.c`` whole runs): sigma points (or Jacobian columns)
through every stage by the FMU's C function pointers, then the step's linear
algebra, with no Python between FMI calls (also with estimated tunable
parameters appended to the state, :mod:`fmukf.models.parameters`, each
member's values written in event mode); :func:`fmukf.filters.run_filter` runs
whole runs in it (``fe_run``, with the innovation gate and per-row ``R``),
handing single rows back to the Python path where they need it. Directional
derivatives are used only where the load-time probe found them working. An FMU
with events or discrete state (event indicators, time events, a
``CompletedIntegratorStep`` need) runs there too where its FMU state works
(``events.c``): each member from the reference FMU state, indicators checked
after every RK step, the reference state advanced along the mean; a step that
holds an event goes to the Python path, which locates and handles it
(:func:`fmukf.engine.kernel.refusal` names why the core does not apply). The
core writes the isolation breadcrumb (:mod:`fmukf.isolation.breadcrumb`) before
each FMI call it makes, naming it ``"<FMI function> (compiled filter core)"``,
and each time it sets, so a crash inside it is named to the call and time. Models and filters dispatch to it where it applies
(:meth:`fmukf.models.Model.compiled_kernel`, ``Filter.engine_steps`` counts the
steps it ran); the Python path stays the reference and the fallback, and both
agree to rounding.

The library is built on first use with CMake (:mod:`fmukf.engine.build`) and
cached. ``FMUKF_ENGINE=off`` turns the core off; without a compiler or CMake the
build fails once, a warning says that filter steps run in Python (slower, same
results), and everything else works.
"""

from __future__ import annotations

import ctypes
import os
import warnings

from fmukf.errors import BuildError

_LIB: ctypes.CDLL | None = None
_FAILED: str | None = None


def enabled() -> bool:
    """False when ``$FMUKF_ENGINE`` is ``off`` (or ``0``, ``false``, ``no``)."""
    return os.environ.get("FMUKF_ENGINE", "on").strip().lower() not in ("off", "0", "false", "no")


def library() -> ctypes.CDLL | None:
    """The loaded core, built on first use; ``None`` (warned once) if it cannot be built."""
    global _LIB, _FAILED
    if _LIB is not None or _FAILED is not None:
        return _LIB
    from fmukf.engine.build import build_engine

    try:
        _LIB = ctypes.CDLL(str(build_engine()))
    except (BuildError, OSError) as e:
        _FAILED = str(e).splitlines()[0]
        warnings.warn(f"fmukf: the compiled core is unavailable ({_FAILED}); filter steps run "
                      f"in Python: same results, 10-100x slower", RuntimeWarning, stacklevel=3)
    return _LIB


def unavailable_reason() -> str | None:
    """Why the core could not be loaded, once :func:`library` has failed; else ``None``."""
    return _FAILED
