"""Evaluate a Function of one observation over every row of a data set.

The law of a curve fit is traced on a single observation; :class:`RowMap` evaluates that
row Function (the model, or its gradient) over all rows with CasADi's ``Function.map``, in
chunks of rows inlined into one SX Function, data and results bound through CasADi's buffer
interface (no conversion to and from DM). Time and memory grow in proportion to the rows.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["RowMap"]


class RowMap:
    """Evaluate a Function of (one observation, parameters) over every observation.

    The row Function is mapped over chunks of ``chunk`` rows; for SX laws a chunk is one
    SX Function (the row inlined ``chunk`` times), which amortises the per-call cost of a
    map (~100 ns per call against ~25 ns per row of a small law). Data and results are
    bound to CasADi through its buffer interface (no conversion to and from DM).
    """

    #: SX nodes of one chunk: large enough to amortise the map's call overhead, small
    #: enough that building it stays a few milliseconds.
    CHUNK_NODES = 50_000
    MAX_CHUNK = 1024

    def __init__(self, row: ca.Function, data: np.ndarray, k: int, n: int, n_out: int) -> None:
        self._n, self._k, self._n_out = n, k, n_out
        self._data = np.ascontiguousarray(data, dtype=float)
        chunk = 1
        if row.is_a("SXFunction"):
            chunk = int(np.clip(self.CHUNK_NODES // max(row.n_nodes(), 1), 1, self.MAX_CHUNK))
        chunk = min(chunk, n)
        self._pieces = []              # (first row, rows, mapped Function)
        full, rest = divmod(n, chunk)
        block = self._block(row, chunk) if chunk > 1 else row
        if full:
            self._pieces.append((0, full * chunk, block.map("law_map", "serial", full, [1], [])))
        if rest:
            tail = self._block(row, rest) if rest > 1 else row
            self._pieces.append((full * chunk, rest, tail.map("law_map_tail", "serial", 1, [1], [])))
        # buffers bound to the data once; the memoryviews must live as long as the buffers
        self._p = np.zeros(row.size1_in(1))
        self._buffers = []
        for first, rows, fn in self._pieces:
            buf, trigger = fn.buffer()
            views = (memoryview(self._data[first * k:(first + rows) * k]), memoryview(self._p))
            buf.set_arg(0, views[0])
            buf.set_arg(1, views[1])
            self._buffers.append((first, rows, buf, trigger, views))

    @staticmethod
    def _block(row: ca.Function, rows: int) -> ca.Function:
        x = ca.SX.sym("x", row.size1_in(0), rows)
        p = ca.SX.sym("p", row.size1_in(1))
        return ca.Function("law_block", [x, p], [ca.densify(row.map(rows)(x, p))])

    def __call__(self, p_all: np.ndarray) -> np.ndarray:
        """Row results for parameters ``p_all``: shape (n * n_out,), row after row."""
        self._p[:] = p_all
        out = np.empty(self._n * self._n_out)
        for first, rows, buf, trigger, _ in self._buffers:
            view = memoryview(out[first * self._n_out:(first + rows) * self._n_out])
            buf.set_res(0, view)
            trigger()
            if buf.ret() != 0:
                raise RuntimeError("evaluating the law failed")
        return out
