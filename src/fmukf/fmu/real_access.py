"""Real variables by value reference through preallocated buffers: one ctypes call a read."""

from __future__ import annotations

from ctypes import c_double, c_uint32
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    from fmukf.fmu.instance import FmuInstance

__all__ = ["RealAccess", "vr_array"]


def vr_array(refs: Sequence[int]):
    """Value references as a C ``unsigned int`` array."""
    return (c_uint32 * len(refs))(*[int(r) for r in refs])


class RealAccess:
    """Get/set a fixed list of real variables through preallocated buffers."""

    def __init__(self, instance: FmuInstance, refs: Sequence[int]):
        self._inst = instance
        self.n = len(refs)
        self._vrs = vr_array(refs)
        self._buf = (c_double * max(self.n, 1))()
        self.view = np.frombuffer(self._buf, dtype=np.float64)[:self.n]
        c = instance._component
        fmi3 = instance.fmi3
        get_fn, set_fn, check = instance._get_real_fn, instance._set_real_fn, instance._check
        finite = instance.check_finite
        vrs, buf, n = self._vrs, self._buf, self.n
        mark = instance._crumb.function
        k_get = instance._crumb.code(instance._crumb_fmu, instance._names.get_real)
        k_set = instance._crumb.code(instance._crumb_fmu, instance._names.set_real)

        if fmi3:
            def get():
                mark[0] = k_get
                check("GetFloat64", get_fn(c, vrs, n, buf, n))
                finite("GetFloat64" if fmi3 else "GetReal", self.view, vrs)
                return self.view.copy()

            def set_(values):
                self.view[:] = values
                mark[0] = k_set
                check("SetFloat64", set_fn(c, vrs, n, buf, n))
        else:
            def get():
                mark[0] = k_get
                check("GetReal", get_fn(c, vrs, n, buf))
                finite("GetFloat64" if fmi3 else "GetReal", self.view, vrs)
                return self.view.copy()

            def set_(values):
                self.view[:] = values
                mark[0] = k_set
                check("SetReal", set_fn(c, vrs, n, buf))
        self.get = get if self.n else (lambda: np.empty(0))
        self.set = set_ if self.n else (lambda values: None)
