"""Training: MATLAB-style hybrid learning, any `torch.optim` optimiser, batched training, k-fold.

Hybrid learning (Jang 1993; MATLAB `anfis`), one epoch:

1. forward pass: with the premises fixed, the consequents are the least-squares solution
   (`anfis_torch.lstsq.solve_consequents`);
2. the training RMSE of that model is recorded, and the checking RMSE when checking data are
   given; the model with the lowest checking error (MATLAB's chkFIS; the lowest training error
   without checking data) is kept;
3. the run stops when the training RMSE reaches `error_goal`;
4. backward pass: one gradient step on the premise parameters, of LENGTH `step_size` as MATLAB
   does: theta <- theta - eta * g / ||g||, g = dE/dtheta for E = sum of squared errors, over all
   premise parameters of the model together. With `premise_space="free"` (default) theta are
   the MF module's unconstrained reparametrised values (softplus widths and break-point
   increments: valid by construction). With "matlab" theta are MATLAB's own parameters
   (a, b, c, ...), as in MATLAB's `anfis`, and a step that leaves the valid set is projected
   back onto it (`MFType.project`: |width|, crossed break points meet at their mean), where
   MATLAB stops with an invalid-parameter error. The two differ in direction and in what a
   step length means; `python -m bench` prints both on Jang's sinc and Mackey-Glass. Runs of
   hundreds of epochs there are sensitive to rounding (the step-size rule compares errors
   that differ in their last digits), so which space ends lower on sinc depends on the
   initial step and can change with the order of floating-point operations;
5. step-size rule (MATLAB's anfisCheckDecreaseSs / anfisCheckIncreaseSs): with e_k the training
   errors, if at least 4 epochs passed since the last decrease and the last five errors go
   up, down, up, down (e_{k-4} < e_{k-3} > e_{k-2} < e_{k-1} > e_k), eta *= `step_decrease`
   (0.9); otherwise, if at least 4 epochs passed since the last increase and the last four
   differences are all reductions, eta *= `step_increase` (1.1).

Consequent regularisation (hybrid): `ridge` is the relative ridge of the least squares
(`anfis_torch.lstsq`); `ridge_target="pooled"` shrinks every rule's consequents toward one
shared linear model instead of toward 0 (a rule that rarely fires falls back to the global
linear fit). `ridge="auto"` re-chooses the ridge at every epoch's least squares from
`ridge_grid` (default `anfis_torch.lstsq.DEFAULT_RIDGE_GRID`, 1e-10 ... 1e1, plus the default
ridge): the one whose solution has the lowest checking RMSE, from one Gram matrix and one
batched Cholesky per grid point. It needs checking data, and the checking data then serve both
this choice and chkFIS. `History.ridge` records the ridge of every epoch.

`method` may instead name a `torch.optim` optimiser ("adam", "sgd", ...; not "lbfgs", which
needs a closure): plain autograd on all parameters, full batch (default) or mini-batches of
`batch_size` samples.

`fit_batched` trains B models of one structure (folds, configurations) as one tensor program,
each exactly as `fit` would; `kfold_indices` is the one data-split function and `pack_folds`
packs its folds into a padded batch.

At the end the model holds the kept parameters; `History` records per-epoch errors.

Cost of a hybrid epoch: `fit` trains a full-grid model with one MF type for all inputs (what
`ANFIS.from_data` builds) with no autograd graph at all: the premise gradient is taken in
closed form (`_FusedHybridEpoch`; the MF derivatives from the registry's
`MFType.value_and_grad`, autograd through the MF layer alone for the piecewise types), in
about a hundred tensor operations per epoch, which is what small problems spend their time
on, with the samples on the last axis of every tensor (small trailing axes are slow on the
CPU).
Otherwise the MF degrees are the only autograd graph (the least squares runs
under `no_grad` on detached degrees, and the premise gradient is one backward pass through the
factorised output of `anfis_torch.model.grid_output` where the rule base allows it); checking
data reuse the epoch's mapped MF parameters and their degrees (shared by ridge="auto" and
chkFIS), and [X, 1] of both data sets is formed once per run. The Gram matrix of the least
squares dominates large problems; for full-grid product models above N P^2 = 2e7 it comes from
`anfis_torch.lstsq.grid_normal_equations` (no design matrix; 6.5x fewer multiply-adds for 3
inputs x 4 MFs). ridge="auto" adds one batched Cholesky solve per grid point (measured ~10 ms
per epoch for 256 unknowns and 13 ridges).
"""

from __future__ import annotations

import enum
import logging
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal, NamedTuple, Protocol

import torch
from torch import Tensor, nn

from anfis_torch._options import (
    check_checkpoint_matches,
    check_training_options,
    data_fingerprint,
)
from anfis_torch.atomic import atomic_path
from anfis_torch.errors import AnfisError, DataError
from anfis_torch.lstsq import (
    DEFAULT_RIDGE_GRID,
    RIDGE_TARGETS,
    RidgeTarget,
    _grid_normal_equations_t,
    _outer_t,
    _pair_products_t,
    _solve_one,
    choose_ridge,
    default_ridge,
    grid_normal_equations,
    normal_equations,
    pooling_matrix,
    scatter_solution,
    solve_normal_equations,
)
from anfis_torch.membership import MFType
from anfis_torch.model import ANFIS, PremiseValues, check_inputs, check_targets

__all__ = [
    "FoldBatch",
    "History",
    "StepSizeRule",
    "TrainingOptions",
    "atomic_torch_save",
    "fit",
    "fit_batched",
    "kfold_indices",
    "pack_folds",
]

_log = logging.getLogger(__name__)


class PremiseSpace(str, enum.Enum):
    """Where the hybrid premise step is taken (a plain string is accepted too)."""

    free = "free"  # the unconstrained reparametrised values (valid by construction)
    matlab = "matlab"  # MATLAB's own parameters, projected back onto valid ones (MATLAB anfis)

    def __str__(self) -> str:
        return str(self.value)


PREMISE_SPACES: tuple[str, ...] = ("matlab", "free")


@dataclass
class History:
    """What a training run recorded, one entry per epoch.

    Attributes:
        train_rmse: training RMSE of each epoch's model (for hybrid: after its least squares).
        check_rmse: checking RMSE of the same models (empty without checking data).
        step_size: step size used in each epoch (the learning rate for torch optimisers).
        best_epoch: 0-based epoch whose model was kept (lowest checking error, MATLAB's
            chkFIS; lowest training error without checking data).
        method: the training method.
        stopped_at_goal: True when the training RMSE reached the error goal.
        ridge: relative ridge of each epoch's least squares (hybrid only; the one chosen on the
            checking data with ridge="auto"); empty for torch optimisers.
    """

    train_rmse: list[float] = field(default_factory=list)
    check_rmse: list[float] = field(default_factory=list)
    step_size: list[float] = field(default_factory=list)
    best_epoch: int = -1
    method: str = "hybrid"
    stopped_at_goal: bool = False
    ridge: list[float] = field(default_factory=list)

    @property
    def best_train_rmse(self) -> float:
        """Training RMSE of the kept model."""
        return self.train_rmse[self.best_epoch]

    @property
    def best_check_rmse(self) -> float:
        """Checking RMSE of the kept model (NaN without checking data)."""
        return self.check_rmse[self.best_epoch] if self.check_rmse else math.nan


@dataclass
class StepSizeRule:
    """Jang's / MATLAB's step-size adaptation (see the module docstring), for one model.

    Attributes:
        step_size: the current step size.
        decrease: factor applied after two up-down alternations (MATLAB default 0.9).
        increase: factor applied after four consecutive reductions (MATLAB default 1.1).
        last_decrease: epoch of the last decrease (MATLAB starts the counters at 0).
        last_increase: epoch of the last increase.
    """

    step_size: float = 0.01
    decrease: float = 0.9
    increase: float = 1.1
    last_decrease: int = 0
    last_increase: int = 0

    def update(self, errors: Sequence[float], epoch: int) -> float:
        """Apply the rule after epoch `epoch` (0-based index into errors); return the new size."""
        e = errors
        k = epoch
        if k - self.last_decrease >= 4 and k >= 4:
            if (
                e[k] < e[k - 1]
                and e[k - 1] > e[k - 2]
                and e[k - 2] < e[k - 3]
                and e[k - 3] > e[k - 4]
            ):
                self.step_size *= self.decrease
                self.last_decrease = k
                return self.step_size
        if k - self.last_increase >= 4 and k >= 4:
            if e[k] < e[k - 1] < e[k - 2] < e[k - 3] < e[k - 4]:
                self.step_size *= self.increase
                self.last_increase = k
        return self.step_size


# ------------------------------------------------------------------------------------------
# Data splits
# ------------------------------------------------------------------------------------------


def kfold_indices(
    n: int, k: int, seed: int = 0, *, shuffle: bool = True, gap: int = 0
) -> list[tuple[Tensor, Tensor]]:
    """The one function for data splits: k folds of range(n) as (train, test) index pairs.

    Fold sizes differ by at most one; every sample is tested exactly once. k = 1 gives a single
    (all, empty) split. For time series pass ``shuffle=False``: each test fold is then a
    contiguous block, and ``gap`` leaves the samples within ``gap`` of the block out of its
    training part (neighbours of a test sample are near copies of it at high sample rates,
    so shuffled folds test on training data in disguise).

    Args:
        n: number of samples.
        k: number of folds, 1 <= k <= n.
        seed: seed of the permutation (a private torch.Generator; global RNG untouched).
        shuffle: permute before splitting (False keeps contiguous blocks, e.g. for time series).
        gap: samples dropped from the training part on each side of a contiguous test block
            (only with ``shuffle=False``).

    Returns:
        k pairs of 1-D long tensors (train indices sorted, test indices sorted).

    Raises:
        DataError: when k is not in [1, n].

    Example:
        >>> [len(te) for _, te in kfold_indices(10, 3)]
        [4, 3, 3]
    """
    if not isinstance(k, int) or not 1 <= k <= max(n, 1) or n < 1:
        raise DataError(f"k: needs 1 <= k <= n (n={n}), got {k}")
    if not isinstance(gap, int) or gap < 0 or (gap and shuffle):
        raise DataError(f"gap: needs an int >= 0, and shuffle=False when > 0; got {gap}")
    if shuffle:
        gen = torch.Generator().manual_seed(int(seed))
        order = torch.randperm(n, generator=gen)
    else:
        order = torch.arange(n)
    sizes = [n // k + (1 if f < n % k else 0) for f in range(k)]
    folds = []
    start = 0
    for size in sizes:
        test = order[start : start + size]
        before, after = max(start - gap, 0), min(start + size + gap, n)
        train = torch.cat([order[:before], order[after:]])
        folds.append((train.sort().values, test.sort().values))
        start += size
    return folds


# ------------------------------------------------------------------------------------------
# Public entry
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainingOptions:
    """The options of `fit` and `fit_batched`, passed to them as keyword arguments.

    Attributes:
        method: "hybrid" (MATLAB anfis) or the name of a `torch.optim` optimiser ("adam", ...).
        epochs: maximum number of epochs.
        step_size: initial step length (hybrid) or learning rate (torch optimisers).
        error_goal: a model stops once its training RMSE is at or below this value.
        seed: seeds mini-batch shuffling (a private generator, kept in checkpoints).
        log_dir: TensorBoard directory for per-epoch scalars (tagged per model for a batch).
        checkpoint_path: file the training state is written to every `checkpoint_every`
            epochs and at the end (atomically), or None.
        checkpoint_every: epochs between checkpoints.
        resume: continue from `checkpoint_path` when it exists.
        progress: show a tqdm progress bar.
        step_decrease: hybrid step-size decrease rate.
        step_increase: hybrid step-size increase rate.
        batch_size: mini-batch size for torch optimisers (None: full batch; `fit` only).
        optimizer_kwargs: extra keyword arguments of the torch optimiser.
        ridge: relative ridge of the hybrid least squares (>= 0; None: `default_ridge`), or
            "auto": chosen by each model at every epoch from `ridge_grid` by its checking RMSE
            (needs checking data). Unused by torch optimisers.
        ridge_target: "zero" (shrink the consequents toward 0) or "pooled" (toward one shared
            linear model; see `anfis_torch.lstsq`).
        ridge_grid: the candidate ridges of ridge="auto" (None: `DEFAULT_RIDGE_GRID`); the
            default ridge of the dtype is always added, so the choice is never worse on the
            checking data than the default ridge.
        premise_space: where the hybrid premise step is taken: "matlab" (MATLAB's parameters,
            projected back onto valid ones; MATLAB's anfis) or "free" (the unconstrained
            reparametrised values). Unused by torch optimisers.
    """

    method: str = "hybrid"
    epochs: int = 100
    step_size: float = 0.01
    error_goal: float = 0.0
    seed: int = 0
    log_dir: str | os.PathLike[str] | None = None
    checkpoint_path: str | os.PathLike[str] | None = None
    checkpoint_every: int = 10
    resume: bool = False
    progress: bool = True
    step_decrease: float = 0.9
    step_increase: float = 1.1
    batch_size: int | None = None
    optimizer_kwargs: dict[str, Any] | None = None
    ridge: float | Literal["auto"] | None = None
    ridge_target: RidgeTarget = "zero"
    ridge_grid: Sequence[float] | None = None
    premise_space: PremiseSpace = "free"

    @classmethod
    def of(cls, options: dict[str, Any], where: str) -> TrainingOptions:
        """The options from keyword arguments, every one checked (`check_training_options`).

        Raises:
            AnfisError: naming an unknown option, or the first one out of bounds.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(options) - known)
        if unknown:
            raise AnfisError(f"{where}: unknown option(s) {unknown}; known: {sorted(known)}")
        opts = cls(**options)
        check_training_options(
            **{k: getattr(opts, k) for k in _CHECKED_OPTIONS}, method=opts.method
        )
        _check_premise_space(opts.premise_space)
        return replace(opts, method=opts.method.lower())

    @property
    def is_hybrid(self) -> bool:
        """Whether the method is hybrid learning."""
        return self.method == "hybrid"


_CHECKED_OPTIONS = (
    "epochs",
    "step_size",
    "error_goal",
    "step_decrease",
    "step_increase",
    "checkpoint_every",
    "batch_size",
    "seed",
    "resume",
    "optimizer_kwargs",
    "checkpoint_path",
)


def fit(
    model: ANFIS,
    X: Tensor,
    y: Tensor,
    *,
    X_check: Tensor | None = None,
    y_check: Tensor | None = None,
    **options: Any,
) -> History:
    """Train `model` in place and return its history (see the module docstring).

    Args:
        model: the ANFIS to train; on return it holds the kept (best) parameters.
        X: (N, n_inputs) training inputs, the model's dtype and device.
        y: (N,) training targets; (N, K) for a model with K outputs.
        X_check: (Nc, n_inputs) checking inputs, or None.
        y_check: (Nc,) (or (Nc, K)) checking targets, or None.
        **options: the fields of `TrainingOptions` (method, epochs, step_size, ridge, ...).

    Returns:
        The `History` of the run.

    Raises:
        DataError: for bad data (NaN/inf, shapes, dtypes, too few samples, mismatched check data).
        AnfisError: for an unknown method or bad options; for a run that diverges (the model
            then holds its best parameters).

    Example:
        >>> X = torch.rand(60, 2, dtype=torch.float64)
        >>> y = X[:, 0] * X[:, 1]
        >>> model = ANFIS.from_data(X, n_mfs=2)
        >>> h = fit(model, X, y, epochs=5, progress=False)
        >>> len(h.train_rmse)
        5
    """
    opts = TrainingOptions.of(options, "fit")
    cons = model.consequents
    X = check_inputs(X, name="X", n_inputs=model.n_inputs, dtype=cons.dtype)
    y = _targets(model, y, X.shape[0], "y")
    if y.dtype != cons.dtype:
        raise DataError(f"y: dtype {y.dtype} differs from the model's {cons.dtype}")
    if X.device != cons.device or y.device != cons.device:
        raise DataError(f"X, y: must be on the model's device {cons.device}")
    if (X_check is None) != (y_check is None):
        raise DataError("X_check, y_check: give both or neither")
    if X_check is not None:
        X_check = check_inputs(X_check, name="X_check", n_inputs=model.n_inputs, dtype=cons.dtype)
        y_check = _targets(model, y_check, X_check.shape[0], "y_check")
    if opts.is_hybrid and X.shape[0] < model.n_consequent_params:
        raise DataError(
            f"X: {X.shape[0]} samples are fewer than the {model.n_consequent_params} consequent "
            "parameters least squares must solve"
        )
    if X.shape[0] < 2:
        raise DataError(f"X: needs at least 2 samples, got {X.shape[0]}")
    ridge_opts = _ridge_options(
        opts, cons.dtype, has_check=X_check is not None, n_outputs=model.n_outputs
    )
    run = _Run.start(model, 1, opts)
    if opts.is_hybrid:
        epoch = _hybrid_epoch_class(model)(
            model, X, y, ridge_opts, X_check, y_check, opts.premise_space
        )
    else:
        epoch = _OptimEpoch(model, X, y, run.optimizer, opts.batch_size, run.gen, X_check, y_check)
    fingerprint = data_fingerprint(X, y, X_check, y_check) if opts.checkpoint_path else ""
    return _train(model, _Members([epoch]), run, opts, fingerprint)[0]


# ------------------------------------------------------------------------------------------
# Epoch implementations
# ------------------------------------------------------------------------------------------


class _RidgeOptions(NamedTuple):
    """Validated ridge options: a fixed ridge, or the grid of ridge="auto"; the pooling flag."""

    value: float
    grid: tuple[float, ...] | None
    is_pooled: bool


def _ridge_options(
    opts: TrainingOptions, dtype: torch.dtype, *, has_check: bool, n_outputs: int = 1
) -> _RidgeOptions:
    """The checked ridge options of a run (ridge="auto" needs checking data for hybrid)."""
    options = _ridge_values(opts.ridge, opts.ridge_target, opts.ridge_grid, dtype, n_outputs)
    if opts.is_hybrid and options.grid is not None and not has_check:
        raise DataError(
            "X_check: ridge='auto' chooses the ridge on checking data; give X_check and y_check"
        )
    return options


def _ridge_values(
    ridge: float | str | None,
    ridge_target: str,
    ridge_grid: Sequence[float] | None,
    dtype: torch.dtype,
    n_outputs: int = 1,
) -> _RidgeOptions:
    if ridge_target not in RIDGE_TARGETS:
        raise AnfisError(f"ridge_target: {ridge_target!r} is not one of {list(RIDGE_TARGETS)}")
    base = default_ridge(dtype)
    if isinstance(ridge, str):
        if ridge != "auto":
            raise AnfisError(f"ridge: must be a number >= 0, None or 'auto', got {ridge!r}")
        if n_outputs > 1:  # one ridge per epoch in the history; K outputs would choose K
            raise AnfisError("ridge: 'auto' is for single-output models; give a number")
        values = list(DEFAULT_RIDGE_GRID if ridge_grid is None else ridge_grid)
        if not values:
            raise AnfisError("ridge_grid: needs at least one ridge")
        for r in values:
            if not isinstance(r, (int, float)) or not r >= 0 or not math.isfinite(r):
                raise AnfisError(f"ridge_grid: every ridge must be a finite number >= 0, got {r!r}")
        grid = tuple(sorted({float(r) for r in values} | {base}))
        return _RidgeOptions(base, grid, ridge_target == "pooled")
    if ridge_grid is not None:
        raise AnfisError("ridge_grid: only used with ridge='auto'")
    value = base if ridge is None else ridge
    if not isinstance(value, (int, float)) or not value >= 0 or not math.isfinite(value):
        raise AnfisError(f"ridge: must be a finite number >= 0, None or 'auto', got {ridge!r}")
    return _RidgeOptions(float(value), None, ridge_target == "pooled")


class _HybridEpoch:
    """Least squares on the consequents + normalised gradient step on the premises."""

    def __init__(
        self,
        model: ANFIS,
        X: Tensor,
        y: Tensor,
        ridge: _RidgeOptions,
        X_check: Tensor | None = None,
        y_check: Tensor | None = None,
        premise_space: PremiseSpace = "free",
    ) -> None:
        self.model = model
        self.in_matlab_space = premise_space == "matlab"
        self.X = X
        self.y = y
        self.ridge = ridge
        self.X_check = X_check
        self.y_check = y_check
        self.pool = (
            pooling_matrix(model.consequent_mask, model.consequents.dtype)
            if ridge.is_pooled
            else None
        )
        self.ridge_used = ridge.value
        self.params = model.premise_parameters()
        self.grads: tuple[Tensor | None, ...] | None = None
        self.mf_params: PremiseValues | None = None
        self.check_degrees: Tensor | None = None
        # fixed for the run: [X, 1] of both data sets, and the consequents' shape
        self.x1 = _with_ones(X)
        self.x1_check = _with_ones(X_check) if X_check is not None else None
        self.cons_shape = tuple(model.consequents.shape)

    def evaluate(self) -> float:
        """Least squares for the consequents (stored in the model); the training RMSE."""
        m = self.model
        self.mf_params, self.params = _premise_graph(m, self.in_matlab_space)
        mu = m.degrees(self.X, self.mf_params)  # the one graph the premise gradient needs
        self.check_degrees = None
        # without `grid_output`, the output needs (w, wbar) of the graph: formed once, and the
        # least squares takes the detached wbar from it
        firing = None if m.uses_grid_output else m.firing(mu)
        with torch.no_grad():
            gram, rhs = _consequent_normal_equations(
                m,
                mu.detach(),
                self.X,
                self.y,
                x1=self.x1,
                wbar=None if firing is None else firing[1].detach(),
            )
            if self.ridge.grid is not None:
                mu_c = self._check_degrees()
                A_c = m.design_matrix(self.X_check, m.normalized_firing(mu_c), self.x1_check)
                choice = choose_ridge(gram, rhs, A_c, self.y_check, self.ridge.grid, pool=self.pool)
                theta = choice.theta
                self.ridge_used = float(choice.ridge)
            else:
                theta = solve_normal_equations(gram, rhs, ridge=self.ridge.value, pool=self.pool)
            if m.is_all_linear:  # every parameter is an unknown: no scatter (and no mask sync)
                m.consequents.copy_(theta.view(self.cons_shape))
            else:
                m.consequents.copy_(scatter_solution(theta, m.consequent_mask))
        cons = m.effective_consequents().detach()
        out = m.output_from_degrees(mu, self.X, cons, self.x1, firing=firing)
        sse = (out - self.y).square().sum()
        if self.params and sse.requires_grad:
            self.grads = torch.autograd.grad(sse, self.params, allow_unused=True)
        return math.sqrt(float(sse.detach()) / self.y.numel())  # over all N K values

    def _check_degrees(self) -> Tensor:
        """MF degrees of the checking data under this epoch's premises (computed once)."""
        if self.check_degrees is None:
            with torch.no_grad():
                self.check_degrees = self.model.degrees(self.X_check, self.mf_params)
        return self.check_degrees

    def check_rmse(self) -> float:
        """Checking RMSE of the model `evaluate` just solved."""
        with torch.no_grad():
            out = self.check_output(self.X_check)  # type: ignore[arg-type]
            return float((out - self.y_check).square().mean().sqrt())

    def check_output(self, X_check: Tensor) -> Tensor:
        """Outputs for checking data of the model `evaluate` just solved (MF mapping reused)."""
        m = self.model
        with torch.no_grad():
            if X_check is self.X_check:
                return m.output_from_degrees(
                    self._check_degrees(), X_check, m.effective_consequents(), self.x1_check
                )
            mu = m.degrees(X_check, self.mf_params)
            return m.output_from_degrees(mu, X_check, m.effective_consequents())

    def step(self, step_size: float) -> None:
        if not self.grads:
            return
        pairs = [(p, g) for p, g in zip(self.params, self.grads, strict=True) if g is not None]
        if not pairs:
            return
        params, grads = [p for p, _ in pairs], [g for _, g in pairs]
        norm = float(torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads))))
        if not norm > 0:
            return
        with torch.no_grad():
            torch._foreach_add_(params, grads, alpha=-step_size / norm)
        if self.in_matlab_space:
            self.model.set_premise_values(self.mf_params, project=True)  # type: ignore[arg-type]


class _FusedHybridEpoch(_HybridEpoch):
    """The hybrid epoch of a full-grid model, its premise gradient in closed form.

    For the rule bases of `ANFIS.has_grid_rule_base` (every combination of one MF per input,
    product AND, "wtaver", one output MF per rule) with one MF type for all inputs, the output
    y = sum_r wbar_r z_r, wbar_r = prod_i nbar_i,r_i, nbar_i,j = mu_i,j / s_i (s_i = sum_j
    mu_i,j), has the derivative

        dy / dmu_i,j = (Q_i,j - y) / s_i,   Q_i,j = sum_{r: r_i = j} z_r prod_{k != i} nbar_k,r_k,

    where Q_i is the rule outputs contracted with the other inputs' nbar: the contraction with
    the inputs after i is `grid_output`'s factorisation (one matrix product for the last
    input and [x, 1], then one contraction per input), that with the inputs before i one
    more contraction with their outer product. With the registry's closed-form MF derivative
    (`MFType.value_and_grad`) and the chain rule of the free reparametrisation
    (`MFType.from_free_with_slope`, else `MFType.free_vjp`) the premise gradient then needs
    no autograd graph; a type without one takes autograd through its MF layer alone. Training
    and checking rows share one pass through the MF layer. The values are those of
    `_HybridEpoch` to rounding, in about a hundred tensor operations instead of several
    hundred: on small problems the operations' fixed cost, not their arithmetic, is the
    epoch's time.

    Every tensor of the epoch keeps the samples on its LAST axis ((n_inputs, K, N + Nc) for
    the degrees, (R, N + Nc) for the firing strengths, (P, N + Nc) for the transposed design
    matrix): products, sums over MFs or rules and the contraction with the MF derivative then
    run over contiguous rows of samples. With the samples first, the small trailing axes (2-4
    MFs, 2-5 columns, 2-3 MF parameters) make broadcasts, stacks and reductions 5-35x slower
    per element on the CPU (docs/decisions.md).
    """

    def __init__(
        self,
        model: ANFIS,
        X: Tensor,
        y: Tensor,
        ridge: _RidgeOptions,
        X_check: Tensor | None = None,
        y_check: Tensor | None = None,
        premise_space: PremiseSpace = "free",
    ) -> None:
        super().__init__(model, X, y, ridge, X_check, y_check, premise_space)
        self.mf_type: MFType = model.uniform_mf  # type: ignore[assignment]  # see `applies`
        n = self.n_train = X.shape[0]
        self.n_mfs = model.n_mfs[0]
        has_check = X_check is not None
        X_all = torch.cat([X, X_check]) if has_check else X  # type: ignore[list-item]
        self.y_all = torch.cat([y, y_check]) if has_check else y  # type: ignore[list-item]
        # samples on the last axis throughout (inputs, MFs, samples): every product and sum is
        # then over contiguous rows of samples, where small trailing axes are slow on the CPU
        self.x_all = X_all.mT.unsqueeze(-2)  # (n_inputs, 1, N + Nc), against (n_inputs, K, 1)
        self.is_linear = model.is_all_linear
        ones = torch.ones_like(X_all[:, :1])
        cols = torch.cat([X_all, ones], dim=-1) if self.is_linear else ones
        self.cols = cols.mT.contiguous()  # (n_cols, N + Nc): [x, 1] (linear) or 1 (constant)
        self.cols_all = cols  # (N + Nc, n_cols), for the checking part of ridge="auto"
        # rows 0 / 1: which samples are training / checking ones (both SSEs in one product)
        self.split = torch.zeros(2, X_all.shape[0], dtype=X.dtype, device=X.device)
        self.split[0, :n] = 1.0
        self.split[1, n:] = 1.0
        self.has_check = has_check
        n_p = model.n_consequent_params
        self.uses_grid_gram = n * n_p * n_p >= _GRID_GRAM_MIN_WORK
        if self.uses_grid_gram:  # the Grid Gram's column factors, fixed for the run
            cols_t = self.cols[:, :n]
            self.column_pairs = _pair_products_t(cols_t) if self.is_linear else cols_t
            self.tail = cols_t * y
        self.frees = [module.free[self.mf_type.name] for module in model.mfs]
        # 0-d constants: a Python number in `torch.where` costs a tensor per call
        self.mid = torch.as_tensor(model.mid_range(y), dtype=X.dtype, device=X.device)
        self.zero = torch.zeros((), dtype=X.dtype, device=X.device)
        self.one = torch.ones((), dtype=X.dtype, device=X.device)
        self.tiny = torch.finfo(X.dtype).tiny  # `has_fired`'s threshold
        self.outputs: Tensor | None = None  # (N + Nc,) outputs of the last evaluated model
        self.last_check_rmse = math.nan
        self.grad_parts: list[Tensor] = []
        self.grad: Tensor | None = None
        self.grad_norm = 0.0
        self.values: Tensor | None = None

    def _training_part(self, t: Tensor) -> Tensor:
        """The training samples (the first N on the last axis) of `t`.

        Without checking data that is `t` itself, not a view: on small tensors each operation
        counts.
        """
        return t[..., : self.n_train] if self.has_check else t

    @staticmethod
    def applies(model: ANFIS) -> bool:
        """Whether the model's rule base and MFs are of the kind this epoch handles."""
        return (
            model.batch_size is None
            and model.n_outputs == 1
            and model.uniform_mf is not None
            and model.has_grid_rule_base
        )

    def evaluate(self) -> float:
        t, n, part = self.mf_type, self.n_train, self._training_part
        k, n_in = self.n_mfs, len(self.frees)
        with torch.no_grad():
            free = torch.stack(self.frees)  # (n_inputs, K, P)
            params, slope = t.from_free_with_slope(free)
            p_col = params.unsqueeze(-2)  # (n_inputs, K, 1, P) against the samples
            if t.value_and_grad is not None:
                mu, dmu = t.value_and_grad(self.x_all, p_col)  # (n_in, K, M), (P, n_in, K, M)
            else:
                mu, dmu = t.fn(self.x_all, p_col), None
            s = mu.sum(dim=-2, keepdim=True)  # (n_inputs, 1, N + Nc)
            # the total firing strength of a sample is prod_i s_i: where every one is a normal
            # number (`has_fired`; the usual case, one check) no sample needs the unfired mask
            total = s.prod(dim=0).squeeze(0)
            if float(total.amin()) >= self.tiny:
                fired = None
            else:
                fired = total > 0
                s = torch.where(s > 0, s, self.one)
            nbar = mu / s
            per_input = nbar.unbind(0)  # each (K, N + Nc)
            prefix: list[Tensor] = [per_input[0]]  # prefix[i]: products over inputs 0..i
            needs_wbar = not self.uses_grid_gram or self.ridge.grid is not None
            for i in range(1, n_in if needs_wbar else n_in - 1):
                prefix.append(_outer_t(prefix[-1], per_input[i]))
            theta = self._solve(nbar, prefix[-1] if needs_wbar else None)
            cols = self.cols
            n_cols = cols.shape[0]
            if n_in == 1:
                q_last = theta.view(k, n_cols) @ cols  # (K, N + Nc): the rule outputs
                y_raw = (q_last * per_input[0]).sum(dim=0)
                q = []
            else:
                # grid_output's factorisation: E_i (K**(i+1), N + Nc) is the rule outputs
                # contracted with the inputs after i; Q_i = E_i contracted with those before
                theta_r = theta.view(-1, k * n_cols)  # rows (j_0..j_{n-2}), cols (j_{n-1}, c)
                e = theta_r @ _outer_t(per_input[-1], cols)
                q = [e]  # E_{n-2}, then E_{n-3}, ..., E_0
                for i in range(n_in - 2, 0, -1):
                    e = (e.view(-1, k, e.shape[-1]) * per_input[i]).sum(dim=1)
                    q.append(e)
                y_raw = (e * per_input[0]).sum(dim=0)
                q.reverse()  # E_0, ..., E_{n-2}
            out = y_raw if fired is None else torch.where(fired, y_raw, self.mid)
            self.outputs = out
            err = out - self.y_all
            sse = self.split @ (err * err)  # (train, check)
            err = part(err)
            # d sse / d mu (n_inputs, K, N), halved (the step is normalised); 0 for samples
            # where no rule fires (their output is a constant)
            for i in range(1, n_in - 1):
                e_i = part(q[i]).view(-1, k, n)
                q[i] = (part(prefix[i - 1]).unsqueeze(1) * e_i).sum(dim=0)
            if n_in == 1:
                q.append(part(q_last))
            else:
                q[0] = part(q[0])
                v = (theta_r.T @ part(prefix[n_in - 2])).view(k, n_cols, n)
                q.append((v * part(cols)).sum(dim=1))
            if fired is not None:
                err = torch.where(part(fired), err, self.zero)
            coef = err / part(s)  # (n_inputs, 1, N)
            g_mu = (torch.stack(q) - part(y_raw)) * coef
            if dmu is not None:
                grad = (part(dmu) * g_mu).sum(dim=-1).permute(1, 2, 0)  # d sse / d params
                if not self.in_matlab_space:
                    grad = grad * slope if slope is not None else t.free_vjp(free, grad)
            else:
                grad = self._autograd_premise_grad(free, params, g_mu)
            sse_train, sse_check, norm = torch.cat(
                [sse, torch.linalg.vector_norm(grad).view(1)]
            ).tolist()
        self.grad, self.grad_norm, self.values = grad, norm, params
        self.grad_parts = list(grad.unbind(0))
        if self.X_check is not None:
            self.last_check_rmse = math.sqrt(sse_check / (self.y_all.shape[0] - n))
        return math.sqrt(sse_train / n)

    def _solve(self, nbar: Tensor, wbar: Tensor | None) -> Tensor:
        """The consequents' least squares (stored in the model); the solution (P,).

        Args:
            nbar: (n_inputs, K, N + Nc) normalised degrees.
            wbar: (R, N + Nc) normalised firing strengths, or None (Grid Gram, fixed ridge).
        """
        m, part = self.model, self._training_part
        if wbar is not None:  # the transposed design matrix (P, N + Nc), rows (rule, column)
            A_t = _outer_t(wbar, self.cols)
        if self.uses_grid_gram:
            gram, rhs = _grid_normal_equations_t(part(nbar), self.column_pairs, self.tail)
        else:
            A = part(A_t)
            gram, rhs = A @ A.T, A @ self.y  # `normal_equations`, without its no_grad wrapper
        if self.ridge.grid is not None:
            A_c = A_t[:, self.n_train :].T
            choice = choose_ridge(gram, rhs, A_c, self.y_check, self.ridge.grid, pool=self.pool)
            theta = choice.theta
            self.ridge_used = float(choice.ridge)
        elif self.pool is None:
            theta = _solve_one(gram, rhs, self.ridge.value)  # `solve_normal_equations`' core
        else:
            theta = solve_normal_equations(gram, rhs, ridge=self.ridge.value, pool=self.pool)
        if self.is_linear:
            m.consequents.copy_(theta.view(self.cons_shape))
        else:
            m.consequents.copy_(scatter_solution(theta, m.consequent_mask))
        return theta

    def _autograd_premise_grad(self, free: Tensor, params: Tensor, g_mu: Tensor) -> Tensor:
        """The premise gradient by autograd through the MF layer (types with no closed form)."""
        t = self.mf_type
        with torch.enable_grad():
            leaf = (params if self.in_matlab_space else free).detach().requires_grad_()
            p = leaf if self.in_matlab_space else t.from_free(leaf)
            degrees = t.fn(self._training_part(self.x_all), p.unsqueeze(-2))
            (grad,) = torch.autograd.grad(degrees, leaf, g_mu)
        return grad

    def check_rmse(self) -> float:
        """Checking RMSE of the model `evaluate` just solved (computed there)."""
        return self.last_check_rmse

    def check_output(self, X_check: Tensor) -> Tensor:
        """Outputs for checking data of the model `evaluate` just solved."""
        if X_check is self.X_check and self.outputs is not None:
            return self.outputs[self.n_train :]
        m = self.model
        with torch.no_grad():
            return m.output_from_degrees(m.degrees(X_check, self.values), X_check, m.consequents)

    def step(self, step_size: float) -> None:
        norm = self.grad_norm
        if not norm > 0:
            return
        with torch.no_grad():
            if self.in_matlab_space:
                values = self.values - (step_size / norm) * self.grad  # type: ignore[operator]
                self.model.set_premise_values(values, project=True)
            else:
                torch._foreach_add_(self.frees, self.grad_parts, alpha=-step_size / norm)


def _hybrid_epoch_class(model: ANFIS) -> type[_HybridEpoch]:
    """The fused closed-form epoch where it applies, else the general autograd one."""
    return _FusedHybridEpoch if _FusedHybridEpoch.applies(model) else _HybridEpoch


def _premise_graph(
    model: ANFIS, in_matlab_space: bool
) -> tuple[PremiseValues | None, list[Tensor]]:
    """The MF parameters to evaluate the degrees with, and the leaves of the premise step.

    In MATLAB's space the model's MATLAB MF parameters become new autograd leaves (returned
    twice: as `_degrees_of` takes them and as a list); in the free space the parameters are
    `_stacked_mf_params` (None: the stored ones) and the leaves the module's parameters.
    """
    if not in_matlab_space:
        stacked = model.premise_values() if model.uniform_mf is not None else None
        return stacked, model.premise_parameters()
    with torch.no_grad():
        values = model.premise_values()
    leaves = [v.requires_grad_() for v in _leaves_of(values)]
    return values, leaves


def _check_premise_space(premise_space: str) -> None:
    if premise_space not in PREMISE_SPACES:
        raise AnfisError(
            f"premise_space: must be one of {', '.join(PREMISE_SPACES)}, got {premise_space!r}"
        )


def _targets(model: ANFIS, y: Tensor, n: int, name: str, batch_dims: int = 0) -> Tensor:
    """Checked targets in the trainers' layout: (*B, N), or (*B, K, N) for K > 1 outputs.

    Users give (*B, N, K), as scikit-learn does; the trainers put the output axis before the
    samples, where the model's `output_from_degrees` has it: a batch axis of layers 4-5 and of
    the least squares (one Gram, K right-hand sides).
    """
    y = check_targets(y, n, name=name, batch_dims=batch_dims, n_outputs=model.n_outputs)
    return y if model.n_outputs == 1 else y.transpose(-1, -2).contiguous()


def _per_model_sse(out: Tensor, y: Tensor, w: Tensor) -> Tensor:
    """(B,) sum_n w_n r_n^2 per model; with K outputs r_n^2 is the mean over the outputs.

    Args:
        out: (B, N) or (B, K, N) outputs.
        y: targets, shaped as `out`.
        w: (B, N) sample weights.
    """
    sq = (out - y).square()
    if sq.ndim > w.ndim:
        sq = sq.mean(dim=-2)
    return (sq * w).sum(dim=-1)


def _with_ones(X: Tensor) -> Tensor:
    """[X, 1] (..., N, n_inputs + 1)."""
    return torch.cat([X, torch.ones_like(X[..., :1])], dim=-1)


class _OptimEpoch:
    """One epoch of a torch optimiser on all parameters (full batch or mini-batches)."""

    def __init__(
        self,
        model: ANFIS,
        X: Tensor,
        y: Tensor,
        optimizer: torch.optim.Optimizer,
        batch_size: int | None,
        gen: torch.Generator,
        X_check: Tensor | None = None,
        y_check: Tensor | None = None,
    ) -> None:
        if batch_size is not None and batch_size < 1:
            raise AnfisError(f"batch_size: must be >= 1, got {batch_size}")
        self.model = model
        self.X = X
        self.y = y
        self.optimizer = optimizer
        self.batch_size = batch_size if batch_size and batch_size < X.shape[0] else None
        self.gen = gen
        self.pending: Tensor | None = None
        self.x1 = _with_ones(X) if self.batch_size is None else None
        self.X_check, self.y_check = X_check, y_check
        self.x1_check = _with_ones(X_check) if X_check is not None else None

    def evaluate(self) -> float:
        """Training RMSE of the model as it stands (full batch: its gradient taken too)."""
        if self.batch_size is None:
            self.optimizer.zero_grad(set_to_none=True)
            loss = (self.model.predict(self.X, x1=self.x1) - self.y).square().mean()
            loss.backward()
            return math.sqrt(float(loss.detach()))
        with torch.no_grad():
            loss = (self.model.predict(self.X) - self.y).square().mean()
        return math.sqrt(float(loss))

    def check_rmse(self) -> float:
        """Checking RMSE of the model as it stands."""
        with torch.no_grad():
            out = self.model.predict(self.X_check, x1=self.x1_check)  # type: ignore[arg-type]
            return float((out - self.y_check).square().mean().sqrt())

    def step(self, step_size: float) -> None:
        if self.batch_size is None:
            self.optimizer.step()
            return
        n = self.X.shape[0]
        order = torch.randperm(n, generator=self.gen).to(self.X.device)
        for start in range(0, n, self.batch_size):
            idx = order[start : start + self.batch_size]
            self.optimizer.zero_grad(set_to_none=True)
            out = self.model.predict(self.X[idx])
            (out - self.y[..., idx]).square().mean().backward()
            self.optimizer.step()


def _make_optimizer(
    method: str, params: Iterator[nn.Parameter], lr: float, kwargs: dict[str, Any] | None
) -> torch.optim.Optimizer:
    names = {
        n.lower(): getattr(torch.optim, n)
        for n in dir(torch.optim)
        if isinstance(getattr(torch.optim, n), type)
        and issubclass(getattr(torch.optim, n), torch.optim.Optimizer)
        and n != "Optimizer"
    }
    cls = names.get(method.lower())
    if cls is None or method.lower() == "lbfgs":
        raise AnfisError(
            f"method: {method!r} is neither 'hybrid' nor a torch.optim optimiser; known: "
            f"{['hybrid', *sorted(k for k in names if k != 'lbfgs')]}"
        )
    return cls(params, lr=lr, **(kwargs or {}))


def _progress(it: range, enabled: bool, method: str, start: int, total: int) -> Any:
    if not enabled:
        return it
    from tqdm.auto import tqdm

    return tqdm(it, desc=f"anfis {method}", initial=start, total=total, leave=False)


def _summary_writer(log_dir: str | os.PathLike[str] | None) -> Any:
    if log_dir is None:
        return None
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(log_dir))


# ------------------------------------------------------------------------------------------
# The one training loop (fit: one model; fit_batched: B models)
# ------------------------------------------------------------------------------------------


class _EpochErrors(NamedTuple):
    """One epoch's per-model results: training RMSE, checking RMSE, relative ridge.

    `check` is None without checking data and `ridge` None for torch optimisers; entries of
    models that stopped are NaN.
    """

    train: list[float]
    check: list[float] | None
    ridge: list[float] | None


class _Epochs(Protocol):
    """One epoch of B models: evaluate (hybrid: least squares first), then step the premises."""

    def evaluate(self, active: list[bool]) -> _EpochErrors: ...

    def step(self, steps: list[float], active: list[bool]) -> None: ...


@dataclass
class _Run:
    """The state of a run of B models, which is what a checkpoint holds (one format).

    `best` holds the parameters (in `model.parameters()` order) of each model's kept epoch.
    """

    histories: list[History]
    rules: list[StepSizeRule]
    active: list[bool]
    best: list[Tensor]
    best_score: list[float]
    gen: torch.Generator
    optimizer: torch.optim.Optimizer | None
    next_epoch: int = 0

    @classmethod
    def start(cls, model: ANFIS, n_models: int, opts: TrainingOptions) -> _Run:
        params = list(model.parameters())
        optimizer = None
        if not opts.is_hybrid:
            optimizer = _make_optimizer(
                opts.method, iter(params), opts.step_size, opts.optimizer_kwargs
            )
        return cls(
            histories=[History(method=opts.method) for _ in range(n_models)],
            rules=[
                StepSizeRule(opts.step_size, opts.step_decrease, opts.step_increase)
                for _ in range(n_models)
            ],
            active=[True] * n_models,
            best=[p.detach().clone() for p in params],
            best_score=[math.inf] * n_models,
            gen=torch.Generator().manual_seed(int(opts.seed)),
            optimizer=optimizer,
        )

    def save(self, path: Path, model: nn.Module, fingerprint: str) -> None:
        payload = {
            "model": model.state_dict(),
            "optimizer": self.optimizer.state_dict() if self.optimizer is not None else None,
            "histories": [asdict(h) for h in self.histories],
            "rules": [asdict(r) for r in self.rules],
            "active": list(self.active),
            "best": self.best,
            "best_score": list(self.best_score),
            "next_epoch": self.next_epoch,
            "generator": self.gen.get_state(),
            "method": self.histories[0].method,
            "data_fingerprint": fingerprint,
        }
        atomic_torch_save(payload, path)

    def load(self, path: Path, model: nn.Module, fingerprint: str) -> None:
        try:
            payload = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as err:  # noqa: BLE001 - re-raised with the file name
            raise AnfisError(f"checkpoint {path}: cannot be read ({err})") from err
        if not isinstance(payload, dict):
            raise AnfisError(f"checkpoint {path}: is not a training checkpoint")
        check_checkpoint_matches(
            payload, path, fingerprint=fingerprint, method=self.histories[0].method
        )
        try:
            if len(payload["histories"]) != len(self.histories):
                raise AnfisError(
                    f"checkpoint {path}: holds {len(payload['histories'])} models, "
                    f"not {len(self.histories)}"
                )
            model.load_state_dict(payload["model"])
            if self.optimizer is not None and payload["optimizer"] is not None:
                self.optimizer.load_state_dict(payload["optimizer"])
            self.histories = [History(**h) for h in payload["histories"]]
            self.rules = [StepSizeRule(**r) for r in payload["rules"]]
            self.active = [bool(a) for a in payload["active"]]
            with torch.no_grad():
                torch._foreach_copy_(self.best, list(payload["best"]))
            self.best_score = [float(s) for s in payload["best_score"]]
            self.next_epoch = int(payload["next_epoch"])
            self.gen.set_state(payload["generator"])
        except (KeyError, RuntimeError, TypeError) as err:
            raise AnfisError(f"checkpoint {path}: does not match this run ({err})") from err


def _train(
    model: ANFIS, epochs: _Epochs, run: _Run, opts: TrainingOptions, fingerprint: str
) -> list[History]:
    """Run the epochs: validation, best-epoch keeping, divergence, checkpoints and logging.

    Each epoch evaluates every active model, records its errors, keeps the parameters of a
    model whose score (checking RMSE, else training RMSE) improved, stops a model at the error
    goal, and steps the others (hybrid: then MATLAB's step-size rule). A non-finite training
    RMSE restores every model's best parameters and raises. At the end each model holds the
    parameters of its kept epoch.
    """
    ckpt = Path(opts.checkpoint_path) if opts.checkpoint_path is not None else None
    if opts.resume and ckpt is not None and ckpt.exists():
        run.load(ckpt, model, fingerprint)
        _log.info("resumed from %s at epoch %d", ckpt, run.next_epoch)
    params = list(model.parameters())
    batched = model.batch_size is not None
    writer = _summary_writer(opts.log_dir)
    label = opts.method if not batched else f"{opts.method} x{model.batch_size}"
    try:
        for epoch in _progress(
            range(run.next_epoch, opts.epochs), opts.progress, label, run.next_epoch, opts.epochs
        ):
            if not any(run.active):
                break
            steps = [r.step_size for r in run.rules] if opts.is_hybrid else None
            if run.optimizer is not None:
                steps = [run.optimizer.param_groups[0]["lr"]] * len(run.rules)
            errors = epochs.evaluate(run.active)
            improved = _record(run, errors, steps, epoch, writer, batched)  # type: ignore[arg-type]
            _copy_where(run.best, params, improved, batched)
            diverged = [
                b for b, a in enumerate(run.active) if a and not math.isfinite(errors.train[b])
            ]
            if diverged:
                _restore_best(run, params, batched)
                b = diverged[0]
                who = f" of model {b}" if batched else ""
                raise AnfisError(
                    f"training{who} diverged at epoch {epoch}: RMSE {errors.train[b]}; the "
                    f"model keeps its best parameters (epoch {run.histories[b].best_epoch})"
                )
            run.next_epoch = epoch + 1
            for b, h in enumerate(run.histories):
                if run.active[b] and errors.train[b] <= opts.error_goal:
                    h.stopped_at_goal = True
                    run.active[b] = False
            if not any(run.active):
                break
            epochs.step(
                [r.step_size if a else 0.0 for r, a in zip(run.rules, run.active, strict=True)],
                run.active,
            )
            if opts.is_hybrid:
                for rule, h, a in zip(run.rules, run.histories, run.active, strict=True):
                    if a:
                        rule.update(h.train_rmse, len(h.train_rmse) - 1)
            if ckpt is not None and run.next_epoch % opts.checkpoint_every == 0:
                run.save(ckpt, model, fingerprint)
    finally:
        if writer is not None:
            writer.close()
    if ckpt is not None:  # the training state (last parameters), so resume continues the run
        run.save(ckpt, model, fingerprint)
    _restore_best(run, params, batched)
    return run.histories


def _record(
    run: _Run,
    errors: _EpochErrors,
    steps: list[float],
    epoch: int,
    writer: Any,
    batched: bool,
) -> list[bool]:
    """Append the epoch to the active models' histories and logs; which models improved."""
    improved = []
    for b, h in enumerate(run.histories):
        score = errors.check[b] if errors.check is not None else errors.train[b]
        better = run.active[b] and math.isfinite(score) and score < run.best_score[b]
        improved.append(better)
        if not run.active[b]:
            continue
        h.train_rmse.append(errors.train[b])
        h.step_size.append(steps[b])
        values = {"rmse/train": errors.train[b], "step_size": steps[b]}
        if errors.check is not None:
            h.check_rmse.append(errors.check[b])
            values["rmse/check"] = errors.check[b]
        if errors.ridge is not None:
            h.ridge.append(errors.ridge[b])
            values["ridge"] = errors.ridge[b]
        if better:
            run.best_score[b] = score
            h.best_epoch = len(h.train_rmse) - 1
        if writer is not None:
            for tag, value in values.items():
                writer.add_scalar(f"{tag}/{b}" if batched else tag, value, epoch)
    return improved


def _copy_where(dst: list[Tensor], src: list[Tensor], which: list[bool], batched: bool) -> None:
    """Copy src into dst for the models in `which` (all parameters of an unbatched model)."""
    if not any(which):
        return
    with torch.no_grad():
        if not batched or all(which):
            torch._foreach_copy_(dst, src)
            return
        mask = torch.tensor(which, device=src[0].device)
        for d, s in zip(dst, src, strict=True):
            d.copy_(torch.where(mask.view(-1, *([1] * (s.ndim - 1))), s, d))


def _restore_best(run: _Run, params: list[Tensor], batched: bool) -> None:
    """Put each model's kept parameters back (models with no kept epoch keep theirs)."""
    _copy_where(params, run.best, [h.best_epoch >= 0 for h in run.histories], batched)


class _Members:
    """Single-model epochs driven as one `_Epochs`: `fit` (one), `fit_batched` on the CPU.

    The members of a batch are `ANFIS.member` views, so each member's epoch trains the batch's
    parameters in place.
    """

    def __init__(self, members: Sequence[_HybridEpoch | _OptimEpoch]) -> None:
        self.members = list(members)

    def evaluate(self, active: list[bool]) -> _EpochErrors:
        nan = [math.nan] * len(self.members)
        train, check, ridge = list(nan), list(nan), list(nan)
        for b, e in enumerate(self.members):
            if active[b]:
                train[b] = e.evaluate()
                check[b] = e.check_rmse() if e.X_check is not None else math.nan
                ridge[b] = getattr(e, "ridge_used", math.nan)
        first = self.members[0]
        return _EpochErrors(
            train,
            check if first.X_check is not None else None,
            ridge if isinstance(first, _HybridEpoch) else None,
        )

    def step(self, steps: list[float], active: list[bool]) -> None:
        for e, s, a in zip(self.members, steps, active, strict=True):
            if a:
                e.step(s)


# ------------------------------------------------------------------------------------------
# Checkpoint files and fold batches
# ------------------------------------------------------------------------------------------


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> None:
    """`torch.save` to a temporary file in the same folder, then rename over `path`."""
    with atomic_path(path, make_parents=True) as tmp:
        torch.save(obj, tmp)


class FoldBatch(NamedTuple):
    """Folds packed as one model batch (padded to the largest fold; weights 0 mark padding).

    Attributes:
        X: (B, N, n_inputs) training inputs of each fold.
        y: (B, N) training targets.
        weight: (B, N) 1 for real samples, 0 for padding.
        X_check: (B, Nc, n_inputs) held-out inputs of each fold.
        y_check: (B, Nc) held-out targets.
        check_weight: (B, Nc) 1 for real samples, 0 for padding.
    """

    X: Tensor
    y: Tensor
    weight: Tensor
    X_check: Tensor
    y_check: Tensor
    check_weight: Tensor


def pack_folds(X: Tensor, y: Tensor, folds: Sequence[tuple[Tensor, Tensor]]) -> FoldBatch:
    """Gather the (train, test) index pairs of `kfold_indices` into one padded batch.

    Padding repeats a fold's first sample with weight 0, so it changes no result.

    Args:
        X: (N, n_inputs) all inputs.
        y: (N,) all targets, or (N, K) for K outputs.
        folds: (train, test) index pairs.

    Returns:
        A `FoldBatch` with B = len(folds).

    Raises:
        DataError: for bad X or y, or an empty training part.
    """
    X = check_inputs(X, name="X")
    y = check_targets(y, X.shape[0], name="y", n_outputs=None)
    if len(folds) == 0:
        raise DataError("folds: need at least one (train, test) pair")

    def pad(parts: list[Tensor], name: str) -> tuple[Tensor, Tensor]:
        n = max(len(p) for p in parts)
        idx = torch.zeros(len(parts), max(n, 1), dtype=torch.long)
        w = torch.zeros(len(parts), max(n, 1), dtype=X.dtype)
        for b, part in enumerate(parts):
            if len(part) == 0 and name == "train":
                raise DataError(f"folds[{b}]: the training part is empty")
            if len(part):
                idx[b, : len(part)] = part
                idx[b, len(part) :] = part[0]
                w[b, : len(part)] = 1.0
        return idx.to(X.device), w.to(X.device)

    tr, w = pad([f[0] for f in folds], "train")
    te, wc = pad([f[1] for f in folds], "test")
    return FoldBatch(X[tr], y[tr], w, X[te], y[te], wc)


def fit_batched(
    model: ANFIS,
    X: Tensor,
    y: Tensor,
    *,
    X_check: Tensor | None = None,
    y_check: Tensor | None = None,
    weight: Tensor | None = None,
    check_weight: Tensor | None = None,
    **options: Any,
) -> list[History]:
    """Train a batch of B models of one structure at once.

    Each model b is trained on its own data X[b], y[b] exactly as `fit` would (hybrid: its own
    least squares, its own normalised gradient step and step-size rule, its own chkFIS and
    error goal), in the same training loop. On the CPU, hybrid learning of full-grid models
    with 0/1 weights runs model by model (`fit`'s closed-form epoch on each model's own rows,
    through `ANFIS.member`: the systems share no work, and one model's working set stays in
    the caches); otherwise the work is done by batched tensor operations. Use `ANFIS.stack` to
    build the batch, `kfold_indices` + `pack_folds` for cross-validation, and
    `model.select(b)` to take one model out.

    Args:
        model: a batched ANFIS (`batch_size` = B); trained in place, keeping each model's best.
        X: (B, N, n_inputs) training inputs.
        y: (B, N) targets; (B, N, K) for a model with K outputs.
        X_check: (B, Nc, n_inputs) checking inputs, or None.
        y_check: (B, Nc) (or (B, Nc, K)) checking targets, or None.
        weight: (B, N) sample weights (0 = padding), or None.
        check_weight: (B, Nc) checking-sample weights, or None.
        **options: the fields of `TrainingOptions` (torch optimisers: full batch only; the
            per-model losses are summed, so element-wise optimisers such as Adam treat the
            models independently; ridge="auto": padded checking samples take no part).

    Returns:
        One `History` per model.

    Raises:
        DataError: for bad data or a model that is not a batch of B.
        AnfisError: for an unknown method or bad options; for a model that diverges (every
            model then holds its best parameters).
    """
    opts = TrainingOptions.of(options, "fit_batched")
    if opts.batch_size is not None:
        raise AnfisError("batch_size: fit_batched trains on the full batch; leave it None")
    B = model.batch_size
    if B is None:
        raise DataError("model: fit_batched needs a batched ANFIS (see ANFIS.stack)")
    data = _check_batch_data(model, X, y, X_check, y_check, weight, check_weight)
    if opts.is_hybrid and bool((data.weight.sum(dim=-1) < model.n_consequent_params).any()):
        raise DataError(
            f"X: some model has {int(data.weight.sum(dim=-1).min())} samples, fewer than the "
            f"{model.n_consequent_params} consequent parameters"
        )
    ridge_opts = _ridge_options(
        opts,
        model.consequents.dtype,
        has_check=data.X_check is not None,
        n_outputs=model.n_outputs,
    )
    run = _Run.start(model, B, opts)
    if opts.is_hybrid and _members_apply(model, data):
        epochs: _Epochs = _member_epochs(model, data, ridge_opts, opts.premise_space)
    elif opts.is_hybrid:
        epochs = _BatchedHybridEpochs(model, data, ridge_opts, opts.premise_space)
    else:
        epochs = _BatchedOptimEpochs(model, data, run.optimizer)  # type: ignore[arg-type]
    fingerprint = ""
    if opts.checkpoint_path is not None:
        fingerprint = data_fingerprint(data.X, data.y, data.weight, data.X_check, data.y_check)
    return _train(model, epochs, run, opts, fingerprint)


def _check_batch_data(
    model: ANFIS,
    X: Tensor,
    y: Tensor,
    X_check: Tensor | None,
    y_check: Tensor | None,
    weight: Tensor | None,
    check_weight: Tensor | None,
) -> FoldBatch:
    """The validated data of `fit_batched` (checking fields None without checking data)."""
    B, dtype = model.batch_size, model.consequents.dtype
    X = check_inputs(X, name="X", n_inputs=model.n_inputs, dtype=dtype, batch_dims=1)
    if X.shape[0] != B:
        raise DataError(f"X: leading dim {X.shape[0]} differs from the batch size {B}")
    y = _targets(model, y, X.shape[1], "y", batch_dims=1)
    if y.shape[0] != B:
        raise DataError(f"y: leading dim {y.shape[0]} differs from the batch size {B}")
    w = _check_weight(weight, X[..., 0], "weight")
    if (X_check is None) != (y_check is None):
        raise DataError("X_check, y_check: give both or neither")
    wc = None
    if X_check is not None:
        X_check = check_inputs(
            X_check, name="X_check", n_inputs=model.n_inputs, dtype=dtype, batch_dims=1
        )
        y_check = _targets(model, y_check, X_check.shape[1], "y_check", batch_dims=1)
        if X_check.shape[0] != B or y_check.shape[0] != B:
            raise DataError(f"X_check, y_check: leading dim must be the batch size {B}")
        wc = _check_weight(check_weight, X_check[..., 0], "check_weight")
    return FoldBatch(X, y, w, X_check, y_check, wc)  # type: ignore[arg-type]


def _members_apply(model: ANFIS, data: FoldBatch) -> bool:
    """Whether `fit_batched` trains model by model with `fit`'s closed-form epoch."""
    weights = [data.weight] if data.check_weight is None else [data.weight, data.check_weight]
    return (
        data.X.device.type == "cpu"
        and _FusedHybridEpoch.applies(model.member(0))
        and all(bool(((w == 0) | (w == 1)).all()) for w in weights)
    )


def _member_epochs(
    model: ANFIS, data: FoldBatch, ridge: _RidgeOptions, premise_space: PremiseSpace
) -> _Members:
    """One closed-form epoch per model of the batch, each on its own rows (weight 1)."""
    epochs = []
    for b in range(model.batch_size):  # type: ignore[arg-type]
        rows = data.weight[b] > 0
        X_check = y_check = None
        if data.X_check is not None:
            kept = data.check_weight[b] > 0
            X_check, y_check = data.X_check[b][kept], data.y_check[b][..., kept]
        epochs.append(
            _FusedHybridEpoch(
                model.member(b),
                data.X[b][rows],
                data.y[b][..., rows],
                ridge,
                X_check,
                y_check,
                premise_space,
            )
        )
    return _Members(epochs)


def _check_rmse_batched(model: ANFIS, data: FoldBatch) -> list[float]:
    """Per-model weighted checking RMSE of the batch as it stands."""
    with torch.no_grad():
        wc = data.check_weight
        sse = _per_model_sse(model.predict(data.X_check), data.y_check, wc)
        return (sse / wc.sum(-1)).sqrt().cpu().double().tolist()


class _BatchedHybridEpochs:
    """Hybrid epochs of a batch as batched tensor operations (autograd premise gradient)."""

    def __init__(
        self, model: ANFIS, data: FoldBatch, ridge: _RidgeOptions, premise_space: PremiseSpace
    ) -> None:
        self.model, self.data, self.ridge, self.premise_space = model, data, ridge, premise_space
        dtype = model.consequents.dtype
        self.pool = pooling_matrix(model.consequent_mask, dtype) if ridge.is_pooled else None
        self.check_data = None
        if data.X_check is not None and ridge.grid is not None:
            self.check_data = (data.X_check, data.y_check, data.check_weight)
        self.premise = model.premise_parameters()
        self.n_eff = data.weight.sum(dim=-1)
        self.grads: tuple[Tensor | None, ...] = ()
        self.values: PremiseValues | None = None

    def evaluate(self, active: list[bool]) -> _EpochErrors:
        d = self.data
        sse, self.grads, ridges, self.values = _batched_hybrid_evaluate(
            self.model, d.X, d.y, d.weight, self.ridge, self.premise_space, self.pool,
            self.check_data,
        )  # fmt: skip
        B = len(active)
        ridge = ridges.tolist() if ridges is not None else [self.ridge.value] * B
        train = (sse / self.n_eff).sqrt().cpu().double().tolist()
        check = _check_rmse_batched(self.model, d) if d.X_check is not None else None
        return _EpochErrors(train, check, ridge)

    def step(self, steps: list[float], active: list[bool]) -> None:
        steps_t = torch.tensor(steps, dtype=self.model.consequents.dtype)
        if self.values is None:
            _batched_normalised_step(self.premise, self.grads, steps_t)
        else:
            _batched_normalised_step(_leaves_of(self.values), self.grads, steps_t)
            self.model.set_premise_values(self.values, project=True)


class _BatchedOptimEpochs:
    """Full-batch epochs of a torch optimiser on a batch (per-model losses summed)."""

    def __init__(self, model: ANFIS, data: FoldBatch, optimizer: torch.optim.Optimizer) -> None:
        self.model, self.data, self.optimizer = model, data, optimizer
        self.n_eff = data.weight.sum(dim=-1)
        self.params = list(model.parameters())

    def evaluate(self, active: list[bool]) -> _EpochErrors:
        d = self.data
        self.optimizer.zero_grad(set_to_none=True)
        sse = _per_model_sse(self.model.predict(d.X), d.y, d.weight)
        (sse / self.n_eff).sum().backward()
        train = (sse.detach() / self.n_eff).sqrt().cpu().double().tolist()
        check = _check_rmse_batched(self.model, d) if d.X_check is not None else None
        return _EpochErrors(train, check, None)

    def step(self, steps: list[float], active: list[bool]) -> None:
        if not all(active):
            keep = torch.tensor(active, device=self.params[0].device)
            for p in self.params:
                if p.grad is not None:
                    p.grad.mul_(keep.view(-1, *([1] * (p.ndim - 1))).to(p.dtype))
        self.optimizer.step()


def _check_weight(weight: Tensor | None, like: Tensor, name: str) -> Tensor:
    if weight is None:
        return torch.ones_like(like)
    if not isinstance(weight, Tensor) or weight.shape != like.shape:
        raise DataError(f"{name}: expected a tensor of shape {tuple(like.shape)}")
    if not bool(torch.isfinite(weight).all()) or bool((weight < 0).any()):
        raise DataError(f"{name}: must be finite and >= 0")
    if bool((weight.sum(dim=-1) <= 0).any()):
        raise DataError(f"{name}: some model has no sample with positive weight")
    return weight.to(like.dtype)


# Below this many multiply-adds of A^T A (N P^2), forming A and one matrix product is faster
# than `grid_normal_equations`' few dozen small operations (measured: Mackey-Glass, N P^2 =
# 3.2e6, 0.28 vs 0.60 ms; the paper-shaped problem, 6.4e8, 25 vs 10 ms).
_GRID_GRAM_MIN_WORK = 2e7


def _consequent_normal_equations(
    model: ANFIS,
    degrees: Tensor,
    X: Tensor,
    y: Tensor,
    weight: Tensor | None = None,
    x1: Tensor | None = None,
    wbar: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """(A^T W A, A^T W y) of the consequents' least squares from detached MF degrees.

    `x1` is the precomputed [X, 1] and `wbar` the normalised firing strengths of `degrees` when
    the caller has them, or None. With K > 1 outputs, y is (..., K, N) and the result is one
    Gram (..., 1, P, P) with K right-hand sides (..., K, P), which the solvers broadcast.

    A model batch on the CPU is solved model by model: the systems share no work, and one
    model's working set stays in the caches where the batch's does not (measured on 10 folds of
    8,820 rows x 64 rules: 122 ms one by one against 161 ms as one batched program).
    """
    n, p = X.shape[-2], model.n_consequent_params
    uses_grid_gram = model.has_grid_rule_base and n * p * p >= _GRID_GRAM_MIN_WORK
    if X.ndim == 3 and X.device.type == "cpu" and X.shape[0] > 1:
        if wbar is None and not uses_grid_gram:  # for the whole batch (per-model rule weights)
            wbar = model.normalized_firing(degrees)
        parts = [
            _consequent_normal_equations(
                model,
                degrees[b],
                X[b],
                y[b],
                None if weight is None else weight[b],
                None if x1 is None else x1[b],
                None if wbar is None else wbar[b],
            )
            for b in range(X.shape[0])
        ]
        return torch.stack([g for g, _ in parts]), torch.stack([r for _, r in parts])
    if model.n_outputs > 1:  # a size-1 output axis on the premise side: one Gram, K rhs
        degrees, X = degrees.unsqueeze(-4), X.unsqueeze(-3)
        x1 = None if x1 is None else x1.unsqueeze(-3)
        wbar = None if wbar is None else wbar.unsqueeze(-3)
        weight = None if weight is None else weight.unsqueeze(-2)
    if uses_grid_gram:
        return grid_normal_equations(
            model.normalized_degrees(degrees),
            X,
            y,
            is_linear=model.is_all_linear,
            sample_weight=weight,
        )
    if wbar is None:
        wbar = model.normalized_firing(degrees)
    if weight is None:
        return normal_equations(model.design_matrix(X, wbar, x1), y)
    # Sample weights enter as sqrt(w) on the rows; folding them into wbar before the outer
    # product avoids a pass over the (..., N, P) design matrix.
    root = weight.sqrt()
    return normal_equations(model.design_matrix(X, wbar * root.unsqueeze(-1)), y * root)


def _batched_hybrid_evaluate(
    model: ANFIS,
    X: Tensor,
    y: Tensor,
    w: Tensor,
    ridge: _RidgeOptions,
    premise_space: PremiseSpace,
    pool: Tensor | None,
    check_data: tuple[Tensor, Tensor, Tensor] | None,
) -> tuple[Tensor, tuple[Tensor | None, ...], Tensor | None, PremiseValues | None]:
    """Least squares per model; per-model SSE (B,), premise gradients, ridges, MATLAB values.

    The chosen ridges (B,) come with ridge="auto" (`check_data` = (X_check, y_check, weights));
    otherwise None. With `premise_space="matlab"` the gradients are those of the returned
    MATLAB parameter leaves (`_premise_graph`); with "free" those of the module parameters,
    and the values are None.
    """
    m = model
    params, premise = _premise_graph(m, premise_space == "matlab")
    values = params if premise_space == "matlab" else None
    mu = m.degrees(X, params)
    chosen = None
    with torch.no_grad():
        gram, rhs = _consequent_normal_equations(m, mu.detach(), X, y, w)
        if check_data is not None and ridge.grid is not None:
            Xc, yc, wc = check_data
            mu_c = m.degrees(Xc, params)
            A_c = m.design_matrix(Xc, m.normalized_firing(mu_c))
            choice = choose_ridge(gram, rhs, A_c, yc, ridge.grid, pool=pool, check_weight=wc)
            theta, chosen = choice.theta, choice.ridge.cpu()
        else:
            theta = solve_normal_equations(gram, rhs, ridge=ridge.value, pool=pool)
        m.consequents.copy_(scatter_solution(theta, m.consequent_mask))
    out = m.output_from_degrees(mu, X, m.effective_consequents().detach())
    sse = _per_model_sse(out, y, w)
    grads = torch.autograd.grad(sse.sum(), premise, allow_unused=True) if premise else ()
    return sse.detach(), grads, chosen, values


def _leaves_of(values: PremiseValues) -> list[Tensor]:
    """The tensors of `values` in the order of `_premise_graph`'s leaves."""
    if isinstance(values, Tensor):
        return [values]
    return [v for groups in values for v in groups.values()]


def _batched_normalised_step(
    params: Sequence[Tensor], grads: tuple[Tensor | None, ...], steps: Tensor
) -> None:
    """p_b -= step_b * g_b / ||g_b|| with one norm per model over all its premise parameters."""
    pairs = [(p, g) for p, g in zip(params, grads, strict=True) if g is not None]
    if not pairs:
        return
    B = steps.shape[0]
    sq = sum(g.reshape(B, -1).square().sum(dim=-1) for _, g in pairs)
    norm = sq.sqrt()
    scale = torch.where(norm > 0, steps.to(norm.device) / norm, torch.zeros_like(norm))
    with torch.no_grad():
        for p, g in pairs:
            p.sub_(g * scale.view(B, *([1] * (p.ndim - 1))))
