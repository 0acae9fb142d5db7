"""Input signals for simulation, written as one call with keyword arguments.

``parse_signal("sine(amplitude=2, frequency=0.5)")`` returns a :class:`Signal`
whose :meth:`Signal.value` is vectorized over time. The text is parsed with
:mod:`ast` and only a single call of a known signal name with literal keyword
arguments (numbers, strings, lists of numbers) is accepted; nothing the user
writes is evaluated as code. A bare number is shorthand for ``constant(value=...)``.

Times are in seconds, frequencies in Hz, phases in radians; amplitudes, offsets
and heights carry the unit of the input they drive.
"""

from __future__ import annotations

import ast
import math
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from fmukf.errors import SpecError

__all__ = [
    "SIGNALS",
    "Chirp",
    "Constant",
    "CsvSignal",
    "Multisine",
    "Prbs",
    "Pulse",
    "Signal",
    "SignalError",
    "Sine",
    "Step",
    "parse_signal",
    "signal_help",
]


class SignalError(SpecError):
    """A signal expression is malformed or names an unknown signal or parameter."""


_REQUIRED = object()


@dataclass(frozen=True)
class Param:
    """One keyword parameter of a signal: name, kind, default, unit."""

    name: str
    kind: str  # "float", "int", "str", "floats"
    default: Any = _REQUIRED
    unit: str = ""

    def describe(self) -> str:
        text = self.name if self.default is _REQUIRED else f"{self.name}={self.default!r}"
        return f"{text} [{self.unit}]" if self.unit else text


class Signal(ABC):
    """A function of time ``u(t)``; call :meth:`value` with a scalar or an array."""

    name: ClassVar[str]
    params: ClassVar[tuple[Param, ...]]

    def __init__(self, **kwargs: Any) -> None:
        self.arguments = dict(kwargs)

    def value(self, t: ArrayLike) -> np.ndarray | float:
        """Signal value at time(s) ``t`` [s]; a float for scalar ``t``."""
        tt = np.asarray(t, dtype=float)
        out = np.asarray(self._value(np.atleast_1d(tt)), dtype=float).reshape(tt.shape)
        return float(out) if out.ndim == 0 else out

    __call__ = value

    @abstractmethod
    def _value(self, t: np.ndarray) -> np.ndarray:
        """Values on a 1-D float array of times."""

    def __str__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.arguments.items())
        return f"{self.name}({args})"

    def __repr__(self) -> str:
        return f"<Signal {self}>"


def _positive(sig: str, name: str, value: float) -> None:
    if not value > 0:
        raise SignalError(f"{sig}: {name} must be > 0, got {value!r}")


class Constant(Signal):
    """``u(t) = value``."""

    name = "constant"
    params = (Param("value", "float"),)

    def __init__(self, value: float) -> None:
        super().__init__(value=value)
        self.level = float(value)

    def _value(self, t):
        return np.full(t.shape, self.level)


class Step(Signal):
    """``u(t) = offset`` for ``t < time`` [s], ``offset + height`` from ``time`` on."""

    name = "step"
    params = (Param("time", "float", unit="s"), Param("height", "float"),
              Param("offset", "float", 0.0))

    def __init__(self, time: float, height: float, offset: float = 0.0) -> None:
        super().__init__(time=time, height=height, offset=offset)
        self.time, self.height, self.offset = float(time), float(height), float(offset)

    def _value(self, t):
        return self.offset + np.where(t >= self.time, self.height, 0.0)


class Pulse(Signal):
    """``offset + height`` on ``start <= t < start + width`` [s], ``offset`` elsewhere."""

    name = "pulse"
    params = (Param("start", "float", unit="s"), Param("width", "float", unit="s"),
              Param("height", "float"),
              Param("offset", "float", 0.0))

    def __init__(self, start: float, width: float, height: float, offset: float = 0.0) -> None:
        super().__init__(start=start, width=width, height=height, offset=offset)
        _positive("pulse", "width", width)
        self.start, self.width = float(start), float(width)
        self.height, self.offset = float(height), float(offset)

    def _value(self, t):
        on = (t >= self.start) & (t < self.start + self.width)
        return self.offset + np.where(on, self.height, 0.0)


class Sine(Signal):
    """``u(t) = offset + amplitude * sin(2 pi frequency t + phase)``, frequency in Hz."""

    name = "sine"
    params = (Param("amplitude", "float"), Param("frequency", "float", unit="Hz"),
              Param("offset", "float", 0.0), Param("phase", "float", 0.0, unit="rad"))

    def __init__(self, amplitude: float, frequency: float, offset: float = 0.0,
                 phase: float = 0.0) -> None:
        super().__init__(amplitude=amplitude, frequency=frequency, offset=offset, phase=phase)
        if frequency < 0:
            raise SignalError(f"sine: frequency must be >= 0 Hz, got {frequency!r}")
        self.amplitude, self.frequency = float(amplitude), float(frequency)
        self.offset, self.phase = float(offset), float(phase)

    def _value(self, t):
        return self.offset + self.amplitude * np.sin(2 * np.pi * self.frequency * t + self.phase)


class Chirp(Signal):
    """Linear frequency sweep from ``f0`` to ``f1`` [Hz] over ``duration`` [s] from ``start``.

    With ``tau = t - start`` and ``k = (f1 - f0) / duration`` the phase is
    ``2 pi (f0 tau + k tau^2 / 2)`` on ``[0, duration]``; afterwards the sine goes on
    at ``f1`` with continuous phase, and before ``start`` the signal is ``offset``.
    ``u = offset + amplitude * sin(phase)``.
    """

    name = "chirp"
    params = (Param("amplitude", "float"), Param("f0", "float", unit="Hz"),
              Param("f1", "float", unit="Hz"), Param("duration", "float", unit="s"),
              Param("start", "float", 0.0, unit="s"), Param("offset", "float", 0.0))

    def __init__(self, amplitude: float, f0: float, f1: float, duration: float,
                 start: float = 0.0, offset: float = 0.0) -> None:
        super().__init__(amplitude=amplitude, f0=f0, f1=f1, duration=duration, start=start,
                         offset=offset)
        _positive("chirp", "duration", duration)
        if f0 < 0 or f1 < 0:
            raise SignalError(f"chirp: f0 and f1 must be >= 0 Hz, got f0={f0!r}, f1={f1!r}")
        self.amplitude, self.f0, self.f1 = float(amplitude), float(f0), float(f1)
        self.duration, self.start, self.offset = float(duration), float(start), float(offset)

    def _value(self, t):
        tau = t - self.start
        T, k = self.duration, (self.f1 - self.f0) / self.duration
        inside = np.clip(tau, 0.0, T)
        cycles = self.f0 * inside + 0.5 * k * inside**2 + self.f1 * np.maximum(tau - T, 0.0)
        wave = self.amplitude * np.sin(2 * np.pi * cycles)
        return self.offset + np.where(tau >= 0, wave, 0.0)


# Feedback taps (1-based register positions) of maximal-length Fibonacci LFSRs: the
# exponents of a primitive polynomial over GF(2), e.g. x^10 + x^7 + 1 for order 10.
_MLS_TAPS = {
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
    9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 11, 10, 4), 13: (13, 12, 11, 8),
    14: (14, 13, 12, 2), 15: (15, 14), 16: (16, 15, 13, 4)}


def maximum_length_sequence(order: int, seed: int) -> np.ndarray:
    """One period (``2**order - 1`` bits, 0/1) of a maximal-length LFSR sequence.

    The register starts from a non-zero ``order``-bit state drawn from
    ``numpy.random.default_rng(seed)``; the feedback taps form a primitive
    polynomial, so the register runs through every non-zero state once per period
    (Ljung, System Identification: Theory for the User, 2nd ed., 1999, sec. 13.3).
    """
    taps = _MLS_TAPS[order]
    state = int(np.random.default_rng(seed).integers(1, 2**order))  # never all zeros
    reg = [(state >> i) & 1 for i in range(order)]
    out = np.empty(2**order - 1, dtype=np.int8)
    for i in range(out.size):
        out[i] = reg[-1]
        feedback = 0
        for tap in taps:
            feedback ^= reg[tap - 1]
        reg = [feedback] + reg[:-1]
    return out


class Prbs(Signal):
    """Pseudo-random binary sequence: ``offset +- amplitude``, held for ``period`` [s].

    Level ``k`` (``start + k period <= t < start + (k+1) period``) is
    ``offset + amplitude (2 b_k - 1)`` where ``b`` is the maximal-length sequence of
    the given ``order`` (period ``2**order - 1`` clock periods) started from ``seed``.
    Before ``start`` the signal is ``offset``.
    """

    name = "prbs"
    params = (Param("amplitude", "float"), Param("period", "float", unit="s"),
              Param("seed", "int", 0), Param("order", "int", 10), Param("offset", "float", 0.0),
              Param("start", "float", 0.0, unit="s"))

    def __init__(self, amplitude: float, period: float, seed: int = 0, order: int = 10,
                 offset: float = 0.0, start: float = 0.0) -> None:
        super().__init__(amplitude=amplitude, period=period, seed=seed, order=order,
                         offset=offset, start=start)
        _positive("prbs", "period", period)
        if order not in _MLS_TAPS:
            raise SignalError(f"prbs: order must be one of {min(_MLS_TAPS)}..{max(_MLS_TAPS)}, "
                              f"got {order!r}")
        if seed < 0:
            raise SignalError(f"prbs: seed must be >= 0, got {seed!r}")
        self.amplitude, self.period = float(amplitude), float(period)
        self.offset, self.start = float(offset), float(start)
        self.bits = maximum_length_sequence(order, seed)

    def _value(self, t):
        k = np.floor((t - self.start) / self.period).astype(np.int64)
        level = self.amplitude * (2.0 * self.bits[np.mod(k, self.bits.size)] - 1.0)
        return self.offset + np.where(k >= 0, level, 0.0)


class Multisine(Signal):
    """Sum of sines ``offset + sum_k a_k sin(2 pi f_k t + phi_k)``, frequencies in Hz.

    ``amplitude`` is one number (the same for every component) or one per
    frequency. Without ``phases`` the Schroeder phases ``phi_k = -pi k (k - 1) / K``
    (k = 1..K) keep the crest factor low (Schroeder, IEEE Trans. Inf. Theory 16, 1970).
    """

    name = "multisine"
    params = (Param("frequencies", "floats", unit="Hz"), Param("amplitude", "floats", 1.0),
              Param("phases", "floats", None, unit="rad"), Param("offset", "float", 0.0))

    def __init__(self, frequencies, amplitude=1.0, phases=None, offset: float = 0.0) -> None:
        super().__init__(frequencies=frequencies, amplitude=amplitude, phases=phases,
                         offset=offset)
        if phases is None:
            del self.arguments["phases"]
        f = np.atleast_1d(np.asarray(frequencies, dtype=float))
        K = f.size
        if K == 0 or np.any(f < 0):
            raise SignalError(f"multisine: frequencies must be a non-empty list of values "
                              f">= 0 Hz, got {frequencies!r}")
        a = np.broadcast_to(np.asarray(amplitude, dtype=float), f.shape) \
            if np.ndim(amplitude) == 0 or np.size(amplitude) == K else None
        if a is None:
            raise SignalError(f"multisine: amplitude must be one number or {K} numbers, "
                              f"got {amplitude!r}")
        if phases is None:
            k = np.arange(1, K + 1)
            ph = -np.pi * k * (k - 1) / K
        else:
            ph = np.atleast_1d(np.asarray(phases, dtype=float))
            if ph.size != K:
                raise SignalError(f"multisine: phases must have {K} entries, got {phases!r}")
        self.frequencies, self.amplitudes, self.phases = f, np.array(a), ph
        self.offset = float(offset)

    def _value(self, t):
        arg = 2 * np.pi * np.outer(t, self.frequencies) + self.phases
        return self.offset + np.sin(arg) @ self.amplitudes


class CsvSignal(Signal):
    """A column of a CSV file against its ``time`` column.

    ``interpolation="linear"`` joins the samples by straight lines;
    ``"zoh"`` holds each sample until the next time stamp. Asking for a time
    outside the file's time range raises :class:`SignalError`. A relative ``path``
    is taken relative to the folder given to :func:`parse_signal` (default: the
    current directory).
    """

    name = "csv"
    params = (Param("path", "str"), Param("column", "str"), Param("time", "str", "time"),
              Param("interpolation", "str", "linear"))

    def __init__(self, path: str, column: str, time: str = "time",
                 interpolation: str = "linear", *, base_dir: str | os.PathLike | None = None):
        super().__init__(path=path, column=column, time=time, interpolation=interpolation)
        from fmukf.errors import DataError
        from fmukf.io import check_input_file, check_time, read_csv, require_columns

        if interpolation not in ("linear", "zoh"):
            raise SignalError(f"csv: interpolation must be 'linear' or 'zoh', "
                              f"got {interpolation!r}")
        file = Path(path)
        if not file.is_absolute() and base_dir is not None:
            file = Path(base_dir) / file
        try:
            check_input_file(file, "csv signal file")
        except DataError as exc:
            raise SignalError(f"csv: {exc}") from None
        data = read_csv(file)
        require_columns(data, [time, column], str(file))
        self.file = file
        self.times = check_time(data[time], str(file), time)
        self.samples = data[column]
        if not np.all(np.isfinite(self.samples)):
            row = int(np.flatnonzero(~np.isfinite(self.samples))[0]) + 1
            raise SignalError(f"csv: {file}, column {column!r} has no finite value in data "
                              f"row {row}; an input signal needs a value at every time")
        self.column, self.interpolation = column, interpolation

    def _value(self, t):
        lo, hi = float(self.times[0]), float(self.times[-1])
        outside = (t < lo) | (t > hi)
        if np.any(outside):
            bad = float(t[np.flatnonzero(outside)[0]])
            raise SignalError(f"csv: time {bad!r} s is outside the range [{lo!r}, {hi!r}] s "
                              f"of {self.file}")
        if self.interpolation == "linear":
            return np.interp(t, self.times, self.samples)
        idx = np.searchsorted(self.times, t, side="right") - 1
        return self.samples[idx]


SIGNALS: dict[str, type[Signal]] = {
    cls.name: cls for cls in (Constant, Step, Pulse, Sine, Chirp, Prbs, Multisine, CsvSignal)}


def signal_help() -> str:
    """One line per signal: its call form with parameters and defaults."""
    lines = []
    for name, cls in SIGNALS.items():
        lines.append(f"{name}({', '.join(p.describe() for p in cls.params)})")
    return "\n".join(lines)


def _fail(text: str, why: str) -> SignalError:
    return SignalError(f"cannot read signal {text!r}: {why}. Valid signals (keyword arguments "
                       f"only): " + "; ".join(signal_help().splitlines()))


def _convert(text: str, sig: str, p: Param, value: Any) -> Any:
    def number(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _fail(text, f"{sig}: {p.name} must be a finite number, got {v!r}")
        return float(v)

    if p.kind == "float":
        return number(value)
    if p.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(text, f"{sig}: {p.name} must be an integer, got {value!r}")
        return value
    if p.kind == "str":
        if not isinstance(value, str):
            raise _fail(text, f"{sig}: {p.name} must be a quoted string, got {value!r}")
        return value
    if isinstance(value, (list, tuple)):
        return [number(v) for v in value]
    return number(value)


def parse_signal(text: str | float | Signal, *,
                 base_dir: str | os.PathLike | None = None) -> Signal:
    """Parse ``"name(key=literal, ...)"`` (or a bare number) into a :class:`Signal`.

    Raises :class:`SignalError` quoting ``text`` and listing every signal with its
    parameters when the text is not one call of a known signal with literal
    keyword arguments.
    """
    if isinstance(text, Signal):
        return text
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return Constant(value=_convert(str(text), "constant", Constant.params[0], text))
    if not isinstance(text, str):
        raise SignalError(f"a signal must be text such as 'step(time=1, height=2)', "
                          f"got {type(text).__name__}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise _fail(text, f"not a call expression ({exc.msg})") from None
    node = tree.body
    try:
        bare = ast.literal_eval(node)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        bare = None
    if isinstance(bare, (int, float)) and not isinstance(bare, bool):
        return parse_signal(bare)
    if not isinstance(node, ast.Call) or not isinstance(node.func, ast.Name):
        raise _fail(text, "expected one call such as sine(amplitude=1, frequency=0.5)")
    sig = node.func.id
    cls = SIGNALS.get(sig)
    if cls is None:
        raise _fail(text, f"unknown signal {sig!r}")
    if node.args:
        raise _fail(text, f"{sig}: give arguments by keyword, e.g. "
                          f"{sig}({', '.join(p.name + '=...' for p in cls.params[:2])})")
    known = {p.name: p for p in cls.params}
    kwargs: dict[str, Any] = {}
    for kw in node.keywords:
        if kw.arg is None:
            raise _fail(text, f"{sig}: '**' is not allowed")
        if kw.arg not in known:
            raise _fail(text, f"{sig} has no parameter {kw.arg!r}")
        if kw.arg in kwargs:
            raise _fail(text, f"{sig}: parameter {kw.arg!r} given twice")
        try:
            value = ast.literal_eval(kw.value)
        except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
            raise _fail(text, f"{sig}: the value of {kw.arg} must be a literal "
                              f"(number, quoted string or list of numbers), got "
                              f"{ast.unparse(kw.value)!r}") from None
        kwargs[kw.arg] = _convert(text, sig, known[kw.arg], value)
    missing = [p.name for p in cls.params if p.default is _REQUIRED and p.name not in kwargs]
    if missing:
        raise _fail(text, f"{sig} needs {', '.join(missing)}")
    if cls is CsvSignal:
        return CsvSignal(**kwargs, base_dir=base_dir)
    return cls(**kwargs)
