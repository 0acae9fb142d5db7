"""The result columns of a :func:`~fmukf.filters.run_filter` pass in one buffer.

The compiled core writes each row's results at addresses into the buffer, the Python path
through writable views of it; once the pass is over the buffer is sealed (read-only) and
:class:`~fmukf.filters.FilterRun` makes each of its arrays from it on first access (a
read-only view; ``stds`` and ``nis_dof`` read-only arrays computed from one), so a run
whose results are read in part pays only for what is read.

Layout over ``n`` rows: ``float64`` means ``(n, nx)``, covariances ``(n, nx, nx)``,
outputs and innovations ``(n, ny)``, innovation covariances ``(n, ny, ny)``, NIS and
log-likelihoods ``(n,)``; then the measured elements ``int32`` ``(n,)`` (as the core
writes them) and the gate marks ``bool`` ``(n, ny)``.
"""

from __future__ import annotations

import ctypes

import numpy as np

COLUMNS = ("means", "covs", "outputs", "innovations", "innovation_covs", "nis", "nis_dof",
           "log_likelihoods", "gated")
"""The columns in the order of the core's result arguments (``fe_run_args``) and of
:meth:`RunColumns.views`: :class:`~fmukf.filters.FilterRun`'s field names."""

_INDEX = {name: i for i, name in enumerate(COLUMNS)}
_DTYPES = (np.float64,) * 6 + (np.int32, np.float64, np.bool_)
_ITEMSIZES = (8,) * 6 + (4, 8, 1)


class RunColumns:
    """The columns of a pass over ``n`` rows (see the module docstring): their
    ``addresses`` (the core writes there), :meth:`views` for the Python path's rows,
    :meth:`row` for a copy of one row; then :meth:`seal` and :meth:`frozen`."""

    __slots__ = ("_at", "_row", "_views", "addresses", "block", "n")

    def __init__(self, n: int, nx: int, ny: int) -> None:
        layout = _LAYOUTS.get((n, nx, ny))
        if layout is None:
            layout = _layout(n, nx, ny)
        self.n, self._row, self._at, self._views = n, layout[0], layout[1], None
        self.block = block = np.empty(layout[2])
        base = ctypes.addressof(ctypes.c_char.from_buffer(block))
        self.addresses = [base + a for a in layout[1]]

    def _shape(self, i: int, n: int) -> tuple[int, ...]:
        r = self._row
        return ((n, r[0]), (n, r[0], r[0]), (n, r[2]), (n, r[2]), (n, r[2], r[2]), (n,), (n,),
                (n,), (n, r[2]))[i]

    def views(self) -> tuple[np.ndarray, ...]:
        """Writable views of the nine columns (:data:`COLUMNS` order; the measured elements
        ``int32``), made once; before :meth:`seal` only."""
        v = self._views
        if v is None:
            v = self._views = tuple(self._view(i, 0) for i in range(9))
        return v

    def _view(self, i: int, row0: int) -> np.ndarray:
        # (by slicing: a view of a read-only buffer by np.ndarray(buffer=) costs an exception)
        n, size = self.n, _ITEMSIZES[i] * self._row[i]
        a, b = self._at[i] + size * row0, self._at[i] + size * n
        flat = self.block[a // 8:b // 8] if i < 6 or i == 7 else self.block.view(np.uint8)[
            a:b].view(_DTYPES[i])
        return flat.reshape(self._shape(i, n - row0))

    def row(self, i: int, k: int) -> np.ndarray:
        """A copy of row ``k`` of the vector column ``i`` (an index into :data:`COLUMNS`:
        means, outputs, innovations)."""
        r = self._row[i]
        a = self._at[i] // 8 + r * k
        return self.block[a:a + r].copy()

    def seal(self) -> None:
        """The pass is over: the buffer read-only, the writable views let go."""
        self.block.flags.writeable = False
        self._views = None

    def frozen(self, name: str, row0: int) -> np.ndarray:
        """``FilterRun``'s ``name`` (a column of :data:`COLUMNS`, or ``stds``) over rows
        ``row0 ..``: read-only, from the sealed buffer."""
        if name == "stds":
            a = np.sqrt(self._view(1, row0).diagonal(0, 1, 2))
        else:
            i = _INDEX[name]
            a = self._view(i, row0)
            if i == 6:
                a = a.astype(np.int_)   # (FilterRun's measured elements are int)
        a.flags.writeable = False
        return a


_LAYOUTS: dict[tuple[int, int, int], tuple] = {}
"""``(elements per row, byte offsets, doubles)`` per ``(n, nx, ny)``, made once each."""


def _layout(n: int, nx: int, ny: int) -> tuple:
    row = (nx, nx * nx, ny, ny, ny * ny, 1, 1, 1, ny)   # elements per row
    at, off = [0] * 9, 0
    for i in (0, 1, 2, 3, 4, 5, 7, 6, 8):   # the doubles, then the int32 and bool columns
        at[i] = off
        off += _ITEMSIZES[i] * row[i] * n
    if len(_LAYOUTS) >= 64:   # (runs of many lengths: keep the latest)
        _LAYOUTS.clear()
    layout = _LAYOUTS[n, nx, ny] = (row, at, -(-off // 8))
    return layout
