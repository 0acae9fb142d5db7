"""Exceptions raised by fmukf.

Every error a user can act on derives from :class:`FmukfError`, so scripts can
catch one type. Each message names the file, variable, key or call at fault and,
where there is one, what would be valid.
"""

from __future__ import annotations


class FmukfError(Exception):
    """Base class of all fmukf errors."""


class BuildError(FmukfError):
    """Building a source FMU into a platform binary failed (names the command)."""


class FMUError(FmukfError):
    """An FMU cannot be used as asked: missing capability, binary, state or variable."""


class FMICallError(FMUError):
    """An FMI function returned an error status.

    Carries the function name, the status and, where known, the simulation time,
    the state vector and the batch member at which the call failed.
    """

    def __init__(self, function: str, status: int | str, *, time: float | None = None,
                 state=None, member: int | None = None, detail: str = ""):
        self.function = function
        self.status = status
        self.time = time
        self.state = state
        self.member = member
        parts = [f"{function} returned status {status}"]
        if time is not None:
            parts.append(f"at t = {time:.17g}")
        if member is not None:
            parts.append(f"for batch member {member}")
        if state is not None:
            parts.append(f"with state {list(map(float, state))}")
        msg = " ".join(parts)
        if detail:
            msg += f": {detail}"
        super().__init__(msg)


class NonFiniteValueError(FMUError):
    """An FMI call returned a NaN or an infinity (with an OK status): the FMU's equations
    failed. Carries the function, the variable, the value, the time and the batch member."""

    def __init__(self, fmu: str, function: str, variable: str, value: float, *,
                 time: float | None = None, member: int | None = None):
        self.function = function
        self.variable = variable
        self.value = value
        self.time = time
        self.member = member
        at = "" if time is None else f" at t = {time:.17g}"
        who = "" if member is None else f" for batch member {member}"
        super().__init__(f"{fmu}: {function} returned {value!r} for {variable}{at}{who} (a "
                         f"non-finite value: the FMU's equations failed there)")


class IntegrationError(FmukfError):
    """Numerical integration failed; carries the time and state at which it failed."""

    def __init__(self, message: str, *, time: float | None = None, state=None):
        self.time = time
        self.state = state
        if time is not None:
            message += f" (at t = {time:.17g}"
            if state is not None:
                message += f", state = {list(map(float, state))}"
            message += ")"
        super().__init__(message)


class CovarianceError(FmukfError):
    """A covariance (or innovation covariance) lost positive definiteness."""


class SpecError(FmukfError):
    """A filter specification is malformed or does not match its FMU."""


class DataError(FmukfError):
    """Input data (CSV, arrays) are malformed: missing columns, non-increasing time, ..."""


class FMUCrashError(FMUError):
    """The FMU's code crashed the worker process that ran it (``isolate=True``, the CLI).

    Carries the FMU's file name, the FMI function that was running (the last one
    entered), the signal's name and the simulation time (NaN before the simulation
    started).
    """

    def __init__(self, fmu: str, function: str | None, signal_name: str, time: float):
        import math

        self.fmu = fmu
        self.function = function
        self.signal_name = signal_name
        self.time = time
        where = f" in {function}" if function else " before its first FMI call"
        if function and math.isfinite(time):
            where += f" at t = {time:.17g}"
        elif function:
            where += " (before the simulation started)"
        super().__init__(f"{fmu} crashed with {signal_name}{where}; its worker process ended "
                         f"and the extracted files were removed")


class FMUTimeoutError(FMUError):
    """One FMI call of the FMU ran longer than the call limit, and its worker process was
    stopped (``isolate=True``, the CLI).

    Carries the FMU's file name, the FMI function, the simulation time (NaN before the
    simulation started) and the limit in seconds; ``hint`` says how to change the limit.
    """

    def __init__(self, fmu: str, function: str, time: float, limit: float, hint: str = ""):
        import math

        self.fmu = fmu
        self.function = function
        self.time = time
        self.limit = limit
        when = f"at t = {time:.17g}" if math.isfinite(time) else "before the simulation started"
        super().__init__(f"{fmu}: {function} did not return within {limit:g} s ({when}); its "
                         f"worker process was stopped and the extracted files were removed"
                         + (f"; {hint}" if hint else ""))


class WriteCrashError(FmukfError):
    """A worker process (``isolate=True``, the CLI) ended by a signal while it wrote an
    output file, not in the FMU's code.

    Carries the output's path and the signal's name. The write is atomic: the output
    is as it was before (absent, or its previous version) unless ``in_place`` (the
    process ended right after the complete file was moved into place).
    """

    def __init__(self, output: str, signal_name: str, in_place: bool = False):
        self.output = output
        self.signal_name = signal_name
        self.in_place = in_place
        after = (f"right after writing {output} (the file is complete)" if in_place else
                 f"while writing {output}, not in the FMU's code; {output} was left as it "
                 f"was before the write")
        super().__init__(f"the worker process ended with {signal_name} {after}")
