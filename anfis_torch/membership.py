"""Membership functions with MATLAB's names, parameter order and formulas, and their registry.

Each MATLAB type is one pure tensor function ``fn(x, params) -> degrees``:

- ``x`` has any shape ``(...)``;
- ``params`` has shape ``(..., P)`` in MATLAB ``.fis`` order; each parameter ``params[..., i]``
  broadcasts against ``x`` with the usual right-aligned rules, so the result has shape
  ``broadcast(x.shape, params.shape[:-1])``. For ``K`` MFs of one type evaluated at ``N`` points,
  pass ``x`` of shape ``(N, 1)`` and ``params`` of shape ``(K, P)`` to get ``(N, K)``.

The formulas are those of MATLAB's Fuzzy Logic Toolbox (its ``.m`` files and the C code of
``evalfis``), including the degenerate parameters MATLAB accepts: ``a == b`` or ``b == c`` in
``trimf``/``trapmf`` (step edges), ``a >= b`` in ``smf``/``zmf``/``pimf`` (a step at the mid
point), non-integer ``b`` in ``gbellmf``. Where GNU Octave's fuzzy-logic-toolkit 0.4.6 differs,
MATLAB rules: ``dsigmf`` is ``|f1 - f2|`` (MATLAB's ``dsigmf.m`` and ``evalfis``), Octave clips
``f1 - f2`` to [0, 1]; at ``x == a == b`` ``smf`` is 1 in MATLAB and 0 in Octave.

Crossed ``smf``/``zmf`` break points (``a > b``, and the pairs ``(a, b)``, ``(c, d)`` of
``pimf``) are MATLAB's step at the midpoint ``(a + b) / 2``: the functions compute it, and the
registry accepts it (:attr:`ParamRole.STEP`). The module stores such a pair as the equal pair
``(m, m)``, ``m = (a + b) / 2``, which is the same function, so that training keeps its break
points ordered; ``pimf`` still needs ``b <= c`` after that.

Every function is differentiable in ``x`` and ``params`` with finite gradients everywhere: the
branches are selected with ``torch.where`` on safe denominators, never patched in hooks.

The registry :data:`MF_TYPES` maps each type name to an :class:`MFType` holding the function,
the parameter names, the constraints (:meth:`MFType.validate`), a MATLAB ``genfis1``-style
grid initialisation (:meth:`MFType.init`) and a reparametrisation
(:meth:`MFType.to_free` / :meth:`MFType.from_free`) under which any real vector maps to valid
parameters. :class:`MembershipFunctions` is the ``nn.Module`` holding the MFs of one input.

Example:
    >>> import torch
    >>> from anfis_torch import membership
    >>> membership.evaluate("gbellmf", [0.0, 2.0], [2.0, 2.0, 0.0])
    tensor([1.0000, 0.5000], dtype=torch.float64)
"""

from __future__ import annotations

import enum
import functools
import math
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from anfis_torch.errors import DataError, InvalidParameterError

__all__ = [
    "MF_TYPES",
    "MFType",
    "MembershipFunctions",
    "ParamRole",
    "dsigmf",
    "evaluate",
    "gauss2mf",
    "get_mf_type",
    "registry_table",
    "gaussmf",
    "gbellmf",
    "pimf",
    "psigmf",
    "sigmf",
    "smf",
    "trapmf",
    "trimf",
    "zmf",
]

ParamsLike = Sequence[float] | Tensor


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def _split(params: Tensor, n: int) -> tuple[Tensor, ...]:
    """The ``n`` parameters of ``params (..., n)`` as ``n`` tensors of shape ``(...)``."""
    # one unbind (a single stack in the backward) rather than n selects, each of whose
    # backwards fills a zero tensor of the parameters' shape
    return params.unbind(-1)[:n]


def _safe(den: Tensor, ok: Tensor) -> Tensor:
    """``den`` where ``ok``, else 1: a denominator whose masked-out entries cannot give inf/NaN."""
    return torch.where(ok, den, torch.ones_like(den))


@functools.lru_cache(maxsize=64)
def _constant(value: float, dtype: torch.dtype, device: torch.device) -> Tensor:
    """A 0-d constant, made once per (value, dtype, device); never written to.

    A Python number in `torch.where` or a fresh 0-d tensor costs a tensor per call, a good part
    of an operation on the small tensors of the hybrid trainer's closed-form epoch. Made
    outside inference mode, so that autograd may save it even when first asked for there.
    """
    with torch.inference_mode(False):
        return torch.tensor(value, dtype=dtype, device=device)


def _softplus(z: Tensor) -> Tensor:
    """log(1 + exp(z)), exact to rounding for every z (torch's softplus is linear above 20)."""
    # logaddexp(z, 0) = max(z, 0) + log1p(exp(-|z|)): one fused op, exact and overflow-free.
    return torch.logaddexp(z, _constant(0.0, z.dtype, z.device))


def _inv_softplus(y: Tensor) -> Tensor:
    """The inverse of :func:`_softplus` for y > 0; y is floored at the dtype's tiny value."""
    y = torch.clamp(y, min=torch.finfo(y.dtype).tiny)
    return y + torch.log(-torch.expm1(-y))


# ---------------------------------------------------------------------------------------------
# The pure functions (MATLAB names and parameter order)
# ---------------------------------------------------------------------------------------------


def trimf(x: Tensor, params: Tensor) -> Tensor:
    r"""Triangular MF, MATLAB ``trimf(x, [a b c])``.

    .. math:: f(x) = \max\left(\min\left(\frac{x-a}{b-a}, \frac{c-x}{c-b}\right), 0\right)

    With ``a == b`` the left edge is a step (``f = (c-x)/(c-b)`` on ``[b, c]``), with ``b == c``
    the right edge is, and ``a == b == c`` gives ``f = (x == a)``, as MATLAB's ``evalfis``.

    Args:
        x: points, shape ``(...)``.
        params: ``[a, b, c]`` with ``a <= b <= c``, shape ``(..., 3)``.

    Returns:
        Degrees in [0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> trimf(torch.tensor([0.5, 1.0]), torch.tensor([0.0, 1.0, 2.0]))
        tensor([0.5000, 1.0000])
    """
    a, b, c = _split(params, 3)
    ab, bc = a == b, b == c
    left = (x - a) / _safe(b - a, ~ab)
    right = (c - x) / _safe(c - b, ~bc)
    zero = torch.zeros_like(left)
    general = torch.clamp(torch.minimum(left, right), min=0.0)
    step_left = torch.where((b <= x) & (x <= c), right, zero)
    step_right = torch.where((a <= x) & (x <= b), left, zero)
    spike = (x == a).to(left.dtype) + zero
    return torch.where(
        ab & bc, spike, torch.where(ab, step_left, torch.where(bc, step_right, general))
    )


def trapmf(x: Tensor, params: Tensor) -> Tensor:
    r"""Trapezoidal MF, MATLAB ``trapmf(x, [a b c d])``.

    .. math:: f(x) = \max\left(\min\left(\frac{x-a}{b-a}, 1, \frac{d-x}{d-c}\right), 0\right)

    Computed as MATLAB does: ``min(y1, y2)`` with ``y1 = 1`` for ``x >= b``, 0 for ``x < a``,
    ``(x-a)/(b-a)`` between, and ``y2`` its mirror on ``[c, d]``; ``a == b`` or ``c == d`` give
    step edges.

    Args:
        x: points, shape ``(...)``.
        params: ``[a, b, c, d]`` with ``a <= b <= c <= d``, shape ``(..., 4)``.

    Returns:
        Degrees in [0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> trapmf(torch.tensor([0.5, 1.5]), torch.tensor([0.0, 1.0, 2.0, 3.0]))
        tensor([0.5000, 1.0000])
    """
    a, b, c, d = _split(params, 4)
    rise = (x - a) / _safe(b - a, a != b)
    fall = (d - x) / _safe(d - c, c != d)
    one, zero = torch.ones_like(rise), torch.zeros_like(rise)
    y1 = torch.where(x >= b, one, torch.where(x < a, zero, rise))
    y2 = torch.where(x <= c, one, torch.where(x > d, zero, fall))
    return torch.minimum(y1, y2)


def gbellmf(x: Tensor, params: Tensor) -> Tensor:
    r"""Generalised bell MF, MATLAB ``gbellmf(x, [a b c])``.

    .. math:: f(x) = \frac{1}{1 + \left|\frac{x-c}{a}\right|^{2b}}

    Evaluated as ``sigmoid(-b log(((x-c)/a)^2))``, which equals the formula and keeps finite
    gradients at ``x == c`` and far in the tails. ``b`` need not be an integer. At ``x == c``
    the value is 1 for ``b > 0``, 0.5 for ``b == 0`` and 0 for ``b < 0``, as MATLAB's
    ``evalfis``.

    Args:
        x: points, shape ``(...)``.
        params: ``[a, b, c]``: half width ``a != 0``, slope ``b > 0``, centre ``c``; shape
            ``(..., 3)``.

    Returns:
        Degrees in (0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> gbellmf(torch.tensor([0.0, 2.0]), torch.tensor([2.0, 2.0, 0.0]))
        tensor([1.0000, 0.5000])
    """
    a, b, c = _split(params, 3)
    u = (x - c) / a
    t = u * u
    pos = t > 0
    # log t on t > 0 only (t = 0 is replaced by 1), so no gradient is inf or NaN; the centre
    # value 1 / (1 + 0**b) is taken from b alone (parameter-sized tensors, no full-size fills).
    inner = torch.sigmoid(torch.log(torch.where(pos, t, 1.0)) * (-b))
    # 1 for b > 0, 1/2 for b = 0, 0 for b < 0 (piecewise constant in b: no gradient)
    at_centre = torch.heaviside(b.detach(), b.new_full((), 0.5))
    return torch.where(pos, inner, at_centre)


def gaussmf(x: Tensor, params: Tensor) -> Tensor:
    r"""Gaussian MF, MATLAB ``gaussmf(x, [sigma c])``.

    .. math:: f(x) = \exp\left(-\frac{(x-c)^2}{2\sigma^2}\right)

    Args:
        x: points, shape ``(...)``.
        params: ``[sigma, c]`` with ``sigma != 0``, shape ``(..., 2)``.

    Returns:
        Degrees in (0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> gaussmf(torch.tensor([0.0, 1.0]), torch.tensor([1.0, 0.0]))
        tensor([1.0000, 0.6065])
    """
    sigma, c = _split(params, 2)
    z = (x - c) / sigma
    return torch.exp(-0.5 * z * z)


def gauss2mf(x: Tensor, params: Tensor) -> Tensor:
    r"""Two-sided Gaussian MF, MATLAB ``gauss2mf(x, [sig1 c1 sig2 c2])``.

    ``f = f1 * f2`` with ``f1 = exp(-(x-c1)^2 / (2 sig1^2))`` for ``x < c1`` and 1 otherwise,
    ``f2 = exp(-(x-c2)^2 / (2 sig2^2))`` for ``x > c2`` and 1 otherwise. It has a plateau of 1
    on ``[c1, c2]`` when ``c1 <= c2``; MATLAB also accepts ``c1 > c2`` (the peak is then < 1).

    Args:
        x: points, shape ``(...)``.
        params: ``[sig1, c1, sig2, c2]`` with nonzero widths, shape ``(..., 4)``.

    Returns:
        Degrees in (0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> gauss2mf(torch.tensor([0.5, 2.0]), torch.tensor([1.0, 0.0, 1.0, 1.0]))
        tensor([1.0000, 0.6065])
    """
    s1, c1, s2, c2 = _split(params, 4)
    z1 = (x - c1) / s1
    z2 = (x - c2) / s2
    e1 = torch.exp(-0.5 * z1 * z1)
    e2 = torch.exp(-0.5 * z2 * z2)
    f1 = torch.where(x >= c1, torch.ones_like(e1), e1)
    f2 = torch.where(x <= c2, torch.ones_like(e2), e2)
    return f1 * f2


def sigmf(x: Tensor, params: Tensor) -> Tensor:
    r"""Sigmoidal MF, MATLAB ``sigmf(x, [a c])``.

    .. math:: f(x) = \frac{1}{1 + e^{-a (x - c)}}

    Args:
        x: points, shape ``(...)``.
        params: ``[a, c]``: slope (its sign opens the MF right or left) and crossover point;
            shape ``(..., 2)``.

    Returns:
        Degrees in [0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> sigmf(torch.tensor([4.0]), torch.tensor([2.0, 4.0]))
        tensor([0.5000])
    """
    a, c = _split(params, 2)
    return torch.sigmoid(a * (x - c))


def dsigmf(x: Tensor, params: Tensor) -> Tensor:
    r"""Difference of two sigmoids, MATLAB ``dsigmf(x, [a1 c1 a2 c2])``.

    .. math:: f(x) = \left| \mathrm{sigmf}(x; a_1, c_1) - \mathrm{sigmf}(x; a_2, c_2) \right|

    The absolute value is MATLAB's (``dsigmf.m`` and ``evalfis``); Octave's toolkit 0.4.6
    clips ``f1 - f2`` to [0, 1] instead. Both agree where ``f1 >= f2``.

    Args:
        x: points, shape ``(...)``.
        params: ``[a1, c1, a2, c2]``, shape ``(..., 4)``.

    Returns:
        Degrees in [0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> dsigmf(torch.tensor([4.5]), torch.tensor([5.0, 2.0, 5.0, 7.0]))
        tensor([1.0000])
    """
    a1, c1, a2, c2 = _split(params, 4)
    return torch.abs(torch.sigmoid(a1 * (x - c1)) - torch.sigmoid(a2 * (x - c2)))


def psigmf(x: Tensor, params: Tensor) -> Tensor:
    r"""Product of two sigmoids, MATLAB ``psigmf(x, [a1 c1 a2 c2])``.

    .. math:: f(x) = \mathrm{sigmf}(x; a_1, c_1) \cdot \mathrm{sigmf}(x; a_2, c_2)

    Args:
        x: points, shape ``(...)``.
        params: ``[a1, c1, a2, c2]``, shape ``(..., 4)``.

    Returns:
        Degrees in [0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> psigmf(torch.tensor([5.5]), torch.tensor([2.0, 3.0, -5.0, 8.0]))
        tensor([0.9933])
    """
    a1, c1, a2, c2 = _split(params, 4)
    return torch.sigmoid(a1 * (x - c1)) * torch.sigmoid(a2 * (x - c2))


def _s_curve(x: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """MATLAB's smf on already split parameters (shared by smf and pimf)."""
    w = b - a
    ok = w > 0
    sw = _safe(w, ok)
    mid = 0.5 * (a + b)
    lo = 2.0 * ((x - a) / sw) ** 2
    hi = 1.0 - 2.0 * ((b - x) / sw) ** 2
    one, zero = torch.ones_like(lo), torch.zeros_like(lo)
    smooth = torch.where(x <= a, zero, torch.where(x <= mid, lo, torch.where(x <= b, hi, one)))
    step = (x >= mid).to(lo.dtype) + zero
    return torch.where(ok, smooth, step)


def _z_curve(x: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """MATLAB's zmf on already split parameters (shared by zmf and pimf)."""
    w = b - a
    ok = w > 0
    sw = _safe(w, ok)
    mid = 0.5 * (a + b)
    hi = 1.0 - 2.0 * ((x - a) / sw) ** 2
    lo = 2.0 * ((b - x) / sw) ** 2
    one, zero = torch.ones_like(lo), torch.zeros_like(lo)
    smooth = torch.where(x <= a, one, torch.where(x <= mid, hi, torch.where(x <= b, lo, zero)))
    step = (x <= mid).to(lo.dtype) + zero
    return torch.where(ok, smooth, step)


def smf(x: Tensor, params: Tensor) -> Tensor:
    r"""S-shaped MF, MATLAB ``smf(x, [a b])``.

    0 for ``x <= a``; ``2((x-a)/(b-a))^2`` up to ``(a+b)/2``; ``1 - 2((b-x)/(b-a))^2`` up to
    ``b``; 1 beyond. For ``a >= b`` MATLAB returns the step ``x >= (a+b)/2``, and so does this.

    Args:
        x: points, shape ``(...)``.
        params: ``[a, b]``, shape ``(..., 2)``.

    Returns:
        Degrees in [0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> smf(torch.tensor([0.5, 2.0]), torch.tensor([0.0, 1.0]))
        tensor([0.5000, 1.0000])
    """
    a, b = _split(params, 2)
    return _s_curve(x, a, b)


def zmf(x: Tensor, params: Tensor) -> Tensor:
    r"""Z-shaped MF, MATLAB ``zmf(x, [a b])``: the mirror image of :func:`smf`.

    1 for ``x <= a``; ``1 - 2((x-a)/(b-a))^2`` up to ``(a+b)/2``; ``2((b-x)/(b-a))^2`` up to
    ``b``; 0 beyond. For ``a >= b`` MATLAB returns the step ``x <= (a+b)/2``, and so does this.

    Args:
        x: points, shape ``(...)``.
        params: ``[a, b]``, shape ``(..., 2)``.

    Returns:
        Degrees in [0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> zmf(torch.tensor([0.5, 2.0]), torch.tensor([0.0, 1.0]))
        tensor([0.5000, 0.0000])
    """
    a, b = _split(params, 2)
    return _z_curve(x, a, b)


def pimf(x: Tensor, params: Tensor) -> Tensor:
    r"""Pi-shaped MF, MATLAB ``pimf(x, [a b c d]) = smf(x, [a b]) .* zmf(x, [c d])``.

    Args:
        x: points, shape ``(...)``.
        params: ``[a, b, c, d]`` with ``a <= b <= c <= d``, shape ``(..., 4)``.

    Returns:
        Degrees in [0, 1], shape ``broadcast(x.shape, params.shape[:-1])``.

    Example:
        >>> pimf(torch.tensor([0.5, 1.5]), torch.tensor([0.0, 1.0, 2.0, 3.0]))
        tensor([0.5000, 1.0000])
    """
    a, b, c, d = _split(params, 4)
    return _s_curve(x, a, b) * _z_curve(x, c, d)


# ---------------------------------------------------------------------------------------------
# Closed-form derivatives (the hybrid trainer's premise gradient without an autograd graph)
# ---------------------------------------------------------------------------------------------


def _gaussmf_value_and_grad(x: Tensor, params: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`gaussmf` and its derivative in ``[sigma, c]``: ``f z^2 / sigma``, ``f z / sigma``."""
    sigma, c = _split(params, 2)
    z = (x - c) / sigma
    f = torch.exp(-0.5 * z * z)
    fz = f * z / sigma
    return f, torch.stack([fz * z, fz])


def _gbellmf_value_and_grad(x: Tensor, params: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`gbellmf` and its derivative in ``[a, b, c]``.

    With ``h = f (1 - f)`` and ``d = x - c``: ``2 b h / a``, ``-h log(d^2 / a^2)`` and
    ``2 b h / d``; 0 at ``x == c``, where the value is piecewise constant in the parameters
    (as autograd differentiates :func:`gbellmf`).
    """
    a, b, c = _split(params, 3)
    one = _constant(1.0, b.dtype, b.device)
    d = x - c
    u = d / a
    t = u * u
    pos = t > 0
    log_t = torch.log(torch.where(pos, t, one))  # 0 at the centre
    at_centre = torch.heaviside(b, _constant(0.5, b.dtype, b.device))
    f = torch.where(pos, torch.sigmoid(log_t * -b), at_centre)
    # with minus h = f^2 - f (exactly -(f - f^2)) the three signs come out of -2b alone
    minus_h = f * f - f  # -f (1 - f); 0 at the centre (f = 1 for the valid b > 0)
    minus_two_b = b * -2.0
    grad = torch.stack(
        [
            minus_h * (minus_two_b / a),
            minus_h * log_t,
            minus_h * minus_two_b / torch.where(pos, d, one),
        ]
    )
    return f, grad


def _sigmf_value_and_grad(x: Tensor, params: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`sigmf` and its derivative in ``[a, c]``: ``h (x - c)`` and ``-h a``, h = f (1 - f)."""
    a, c = _split(params, 2)
    d = x - c
    f = torch.sigmoid(a * d)
    h = f - f * f
    return f, torch.stack([h * d, -(h * a)])


def _two_sigmoids(x: Tensor, params: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(f1, f2, d[f1, f2] / d[a1, c1, a2, c2])`` of the sigmoid pair of dsigmf / psigmf."""
    a1, c1, a2, c2 = _split(params, 4)
    d1, d2 = x - c1, x - c2
    f1, f2 = torch.sigmoid(a1 * d1), torch.sigmoid(a2 * d2)
    h1, h2 = f1 - f1 * f1, f2 - f2 * f2
    return f1, f2, torch.stack([h1 * d1, -(h1 * a1), h2 * d2, -(h2 * a2)])


def _psigmf_value_and_grad(x: Tensor, params: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`psigmf` and its derivative: the product rule on the two sigmoids."""
    f1, f2, g = _two_sigmoids(x, params)
    other = torch.stack([f2, f2, f1, f1])
    return f1 * f2, g * other


def _dsigmf_value_and_grad(x: Tensor, params: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`dsigmf` and its derivative: ``sign(f1 - f2)`` times that of ``f1 - f2``.

    The sign is 0 where ``f1 == f2``, as autograd differentiates ``abs`` there.
    """
    f1, f2, g = _two_sigmoids(x, params)
    diff = f1 - f2
    sign = torch.sign(diff)
    flip = g.new_tensor([1.0, 1.0, -1.0, -1.0]).view(4, *[1] * diff.ndim)
    return torch.abs(diff), g * flip * sign


def _gauss2mf_value_and_grad(x: Tensor, params: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`gauss2mf` and its derivative; each side is constant (1) beyond its centre."""
    s1, c1, s2, c2 = _split(params, 4)
    z1 = (x - c1) / s1
    z2 = (x - c2) / s2
    e1 = torch.exp(-0.5 * z1 * z1)
    e2 = torch.exp(-0.5 * z2 * z2)
    left = x >= c1
    right = x <= c2
    f1 = torch.where(left, torch.ones_like(e1), e1)
    f2 = torch.where(right, torch.ones_like(e2), e2)
    f = f1 * f2
    g1 = torch.where(left, 0.0, f * z1 / s1)  # d f / d c1; d f / d sig1 = that times z1
    g2 = torch.where(right, 0.0, f * z2 / s2)
    return f, torch.stack([g1 * z1, g1, g2 * z2, g2])


# ---------------------------------------------------------------------------------------------
# The registry
# ---------------------------------------------------------------------------------------------


class ParamRole(enum.Enum):
    """What a parameter may be, and how it is mapped to an unconstrained ("free") value.

    - ``REAL``: any finite number; free value = the parameter.
    - ``WIDTH``: nonzero, only ``|p|`` matters (``gaussmf`` sigma, ``gbellmf`` a); free value =
      inverse softplus of ``|p|``, so the width comes back positive (and at least
      ``sqrt(finfo.tiny)``, so that it never underflows to 0).
    - ``POSITIVE``: > 0 (``gbellmf`` b); free value = inverse softplus of ``p``.
    - ``ORDERED``: >= the previous parameter (break points); free value = inverse softplus of
      the increment, so any free vector gives ordered break points. A zero increment maps to
      the most negative free value the dtype allows (its gradient is then ~0).
    - ``STEP``: an ``ORDERED`` break point that MATLAB also accepts below the previous one
      (``smf``/``zmf`` ``b < a``), meaning a step at their midpoint; :meth:`MFType.canonical`
      replaces such a crossed pair by its midpoint twice (the same function), which is then
      ordered.
    """

    REAL = "real"
    WIDTH = "width"
    POSITIVE = "positive"
    ORDERED = "ordered"
    STEP = "step"


def _as_params(params: ParamsLike, n: int, name: str, where: str) -> Tensor:
    """``params`` as a float64 CPU tensor of shape (..., n), for validation messages."""
    if isinstance(params, Tensor):
        t = params.detach().to(device="cpu", dtype=torch.float64)
    else:
        try:
            t = torch.as_tensor(params, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise InvalidParameterError(
                f"{where}: {name} parameters must be numbers, got {params!r}"
            ) from exc
    if t.ndim == 0 or t.shape[-1] != n:
        raise InvalidParameterError(
            f"{where}: {name} takes {n} parameters, got shape {tuple(t.shape)}: {params!r}"
        )
    return t


def _grid(lo: float, hi: float, n: int, name: str) -> tuple[list[float], float]:
    """Centres ``linspace(lo, hi, n)`` and half spacing ``h = (hi - lo) / (2n - 2)``.

    For ``n == 1`` the single centre is the middle and ``h = (hi - lo) / 2``.
    """
    try:
        count = -1 if isinstance(n, bool) else operator.index(n)  # ints, numpy integers
    except TypeError:
        count = -1
    if count < 1:
        raise InvalidParameterError(f"n_mfs: need an integer >= 1 for {name}, got {n!r}")
    n = count
    if not (math.isfinite(lo) and math.isfinite(hi)) or not hi > lo:
        raise InvalidParameterError(
            f"range: {name} initialisation needs finite lo < hi, got [{lo!r}, {hi!r}]"
            " (is the input constant?)"
        )
    if n == 1:
        return [0.5 * (lo + hi)], 0.5 * (hi - lo)
    step = (hi - lo) / (n - 1)
    centres = [lo + i * step for i in range(n - 1)] + [hi]
    return centres, 0.5 * step


_SQRT_2LN2 = math.sqrt(2.0 * math.log(2.0))
_LN9 = math.log(9.0)


def _init_trimf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "trimf")
    return [(c - 2 * h, c, c + 2 * h) for c in cs]


def _init_trapmf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "trapmf")
    return [(c - 1.4 * h, c - 0.6 * h, c + 0.6 * h, c + 1.4 * h) for c in cs]


def _init_gbellmf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "gbellmf")
    return [(h, 2.0, c) for c in cs]


def _init_gaussmf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "gaussmf")
    return [(h / _SQRT_2LN2, c) for c in cs]


def _init_gauss2mf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "gauss2mf")
    s = 0.4 * h / _SQRT_2LN2
    return [(s, c - 0.6 * h, s, c + 0.6 * h) for c in cs]


def _init_pimf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "pimf")
    return [(c - 1.4 * h, c - 0.6 * h, c + 0.6 * h, c + 1.4 * h) for c in cs]


def _init_sigmf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "sigmf")
    return [(_LN9 / h, c) for c in cs]


def _init_dsigmf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "dsigmf")
    a = 10.0 * n / (hi - lo)
    return [(a, c - h, a, c + h) for c in cs]


def _init_psigmf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "psigmf")
    a = 10.0 * n / (hi - lo)
    return [(a, c - h, -a, c + h) for c in cs]


def _init_smf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "smf")
    return [(c - h, c + h) for c in cs]


def _init_zmf(lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
    cs, h = _grid(lo, hi, n, "zmf")
    return [(c - h, c + h) for c in cs]


def _peak_centre(i: int) -> Callable[[Sequence[float]], float | None]:
    return lambda p: p[i]


def _peak_plateau(i: int, j: int) -> Callable[[Sequence[float]], float | None]:
    return lambda p: 0.5 * (p[i] + p[j]) if p[i] <= p[j] else None


@dataclass(frozen=True)
class MFType:
    """One MATLAB membership-function type: function, parameters, constraints, init, reparam.

    Attributes:
        name: the MATLAB / ``.fis`` type string, e.g. ``"gbellmf"``.
        param_names: parameter names in MATLAB ``.fis`` order.
        fn: the pure function ``fn(x, params) -> degrees`` (see the module docstring).
        roles: one :class:`ParamRole` per parameter (constraints and reparametrisation).
        init_fn: ``(lo, hi, n) -> n`` parameter tuples spread over ``[lo, hi]``.
        peak_fn: parameters -> a point where the degree is exactly 1, or None where the type
            only approaches 1 (``sigmf``, ``dsigmf``, ``psigmf``, ``gauss2mf`` with c1 > c2).
        value_and_grad: ``(x, params) -> (fn(x, params), d fn / d params)``, the derivative
            with a LEADING axis of size P (``(P, *fn's shape)``: one contiguous block per
            parameter, so stacking them is a plain copy), in closed form; None for the
            piecewise types, whose derivative the hybrid trainer takes by autograd.
    """

    name: str
    param_names: tuple[str, ...]
    fn: Callable[[Tensor, Tensor], Tensor]
    roles: tuple[ParamRole, ...]
    init_fn: Callable[[float, float, int], list[tuple[float, ...]]]
    peak_fn: Callable[[Sequence[float]], float | None]
    value_and_grad: Callable[[Tensor, Tensor], tuple[Tensor, Tensor]] | None = None

    @property
    def n_params(self) -> int:
        """Number of parameters P."""
        return len(self.param_names)

    def init(self, lo: float, hi: float, n: int) -> list[tuple[float, ...]]:
        """A MATLAB ``genfis1``-style grid partition of ``[lo, hi]`` into ``n`` MFs.

        Centres are ``c = linspace(lo, hi, n)`` and ``h = (hi - lo) / (2n - 2)`` is half their
        spacing; adjacent MFs cross near degree 0.5 half way between centres. The eight types
        that MATLAB's ``genfis1`` (``genparam``) supports get exactly its values: ``gbellmf
        [h, 2, c]``, ``gaussmf [h / sqrt(2 ln 2), c]``, ``trimf [c-2h, c, c+2h]``,
        ``trapmf``/``pimf [c-1.4h, c-0.6h, c+0.6h, c+1.4h]``, ``gauss2mf [s, c-0.6h, s,
        c+0.6h]`` with ``s = 0.4h / sqrt(2 ln 2)``, ``dsigmf [a, c-h, a, c+h]`` and ``psigmf
        [a, c-h, -a, c+h]`` with ``a = 10 n / (hi - lo)``. MATLAB refuses the open types; here
        ``sigmf [ln 9 / h, c]`` (0.1 to 0.9 over one spacing) and ``smf``/``zmf [c-h, c+h]``.
        MATLAB divides by zero for ``n == 1``; here one MF is centred with ``h = (hi - lo) / 2``.

        Args:
            lo: lower end of the input range.
            hi: upper end, ``hi > lo``.
            n: number of MFs, >= 1.

        Returns:
            ``n`` parameter tuples in MATLAB order.

        Raises:
            InvalidParameterError: ``n < 1`` or an empty / non-finite range.
        """
        return self.init_fn(float(lo), float(hi), n)

    def validate(self, params: ParamsLike, where: str) -> None:
        """Check that ``params`` (shape ``(..., P)``) are parameters MATLAB and this library accept.

        Args:
            params: parameters in MATLAB order, a sequence or a tensor ``(..., P)``.
            where: where they come from (a file and line, a field), used in the message.

        Raises:
            InvalidParameterError: wrong count, non-finite values or a violated constraint;
                the message names ``where``, the type and the parameter.
        """
        t = _as_params(params, self.n_params, self.name, where)
        rows = t.reshape(-1, self.n_params)
        canon = self.canonical(rows).tolist() if bool(torch.isfinite(rows).all()) else None
        for r, row in enumerate(rows.tolist()):
            at = f" (row {r})" if rows.shape[0] > 1 else ""
            ordered = row if canon is None else canon[r]
            for i, (v, role) in enumerate(zip(row, self.roles, strict=True)):
                pname = self.param_names[i]
                bad = ""
                prev = ordered[i - 1]
                if not math.isfinite(v):
                    bad = "must be finite"
                elif role is ParamRole.WIDTH and v == 0:
                    bad = "must be nonzero"
                elif role is ParamRole.POSITIVE and not v > 0:
                    bad = "must be > 0"
                elif role is ParamRole.ORDERED and math.isfinite(prev) and ordered[i] < prev:
                    bad = f"must be >= {self.param_names[i - 1]}={row[i - 1]!r}"
                    if ordered != row:
                        bad += f" (crossed pairs read as their midpoints: {ordered})"
                if bad:
                    raise InvalidParameterError(
                        f"{where}: {self.name} parameter {pname}={v!r} {bad}{at}; "
                        f"params [{', '.join(self.param_names)}] = {row}"
                    )

    def canonical(self, params: Tensor) -> Tensor:
        """``params (..., P)`` with each crossed ``STEP`` pair replaced by its midpoint twice.

        A ``STEP`` parameter below the previous one (``smf``/``zmf`` ``b < a``) is MATLAB's step
        at ``m = (a + b) / 2``; ``(m, m)`` is the same function with ordered break points.
        Other parameters are returned unchanged (a new tensor).
        """
        out = params.clone()
        for i, role in enumerate(self.roles):
            if role is ParamRole.STEP:
                lo, hi = out[..., i - 1], out[..., i]
                crossed = hi < lo
                mid = 0.5 * (lo + hi)
                out[..., i - 1] = torch.where(crossed, mid, lo)
                out[..., i] = torch.where(crossed, mid, hi)
        return out

    def to_free(self, params: Tensor) -> Tensor:
        """Map valid MATLAB parameters ``(..., P)`` to unconstrained values ``(..., P)``.

        ``from_free(to_free(p)) == p`` to rounding (WIDTH parameters come back as ``|p|``,
        crossed STEP pairs as their :meth:`canonical` midpoint).
        """
        params = self.canonical(params)
        cols = []
        for i, role in enumerate(self.roles):
            p = params[..., i]
            if role is ParamRole.REAL:
                cols.append(p)
            elif role is ParamRole.WIDTH:
                cols.append(_inv_softplus(torch.abs(p)))
            elif role is ParamRole.POSITIVE:
                cols.append(_inv_softplus(p))
            else:
                cols.append(_inv_softplus(p - params[..., i - 1]))
        return torch.stack(cols, dim=-1)

    def from_free(self, free: Tensor) -> Tensor:
        """Map any real ``free (..., P)`` to valid MATLAB parameters ``(..., P)``."""
        roles = self.roles
        if all(r in (ParamRole.REAL, ParamRole.WIDTH, ParamRole.POSITIVE) for r in roles):
            # no ordered break points: map all columns at once (three ops instead of ~3P; the
            # same values: softplus floored at sqrt(tiny) where positive, the identity elsewhere)
            is_pos = _positive_columns(roles, free.device)
            pos = torch.clamp(_softplus(free), min=torch.finfo(free.dtype).tiny ** 0.5)
            return torch.where(is_pos, pos, free)
        cols: list[Tensor] = []
        for i, role in enumerate(self.roles):
            f = free[..., i]
            if role is ParamRole.REAL:
                cols.append(f)
            elif role in (ParamRole.WIDTH, ParamRole.POSITIVE):
                # floored at sqrt(tiny) (1.5e-154 in float64): a width that underflows to 0
                # would make (x - c) / width infinite and its gradient NaN
                cols.append(torch.clamp(_softplus(f), min=torch.finfo(f.dtype).tiny ** 0.5))
            else:
                # the zero increment of equal break points (to_free's floor, softplus = tiny)
                # comes back as exactly 0, so that trimf [0 0 2] is 1 at x = 0 as in MATLAB
                inc = _softplus(f)
                inc = torch.where(inc > 2 * torch.finfo(f.dtype).tiny, inc, torch.zeros_like(inc))
                cols.append(cols[i - 1] + inc)
        return torch.stack(cols, dim=-1)

    def from_free_with_slope(self, free: Tensor) -> tuple[Tensor, Tensor | None]:
        """:meth:`from_free` and, where that map acts column by column, its slope.

        For the types without ordered break points (every role REAL, WIDTH or POSITIVE) each
        parameter depends on its own free value only, so the Jacobian is the elementwise slope
        ``d params / d free (..., P)`` (``sigmoid(free)`` for softplus columns, 0 where the
        floor holds the value, 1 for REAL ones) and ``grad * slope`` is :meth:`free_vjp`'s
        value; one softplus serves both. Other types return ``(from_free(free), None)``.
        """
        roles = self.roles
        if not all(r in (ParamRole.REAL, ParamRole.WIDTH, ParamRole.POSITIVE) for r in roles):
            return self.from_free(free), None
        is_pos = _positive_columns(roles, free.device)
        soft = _softplus(free)
        floor = torch.finfo(free.dtype).tiny ** 0.5
        params = torch.where(is_pos, torch.clamp(soft, min=floor), free)
        slope = torch.where(
            is_pos, torch.sigmoid(free) * (soft >= floor), _constant(1.0, free.dtype, free.device)
        )
        return params, slope

    def free_vjp(self, free: Tensor, grad: Tensor) -> Tensor:
        """The gradient in the free values from the gradient ``grad`` in MATLAB's parameters.

        The chain rule of :meth:`from_free` at ``free (..., P)``, without an autograd graph:
        softplus columns are scaled by ``sigmoid(free)`` (0 where the floor holds the value),
        and each run of ordered break points sums the gradients of the break points above
        it (each increment moves every later break point too).
        """
        floor = torch.finfo(free.dtype).tiny ** 0.5
        roles = self.roles
        if all(r in (ParamRole.REAL, ParamRole.WIDTH, ParamRole.POSITIVE) for r in roles):
            is_pos = _positive_columns(roles, free.device)
            local = torch.sigmoid(free) * (_softplus(free) >= floor)
            return grad * torch.where(is_pos, local, 1.0)
        summed = list(grad.unbind(-1))
        for start, stop in _ordered_runs(roles):
            for i in range(stop - 2, start - 1, -1):
                summed[i] = summed[i] + summed[i + 1]
        cols: list[Tensor] = []
        for i, role in enumerate(roles):
            f, g = free[..., i], summed[i]
            if role is ParamRole.REAL:
                cols.append(g)
            elif role in (ParamRole.WIDTH, ParamRole.POSITIVE):
                cols.append(g * torch.sigmoid(f) * (_softplus(f) >= floor))
            else:  # an increment: from_free zeroes it at or below 2 tiny
                inc = _softplus(f)
                cols.append(g * torch.sigmoid(f) * (inc > 2 * torch.finfo(f.dtype).tiny))
        return torch.stack(cols, dim=-1)

    def project(self, params: Tensor) -> Tensor:
        """The valid parameters nearest to any finite ``params (..., P)`` (a new tensor).

        Used after a gradient step taken on MATLAB's parameters themselves (the hybrid
        trainer's ``premise_space="matlab"``): ``WIDTH`` parameters become ``|p|`` and
        ``POSITIVE`` ones at least the dtype's ``sqrt(tiny)`` floor; crossed ``STEP`` pairs
        their :meth:`canonical` midpoints; and each run of break points linked by ``ORDERED``
        / ``STEP`` roles its Euclidean projection onto non-decreasing sequences (isotonic
        regression: crossed neighbours meet at their mean). Valid parameters come back
        unchanged, apart from ``WIDTH`` signs and crossed ``STEP`` pairs (the same function).
        """
        out = self.canonical(params)
        floor = torch.finfo(out.dtype).tiny ** 0.5
        is_width, is_positive = _role_columns(self.roles, out.device)
        if any(r in (ParamRole.WIDTH, ParamRole.POSITIVE) for r in self.roles):
            out = torch.where(is_width, out.abs(), out)
            out = torch.where(is_positive, out.clamp(min=floor), out)
        for start, stop in _ordered_runs(self.roles):
            out[..., start:stop] = _isotonic(out[..., start:stop])
        return out

    def peak(self, params: Sequence[float]) -> float | None:
        """A point where the degree is exactly 1, or None if the MF only approaches 1."""
        canon = self.canonical(torch.as_tensor([float(v) for v in params], dtype=torch.float64))
        return self.peak_fn(canon.tolist())


@functools.lru_cache(maxsize=64)
def _role_columns(roles: tuple[ParamRole, ...], device: torch.device) -> tuple[Tensor, Tensor]:
    """(P,) bool masks of the ``WIDTH`` columns and of the ``WIDTH`` or ``POSITIVE`` ones."""
    width = [r is ParamRole.WIDTH for r in roles]
    positive = [r in (ParamRole.WIDTH, ParamRole.POSITIVE) for r in roles]
    return (
        torch.tensor(width, dtype=torch.bool, device=device),
        torch.tensor(positive, dtype=torch.bool, device=device),
    )


@functools.lru_cache(maxsize=64)
def _ordered_runs(roles: tuple[ParamRole, ...]) -> tuple[tuple[int, int], ...]:
    """Column ranges [start, stop) of break points linked by ``ORDERED`` / ``STEP`` roles."""
    runs, start = [], None
    for i, role in enumerate((*roles, ParamRole.REAL)):
        linked = role in (ParamRole.ORDERED, ParamRole.STEP)
        if linked and start is None:
            start = i - 1
        elif not linked and start is not None:
            runs.append((start, i))
            start = None
    return tuple(runs)


def _isotonic(v: Tensor) -> Tensor:
    """Euclidean projection of each row of ``v (..., L)`` onto non-decreasing sequences.

    The min-max formula of isotonic regression, y_i = max_{j <= i} min_{k >= i} mean(v_j..v_k),
    on all L^2 window means at once (break-point runs are at most 4 long).
    """
    n = v.shape[-1]
    csum = torch.nn.functional.pad(v.cumsum(-1), (1, 0))
    j = torch.arange(n, device=v.device)
    length = (j.view(1, n) - j.view(n, 1) + 1).to(v.dtype)  # [j, k] = k - j + 1
    means = (csum[..., 1:].unsqueeze(-2) - csum[..., :-1].unsqueeze(-1)) / length.clamp(min=1)
    i = j.view(n, 1, 1)
    # [i, j, k]: the window (j, k) counts for y_i when j <= i <= k
    upper = torch.where(j.view(1, 1, n) >= i, means.unsqueeze(-3), math.inf)
    lower = torch.where(j.view(1, n) <= j.view(n, 1), upper.amin(-1), -math.inf)
    is_sorted = (v[..., 1:] >= v[..., :-1]).all(dim=-1, keepdim=True)
    return torch.where(is_sorted, v, lower.amax(-1))  # ordered rows exactly, not by the means


@functools.lru_cache(maxsize=64)
def _positive_columns(roles: tuple[ParamRole, ...], device: torch.device) -> Tensor:
    """(P,) bool, the columns `MFType.from_free` maps through softplus (made once per device)."""
    return torch.tensor([r is not ParamRole.REAL for r in roles], dtype=torch.bool, device=device)


_R, _W, _P, _O, _S = (
    ParamRole.REAL,
    ParamRole.WIDTH,
    ParamRole.POSITIVE,
    ParamRole.ORDERED,
    ParamRole.STEP,
)

MF_TYPES: dict[str, MFType] = {
    t.name: t
    for t in (
        MFType("trimf", ("a", "b", "c"), trimf, (_R, _O, _O), _init_trimf, _peak_centre(1)),
        MFType(
            "trapmf", ("a", "b", "c", "d"), trapmf, (_R, _O, _O, _O), _init_trapmf,
            _peak_plateau(1, 2),
        ),
        MFType(
            "gbellmf", ("a", "b", "c"), gbellmf, (_W, _P, _R), _init_gbellmf, _peak_centre(2),
            _gbellmf_value_and_grad,
        ),
        MFType(
            "gaussmf", ("sigma", "c"), gaussmf, (_W, _R), _init_gaussmf, _peak_centre(1),
            _gaussmf_value_and_grad,
        ),
        MFType(
            "gauss2mf", ("sig1", "c1", "sig2", "c2"), gauss2mf, (_W, _R, _W, _R),
            _init_gauss2mf, _peak_plateau(1, 3), _gauss2mf_value_and_grad,
        ),
        MFType(
            "pimf", ("a", "b", "c", "d"), pimf, (_R, _S, _O, _S), _init_pimf,
            _peak_plateau(1, 2),
        ),
        MFType(
            "dsigmf", ("a1", "c1", "a2", "c2"), dsigmf, (_R, _R, _R, _R), _init_dsigmf,
            lambda p: None, _dsigmf_value_and_grad,
        ),
        MFType(
            "psigmf", ("a1", "c1", "a2", "c2"), psigmf, (_R, _R, _R, _R), _init_psigmf,
            lambda p: None, _psigmf_value_and_grad,
        ),
        MFType(
            "sigmf", ("a", "c"), sigmf, (_R, _R), _init_sigmf, lambda p: None,
            _sigmf_value_and_grad,
        ),
        MFType("smf", ("a", "b"), smf, (_R, _S), _init_smf, lambda p: p[1]),
        MFType("zmf", ("a", "b"), zmf, (_R, _S), _init_zmf, lambda p: p[0]),
    )
}  # fmt: skip
"""MATLAB type name -> :class:`MFType`. Adding a type means adding one entry here."""


def get_mf_type(name: str, where: str = "mf_type") -> MFType:
    """The registry entry of ``name``.

    Raises:
        InvalidParameterError: ``name`` is not a known type; the message lists the known ones.
    """
    try:
        return MF_TYPES[name]
    except (KeyError, TypeError):
        raise InvalidParameterError(
            f"{where}: unknown membership function type {name!r}; known: "
            f"{', '.join(sorted(MF_TYPES))}"
        ) from None


_ROLE_TEXT = {ParamRole.REAL: "", ParamRole.WIDTH: "≠ 0", ParamRole.POSITIVE: "> 0"}


def _param_text(t: MFType, i: int) -> str:
    p, role = t.param_names[i], t.roles[i]
    if role is ParamRole.ORDERED:
        return f"{p} ≥ {t.param_names[i - 1]}"
    if role is ParamRole.STEP:
        return f"{p} ≥ {t.param_names[i - 1]} (or < {t.param_names[i - 1]}: a step)"
    return f"{p} {_ROLE_TEXT[role]}".strip()


def registry_table(lo: float = 0.0, hi: float = 1.0, n: int = 3) -> str:
    """A Markdown table of :data:`MF_TYPES`, built from the registry entries themselves.

    One row per type, sorted by name: the MATLAB type, its parameters in ``.fis`` order with
    their constraints (from the roles), the parameters of the middle MF of an ``n``-MF grid
    partition of ``[lo, hi]`` (:meth:`MFType.init`) and where that MF reaches degree 1
    (:meth:`MFType.peak`; "-" where it only approaches 1). The README's table is this output.

    Args:
        lo: lower end of the example input range.
        hi: upper end, ``hi > lo``.
        n: MFs in the example grid partition, >= 1.

    Returns:
        The table, one line per row, ending with a newline.

    Example:
        >>> registry_table().splitlines()[0]
        '| type | parameters (MATLAB order) | middle of 3 MFs on [0, 1] | degree 1 at |'
    """
    example = f"middle of {n} MFs on [{lo:g}, {hi:g}]"
    lines = [
        f"| type | parameters (MATLAB order) | {example} | degree 1 at |",
        "| --- | --- | --- | --- |",
    ]
    for name in sorted(MF_TYPES):
        t = MF_TYPES[name]
        names = ", ".join(_param_text(t, i) for i in range(t.n_params))
        mid = t.init(lo, hi, n)[(n - 1) // 2]
        peak = t.peak(mid)
        at = "-" if peak is None else f"{peak:.4g}"
        lines.append(f"| `{name}` | {names} | [{' '.join(f'{v:.4g}' for v in mid)}] | {at} |")
    return "\n".join(lines) + "\n"


def evaluate(mf_type: str, x: Tensor | Sequence[float] | float, params: ParamsLike) -> Tensor:
    """Evaluate one MATLAB membership function, validating its parameters first.

    Args:
        mf_type: MATLAB type name, e.g. ``"gbellmf"``.
        x: points, any shape; a non-tensor becomes a float64 tensor.
        params: parameters in MATLAB order (a list, tuple or tensor ``(..., P)``); a
            non-tensor takes ``x``'s dtype and device.

    Returns:
        Degrees, shape ``broadcast(x.shape, params.shape[:-1])``.

    Raises:
        InvalidParameterError: unknown type or invalid parameters.

    Example:
        >>> evaluate("trimf", [0.0, 0.5, 1.0], [0.0, 1.0, 2.0])
        tensor([0.0000, 0.5000, 1.0000], dtype=torch.float64)
    """
    t = get_mf_type(mf_type)
    if not isinstance(x, Tensor):
        x = torch.as_tensor(x, dtype=torch.float64)
    t.validate(params, where="params")
    if not isinstance(params, Tensor):
        dtype = x.dtype if x.is_floating_point() else torch.float64
        params = torch.as_tensor([float(p) for p in params], dtype=dtype, device=x.device)
    if not x.is_floating_point():
        x = x.to(params.dtype)
    return t.fn(x, params)


# ---------------------------------------------------------------------------------------------
# The module: the MFs of one input
# ---------------------------------------------------------------------------------------------


def _fmt(v: float) -> str:
    return f"{v:.6g}"


class MembershipFunctions(nn.Module):
    """The membership functions of one input, possibly of mixed MATLAB types.

    The parameters are stored unconstrained, one ``nn.Parameter`` per type group
    (``free_<type>``, shape ``(k, P)``, or ``(B, k, P)`` for a batch of ``B`` models), and are
    mapped to valid MATLAB parameters with :meth:`MFType.from_free` on each use, so any
    optimiser step keeps them valid.

    Model batch: give a parameter tensor of shape ``(B, P)`` for any MF (others are repeated) or
    ``batch_size=B``. Then ``forward`` takes ``x`` of shape ``(B, ...)`` and returns
    ``(B, ..., n_mfs)``: model ``b`` evaluates ``x[b]`` with its own parameters.

    Args:
        mfs: ``(type, params)`` pairs in MF order; params in MATLAB order, a sequence of floats,
            a tensor ``(P,)`` or a tensor ``(B, P)``.
        names: optional MF labels (as in a ``.fis`` file); default ``mf1, mf2, ...``.
        batch_size: number of models B, or None for one model.
        dtype: parameter dtype.
        device: parameter device.
        where: prefix of validation messages (e.g. the input's name).

    Raises:
        InvalidParameterError: unknown type, invalid parameters or inconsistent batch sizes.

    Example:
        >>> m = MembershipFunctions([("gaussmf", [1.0, 0.0]), ("gbellmf", [1.0, 2.0, 1.0])])
        >>> m(torch.zeros(5, dtype=torch.float64)).shape
        torch.Size([5, 2])
    """

    def __init__(
        self,
        mfs: Sequence[tuple[str, ParamsLike]],
        *,
        names: Sequence[str] | None = None,
        batch_size: int | None = None,
        dtype: torch.dtype = torch.float64,
        device: torch.device | str | None = None,
        where: str = "mfs",
    ) -> None:
        super().__init__()
        if len(mfs) == 0:
            raise InvalidParameterError(f"{where}: need at least one membership function")
        if names is not None and len(names) != len(mfs):
            raise InvalidParameterError(
                f"{where}: {len(names)} names given for {len(mfs)} membership functions"
            )
        types: list[str] = []
        tensors: list[Tensor] = []
        batch = batch_size
        for j, (name, p) in enumerate(mfs):
            t = get_mf_type(name, where=f"{where}[{j}]")
            t.validate(p, where=f"{where}[{j}] ({name})")
            pt = (
                torch.as_tensor(
                    p if isinstance(p, Tensor) else [float(v) for v in p],
                    dtype=dtype,
                    device=device,
                )
                .detach()
                .clone()
            )
            if pt.ndim == 2:
                if batch is not None and pt.shape[0] != batch:
                    raise InvalidParameterError(
                        f"{where}[{j}]: batch of {pt.shape[0]} parameter rows, expected {batch}"
                    )
                batch = pt.shape[0]
            elif pt.ndim != 1:
                raise InvalidParameterError(
                    f"{where}[{j}]: params must have shape (P,) or (B, P), got {tuple(pt.shape)}"
                )
            types.append(name)
            tensors.append(pt)
        if batch is not None and (isinstance(batch, bool) or batch < 1):
            raise InvalidParameterError(f"batch_size: must be >= 1, got {batch!r}")
        self.types: tuple[str, ...] = tuple(types)
        self.names: tuple[str, ...] = (
            tuple(names) if names is not None else tuple(f"mf{j + 1}" for j in range(len(mfs)))
        )
        self.batch_size: int | None = batch
        self.groups: tuple[tuple[str, tuple[int, ...]], ...] = tuple(
            (name, tuple(j for j, t in enumerate(types) if t == name))
            for name in dict.fromkeys(types)
        )
        self.free = nn.ParameterDict()
        for name, idx in self.groups:
            rows = [tensors[j] for j in idx]
            if batch is not None:
                rows = [r.expand(batch, -1) if r.ndim == 1 else r for r in rows]
            stacked = torch.stack(rows, dim=-2)  # (k, P) or (B, k, P)
            self.free[name] = nn.Parameter(MF_TYPES[name].to_free(stacked))
        order = [j for _, idx in self.groups for j in idx]
        inverse = [order.index(j) for j in range(len(order))]
        self._is_sorted = inverse == list(range(len(order)))
        self.register_buffer(
            "_inverse", torch.tensor(inverse, dtype=torch.long, device=device), persistent=False
        )

    @property
    def n_mfs(self) -> int:
        """Number of membership functions."""
        return len(self.types)

    def param_tensors(self) -> dict[str, Tensor]:
        """Current MATLAB parameters per type group, ``(k, P)`` or ``(B, k, P)``, differentiable."""
        return {name: MF_TYPES[name].from_free(self.free[name]) for name, _ in self.groups}

    def set_params(self, values: dict[str, Tensor]) -> None:
        """Store MATLAB parameters per type group (as :meth:`param_tensors` gives them).

        Args:
            values: type name -> valid parameters ``(k, P)`` (or ``(B, k, P)``) of that group.
        """
        with torch.no_grad():
            for name, _ in self.groups:
                self.free[name].copy_(MF_TYPES[name].to_free(values[name]))

    def forward(self, x: Tensor, params: dict[str, Tensor] | None = None) -> Tensor:
        """Membership degrees of ``x``.

        Args:
            x: points, shape ``(...)``; with a model batch, shape ``(B, ...)``.
            params: MATLAB parameters per type group to evaluate instead of the stored ones
                (as :meth:`param_tensors` gives them), or None.

        Returns:
            Degrees, shape ``(..., n_mfs)`` (or ``(B, ..., n_mfs)``), MFs in construction order.
        """
        parts = []
        if self.batch_size is not None and (x.ndim == 0 or x.shape[0] != self.batch_size):
            raise DataError(
                f"x: expected a leading model-batch dimension of {self.batch_size}, "
                f"got shape {tuple(x.shape)}"
            )
        xe = x.unsqueeze(-1)
        for name, _ in self.groups:
            p = MF_TYPES[name].from_free(self.free[name]) if params is None else params[name]
            if self.batch_size is not None:
                b, k, n_p = p.shape
                p = p.reshape(b, *([1] * (x.ndim - 1)), k, n_p)
            parts.append(MF_TYPES[name].fn(xe, p))
        out = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
        return out if self._is_sorted else out.index_select(-1, self._inverse)

    def params(self, model: int | None = None) -> list[tuple[str, tuple[float, ...]]]:
        """The current MATLAB parameters as ``(type, params)`` pairs in MF order.

        Args:
            model: with a model batch, which model (required); None otherwise.

        Raises:
            InvalidParameterError: ``model`` missing with a batch, or given without one.
        """
        if (self.batch_size is None) != (model is None):
            raise InvalidParameterError(
                "model: give a model index exactly when the MFs hold a model batch "
                f"(batch_size={self.batch_size}, model={model!r})"
            )
        out: list[tuple[str, tuple[float, ...]] | None] = [None] * self.n_mfs
        with torch.no_grad():
            for name, idx in self.groups:
                p = MF_TYPES[name].from_free(self.free[name])
                if model is not None:
                    p = p[model]
                for row, j in zip(p.to(torch.float64).cpu().tolist(), idx, strict=True):
                    out[j] = (name, tuple(row))
        return [o for o in out if o is not None]

    def extra_repr(self) -> str:
        """The MFs in ``.fis`` words (first model of a batch)."""
        head = f"n_mfs={self.n_mfs}" + (
            f", batch_size={self.batch_size}" if self.batch_size is not None else ""
        )
        ps = self.params(0 if self.batch_size is not None else None)
        lines = [
            f"MF{j + 1}='{n}':'{t}',[{' '.join(_fmt(v) for v in p)}]"
            for j, (n, (t, p)) in enumerate(zip(self.names, ps, strict=True))
        ]
        return "\n".join([head, *lines])
