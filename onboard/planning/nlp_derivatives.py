"""The free-step NLP's Jacobian and Hessian, assembled from one piece's derivatives.

CasADi derives ``jac_g`` and ``hess_lag`` of :mod:`onboard.planning.nlp`'s flat graph by
colouring the whole problem: ~1.4 s of CPU at 800 viewpoints, paid for every new survey
shape. The problem is a chain of identical pieces, so this module differentiates ONE piece
(its knot defect, its step, its thrust and tilt rows in 10 local variables ``dt, u, v_a,
v_b``), evaluates those small derivative functions on every piece's symbols at once, and
places the entries at their global rows and columns. The knot constraints (blur, horizontal
speed) are quadratic in one knot's velocity, and the objective touches only the piece
lengths, so their derivatives are written out (the objective's by CasADi on its small
graph). The result is the same Jacobian and Hessian, as MX: every piece's derivatives are
one mapped call of the piece's SX function, so nothing is expanded per piece and the build
takes a fraction of the time (tests compare them with CasADi's own from the SX graph).

Variable order is :func:`onboard.planning.nlp._build`'s: ``[dt (m), vec(u) (3m), vec(v)
(3m + 3)]``; constraint order: defects (3m), leg displacements (3L), thrust (m), blur (n_wp),
tilt (m), horizontal speed (m - 1).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

IntArray = np.ndarray
PieceRows = Callable[[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX, ca.SX], list[ca.SX]]


@dataclass(frozen=True)
class NlpSymbols:
    """The MX symbols and expressions of one built NLP, as :func:`nlp._build` made them."""

    x: ca.MX
    p: ca.MX
    f: ca.MX
    g: ca.MX
    dt: ca.MX
    u: ca.MX
    v: ca.MX
    u_max: ca.MX
    gravity: ca.MX
    drag: ca.MX
    tan_tilt: ca.MX
    objective_gradient: ca.MX  # by the piece lengths (m)
    objective_hessian: ca.MX  # by the piece lengths, upper triangle (m x m)


@dataclass(frozen=True)
class ConstraintLayout:
    """Where each constraint family starts in ``g`` and which knots carry the knot rows."""

    n_pieces: int
    n_legs: int
    leg_of_piece: IntArray
    blur_knots: IntArray  # knots with a blur row, in row order
    blur_bound: ca.MX | None  # their bounds (row vector), or None
    tilt: bool
    xy_bound: ca.MX | None  # the inner knots' horizontal bound (scalar or row), or None

    @property
    def defect_row(self) -> int:
        return 0

    @property
    def step_row(self) -> int:
        return 3 * self.n_pieces

    @property
    def thrust_row(self) -> int:
        return 3 * self.n_pieces + 3 * self.n_legs

    @property
    def blur_row(self) -> int:
        return self.thrust_row + self.n_pieces

    @property
    def tilt_row(self) -> int:
        return self.blur_row + int(self.blur_knots.size)

    @property
    def xy_row(self) -> int:
        return self.tilt_row + (self.n_pieces if self.tilt else 0)

    def piece_rows(self) -> IntArray:
        """(n_local, m) global row of each local piece row (defect 3, step 3, thrust, tilt)."""
        m = self.n_pieces
        k = np.arange(m)
        rows = [self.defect_row + 3 * k + a for a in range(3)]
        rows += [self.step_row + 3 * self.leg_of_piece + a for a in range(3)]
        rows.append(self.thrust_row + k)
        if self.tilt:
            rows.append(self.tilt_row + k)
        return np.array(rows)


def piece_columns(m: int) -> IntArray:
    """(10, m) global variable index of each piece's local variables ``dt, u, v_a, v_b``
    (increasing along the 10, so a local upper triangle is a global one)."""
    k = np.arange(m)
    cols = [k]
    cols += [m + 3 * k + a for a in range(3)]
    cols += [4 * m + 3 * k + a for a in range(3)]
    cols += [4 * m + 3 * (k + 1) + a for a in range(3)]
    return np.array(cols)


def derivative_functions(
    symbols: NlpSymbols, constraints: ConstraintLayout, piece_rows: PieceRows
) -> dict[str, ca.Function]:
    """``grad_f``, ``jac_g`` and ``hess_lag`` for :func:`casadi.nlpsol` (its signatures).

    ``piece_rows(dt, u, v_a, v_b, u_max, q)`` returns one piece's local constraint rows
    (defect 3, step 3, thrust 1, and tilt 1 with ``constraints.tilt``) exactly as the full
    NLP writes them, ``q = (g (3), drag, tan_tilt)``.
    """
    x, p = symbols.x, symbols.p
    n_x, n_g = x.numel(), symbols.g.numel()
    lam_g, lam_f = ca.MX.sym("lam_g", n_g), ca.MX.sym("lam_f")
    entries, piece_hessian = _piece_terms(symbols, constraints, piece_rows, lam_g)
    knot_jac, knot_hess = _knot_terms(symbols, constraints, lam_g)
    entries += knot_jac
    jac = _sparse(
        np.concatenate([e[0] for e in entries]),
        np.concatenate([e[1] for e in entries]),
        ca.vertcat(*[e[2] for e in entries]),
        n_g,
        n_x,
    )
    # the objective depends on the piece lengths only, the first m variables
    rest = n_x - constraints.n_pieces
    f_grad = ca.densify(ca.vertcat(symbols.objective_gradient, ca.MX(rest, 1)))
    hess = lam_f * ca.diagcat(symbols.objective_hessian, ca.MX(rest, rest))
    for r, c, values in [*piece_hessian, *knot_hess]:
        hess = hess + _sparse(r, c, values, n_x, n_x)
    return {
        "grad_f": ca.Function("nlp_grad_f", [x, p], [symbols.f, f_grad]),
        "jac_g": ca.Function("nlp_jac_g", [x, p], [symbols.g, jac]),
        "hess_lag": ca.Function("nlp_hess_l", [x, p, lam_f, lam_g], [ca.triu(hess)]),
    }


def _piece_terms(
    symbols: NlpSymbols, constraints: ConstraintLayout, piece_rows: PieceRows, lam_g: ca.MX
) -> tuple[list[Entry], list[Entry]]:
    """Every piece's Jacobian entries and upper-triangle Hessian entries, from one piece's
    derivative functions mapped over all pieces."""
    m = constraints.n_pieces
    z = ca.SX.sym("z", 10)
    q = ca.SX.sym("q", 5)  # g (3), drag, tan_tilt
    u_max = ca.SX.sym("u_max")
    local = ca.vertcat(*piece_rows(z[0], z[1:4], z[4:7], z[7:10], u_max, q))
    n_local = local.numel()
    w = ca.SX.sym("w", n_local)
    jac_local = ca.jacobian(local, z)
    hess_local = ca.triu(ca.hessian(ca.dot(w, local), z)[0])
    jr, jc = (np.array(i, dtype=np.int64) for i in jac_local.sparsity().get_triplet())
    hr, hc = (np.array(i, dtype=np.int64) for i in hess_local.sparsity().get_triplet())
    if np.any((hr >= 4) & (hc >= 4)):  # two pieces would write the same knot entries
        raise ValueError("a piece's Hessian couples its knot velocities")
    jac_piece = ca.Function("jac_piece", [z, u_max, q], [jac_local.nz[:]])
    hess_piece = ca.Function("hess_piece", [z, u_max, q, w], [hess_local.nz[:]])
    z_all = ca.vertcat(symbols.dt.T, symbols.u, symbols.v[:, :-1], symbols.v[:, 1:])
    q_all = ca.vertcat(symbols.gravity, symbols.drag, symbols.tan_tilt)
    cols = piece_columns(m)
    rows = constraints.piece_rows()
    # mapped values are (nnz, m): piece by piece in ca.vec's column order
    jac = [
        (
            rows[jr].T.ravel(),
            cols[jc].T.ravel(),
            ca.vec(jac_piece.map(m)(z_all, symbols.u_max, q_all)),
        )
    ]
    if not hr.size:
        return jac, []
    # w_all[i, k] = lam_g[rows[i, k]]: reshape fills column by column
    w_all = ca.reshape(lam_g[rows.T.ravel().tolist()], n_local, m)
    values = ca.vec(hess_piece.map(m)(z_all, symbols.u_max, q_all, w_all))
    return jac, [(cols[hr].T.ravel(), cols[hc].T.ravel(), values)]


def _sparse(rows: IntArray, cols: IntArray, values: ca.MX, n_rows: int, n_cols: int) -> ca.MX:
    """A sparse matrix from entries that never repeat a (row, column): the values are put in
    the sparsity's column-major order."""
    order = np.lexsort((rows, cols)).tolist()
    sparsity = ca.Sparsity.triplet(n_rows, n_cols, [int(r) for r in rows], [int(c) for c in cols])
    return ca.MX(sparsity, values[order])


Entry = tuple[IntArray, IntArray, ca.MX]


def _knot_terms(
    symbols: NlpSymbols, constraints: ConstraintLayout, lam_g: ca.MX
) -> tuple[list[Entry], list[Entry]]:
    """Jacobian entries and Hessian diagonals of the knot rows ``|v_j|^2 / b^2 - 1``."""
    m = constraints.n_pieces
    jac: list[Entry] = []
    hess: list[Entry] = []
    v = symbols.v
    families: list[tuple[IntArray, int, ca.MX, int]] = []
    if constraints.blur_bound is not None and constraints.blur_knots.size:
        families.append((constraints.blur_knots, 3, constraints.blur_bound, constraints.blur_row))
    if constraints.xy_bound is not None and m > 1:
        families.append((np.arange(1, m), 2, constraints.xy_bound, constraints.xy_row))
    for knots, n_axes, bound, first_row in families:
        scale = 2.0 / (bound * bound)  # (n, 1), or a scalar for every knot
        row = first_row + np.arange(knots.size)
        for a in range(n_axes):
            col = 4 * m + 3 * knots + a
            jac.append((row, col, ca.vec(v[a, knots.tolist()]) * scale))
            hess.append((col, col, lam_g[row.tolist()] * scale))
    return jac, _merge_diagonals(hess)


def _merge_diagonals(entries: list[Entry]) -> list[Entry]:
    """Split diagonal entries into groups without a repeated index (a knot with both a blur
    and a horizontal row gets two groups, which the caller adds)."""
    groups: list[list[Entry]] = []
    for entry in entries:
        for group in groups:
            taken = np.concatenate([g[0] for g in group])
            if not np.intersect1d(taken, entry[0]).size:
                group.append(entry)
                break
        else:
            groups.append([entry])
    return [
        (
            np.concatenate([g[0] for g in group]),
            np.concatenate([g[1] for g in group]),
            ca.vertcat(*[g[2] for g in group]),
        )
        for group in groups
    ]
