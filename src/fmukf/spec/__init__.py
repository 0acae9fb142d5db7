"""The filter specification: what to estimate, from which FMU, with which filter.

A spec is the by-name form of the original Modelica block's tables: per continuous
state an initial estimate ``init``, a process-noise variance ``Q`` and an initial
variance ``P0`` (the *xData* table, plus optional bounds ``min`` / ``max``), per
measured output a measurement-noise variance ``R`` and the data column it reads (the
*yData* table), the plant's inputs and their columns, the plant parameters to
override, the algorithm and its options, the integrator, the sample time and the
sample factor. Every name is an FMU variable name. On disk it is a TOML file::

    [fmu]          path (relative to the spec file; python:<name> for a plant given as a
                   Python model, FilterSpec.for_model), mode, isolate (true: run the FMU in a
                   worker process, so a crash of its code is an error, not the end of
                   the caller; default false; the command line always isolates),
                   call_timeout (seconds one FMI call may run before the supervised
                   worker is stopped; default 60, 0 = no limit)
    [filter]       algorithm, sample_time, sample_factor, threads, [filter.options]
    [integrator]   method, step / rtol / atol
    [data]         time (the time column)
    [states."x"]   init, Q, P0, min, max
    [outputs."y"]  R, column ("" = estimated but never measured), gate, R_column
    [inputs."u"]   column, or value (held constant)
    [parameters]   name = value (a fixed override), or a table [parameters."p"] with
                   init, P0, Q, optional min / max: the parameter is estimated
    [matrices.Q]   optional full matrices: one row per state ("x" = [..], columns in
    [matrices.P0]  the order of the [states] tables); [matrices.R] one row per output.
                   A matrix replaces the per-variable Q / P0 / R (give one or the other)

``gate`` is the output's innovation-gate probability (a measurement less likely
than that under the filter's own prediction is skipped and reported; default
``1e-9``, ``false`` = never gate; see :mod:`fmukf.filters.gating`). ``R_column``
names a data column holding that output's measurement variance per row
(time-varying ``R``; an empty cell falls back to ``R``).

An estimated parameter (joint state and parameter estimation,
:mod:`fmukf.models.parameters`) is appended to the filter's state: ``init`` its
initial estimate, ``P0`` its initial variance, ``Q`` the variance of its random walk
per filter period (default 0: a constant), all in physical units; ``min`` / ``max`` bound it
(``init`` strictly inside; where the FMU declares a min / max, the spec must give one inside
the FMU's range), and the filter estimates it in an unconstrained
coordinate (log with one bound, logit with both) so that the FMU never sees a value
outside ``[min, max]``. Estimates of it are reported in physical units.

``Q`` is the variance added per *filter period* (discrete-time process noise, as in
the original block), ``P0`` the variance of the initial estimate, ``R`` the variance
of one measurement; all in the squared unit of their variable.

Sample factor: the filter period is ``sample_factor x sample_time``, where
``sample_time`` is the clock period (the spacing of the data rows, or of the calls
to :meth:`fmukf.estimator.Estimator.step`). The filter uses rows / calls
0, f, 2f, ... and holds the input of the row it last used over each filter period.

A spec generated from an FMU (``fmukf init``, :meth:`FilterSpec.from_fmu`) takes the
defaults written in :mod:`fmukf.spec.generate`.

Loading keeps the TOML document (comments, order, layout); :meth:`FilterSpec.save`
writes back only the values that changed, so load -> save reproduces the file byte
for byte and an edited spec keeps its comments (:mod:`fmukf.toml_document` does
the line lookup for messages and the in-place merge).

The modules: :mod:`~fmukf.spec.filter_spec` (:class:`FilterSpec`), :mod:`~fmukf.spec.parts`
(its states, estimated parameters, outputs, inputs, integrator), :mod:`~fmukf.spec.choices`
(valid algorithms, modes, integrators, options), :mod:`~fmukf.spec.schema` (the file's tables
and keys), :mod:`~fmukf.spec.reading` (TOML to spec), :mod:`~fmukf.spec.validation`,
:mod:`~fmukf.spec.matrices`, :mod:`~fmukf.spec.parameters` (estimated parameters),
:mod:`~fmukf.spec.fmu_check` (the spec against its FMU), :mod:`~fmukf.spec.generate` (a spec
from an FMU), :mod:`~fmukf.spec.model_spec` (a spec for a plant given as a Python model,
``python:<name>``), :mod:`~fmukf.spec.writing` (spec to TOML) and :mod:`~fmukf.spec.values`
(names and values quoted in messages).
"""

from fmukf.spec.choices import (
    ADAPTIVE_INTEGRATORS,
    ALGORITHMS,
    FMU_MODES,
    MAX_STEPS,
    MIN_ADAPTIVE_ALPHA,
    filter_option_names,
    integrator_names,
)
from fmukf.spec.filter_spec import FilterSpec
from fmukf.spec.generate import (
    ADAPTIVE_ALPHA,
    DEFAULT_SAMPLE_TIME,
    P0_FRACTION,
    Q_FRACTION_PER_SECOND,
    R_FRACTION,
)
from fmukf.spec.matrices import MATRICES
from fmukf.spec.parts import InputSpec, IntegratorSpec, OutputSpec, ParameterSpec, StateSpec

__all__ = [
    "ADAPTIVE_ALPHA",
    "ADAPTIVE_INTEGRATORS",
    "ALGORITHMS",
    "DEFAULT_SAMPLE_TIME",
    "FMU_MODES",
    "FilterSpec",
    "InputSpec",
    "IntegratorSpec",
    "MATRICES",
    "MAX_STEPS",
    "MIN_ADAPTIVE_ALPHA",
    "OutputSpec",
    "P0_FRACTION",
    "ParameterSpec",
    "Q_FRACTION_PER_SECOND",
    "R_FRACTION",
    "StateSpec",
    "filter_option_names",
    "integrator_names",
]
