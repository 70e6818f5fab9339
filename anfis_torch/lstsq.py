"""Least squares for the consequent parameters (the forward half of hybrid learning).

With the premises fixed, a Sugeno model is linear in its consequents: y = A theta, where the
design matrix A holds, for each output MF m and sample n, wbar_m[n] * [x_1[n], ..., x_n[n], 1]
(wbar_m = the sum of the normalised firing strengths of the rules pointing to m; constant output
MFs keep only the last column). `solve_consequents` solves min ||A theta - y||^2 robustly:

1. column scaling: each column is divided by its 2-norm (zero columns, rules that never fire,
   keep scale 1), so badly scaled inputs do not hurt the conditioning;
2. a ridge term: (As^T As + lambda I) theta_s = As^T y with lambda = `ridge` relative to the unit
   column norms (default 1e-10 in float64, 1e-6 in float32; 0 disables it), which makes
   rank-deficient systems and all-zero columns well posed (their coefficient becomes 0);
3. the normal equations are solved by Cholesky (fast: one Gram product and a P x P factor); if
   the factorisation fails, the solve falls back to `torch.linalg.lstsq` (driver "gelsd" on
   CPU) or to an eigendecomposition pseudo-inverse on CUDA.

Ridge target ("zero" | "pooled"). The ridge above shrinks every consequent toward 0. With
`pool` (the matrix of `pooling_matrix`), it instead shrinks each output MF's consequents toward
ONE shared linear model: theta_m = E_m theta_0 + delta_m, with the ridge on the deltas only, so
an output MF whose rules rarely fire falls back to the global linear fit, not to 0. For a
design matrix A = [B_1, ..., B_M] (B_m = wbar_m [x, 1]), the pooled block is A E = sum_m B_m
(= [x, 1] for "wtaver"), and the normal equations of u = [theta_0, delta] are

    [[E^T G E, E^T G],   [theta_0]   [E^T b]
     [G E,     G    ]] @ [delta  ] = [b    ],   G = A^T A, b = A^T y,

i.e. sums of Gram blocks: no larger design matrix is formed. The same column scaling applies to
all (P + n0) unknowns; delta gets the relative ridge lambda, theta_0 only min(lambda,
`default_ridge`) as a numerical floor (so lambda -> inf gives the ordinary least squares on the
pooled block, every output MF the same consequents, and lambda -> 0 the unregularised fit).
The pooling is over OUTPUT MFs: rules that share an output MF share its consequents anyway. A
constant output MF pools only its constant term (with the constant of theta_0); zero-order
models are the case n + 1 -> 1.

Ridge path. `solve_ridge_path` solves one Gram for K ridges at once (K Cholesky factors of the
same scaled Gram, batched); `choose_ridge` picks, per system, the ridge whose solution has the
lowest checking RMSE (hybrid training's ridge="auto", over `DEFAULT_RIDGE_GRID` by default).

Grid Gram. For the full grid rule base with product firing and "wtaver" (wbar_r = prod_i
nbar_i,r_i with nbar_i the per-input normalised degrees), `grid_normal_equations` forms A^T A
and A^T y without A: an entry G[(u, c), (v, d)] = sum_n prod_i nbar_i,u_i nbar_i,v_i x1_c x1_d
depends on each input only through the UNORDERED pair {u_i, v_i} and on the columns through
{c, d}, so G is gathered from one small product H = L^T R, L = the row-wise Kronecker product
of the pair products of inputs 1..n-1, R = that of input n and of [x, 1]. For 3 inputs with
4 MFs and linear consequents, L and R have 100 columns: 100 x 100 x N multiply-adds instead of
256 x 256 x N (6.5x fewer), and no N x 256 design matrix. The work is done with the samples on
the last axis (`_grid_normal_equations_t`, which the hybrid trainer calls with its column
factors computed once per run), and L R^T is summed over blocks of samples whose L and R fit
in the cache.

`normal_equations` and `solve_normal_equations` are the two halves of `solve_consequents`;
`fold_normal_equations` forms the k training systems of a k-fold split that shares one design
matrix (shared premises) from one pass over the data, as total minus held-out Gram.

Several outputs. A model whose outputs share the premises (`anfis_torch.model.ANFIS` with
n_outputs = K) has ONE design matrix for all outputs, so its least squares is one Gram with K
right-hand sides: `solve_consequents(A, Y)` takes Y (..., N, K), and the normal-equation
solvers take a Gram (..., 1, P, P) with right-hand sides (..., K, P) (the output axis is a
batch axis that broadcasts: the Gram is scaled and factorised once, then K triangular solves).

Everything here is pure, runs under `torch.no_grad()`, works with leading batch dimensions and
never edits its inputs.
"""

from __future__ import annotations

import enum
import functools
import logging
import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = [
    "DEFAULT_RIDGE_GRID",
    "RIDGE_TARGETS",
    "RidgeChoice",
    "RidgeTarget",
    "choose_ridge",
    "consequent_design_matrix",
    "default_ridge",
    "fold_normal_equations",
    "grid_normal_equations",
    "normal_equations",
    "pooling_matrix",
    "scatter_solution",
    "solve_consequents",
    "solve_normal_equations",
    "solve_ridge_path",
]

_log = logging.getLogger(__name__)


class RidgeTarget(str, enum.Enum):
    """What the ridge shrinks the consequents toward (a plain string is accepted too)."""

    zero = "zero"  # toward 0 (classic ridge regression)
    pooled = "pooled"  # toward one linear model shared by all rules

    def __str__(self) -> str:
        return str(self.value)


RIDGE_TARGETS: tuple[str, ...] = tuple(t.value for t in RidgeTarget)

DEFAULT_RIDGE_GRID: tuple[float, ...] = tuple(10.0**k for k in range(-10, 2))
"""Relative ridges tried by ridge="auto": 1e-10, 1e-9, ..., 1e0, 1e1 (12 decades)."""


def default_ridge(dtype: torch.dtype) -> float:
    """The default relative ridge: 1e-10 for float64, 1e-6 for lower precision."""
    return 1e-10 if dtype == torch.float64 else 1e-6


@torch.no_grad()
def consequent_design_matrix(
    normalized: Tensor,
    X: Tensor,
    rule_output: Tensor | None = None,
    n_output_mfs: int | None = None,
    mask: Tensor | None = None,
    *,
    x1: Tensor | None = None,
) -> Tensor:
    """The least-squares design matrix of the consequents.

    Args:
        normalized: (..., N, R) normalised firing strengths wbar.
        X: (..., N, n_inputs) inputs.
        rule_output: (R,) long, 0-based output MF of each rule; None means rule r -> MF r.
        n_output_mfs: number of output MFs M (needed when `rule_output` is given).
        mask: (M, n_inputs + 1) bool, which consequent parameters are unknowns (False for the
            linear terms of constant output MFs); None means all.
        x1: (..., N, n_inputs + 1) the precomputed [X, 1], or None.

    Returns:
        (..., N, P) design matrix, P = mask.sum(), columns ordered output MF by output MF as
        [a_1, ..., a_n, c].
    """
    if rule_output is not None:
        m = n_output_mfs if n_output_mfs is not None else int(rule_output.max()) + 1
        is_identity = m == rule_output.shape[0] and bool(
            torch.equal(rule_output, torch.arange(m, device=rule_output.device))
        )
        if not is_identity:
            onehot = torch.zeros(
                rule_output.shape[0], m, dtype=normalized.dtype, device=normalized.device
            )
            onehot[torch.arange(rule_output.shape[0], device=rule_output.device), rule_output] = 1
            normalized = normalized @ onehot
    if x1 is None:
        x1 = torch.cat([X, torch.ones_like(X[..., :1])], dim=-1)
    A = (normalized.unsqueeze(-1) * x1.unsqueeze(-2)).flatten(-2)
    if mask is not None and not bool(mask.all()):
        A = A[..., mask.flatten()]
    return A


@torch.no_grad()
def scatter_solution(theta: Tensor, mask: Tensor) -> Tensor:
    """Place the solved unknowns (..., P) into consequents (..., M, n_inputs + 1), zeros elsewhere.

    Args:
        theta: (..., P) solution of `solve_consequents`.
        mask: (M, n_inputs + 1) bool, the unknowns.

    Returns:
        (..., M, n_inputs + 1) consequent parameters.
    """
    if bool(mask.all()):
        return theta.reshape(*theta.shape[:-1], *mask.shape)
    out = theta.new_zeros(*theta.shape[:-1], mask.numel())
    out[..., mask.flatten()] = theta
    return out.reshape(*theta.shape[:-1], *mask.shape)


@torch.no_grad()
def solve_consequents(
    A: Tensor,
    y: Tensor,
    *,
    ridge: float | None = None,
    sample_weight: Tensor | None = None,
    pool: Tensor | None = None,
) -> Tensor:
    """Solve min_theta ||A theta - y||^2 + lambda ||S theta||^2 (S = column norms of A).

    With `pool`, the ridge shrinks toward one shared linear model instead of 0 (module
    docstring, "Ridge target").

    Args:
        A: (..., N, P) design matrix (see `consequent_design_matrix`).
        y: (..., N) targets, or (..., N, K): K right-hand sides on the one Gram of A (the
            outputs of a model with shared premises), solved with one factorisation.
        ridge: relative ridge lambda (>= 0), see the module docstring; None picks
            `default_ridge(A.dtype)`.
        sample_weight: (..., N) non-negative weights of the samples (e.g. 0/1 to drop padded
            samples in batched training); None weighs all samples 1.
        pool: (P, n0) pooling matrix of `pooling_matrix` (ridge target "pooled"), or None
            (ridge target "zero").

    Returns:
        (..., P) least-squares solution, (..., K, P) for y (..., N, K); never NaN for finite
        input: unknowns with no data (zero columns) come out as 0.

    Raises:
        ValueError: for a negative ridge or mismatched shapes.

    Example:
        >>> A = torch.randn(20, 3, dtype=torch.float64)
        >>> theta = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
        >>> torch.allclose(solve_consequents(A, A @ theta), theta)
        True
    """
    if ridge is None:
        ridge = default_ridge(A.dtype)
    if ridge < 0:
        raise ValueError(f"ridge: must be >= 0, got {ridge}")
    is_multi = y.ndim == A.ndim
    if A.shape[:-1] != (y.shape[:-1] if is_multi else y.shape):
        raise ValueError(f"A {tuple(A.shape)} and y {tuple(y.shape)}: N and batch dims differ")
    if A.dtype != y.dtype:
        raise ValueError(f"A and y: dtypes differ ({A.dtype} vs {y.dtype})")
    if sample_weight is not None:
        root = sample_weight.clamp_min(0).sqrt()
        A = A * root.unsqueeze(-1)
        y = y * (root.unsqueeze(-1) if is_multi else root)
    if is_multi:  # one Gram (..., 1, P, P), K right-hand sides (..., K, P)
        At = A.transpose(-1, -2)
        gram, rhs = (At @ A).unsqueeze(-3), (At @ y).transpose(-1, -2)
    else:
        gram, rhs = normal_equations(A, y)
    return solve_normal_equations(gram, rhs, ridge=ridge, pool=pool)


@torch.no_grad()
def normal_equations(A: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
    """The normal equations of min ||A theta - y||^2: (A^T A, A^T y).

    Args:
        A: (..., N, P) design matrix.
        y: (..., N) targets.

    Returns:
        (Gram matrix (..., P, P), right-hand side (..., P)).
    """
    At = A.transpose(-1, -2)
    return At @ A, (At @ y.unsqueeze(-1)).squeeze(-1)


@torch.no_grad()
def grid_normal_equations(
    normalized_degrees: Tensor,
    X: Tensor,
    y: Tensor,
    *,
    is_linear: bool = True,
    sample_weight: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Normal equations of a full-grid, product, "wtaver" model without its design matrix.

    Equal (to rounding) to `normal_equations(consequent_design_matrix(wbar, X), y)` with
    wbar_r = prod_i nbar[..., i, r_i] over the rules of `anfis_torch.model.grid_rules` (last
    input fastest); see the module docstring ("Grid Gram") for the method.

    Args:
        normalized_degrees: (..., N, n_inputs, K) per-input normalised MF degrees
            nbar_i,j = mu_i,j / sum_j mu_i,j (0 where that sum is 0).
        X: (..., N, n_inputs) inputs.
        y: (..., N) targets.
        is_linear: linear consequents (unknowns [a_1..a_n, c] per rule) or constant ([c]).
        sample_weight: (..., N) non-negative sample weights, or None.

    Returns:
        (Gram (..., P, P), right-hand side (..., P)), P = K**n_inputs * (n_inputs + 1) (linear)
        or K**n_inputs (constant), unknowns ordered as in `consequent_design_matrix`.

    Example:
        >>> nb = torch.rand(30, 3, 2, dtype=torch.float64)
        >>> nb = nb / nb.sum(-1, keepdim=True)
        >>> G, b = grid_normal_equations(nb, torch.rand(30, 3, dtype=torch.float64),
        ...                              torch.rand(30, dtype=torch.float64))
        >>> G.shape
        torch.Size([32, 32])
    """
    x1 = torch.cat([X, torch.ones_like(X[..., :1])], dim=-1) if is_linear else None
    ty = y if sample_weight is None else y * sample_weight
    if x1 is not None:
        cols = x1.mT  # (..., n_cols, N)
        pairs = _pair_products_t(cols)
        tail = cols * ty.unsqueeze(-2)
    else:
        pairs = torch.ones_like(X[..., :1]).mT
        tail = ty.unsqueeze(-2)
    if sample_weight is not None:
        pairs = pairs * sample_weight.unsqueeze(-2)
    return _grid_normal_equations_t(normalized_degrees.movedim(-3, -1), pairs, tail)


def _grid_normal_equations_t(
    normalized_degrees: Tensor, column_pairs: Tensor, tail: Tensor
) -> tuple[Tensor, Tensor]:
    """`grid_normal_equations` with the samples on the last axis, from fixed column factors.

    The layout (..., n_inputs, K, N) keeps every product and reduction on contiguous rows of
    N samples (on the CPU several times faster than small trailing axes), and the two column
    factors, fixed for a training run, are computed once by the caller.

    Args:
        normalized_degrees: (..., n_inputs, K, N) per-input normalised MF degrees.
        column_pairs: (..., Pc, N) the pair products x1_c x1_d (c <= d, row-major) of the
            consequent columns x1 = [x, 1] (linear; (..., 1, N) ones for constant ones), times
            the sample weights.
        tail: (..., n_cols, N) the columns times the (weighted) target: x1_c w y.

    Returns:
        (Gram (..., P, P), right-hand side (..., P)) as `grid_normal_equations`.
    """
    n_in, k = normalized_degrees.shape[-3], normalized_degrees.shape[-2]
    n_cols = tail.shape[-2]
    per_input = normalized_degrees.unbind(-3)  # each (..., K, N)
    pairs = [_pair_products_t(v) for v in per_input]  # each (..., Pk, N)
    first = None
    for i in range(n_in - 1):
        first = per_input[i] if first is None else _outer_t(first, per_input[i])
    # H = L R^T over blocks of samples whose L and R (Kronecker products of the pair
    # products) fit in about 1 MiB of cache together, instead of two (..., 100, N) arrays
    # written out and read back (measured 2x on 9,800 samples x 3 inputs x 4 MFs)
    n_left = math.prod(p.shape[-2] for p in pairs[:-1])
    n_right = pairs[-1].shape[-2] * column_pairs.shape[-2]
    n = tail.shape[-1]
    block = max(64, _GRID_BLOCK_ELEMENTS // (n_left + n_right))
    H = None
    for start in range(0, n, block):
        part = slice(start, start + block) if block < n else slice(None)
        right = _outer_t(pairs[-1][..., part], column_pairs[..., part])  # (..., Pk Pc, n_b)
        if n_in == 1:
            h = right.sum(dim=-1, keepdim=True).mT
        else:
            left = pairs[0][..., part]
            for p in pairs[1:-1]:
                left = _outer_t(left, p[..., part])
            h = left @ right.mT
        H = h if H is None else H.add_(h)
    index = _grid_gram_index(n_in, k, n_cols, str(tail.device))
    gram = H.flatten(-2)[..., index]
    # right-hand side: sum_n wbar_u x1_c y, split as H is: the outer product of the first
    # n - 1 inputs' nbar against that of the last input's nbar and x1 y (no (R, N) wbar)
    last = _outer_t(per_input[-1], tail)  # (..., K n_cols, N)
    rhs = last.sum(dim=-1).unsqueeze(-2) if first is None else first @ last.mT
    return gram, rhs.flatten(-2)


def _outer_t(a: Tensor, b: Tensor) -> Tensor:
    """Per sample n, the outer product of columns: (..., m, N), (..., p, N) -> (..., m p, N)."""
    return (a.unsqueeze(-2) * b.unsqueeze(-3)).flatten(-3, -2)


def _pair_products_t(v: Tensor) -> Tensor:
    """v_a v_b for a <= b (row-major upper triangle), per sample: (..., m, N) -> (..., Pm, N)."""
    m = v.shape[-2]
    return torch.cat([v[..., a : a + 1, :] * v[..., a:, :] for a in range(m)], dim=-2)


# elements of one block of L and R in `_grid_normal_equations_t` (1 MiB in float64)
_GRID_BLOCK_ELEMENTS = 1 << 17


@functools.lru_cache(maxsize=16)
def _grid_gram_index(n_in: int, k: int, n_cols: int, device: str) -> Tensor:
    """(P, P) flat index into H of `grid_normal_equations` for every Gram entry."""
    pk = k * (k + 1) // 2
    pc = n_cols * (n_cols + 1) // 2

    def pair_id(m: int) -> Tensor:
        ids = torch.empty(m, m, dtype=torch.long)
        iu = torch.triu_indices(m, m)
        ids[iu[0], iu[1]] = torch.arange(iu.shape[1])
        ids[iu[1], iu[0]] = torch.arange(iu.shape[1])
        return ids

    pid_k = pair_id(k)
    pid_c = pair_id(n_cols)
    # rule r's MF index per input, last input fastest: (R, n_in)
    digits = torch.cartesian_prod(*[torch.arange(k)] * n_in).reshape(-1, n_in)
    left = torch.zeros(digits.shape[0], digits.shape[0], dtype=torch.long)
    for i in range(n_in - 1):
        left = left * pk + pid_k[digits[:, i, None], digits[None, :, i]]
    last = pid_k[digits[:, -1, None], digits[None, :, -1]]  # (R, R)
    flat = (left * (pk * pc) + last * pc)[:, :, None, None] + pid_c[None, None, :, :]
    n_p = digits.shape[0] * n_cols
    return flat.permute(0, 2, 1, 3).reshape(n_p, n_p).to(device)


@torch.no_grad()
def fold_normal_equations(A: Tensor, y: Tensor, fold: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """Normal equations of every fold's training part, as total minus held-out part.

    With the samples partitioned into folds F_1..F_k and ONE design matrix A for all of them
    (the premises, hence A, shared by the k models), the training Gram of fold j is

        G_train_j = sum_{f != j} A_f^T A_f = G - A_j^T A_j,  G = sum_f A_f^T A_f,

    and likewise for A^T y. Forming the k held-out parts costs one pass over the N samples
    (sum_j N_j P^2 = N P^2) and G is their sum, so all k systems cost about one Gram instead of
    k (k - 1) / k of them. The result equals the direct A_train^T A_train to rounding. It does
    not apply once the folds' premises differ (each model then has its own A).

    Args:
        A: (N, P) design matrix of all samples.
        y: (N,) targets.
        fold: (N,) long, the fold (0..k-1) each sample is held out in.
        k: number of folds.

    Returns:
        (Gram matrices (k, P, P), right-hand sides (k, P)) of the k training parts.

    Raises:
        ValueError: for mismatched shapes or fold ids outside [0, k).

    Example:
        >>> A = torch.randn(30, 3, dtype=torch.float64)
        >>> fold = torch.arange(30) % 3
        >>> G, b = fold_normal_equations(A, A @ torch.ones(3, dtype=torch.float64), fold, 3)
        >>> G.shape, b.shape
        (torch.Size([3, 3, 3]), torch.Size([3, 3]))
    """
    if A.ndim != 2 or y.shape != A.shape[:1] or fold.shape != A.shape[:1]:
        raise ValueError(
            f"A {tuple(A.shape)}, y {tuple(y.shape)}, fold {tuple(fold.shape)}: expected "
            "(N, P), (N,), (N,)"
        )
    if k < 1 or (fold.numel() and (int(fold.min()) < 0 or int(fold.max()) >= k)):
        raise ValueError(f"fold: ids must lie in [0, {k}), k >= 1")
    parts_g = []
    parts_b = []
    for j in range(k):
        Aj = A[fold == j]
        gj, bj = normal_equations(Aj, y[fold == j])
        parts_g.append(gj)
        parts_b.append(bj)
    held_g = torch.stack(parts_g)
    held_b = torch.stack(parts_b)
    return held_g.sum(dim=0) - held_g, held_b.sum(dim=0) - held_b


@torch.no_grad()
def pooling_matrix(mask: Tensor, dtype: torch.dtype | None = None) -> Tensor:
    """The matrix E that maps the shared consequents theta_0 onto every output MF's unknowns.

    Unknown p (output MF m, column j of [a_1, ..., a_n, c], in the order of
    `consequent_design_matrix`) gets E[p, j'] = 1, where j' indexes the columns j that some
    output MF solves for (all n + 1 for linear models; only c for zero-order ones). A E is then
    the pooled design block sum_m B_m.

    Args:
        mask: (M, n_inputs + 1) bool, the unknowns (a model's `consequent_mask`).
        dtype: dtype of E (default float64).

    Returns:
        (P, n0) 0/1 matrix, P = mask.sum(), n0 = number of columns with an unknown.

    Example:
        >>> pooling_matrix(torch.ones(2, 2, dtype=torch.bool)).tolist()
        [[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]
    """
    used = mask.any(dim=0)
    col = torch.cumsum(used.long(), dim=0) - 1  # column j -> index among the used columns
    cols = col.expand_as(mask)[mask]  # (P,) pooled column of each unknown, row-major order
    E = torch.zeros(
        cols.shape[0], int(used.sum()), dtype=dtype or torch.float64, device=mask.device
    )
    E[torch.arange(cols.shape[0], device=mask.device), cols] = 1.0
    return E


@torch.no_grad()
def solve_normal_equations(
    gram: Tensor, rhs: Tensor, *, ridge: float | None = None, pool: Tensor | None = None
) -> Tensor:
    """Solve (A^T A) theta = A^T y with column scaling and a relative ridge (module docstring).

    Args:
        gram: (..., P, P) Gram matrix A^T A; (..., 1, P, P) for K right-hand sides.
        rhs: (..., P) right-hand side A^T y, or (..., K, P) (module docstring, "Several
            outputs").
        ridge: relative ridge (>= 0); None picks `default_ridge(gram.dtype)`.
        pool: (P, n0) pooling matrix (ridge toward one shared model), or None (toward 0).

    Returns:
        (..., P) solution, (..., K, P) for K right-hand sides; unknowns whose column is all
        zero come out as 0 (with `pool`: as the shared model's value).

    Raises:
        ValueError: for a negative ridge or a pooling matrix of the wrong size.
    """
    if ridge is None:
        ridge = default_ridge(gram.dtype)
    return _solve(gram, rhs, [_checked_ridge(ridge)], pool, squeeze=True)


@torch.no_grad()
def solve_ridge_path(
    gram: Tensor, rhs: Tensor, ridges: Sequence[float], *, pool: Tensor | None = None
) -> Tensor:
    """Solutions of one set of normal equations for K relative ridges at once.

    One column scaling, then K Cholesky factors of the scaled Gram plus each ridge (one batched
    call); each solution equals `solve_normal_equations(gram, rhs, ridge=ridges[k], pool=pool)`
    to rounding.

    Args:
        gram: (..., P, P) Gram matrix A^T A.
        rhs: (..., P) right-hand side A^T y.
        ridges: K >= 1 relative ridges (>= 0).
        pool: (P, n0) pooling matrix, or None.

    Returns:
        (..., K, P) solutions.

    Raises:
        ValueError: for no ridges, a negative ridge or a pooling matrix of the wrong size.

    Example:
        >>> A = torch.randn(50, 4, dtype=torch.float64)
        >>> G, b = normal_equations(A, A @ torch.ones(4, dtype=torch.float64))
        >>> solve_ridge_path(G, b, [1e-10, 1.0]).shape
        torch.Size([2, 4])
    """
    values = [_checked_ridge(float(r)) for r in ridges]
    if not values:
        raise ValueError("ridges: need at least one ridge")
    return _solve(gram, rhs, values, pool, squeeze=False)


class RidgeChoice(NamedTuple):
    """The result of `choose_ridge`.

    Attributes:
        theta: (..., P) the solution with the chosen ridge.
        ridge: (...,) the chosen relative ridge (float64).
        index: (...,) long, its index in the ridge grid.
        check_rmse: (..., K) checking RMSE of every ridge's solution.
    """

    theta: Tensor
    ridge: Tensor
    index: Tensor
    check_rmse: Tensor


@torch.no_grad()
def choose_ridge(
    gram: Tensor,
    rhs: Tensor,
    A_check: Tensor,
    y_check: Tensor,
    ridges: Sequence[float],
    *,
    pool: Tensor | None = None,
    check_weight: Tensor | None = None,
) -> RidgeChoice:
    """Pick, per system, the ridge whose solution predicts the checking data best.

    Solves the normal equations for every ridge (`solve_ridge_path`), evaluates
    A_check theta_k and keeps the k of lowest checking RMSE (the first, i.e. smallest
    ridge of a sorted grid, on ties; a non-finite RMSE never wins unless all are).

    Args:
        gram: (..., P, P) training Gram matrix.
        rhs: (..., P) training right-hand side.
        A_check: (..., Nc, P) design matrix of the checking data (same premises).
        y_check: (..., Nc) checking targets.
        ridges: K relative ridges (>= 0).
        pool: (P, n0) pooling matrix, or None.
        check_weight: (..., Nc) non-negative checking-sample weights (0 = padding), or None.

    Returns:
        A `RidgeChoice`.

    Raises:
        ValueError: for mismatched shapes or bad ridges.

    Example:
        >>> A = torch.randn(40, 3, dtype=torch.float64)
        >>> y = A @ torch.ones(3, dtype=torch.float64)
        >>> choose_ridge(*normal_equations(A, y), A, y, [1e-10, 1e3]).index
        tensor(0)
    """
    if A_check.shape[:-1] != y_check.shape or A_check.shape[-1] != gram.shape[-1]:
        raise ValueError(
            f"A_check {tuple(A_check.shape)}, y_check {tuple(y_check.shape)}: expected "
            f"(..., Nc, {gram.shape[-1]}) and (..., Nc)"
        )
    thetas = solve_ridge_path(gram, rhs, ridges, pool=pool)  # (..., K, P)
    resid = (A_check @ thetas.transpose(-1, -2)) - y_check.unsqueeze(-1)  # (..., Nc, K)
    sq = resid.square()
    if check_weight is None:
        mse = sq.mean(dim=-2)
    else:
        w = check_weight.unsqueeze(-1)
        mse = (sq * w).sum(dim=-2) / w.sum(dim=-2)
    rmse = mse.sqrt()
    score = torch.where(torch.isfinite(rmse), rmse, torch.full_like(rmse, torch.inf))
    index = score.argmin(dim=-1)
    theta = thetas.gather(-2, index[..., None, None].expand(*index.shape, 1, thetas.shape[-1]))
    grid = torch.tensor([float(r) for r in ridges], dtype=torch.float64, device=index.device)
    return RidgeChoice(theta.squeeze(-2), grid[index], index, rmse)


def _checked_ridge(ridge: float) -> float:
    if not ridge >= 0:  # also refuses NaN
        raise ValueError(f"ridge: must be >= 0, got {ridge}")
    return float(ridge)


def _pooled_system(gram: Tensor, rhs: Tensor, pool: Tensor) -> tuple[Tensor, Tensor]:
    """Normal equations of [A E, A] from those of A (module docstring): sums of Gram blocks."""
    if pool.ndim != 2 or pool.shape[0] != gram.shape[-1]:
        raise ValueError(
            f"pool: expected shape ({gram.shape[-1]}, n0) for {gram.shape[-1]} unknowns, got "
            f"{tuple(pool.shape)}"
        )
    E = pool.to(gram.dtype)
    GE = gram @ E  # (..., P, n0)
    EtGE = E.transpose(-1, -2) @ GE  # (..., n0, n0)
    top = torch.cat([EtGE, GE.transpose(-1, -2)], dim=-1)
    bottom = torch.cat([GE, gram], dim=-1)
    return torch.cat([top, bottom], dim=-2), torch.cat([rhs @ E, rhs], dim=-1)


def _solve_one(gram: Tensor, rhs: Tensor, ridge: float) -> Tensor:
    """`_solve` for one ridge toward 0, its few operations written out.

    Hybrid training's hot path: on small systems the general wrapper's own work is a good
    part of the solve.
    """
    diag = gram.diagonal(dim1=-2, dim2=-1)
    scale = torch.where(diag > 0, diag, 1.0).sqrt()  # 1 for a zero column
    inv = scale.reciprocal()
    scaled = gram * inv.unsqueeze(-1) * inv.unsqueeze(-2)
    if ridge > 0:
        scaled.diagonal(dim1=-2, dim2=-1).add_(ridge)
    rhs = rhs * inv
    factor, info = torch.linalg.cholesky_ex(scaled)
    if bool(info) if info.ndim == 0 else bool(info.any()):
        _log.debug("cholesky failed (info=%s); falling back to a rank-revealing solve", info)
        return _robust_solve(scaled, rhs) / scale
    # the two triangular solves of `torch.cholesky_solve`, called directly: the same values
    # without its argument checks and copies (most of its time on small systems)
    half = torch.linalg.solve_triangular(factor, rhs.unsqueeze(-1), upper=False)
    return torch.linalg.solve_triangular(factor.mT, half, upper=True).squeeze(-1) / scale


def _solve(
    gram: Tensor, rhs: Tensor, ridges: list[float], pool: Tensor | None, *, squeeze: bool
) -> Tensor:
    """Scaled, ridged Cholesky solves for K ridges: (..., K, P), or (..., P) with squeeze."""
    if squeeze and pool is None:
        return _solve_one(gram, rhs, ridges[0])
    n0 = 0
    if pool is not None:
        n0 = pool.shape[-1]
        gram, rhs = _pooled_system(gram, rhs, pool)
    # Column scaling applied to the Gram matrix: S^-1 A^T A S^-1 with S = diag(||A_j||), the
    # same as the Gram of the scaled columns without forming A S^-1.
    diag = gram.diagonal(dim1=-2, dim2=-1)
    scale = torch.where(diag > 0, diag, 1.0).sqrt()  # 1 for a zero column
    inv = scale.reciprocal()
    gram = gram * inv.unsqueeze(-1) * inv.unsqueeze(-2)
    rhs = rhs * inv
    q = gram.shape[-1]
    floor = default_ridge(gram.dtype)
    if squeeze:
        lam = ridges[0]
        if lam > 0:
            diag = gram.diagonal(dim1=-2, dim2=-1)
            if n0:
                diag[..., :n0].add_(min(lam, floor))
                diag[..., n0:].add_(lam)
            else:
                diag.add_(lam)
        gram_k, rhs_k = gram, rhs
    else:
        lam = torch.tensor(
            [[min(r, floor)] * n0 + [r] * (q - n0) for r in ridges],
            dtype=gram.dtype,
            device=gram.device,
        )  # (K, Q)
        # K copies of the Gram with each ridge added to the diagonal (the values of
        # gram + diag_embed(lam), without forming and adding K dense diagonal matrices)
        gram_k = gram.unsqueeze(-3).repeat(*([1] * (gram.ndim - 2)), len(ridges), 1, 1)
        gram_k.diagonal(dim1=-2, dim2=-1).add_(lam)
        rhs_k = rhs.unsqueeze(-2).expand(*rhs.shape[:-1], len(ridges), q)
    factor, info = torch.linalg.cholesky_ex(gram_k)
    if bool(info.any()):
        _log.debug("cholesky failed (info=%s); falling back to a rank-revealing solve", info)
        theta_s = _robust_solve(gram_k, rhs_k)
    else:
        # the two triangular solves of `torch.cholesky_solve`, called directly: the same
        # values without its argument checks and copies (most of its time on small systems)
        half = torch.linalg.solve_triangular(factor, rhs_k.unsqueeze(-1), upper=False)
        theta_s = torch.linalg.solve_triangular(factor.mT, half, upper=True).squeeze(-1)
    theta = theta_s / (
        scale if squeeze else scale.unsqueeze(-2)
    )  # divide, as always: same rounding
    if pool is not None:
        theta = theta[..., n0:] + theta[..., :n0] @ pool.to(theta.dtype).transpose(-1, -2)
    return theta


def _robust_solve(gram: Tensor, rhs: Tensor) -> Tensor:
    """Minimum-norm solve of the (symmetric PSD) normal equations."""
    if gram.device.type == "cpu":
        return torch.linalg.lstsq(gram, rhs.unsqueeze(-1), driver="gelsd").solution.squeeze(-1)
    evals, evecs = torch.linalg.eigh(gram)
    tol = evals.amax(dim=-1, keepdim=True) * gram.shape[-1] * torch.finfo(gram.dtype).eps
    inv = torch.where(evals > tol, 1.0 / evals, torch.zeros_like(evals))
    coeff = (evecs.transpose(-1, -2) @ rhs.unsqueeze(-1)).squeeze(-1) * inv
    return (evecs @ coeff.unsqueeze(-1)).squeeze(-1)
