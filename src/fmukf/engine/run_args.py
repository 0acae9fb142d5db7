"""``fe_run_args`` (run.c): the arguments of ``fe_run`` in one struct, for ``fe_run_packed``.

A caller that runs the same rows again and again (a filter's online step: one row per
call) fills one such struct with its buffers' addresses once and then makes each call
with two pointers, where ``fe_run``'s 34 arguments would each be converted by ctypes on
every call.
"""

from __future__ import annotations

import ctypes
from ctypes import c_double, c_int, c_void_p

FIELDS = (
    ("kind", c_int), ("sqrt_form", c_int), ("k0", c_int), ("K", c_int),
    ("t", c_void_p), ("U", c_void_p), ("Y", c_void_p), ("Wm", c_void_p), ("Wc", c_void_p),
    ("gamma", c_double),
    ("Q", c_void_p), ("Qs", c_void_p), ("R", c_void_p),
    ("joseph", c_int), ("jac_route", c_int), ("out_route", c_int),
    ("mean", c_void_p), ("PL", c_void_p), ("means", c_void_p), ("covs", c_void_p),
    ("outs", c_void_p), ("innov", c_void_p), ("Sout", c_void_p), ("nis", c_void_p),
    ("dof", c_void_p), ("loglik", c_void_p), ("Rrows", c_void_p), ("gate", c_void_p),
    ("gated", c_void_p), ("joint", c_int), ("gate_run", c_void_p), ("gate_off", c_void_p),
    ("gate_limit", c_int), ("z", c_void_p), ("check", c_int), ("lost", c_int),
)


class FeRunArgs(ctypes.Structure):
    """Mirror of ``fe_run_args`` in run.c (same field order; pointers as addresses).

    Beyond ``fe_run``'s arguments: ``z`` (``K x ny``, or NULL) receives each row's
    predicted outputs (those of ``Filter.update``); ``means``, ``covs``, ``outs`` may be
    NULL (not written; ``outs`` NULL also skips the outputs at the posterior mean);
    ``check`` refuses rows with non-finite inputs or infinite measurements (the call
    returns -1, nothing run); ``lost`` is set to 1 when the call ended after a row that
    started the gate's recovery rule.
    """

    _fields_ = list(FIELDS)
