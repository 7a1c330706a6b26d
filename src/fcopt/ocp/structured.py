"""Structured NLP derivatives: per-interval SX blocks, mapped and scattered.

The interval rows (defects, Gauss continuity, path values) and the Lagrange quadrature of
a phase are a sum over intervals of SX functions of the interval's inputs
``z_k = A_k w + b``, an affine map of the NLP variables ``w`` (node selections, ``h`` and
``t`` linear in the durations, static parameters). Their Jacobian and Hessian are
therefore ``dF/dz A_k`` and ``A_k^T d2(lam_k^T F)/dz2 A_k``: the blocks come from one SX
Function per phase (exact SX AD of one interval, ``map``-ped), and the constant ``A_k``
turns into one sparse scatter (:class:`Scatter`). The remaining rows (links, slew limits,
duration links, runtime initial states, boundary constraints) and the Mayer term are
small and keep CasADi's MX AD.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from fcopt.errors import SolverError
from fcopt.ocp.rows import ConstraintRows

#: The nlpsol options the structured mode sets.
STRUCTURED_FUNCTIONS = ("grad_f", "jac_g", "hess_lag")


@dataclass(frozen=True, eq=False)
class IntervalBlock:
    """One phase's interval function: SX inputs and outputs, and the mapped MX inputs.

    ``outputs`` are (defect, continuity, path); ``inputs`` the MX arguments of the mapped
    function, one column per interval (the parameter vector once for all).
    """

    phase: str
    n_intervals: int
    args: tuple[ca.SX, ...]
    names: tuple[str, ...]
    outputs: tuple[ca.SX, ...]
    quadrature: ca.SX | None
    inputs: tuple[ca.MX, ...]


def row_entries(A: sp.csr_matrix, zrows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nonzeros of rows ``zrows`` of ``A``: (index into zrows, column, value)."""
    counts = np.diff(A.indptr)[zrows]
    owner = np.repeat(np.arange(zrows.size), counts)
    start = np.repeat(A.indptr[zrows] - (np.cumsum(counts) - counts), counts)
    pos = start + np.arange(owner.size)
    return owner, A.indices[pos], A.data[pos]


def row_pairs(
    A: sp.csr_matrix, za: np.ndarray, zb: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All products ``A[za[s], i] * A[zb[s], j]``: (s, i, j, value)."""
    ca_ = np.diff(A.indptr)[za]
    cb = np.diff(A.indptr)[zb]
    tot = ca_ * cb
    owner = np.repeat(np.arange(za.size), tot)
    t = np.arange(owner.size) - np.repeat(np.cumsum(tot) - tot, tot)
    nb = cb[owner]
    pa = A.indptr[za][owner] + t // np.maximum(nb, 1)
    pb = A.indptr[zb][owner] + t % np.maximum(nb, 1)
    return owner, A.indices[pa], A.indices[pb], A.data[pa] * A.data[pb]


class Scatter:
    """A sparse MX matrix summed from vectors of mapped block nonzeros.

    Every source nonzero ``v[s]`` adds ``coef * v[s]`` to one or more entries ``(row, col)``
    of the result. The map is one constant sparse matrix ``S``, so evaluating the result is
    one sparse product ``S @ v`` (duplicates summed, e.g. the Hessian entries of a node that
    two intervals share) and a copy into the fixed sparsity.
    """

    def __init__(self, nrow: int, ncol: int, *, triu: bool = False) -> None:
        self.nrow, self.ncol, self.triu = nrow, ncol, triu
        self.values: list[ca.MX] = []
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.n_src = 0

    def _push(self, values: ca.MX, n: int, row: np.ndarray, col: np.ndarray, src: np.ndarray,
              coef: np.ndarray) -> None:
        if self.triu:
            keep = row <= col
            row, col, src, coef = row[keep], col[keep], src[keep], coef[keep]
        self.parts.append((row, col, src + self.n_src, coef))
        self.values.append(values)
        self.n_src += n

    def add_rows(self, values: ca.MX, rows: np.ndarray, zrows: np.ndarray, A: sp.csr_matrix) -> None:
        """Jacobian blocks: ``out[rows[s], :] += v[s] * A[zrows[s], :]``."""
        owner, col, coef = row_entries(A, zrows)
        self._push(values, zrows.size, rows[owner], col, owner, coef)

    def add_pairs(self, values: ca.MX, za: np.ndarray, zb: np.ndarray, mirror: np.ndarray,
                  A: sp.csr_matrix) -> None:
        """Hessian blocks: ``out += v[s] * A[za[s]]^T A[zb[s]]``, plus the transpose where
        ``mirror[s]`` (an off-diagonal entry of a triangular block stands for two)."""
        owner, i, j, coef = row_pairs(A, za, zb)
        m = mirror[owner]
        row = np.concatenate([i, j[m]])
        col = np.concatenate([j, i[m]])
        src = np.concatenate([owner, owner[m]])
        self._push(values, za.size, row, col, src, np.concatenate([coef, coef[m]]))

    def mx(self) -> ca.MX:
        """The assembled sparse matrix (an MX expression of the source vectors)."""
        if not self.parts or not any(p[0].size for p in self.parts):
            return ca.MX(self.nrow, self.ncol)
        row, col, src, coef = (np.concatenate(x) for x in zip(*self.parts, strict=True))
        key = col.astype(np.int64) * self.nrow + row
        uniq, inv = np.unique(key, return_inverse=True)
        S = sp.coo_matrix((coef, (inv, src)), shape=(uniq.size, self.n_src)).tocsc()
        S.sum_duplicates()
        S.sort_indices()
        S_dm = ca.DM(ca.Sparsity(uniq.size, self.n_src, S.indptr.tolist(), S.indices.tolist()), S.data)
        # Keys sort column-major, so they are the nonzeros of the result in CCS order.
        cols = uniq // self.nrow
        colind = np.searchsorted(cols, np.arange(self.ncol + 1))
        pattern = ca.Sparsity(self.nrow, self.ncol, colind.tolist(), (uniq % self.nrow).tolist())
        return ca.MX(pattern, ca.mtimes(S_dm, ca.vertcat(*self.values)))


def dm_to_csr(m: ca.DM) -> sp.csr_matrix:
    """A CasADi DM as scipy CSR, explicit zeros dropped (they would add dead entries)."""
    colind, row = m.sparsity().get_ccs()
    A = sp.csc_matrix((np.asarray(m.nonzeros(), dtype=float), row, colind), shape=m.shape).tocsr()
    A.eliminate_zeros()
    return A


def _triplet(m: ca.SX) -> tuple[np.ndarray, np.ndarray]:
    r, c = m.sparsity().get_triplet()
    return np.asarray(r, dtype=np.int64), np.asarray(c, dtype=np.int64)


def structured_derivatives(
    w: ca.MX, p: ca.MX, blocks: Sequence[IntervalBlock], rows: ConstraintRows, mayer: ca.MX,
    objective_scale: float, map_mode: str,
) -> dict[str, ca.Function]:
    """``grad_f``, ``jac_g`` and ``hess_lag`` for nlpsol, built from per-interval blocks.

    Parameters
    ----------
    w, p
        The NLP variables and parameters.
    blocks
        One :class:`IntervalBlock` per phase, in phase order; their outputs are the row
        blocks of ``rows`` whose source is (phase index, output index).
    rows
        All constraint rows.
    mayer
        The Mayer term (unscaled); the NLP minimises ``(mayer + quadratures) / objective_scale``.
    map_mode
        ``Function.map`` parallelisation of the interval functions.

    Returns
    -------
    dict
        nlpsol options ``grad_f`` ((x, p) -> (f, grad)), ``jac_g`` ((x, p) -> (g, jac))
        and ``hess_lag`` ((x, p, lam_f, lam_g) -> upper triangle, as IPOPT's interface
        asserts).
    """
    nw, ng = w.numel(), rows.n
    ref = float(objective_scale)
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", ng)
    offset = {src: off for src, off in zip(rows.sources, rows.offsets, strict=True) if src is not None}
    jac, hess, grad = Scatter(ng, nw), Scatter(nw, nw, triu=True), Scatter(1, nw)
    mapped_rows: dict[tuple[int, int], ca.MX] = {}
    quads: list[ca.MX] = []

    def mapped(fn: ca.Function, n: int) -> ca.Function:
        return fn.map(n, map_mode) if n > 1 else fn

    for li, blk in enumerate(blocks):
        N, args, names, outs, quad = blk.n_intervals, list(blk.args), list(blk.names), blk.outputs, blk.quadrature
        inputs = blk.inputs
        # Rows of the stacked mapped inputs (all intervals) per interval and input entry.
        sizes = [a.numel() for a in args]
        zrow_parts, base = [], 0
        for i, n in enumerate(sizes):
            if i < len(args) - 1:
                zrow_parts.append(base + np.arange(N)[:, None] * n + np.arange(n)[None, :])
                base += N * n
            else:  # the parameter vector is the same for every interval
                zrow_parts.append(np.broadcast_to(base + np.arange(n), (N, n)))
                base += n
        zrow_all = np.hstack(zrow_parts)
        # The inputs are affine in w, so their Jacobian A is constant: evaluate it once.
        Z = ca.vertcat(*[ca.vec(ca.MX(a)) for a in inputs])
        dZ = ca.jacobian(Z, w)
        if ca.depends_on(dZ, w):  # the block formulas below would be wrong
            raise SolverError(f"phase {blk.phase!r}: interval inputs are not affine in the NLP variables")
        A = dm_to_csr(ca.Function("zmap", [w, p], [dZ])(np.zeros(nw), np.zeros(p.numel())))
        # Differentiate only by the inputs that vary with w (not h of a fixed duration,
        # nor runtime parameters, which may be many).
        used = np.flatnonzero((np.diff(A.indptr)[zrow_all] > 0).any(axis=0))
        zrow = zrow_all[:, used]
        zs = ca.vertcat(*[ca.vec(a) for a in args])[used.tolist()]
        # Global constraint row of each interval output entry.
        y = ca.vertcat(*[ca.vec(o) for o in outs])
        m = y.numel()
        grow = np.zeros((N, m), dtype=np.int64)
        lo = 0
        for o, out in enumerate(outs):
            n = out.numel()
            if n:
                grow[:, lo:lo + n] = offset[(li, o)] + np.arange(N)[:, None] * n + np.arange(n)[None, :]
            lo += n

        # Jacobian block dF/dz (values and block nonzeros from one evaluation).
        Jy = ca.jacobian(y, zs)
        r_e, c_e = _triplet(Jy)
        JF = mapped(ca.Function(f"interval_jac_{li}", args, [*outs, Jy.nz[:]], names,
                                ["defect", "continuity", "path", "jac"]), N)
        res = JF(*inputs)
        for o in range(len(outs)):
            mapped_rows[(li, o)] = ca.vec(res[o])
        jac.add_rows(ca.vec(res[-1]), grow[:, r_e].ravel(), zrow[:, c_e].ravel(), A)
        # Hessian block of lam^T F (+ lam_f q / objective_scale), upper triangle.
        lam_y = ca.SX.sym("lam_y", m)
        lag = ca.dot(lam_y, y)
        extra: list[ca.SX] = [lam_y]
        if quad is not None:
            lam_q = ca.SX.sym("lam_q")
            lag = lag + lam_q * quad
            extra.append(lam_q)
        Hb = ca.triu(ca.hessian(lag, zs)[0])
        a_e, b_e = _triplet(Hb)
        HF = mapped(ca.Function(f"interval_hess_{li}", [*args, *extra], [Hb.nz[:]]), N)
        LAMY = ca.reshape(lam_g[grow.ravel().tolist()], m, N)
        hargs = [*inputs, LAMY] + ([lam_f / ref] if quad is not None else [])
        hess.add_pairs(ca.vec(HF(*hargs)), zrow[:, a_e].ravel(), zrow[:, b_e].ravel(),
                       np.tile(a_e != b_e, N), A)
        if quad is not None:
            dq = ca.jacobian(quad, zs)
            _, q_e = _triplet(dq)
            QF = mapped(ca.Function(f"interval_quad_grad_{li}", args, [quad, dq.nz[:]]), N)
            q, dqv = QF(*inputs)
            quads.append(ca.sum2(q))
            grad.add_rows(ca.vec(dqv) / ref, np.zeros(N * q_e.size, dtype=np.int64),
                          zrow[:, q_e].ravel(), A)
    # The rest: CasADi's MX AD on the coupling rows (interval rows are structural zeros).
    coupling = ca.vertcat(*[e if src is None else ca.MX(e.numel(), 1)
                            for e, src in zip(rows.exprs, rows.sources, strict=True)])
    g = ca.vertcat(*[e if src is None else mapped_rows[src]
                     for e, src in zip(rows.exprs, rows.sources, strict=True)])
    mayer = ca.MX(mayer) / ref
    f = mayer + sum(quads, ca.MX(0)) / ref
    J = jac.mx() + ca.jacobian(coupling, w)
    G = grad.mx().T + ca.gradient(mayer, w)
    H = hess.mx() + ca.triu(ca.hessian(ca.dot(lam_g, coupling) + lam_f * mayer, w)[0])
    return {
        "grad_f": ca.Function("ocp_grad_f", [w, p], [f, G], ["x", "p"], ["f", "grad_f_x"]),
        "jac_g": ca.Function("ocp_jac_g", [w, p], [g, J], ["x", "p"], ["g", "jac_g_x"]),
        "hess_lag": ca.Function("ocp_hess_lag", [w, p, lam_f, lam_g], [H],
                                ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]),
    }
