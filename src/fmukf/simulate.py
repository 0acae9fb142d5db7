"""Synthetic truth and noisy measurements from a plant, sample by sample.

On the grid ``t_k = start + k * sample_time`` (``k = 0..N``, the last sample at
or before ``stop``) the plant is advanced with the model contract::

    u_k  = signal(t_k)                              (held over [t_k, t_k+1], ZOH)
    x_k+1 = propagate(x_k, u_k, t_k, t_k+1) + w_k,  w_k ~ N(0, diag(sd_w^2))
    y_k  = output(x_k, u_k, t_k) + v_k,   v_k ~ N(0, diag(sd^2))

so the plant sees each input exactly as a sampled controller would apply it, and
the filters, which make the same zero-order-hold assumption, see a consistent
system. The process noise ``w_k`` (zero unless ``process_noise`` names states) is
the discrete-time disturbance a filter's ``Q`` models: per sample, in the unit of
its state, so ``Q_i = sd_w,i^2`` makes the filter's model of the truth exact. The
result is a table: ``time``, each input, each output as measured, and
``<name>:true`` for every state and every output (names as :mod:`fmukf.columns` gives
them: an output that shares a state's name has its truth in ``<name>:output:true``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Union

import numpy as np
from numpy.typing import ArrayLike

from fmukf.columns import TRUE, data_input_columns, estimate_columns
from fmukf.errors import IntegrationError, SpecError
from fmukf.models.base import Model
from fmukf.signals import Signal, parse_signal

__all__ = ["simulate", "sample_times", "load_plant", "DEFAULT_STEPS_PER_SAMPLE"]

SignalLike = Union[Signal, str, float]

#: A fixed-step truth integrator steps ``sample_time / DEFAULT_STEPS_PER_SAMPLE`` unless given.
DEFAULT_STEPS_PER_SAMPLE = 10
#: Tolerances of the default truth integrator (CVODE): relative ``DEFAULT_RTOL``, absolute
#: ``DEFAULT_ATOL`` times each state's nominal (1 where the FMU declares none). Tight
#: enough for a chaotic plant: the crane's 10 s under a 20 N, 0.2 Hz sine agree with
#: DOP853 at rtol 1e-13 on independent equations to 2e-7 in every state.
DEFAULT_RTOL = 1e-11
DEFAULT_ATOL = 1e-13


def sample_times(start: float, stop: float, sample_time: float) -> np.ndarray:
    """``start + k * sample_time`` for ``k = 0..N``, the last at or before ``stop``.

    A last sample within ``1e-9 * sample_time`` of ``stop`` counts as reaching it.
    """
    for name, value in (("start", start), ("stop", stop), ("sample_time", sample_time)):
        if not np.isfinite(value):
            raise SpecError(f"simulate: {name} must be finite, got {value!r}")
    if not sample_time > 0:
        raise SpecError(f"simulate: sample_time must be > 0 s, got {sample_time!r}")
    if not stop > start:
        raise SpecError(f"simulate: stop ({stop!r} s) must be after start ({start!r} s)")
    n = int(np.floor((stop - start) / sample_time + 1e-9))
    if n < 1:
        raise SpecError(f"simulate: sample_time {sample_time!r} s is longer than the run "
                        f"[{start!r}, {stop!r}] s")
    return start + sample_time * np.arange(n + 1)


def _unknown(kind: str, name: str, valid: tuple[str, ...]) -> SpecError:
    listing = ", ".join(valid) if valid else "none"
    article = "an" if kind[0] in "aeiou" else "a"
    return SpecError(f"simulate: {name!r} is not {article} {kind} of the plant "
                     f"(its {kind}s: {listing})")


def load_plant(fmu: str | os.PathLike, *, integrator: str | None = None,
               step: float | None = None, rtol: float | None = None,
               atol: float | None = None, parameters: Mapping[str, float] | None = None,
               sample_time: float | None = None):
    """``(model, input starts, initial state)`` of the FMU at ``fmu``, as simulate runs it.

    The initial state is the initialized instance's (instantiate, set
    ``parameters``, enter and exit initialization, event iteration, read the
    states), not the modelDescription's ``start`` attributes: ``fmukf init`` writes
    the spec's ``init`` from this same function, so both agree by construction.
    ``integrator`` defaults to CVODE (``DEFAULT_RTOL``, ``DEFAULT_ATOL`` x nominal)
    for Model Exchange, else the Co-Simulation FMU's own solver.
    """
    from fmukf.fmu import read_description
    from fmukf.models import load_fmu_model

    description = read_description(Path(fmu))
    if integrator is None:  # CVODE where we own the integrator, else the FMU's solver
        integrator = "cvode" if description.me_capabilities is not None else "fmu"
        if integrator == "cvode" and rtol is None and atol is None:
            rtol = DEFAULT_RTOL
            atol = DEFAULT_ATOL * np.array([abs(v.nominal) if v.nominal else 1.0
                                            for v in description.states])
    if step is None and integrator not in ("cvode", "fmu") and sample_time is not None:
        step = sample_time / DEFAULT_STEPS_PER_SAMPLE
    model = load_fmu_model(description, mode="cs" if integrator == "fmu" else "auto",
                           integrator=integrator, step=step, rtol=rtol, atol=atol,
                           parameters=dict(parameters or {}) or None)
    u_start = {v.name: float(v.start) if v.start is not None else 0.0
               for v in description.inputs}
    return model, u_start, _start_state(model)


def _load_model(plant, integrator: str | None, step: float | None, rtol, atol, parameters,
                sample_time: float):
    """``(model, input starts, state starts, owned)`` from a Model or an FMU path."""
    if isinstance(plant, Model):
        return plant, {}, _start_state(plant), False
    if not isinstance(plant, (str, os.PathLike)):
        raise SpecError(f"simulate: the plant must be an FMU path or a fmukf Model, "
                        f"got {type(plant).__name__}")
    model, u_start, x_start = load_plant(plant, integrator=integrator, step=step, rtol=rtol,
                                         atol=atol, parameters=parameters,
                                         sample_time=sample_time)
    return model, u_start, x_start, True


def _start_state(model: Model) -> np.ndarray | None:
    """The model's ``initial_state`` (an array or a method returning one), None without."""
    starts = getattr(model, "initial_state", None)
    if starts is None:
        return None
    return np.asarray(starts() if callable(starts) else starts, dtype=float)


def _initial_state(model: Model, x_start: np.ndarray | None,
                   x0: Mapping[str, float] | ArrayLike | None) -> np.ndarray:
    if isinstance(x0, Mapping):
        for name in x0:
            if name not in model.state_names:
                raise _unknown("state", name, model.state_names)
        if x_start is None:
            x_start = np.zeros(model.nx)
            missing = [n for n in model.state_names if n not in x0]
            if missing:
                raise SpecError(f"simulate: x0 lacks state(s) {', '.join(missing)} and the "
                                f"model declares no start values")
        x = np.array(x_start, dtype=float)
        for name, value in x0.items():
            x[model.state_names.index(name)] = float(value)
    elif x0 is not None:
        x = np.asarray(x0, dtype=float).reshape(-1)
        if x.shape[0] != model.nx:
            raise SpecError(f"simulate: x0 must have {model.nx} elements "
                            f"({', '.join(model.state_names)}), got {x.shape[0]}")
    elif x_start is not None:
        x = np.array(x_start, dtype=float)
    else:
        raise SpecError("simulate: the model declares no start values; give x0")
    if not np.all(np.isfinite(x)):
        bad = [n for n, v in zip(model.state_names, x) if not np.isfinite(v)]
        raise SpecError(f"simulate: initial state is not finite for {', '.join(bad)}")
    return x


def _input_matrix(model: Model, times: np.ndarray, inputs: Mapping[str, SignalLike],
                  u_start: Mapping[str, float], base_dir) -> np.ndarray:
    for name in inputs:
        if name not in model.input_names:
            raise _unknown("input", name, model.input_names)
    U = np.empty((times.size, model.nu))
    for j, name in enumerate(model.input_names):
        if name in inputs:
            values = np.asarray(parse_signal(inputs[name], base_dir=base_dir).value(times))
            U[:, j] = np.broadcast_to(values, times.shape)
        else:
            U[:, j] = u_start.get(name, 0.0)
        if not np.all(np.isfinite(U[:, j])):
            k = int(np.flatnonzero(~np.isfinite(U[:, j]))[0])
            raise SpecError(f"simulate: input {name!r} is not finite at t = {times[k]!r} s")
    return U


def _noise_levels(names: tuple[str, ...], noise: Mapping[str, float], kind: str,
                  what: str = "noise") -> np.ndarray:
    """Standard deviations over ``names`` (0 where not given); ``kind`` is state / output."""
    sd = np.zeros(len(names))
    for name, value in noise.items():
        if name not in names:
            raise _unknown(kind, name, names)
        try:
            level = float(value)
        except (TypeError, ValueError):
            raise SpecError(f"simulate: {what} sd of {name!r} must be a number, "
                            f"got {value!r}") from None
        if not (np.isfinite(level) and level >= 0):
            raise SpecError(f"simulate: {what} sd of {name!r} must be finite and >= 0, "
                            f"got {value!r}")
        sd[names.index(name)] = level
    return sd


def simulate(plant: Model | str | os.PathLike, *, stop: float, sample_time: float,
             inputs: Mapping[str, SignalLike] | None = None,
             noise: Mapping[str, float] | None = None,
             process_noise: Mapping[str, float] | None = None, seed: int | None = None,
             x0: Mapping[str, float] | ArrayLike | None = None, start: float = 0.0,
             integrator: str | None = None, step: float | None = None,
             rtol: float | None = None, atol: float | None = None,
             parameters: Mapping[str, float] | None = None,
             base_dir: str | os.PathLike | None = None,
             progress: bool = False) -> dict[str, np.ndarray]:
    """Simulate ``plant`` and return the measurement table (see the module docstring).

    ``plant`` is an FMU path (loaded with :func:`fmukf.models.load_fmu_model` using
    ``integrator`` — default ``"cvode"`` with ``rtol = 1e-11``, ``atol = 1e-13`` times
    each state's nominal for a Model Exchange FMU, else the Co-Simulation FMU's own solver ``"fmu"`` — its
    ``step`` [s] (fixed-step methods; default ``sample_time / 10``) or ``rtol`` /
    ``atol``, and ``parameters``) or a :class:`fmukf.models.Model`. ``inputs`` maps
    input names to signals (objects, signal text or numbers); inputs not named hold
    their start value. ``noise`` maps output names to the standard deviation of
    zero-mean Gaussian noise added to that measured column, and ``process_noise``
    maps state names to the standard deviation of the noise ``w_k`` added to that
    state at each sample (the truth then follows a filter's model with
    ``Q = sd^2``); both are drawn from ``numpy.random.default_rng(seed)``, the
    measurement noise first, so adding process noise leaves it unchanged. ``x0`` overrides the start state (by name
    or as a vector). Names that the plant lacks raise :class:`SpecError` listing the
    valid ones.
    """
    times = sample_times(float(start), float(stop), float(sample_time))
    model, u_start, x_start, owned = _load_model(plant, integrator, step, rtol, atol,
                                                 parameters, float(sample_time))
    try:
        U = _input_matrix(model, times, dict(inputs or {}), u_start, base_dir)
        sd = _noise_levels(model.output_names, dict(noise or {}), "output")
        sd_w = _noise_levels(model.state_names, dict(process_noise or {}), "state",
                             "process noise")
        rng = np.random.default_rng(seed)
        V = rng.standard_normal((times.size, model.ny)) * sd
        W = (rng.standard_normal((times.size - 1, model.nx)) * sd_w if np.any(sd_w > 0)
             else np.zeros((times.size - 1, model.nx)))
        X = np.empty((times.size, model.nx))
        Y = np.empty((times.size, model.ny))
        X[0] = _initial_state(model, x_start, x0)
        steps = range(times.size)
        if progress:
            from tqdm import tqdm

            steps = tqdm(steps, desc="simulate", unit="sample", leave=False)
        # ``advance`` (where a backend has it) also carries the FMU's discrete state along
        advance = getattr(model, "advance", None) or model.propagate
        for k in steps:
            Y[k] = model.output(X[k], U[k], times[k])
            if k + 1 < times.size:
                X[k + 1] = advance(X[k], U[k], times[k], times[k + 1]) + W[k]
                if not np.all(np.isfinite(X[k + 1])):
                    raise IntegrationError("simulate: the plant state became non-finite",
                                           time=float(times[k + 1]), state=X[k + 1])
    finally:
        if owned and hasattr(model, "close"):
            model.close()
    measured = Y + V
    table: dict[str, np.ndarray] = {"time": times}
    for j, name in enumerate(data_input_columns(model.input_names, model.output_names)):
        table[name] = U[:, j]
    for j, name in enumerate(model.output_names):
        table[name] = measured[:, j]
    states, outputs = estimate_columns(model.state_names, model.output_names)
    for j, name in enumerate(states):
        table[name + TRUE] = X[:, j]
    for j, name in enumerate(outputs):   # an output that is also a state: '<name>:output:true'
        table[name + TRUE] = Y[:, j]
    return table
