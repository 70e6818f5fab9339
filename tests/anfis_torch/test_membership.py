"""Tests of anfis_torch.membership: every MF type from the registry gets the same checks."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from anfis_torch.errors import DataError, InvalidParameterError
from anfis_torch.membership import (
    MF_TYPES,
    MembershipFunctions,
    ParamRole,
    evaluate,
)
from tests.helpers import tolerances

TYPES = sorted(MF_TYPES)
DATA = Path(__file__).resolve().parent / "data"
F64 = torch.float64


# --- an independent oracle: MATLAB's formulas, written out per scalar as in MATLAB's code -----


def _sig(a: float, c: float, x: float) -> float:
    z = -a * (x - c)
    return 1.0 / (1.0 + math.exp(z)) if z < 700 else 0.0


def _smf(x: float, a: float, b: float) -> float:
    if a >= b:
        return float(x >= (a + b) / 2)
    if x <= a:
        return 0.0
    if x <= (a + b) / 2:
        return 2 * ((x - a) / (b - a)) ** 2
    if x <= b:
        return 1 - 2 * ((b - x) / (b - a)) ** 2
    return 1.0


def _zmf(x: float, a: float, b: float) -> float:
    if a >= b:
        return float(x <= (a + b) / 2)
    if x <= a:
        return 1.0
    if x <= (a + b) / 2:
        return 1 - 2 * ((x - a) / (b - a)) ** 2
    if x <= b:
        return 2 * ((b - x) / (b - a)) ** 2
    return 0.0


def matlab_mf(name: str, x: float, p: list[float]) -> float:
    """MATLAB's membership value at one point (Fuzzy Logic Toolbox .m files / evalfis C code)."""
    if name == "trimf":
        a, b, c = p
        if a == b == c:
            return float(x == a)
        if a == b:
            return (c - x) / (c - b) * (b <= x) * (x <= c)
        if b == c:
            return (x - a) / (b - a) * (a <= x) * (x <= b)
        return max(min((x - a) / (b - a), (c - x) / (c - b)), 0.0)
    if name == "trapmf":
        a, b, c, d = p
        y1 = 1.0 if x >= b else 0.0 if x < a else (x - a) / (b - a)
        y2 = 1.0 if x <= c else 0.0 if x > d else (d - x) / (d - c)
        return min(y1, y2)
    if name == "gbellmf":
        a, b, c = p
        t = ((x - c) / a) ** 2
        if t == 0:
            return 1.0 if b > 0 else 0.5 if b == 0 else 0.0
        return 1 / (1 + t**b)
    if name == "gaussmf":
        s, c = p
        return math.exp(-((x - c) ** 2) / (2 * s * s))
    if name == "gauss2mf":
        s1, c1, s2, c2 = p
        f1 = 1.0 if x >= c1 else math.exp(-((x - c1) ** 2) / (2 * s1 * s1))
        f2 = 1.0 if x <= c2 else math.exp(-((x - c2) ** 2) / (2 * s2 * s2))
        return f1 * f2
    if name == "sigmf":
        return _sig(p[0], p[1], x)
    if name == "dsigmf":
        return abs(_sig(p[0], p[1], x) - _sig(p[2], p[3], x))
    if name == "psigmf":
        return _sig(p[0], p[1], x) * _sig(p[2], p[3], x)
    if name == "smf":
        return _smf(x, *p)
    if name == "zmf":
        return _zmf(x, *p)
    if name == "pimf":
        return _smf(x, p[0], p[1]) * _zmf(x, p[2], p[3])
    raise KeyError(name)


def random_params(name: str, rng: random.Random) -> list[float]:
    """Valid parameters of `name` drawn from its roles (independently of the reparametrisation)."""
    out: list[float] = []
    for role in MF_TYPES[name].roles:
        if role is ParamRole.REAL:
            out.append(rng.uniform(-3, 3))
        elif role in (ParamRole.WIDTH, ParamRole.POSITIVE):
            out.append(rng.uniform(0.3, 3))
        else:
            out.append(out[-1] + rng.uniform(0.2, 2))
    return out


def breakpoints(p: list[float]) -> list[float]:
    s = sorted(p)
    return s + [0.5 * (u + v) for u, v in zip(s[:-1], s[1:], strict=True)]


# MATLAB accepts these; Octave 0.4.6 refuses most of them (a == b, non-integer b) or differs.
DEGENERATE = [
    ("trimf", [0.0, 0.0, 2.0]),
    ("trimf", [0.0, 2.0, 2.0]),
    ("trimf", [1.0, 1.0, 1.0]),
    ("trapmf", [0.0, 0.0, 1.0, 2.0]),
    ("trapmf", [0.0, 1.0, 2.0, 2.0]),
    ("trapmf", [1.0, 1.0, 1.0, 1.0]),
    ("gbellmf", [1.5, 1.7, 0.0]),
    ("gbellmf", [-1.5, 2.0, 0.0]),
    ("gbellmf", [1.0, 0.3, 0.5]),
    ("smf", [1.0, 1.0]),
    ("zmf", [1.0, 1.0]),
    ("pimf", [0.0, 0.0, 1.0, 1.0]),
    ("pimf", [0.0, 1.0, 1.0, 2.0]),
    ("smf", [1.0, 0.0]),  # crossed: MATLAB's step x >= (a + b) / 2
    ("zmf", [1.0, 0.0]),
    ("pimf", [0.5, -0.5, 1.5, 1.0]),  # both pairs crossed
    ("dsigmf", [2.0, -1.0, 1.0, 1.0]),  # f1 < f2 for x < -3: MATLAB's |f1 - f2|
    ("gauss2mf", [1.0, 1.0, 1.0, -1.0]),  # c1 > c2: peak below 1
]


# --- smoke -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", TYPES)
def test_mf_keeps_shape_device_dtype(name: str, device: torch.device, dtype: torch.dtype) -> None:
    t = MF_TYPES[name]
    p = torch.tensor(t.init(-1.0, 1.0, 3), dtype=dtype, device=device)  # (3, P)
    x = torch.randn(2, 3, 5, generator=torch.Generator().manual_seed(0)).to(device, dtype)
    y = t.fn(x, p[0])
    assert y.shape == x.shape and y.dtype == dtype and y.device.type == device.type
    grid = t.fn(x.reshape(-1, 1), p)  # (N, 1) with (K, P) -> (N, K)
    assert grid.shape == (30, 3) and grid.dtype == dtype
    torch.testing.assert_close(grid[:, 0], y.reshape(-1), **tolerances(dtype))


# --- range and peak ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", TYPES)
def test_mf_range_is_unit_interval_and_peak_reaches_one(name: str) -> None:
    t = MF_TYPES[name]
    rng = random.Random(1)
    sets = [list(p) for p in t.init(-10.0, 10.0, 4)] + [random_params(name, rng) for _ in range(5)]
    sets += [p for n, p in DEGENERATE if n == name]
    x = torch.linspace(-20, 20, 2001, dtype=F64)
    for p in sets:
        pt = torch.tensor(p, dtype=F64)
        y = t.fn(torch.cat([x, torch.tensor(breakpoints(p), dtype=F64)]), pt)
        assert torch.all((y >= 0) & (y <= 1)), (p, y.min(), y.max())
        peak = t.peak(p)
        if peak is not None:
            assert t.fn(torch.tensor([peak], dtype=F64), pt).item() == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("name", ["sigmf", "dsigmf", "psigmf"])
def test_sigmoid_types_approach_one(name: str) -> None:
    t = MF_TYPES[name]
    x = torch.linspace(-30, 30, 6001, dtype=F64)
    p = torch.tensor({"sigmf": [4.0, 0.0], "dsigmf": [8, -5, 8, 5], "psigmf": [8, -5, -8, 5]}[name])
    assert t.fn(x, p.to(F64)).max().item() > 1 - 1e-12


# --- reference values --------------------------------------------------------------------------


def _octave_cases() -> list[dict]:
    return json.loads((DATA / "mf_reference.json").read_text())["cases"]


@pytest.mark.parametrize("name", TYPES)
def test_mf_matches_octave_reference(name: str) -> None:
    cases = [c for c in _octave_cases() if c["type"] == name]
    assert cases, f"no Octave reference values for {name}; rerun generate_mf_reference.py"
    for c in cases:
        y = MF_TYPES[name].fn(torch.tensor(c["x"], dtype=F64), torch.tensor(c["params"], dtype=F64))
        torch.testing.assert_close(y, torch.tensor(c["y"], dtype=F64), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", TYPES)
def test_mf_matches_matlab_closed_form(name: str) -> None:
    t = MF_TYPES[name]
    rng = random.Random(7)
    sets = [random_params(name, rng) for _ in range(10)] + [p for n, p in DEGENERATE if n == name]
    for p in sets:
        xs = [rng.uniform(-8, 8) for _ in range(40)] + breakpoints(p)
        got = t.fn(torch.tensor(xs, dtype=F64), torch.tensor(p, dtype=F64))
        want = torch.tensor([matlab_mf(name, x, p) for x in xs], dtype=F64)
        torch.testing.assert_close(
            got, want, rtol=1e-12, atol=1e-14, msg=lambda m, p=p: f"{p}: {m}"
        )


def test_matlab_semantics_where_octave_differs() -> None:
    # dsigmf is |f1 - f2| (MATLAB); Octave 0.4.6 would give max(0, f1 - f2) = 0 here.
    x = torch.tensor([-5.0], dtype=F64)
    f1, f2 = 1 / (1 + math.exp(-2 * (-5 + 1))), 1 / (1 + math.exp(-(-5 - 1)))
    assert evaluate("dsigmf", x, [2.0, -1.0, 1.0, 1.0]).item() == pytest.approx(abs(f1 - f2))
    # smf with a == b is the step x >= a in MATLAB (Octave: x > a).
    assert evaluate("smf", [1.0], [1.0, 1.0]).item() == 1.0
    assert evaluate("zmf", [1.0], [1.0, 1.0]).item() == 1.0
    # trimf with a == b: a step left edge, 1 at x == b (Octave's validation refuses it).
    assert evaluate("trimf", [0.0, 1.0, -1e-9], [0.0, 0.0, 2.0]).tolist() == [1.0, 0.5, 0.0]


# --- gradients ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", TYPES)
def test_mf_gradcheck_in_x_and_params(name: str) -> None:
    t = MF_TYPES[name]
    rng = random.Random(3)
    p = random_params(name, rng)
    bps = breakpoints(p)
    xs = [v for v in (rng.uniform(-6, 6) for _ in range(60)) if min(abs(v - b) for b in bps) > 1e-2]
    x = torch.tensor(xs[:20], dtype=F64, requires_grad=True)
    pt = torch.tensor(p, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(t.fn, (x, pt), eps=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", TYPES)
def test_mf_gradients_are_finite_at_breakpoints_and_degenerate_params(name: str) -> None:
    t = MF_TYPES[name]
    sets = [list(p) for p in t.init(-1, 1, 3)] + [p for n, p in DEGENERATE if n == name]
    for p in sets:
        x = torch.tensor(breakpoints(p) + [-50.0, 50.0], dtype=F64, requires_grad=True)
        pt = torch.tensor(p, dtype=F64, requires_grad=True)
        gx, gp = torch.autograd.grad(t.fn(x, pt).sum(), (x, pt))
        assert torch.isfinite(gx).all() and torch.isfinite(gp).all(), (p, gx, gp)


CLOSED_FORM = [name for name in TYPES if MF_TYPES[name].value_and_grad is not None]


def test_the_smooth_types_carry_a_closed_form_derivative() -> None:
    assert CLOSED_FORM == ["dsigmf", "gauss2mf", "gaussmf", "gbellmf", "psigmf", "sigmf"]


@pytest.mark.parametrize("name", CLOSED_FORM)
def test_value_and_grad_equals_the_function_and_its_autograd_derivative(name: str) -> None:
    t = MF_TYPES[name]
    rng = random.Random(7)
    p = torch.tensor([random_params(name, rng) for _ in range(5)], dtype=F64)  # (5, P)
    # random points, and every parameter value: x == c (gbellmf's centre, gauss2mf's branch
    # points), where the derivative is a one-sided or piecewise-constant limit
    xs = [rng.uniform(-6, 6) for _ in range(40)] + p.flatten().tolist()
    x = torch.tensor(xs, dtype=F64).unsqueeze(-1)  # (M, 1) against (5, P): (M, 5)
    f, grad = t.value_and_grad(x, p)
    torch.testing.assert_close(f, t.fn(x, p), rtol=0, atol=0)
    cotangent = torch.randn(f.shape, generator=torch.Generator().manual_seed(1), dtype=F64)
    leaf = p.clone().requires_grad_()
    (want,) = torch.autograd.grad(t.fn(x, leaf), leaf, cotangent)
    assert grad.shape == (t.n_params, *f.shape)
    got = (cotangent * grad).sum(dim=1).T
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", TYPES)
def test_free_vjp_is_the_chain_rule_of_from_free(name: str) -> None:
    t = MF_TYPES[name]
    gen = torch.Generator().manual_seed(2)
    free = 3.0 * torch.randn(30, t.n_params, generator=gen, dtype=F64)
    free[0] = -800.0  # softplus below the width floor and zero break-point increments
    cotangent = torch.randn(free.shape, generator=gen, dtype=F64)
    leaf = free.clone().requires_grad_()
    (want,) = torch.autograd.grad(t.from_free(leaf), leaf, cotangent)
    torch.testing.assert_close(t.free_vjp(free, cotangent), want, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("name", TYPES)
def test_from_free_with_slope_gives_from_free_and_the_chain_rule_of_free_vjp(name: str) -> None:
    t = MF_TYPES[name]
    gen = torch.Generator().manual_seed(5)
    free = 3.0 * torch.randn(30, t.n_params, generator=gen, dtype=F64)
    free[0] = -800.0  # below the width floor: slope 0 there
    cotangent = torch.randn(free.shape, generator=gen, dtype=F64)
    params, slope = t.from_free_with_slope(free)
    assert torch.equal(params, t.from_free(free))
    elementwise = all(r.name in ("REAL", "WIDTH", "POSITIVE") for r in t.roles)
    assert (slope is not None) == elementwise
    if slope is not None:
        assert torch.equal(cotangent * slope, t.free_vjp(free, cotangent))


# --- module == function ------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "params"), DEGENERATE, ids=[f"{n}{p}" for n, p in DEGENERATE])
def test_module_matches_function_for_degenerate_params_at_their_breakpoints(
    name: str, params: list[float]
) -> None:
    """Equal break points survive the reparametrisation exactly (trimf [0 0 2] is 1 at 0), and
    a crossed smf/zmf/pimf pair is stored as its midpoint twice, the same function."""
    x = torch.tensor([*breakpoints(params), -9.0, 9.0], dtype=F64)
    m = MembershipFunctions([(name, params)])
    torch.testing.assert_close(m(x)[:, 0], evaluate(name, x, params), rtol=0, atol=1e-15)


def test_crossed_step_pairs_are_accepted_and_stored_as_their_midpoint() -> None:
    m = MembershipFunctions([("smf", [1.0, 0.0]), ("pimf", [0.5, -0.5, 1.5, 1.0])])
    assert [p for _, p in m.params()] == [(0.5, 0.5), (0.0, 0.0, 1.25, 1.25)]
    assert MF_TYPES["smf"].peak([1.0, 0.0]) == 0.5
    assert evaluate("smf", [0.5, 0.49], [1.0, 0.0]).tolist() == [1.0, 0.0]
    # pimf still needs b <= c once the crossed pairs are read as their midpoints
    with pytest.raises(InvalidParameterError, match=r"pimf parameter c=3.0 must be >= b=2.0"):
        evaluate("pimf", [0.0], [0.0, 2.0, 3.0, 0.0])


@pytest.mark.parametrize("name", TYPES)
def test_module_matches_function(name: str, device: torch.device, dtype: torch.dtype) -> None:
    t = MF_TYPES[name]
    own = t.init(-2.0, 3.0, 3)
    mfs = [(name, own[0]), ("gaussmf", [0.7, 0.0]), (name, own[1]), (name, own[2])]
    m = MembershipFunctions(mfs, dtype=dtype, device=device)
    x = torch.linspace(-4, 5, 37, dtype=dtype, device=device).reshape(37, 1)
    y = m(x)
    assert y.shape == (37, 1, 4) and y.dtype == dtype
    for j, (tn, p) in enumerate(mfs):
        want = MF_TYPES[tn].fn(x, torch.tensor(p, dtype=dtype, device=device))
        torch.testing.assert_close(y[..., j], want, **tolerances(dtype))
    got = m.params()
    for (tn, p), (gn, gp) in zip(mfs, got, strict=True):
        assert gn == tn and gp == pytest.approx(p, abs=1e-5 if dtype == torch.float32 else 1e-12)


@pytest.mark.parametrize("name", TYPES)
def test_batched_module_matches_per_model(name: str) -> None:
    t = MF_TYPES[name]
    inits = [t.init(-1.0 - b, 2.0 + b, 2) for b in range(3)]  # 3 models, 2 MFs each
    mfs = [(name, torch.tensor([inits[b][j] for b in range(3)], dtype=F64)) for j in range(2)]
    mfs.append(("gaussmf", [0.5, 0.5]))  # shared by all models
    m = MembershipFunctions(mfs)
    assert m.batch_size == 3
    x = torch.randn(3, 11, generator=torch.Generator().manual_seed(2), dtype=F64)
    y = m(x)
    assert y.shape == (3, 11, 3)
    for b in range(3):
        single = MembershipFunctions([(name, inits[b][0]), (name, inits[b][1]), mfs[2]])
        torch.testing.assert_close(y[b], single(x[b]), rtol=1e-12, atol=1e-14)
        got = [v for _, p in m.params(b) for v in p]
        assert got == pytest.approx([v for _, p in single.params() for v in p], abs=1e-12)
    with pytest.raises(DataError, match="model-batch"):
        m(torch.zeros(2, 11, dtype=F64))
    with pytest.raises(InvalidParameterError, match="model"):
        m.params()


def test_module_prints_mfs_in_fis_words() -> None:
    m = MembershipFunctions([("gbellmf", [2.0, 2.0, 0.0])], names=["low"])
    assert "MF1='low':'gbellmf',[2 2 0]" in repr(m)


def test_training_keeps_parameters_valid() -> None:
    mfs = [(n, MF_TYPES[n].init(0.0, 1.0, 1)[0]) for n in TYPES]
    m = MembershipFunctions(mfs)
    opt = torch.optim.SGD(m.parameters(), lr=50.0)
    x = torch.linspace(-1, 2, 50, dtype=F64)
    for step in range(5):
        opt.zero_grad()
        loss = ((m(x) - (step % 2)) ** 2).sum() * 100
        loss.backward()
        opt.step()
    for j, (name, p) in enumerate(m.params()):
        MF_TYPES[name].validate(p, where=f"mf{j}")
    assert torch.isfinite(m(x)).all()
    assert all(torch.isfinite(p.grad).all() for p in m.parameters())


# --- validation --------------------------------------------------------------------------------


def _violations(name: str) -> list[tuple[list[float], str]]:
    """Parameter vectors that break each constraint of `name`, with the parameter named."""
    t = MF_TYPES[name]
    base = list(t.init(0.0, 1.0, 2)[0])
    out = [(base[:-1], "takes"), ([*base[:-1], math.nan], t.param_names[-1])]
    for i, role in enumerate(t.roles):
        bad = list(base)
        if role is ParamRole.WIDTH:
            bad[i] = 0.0
        elif role is ParamRole.POSITIVE:
            bad[i] = -1.0
        elif role is ParamRole.ORDERED:
            bad[i] = bad[i - 1] - 1.0
        else:
            continue
        out.append((bad, t.param_names[i]))
    return out


@pytest.mark.parametrize("name", TYPES)
def test_invalid_params_raise_naming_place_and_parameter(name: str) -> None:
    t = MF_TYPES[name]
    for bad, pname in _violations(name):
        with pytest.raises(InvalidParameterError, match=rf"model\.fis:12.*{pname}"):
            t.validate(bad, where="model.fis:12")
        with pytest.raises(InvalidParameterError):
            evaluate(name, [0.0], bad)
        with pytest.raises(InvalidParameterError):
            MembershipFunctions([(name, bad)])


def test_unknown_type_lists_known_types() -> None:
    with pytest.raises(InvalidParameterError, match="gbellmf.*trimf"):
        evaluate("bellmf", [0.0], [1.0, 2.0, 3.0])


def test_init_refuses_bad_range_and_count() -> None:
    with pytest.raises(InvalidParameterError, match="range"):
        MF_TYPES["gaussmf"].init(1.0, 1.0, 3)
    with pytest.raises(InvalidParameterError, match="n_mfs"):
        MF_TYPES["gaussmf"].init(0.0, 1.0, 0)


# --- reparametrisation -------------------------------------------------------------------------


@pytest.mark.parametrize("name", TYPES)
def test_reparam_round_trip_and_any_free_vector_is_valid(name: str) -> None:
    t = MF_TYPES[name]
    rng = random.Random(11)
    sets = [list(p) for p in t.init(-10.0, 10.0, 5)] + [random_params(name, rng) for _ in range(20)]
    sets += [p for n, p in DEGENERATE if n == name and t.validate(p, "x") is None]
    p = torch.tensor(sets, dtype=F64)
    back = t.from_free(t.to_free(p))
    want = t.canonical(p)  # crossed STEP pairs come back as their midpoint twice
    for i, role in enumerate(t.roles):
        if role is ParamRole.WIDTH:
            want[:, i] = want[:, i].abs()
    torch.testing.assert_close(back, want, rtol=0, atol=1e-12)
    free = 5 * torch.randn(200, t.n_params, generator=torch.Generator().manual_seed(5), dtype=F64)
    t.validate(t.from_free(free), where="from_free")


@pytest.mark.parametrize("name", TYPES)
def test_projection_keeps_valid_params_and_makes_any_vector_valid(name: str) -> None:
    t = MF_TYPES[name]
    rng = random.Random(12)
    valid = torch.tensor([random_params(name, rng) for _ in range(20)], dtype=F64)
    want = t.canonical(valid)
    for i, role in enumerate(t.roles):
        if role is ParamRole.WIDTH:
            want[:, i] = want[:, i].abs()
    torch.testing.assert_close(t.project(valid), want, rtol=0, atol=0)
    anything = 5 * torch.randn(300, t.n_params, generator=torch.Generator().manual_seed(6))
    t.validate(t.project(anything.to(F64)), where="project")


def test_projection_of_break_points_is_isotonic_regression() -> None:
    from sklearn.isotonic import isotonic_regression

    gen = torch.Generator().manual_seed(7)
    for name in ("trimf", "trapmf"):
        v = 3 * torch.randn(200, MF_TYPES[name].n_params, generator=gen, dtype=F64)
        got = MF_TYPES[name].project(v)
        want = torch.from_numpy(np.stack([isotonic_regression(row.numpy()) for row in v]))
        torch.testing.assert_close(got, want, rtol=0, atol=1e-12)
    # a crossed trimf peak and foot meet at their mean; the other break point stays
    got = MF_TYPES["trimf"].project(torch.tensor([0.0, 2.0, 1.0], dtype=F64))
    assert got.tolist() == [0.0, 1.5, 1.5]


# --- initialisation ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", TYPES)
def test_init_spreads_valid_mfs_over_the_range(name: str) -> None:
    t = MF_TYPES[name]
    for n in (1, 2, 4, 7):
        ps = t.init(-3.0, 5.0, n)
        assert len(ps) == n
        t.validate(ps if n > 0 else [], where="init")
        assert all(len(p) == t.n_params for p in ps)
    ps = torch.tensor(t.init(-3.0, 5.0, 5), dtype=F64)
    # adjacent MFs cross half way between the grid centres linspace(-3, 5, 5)
    mids = torch.tensor([-2.0, 0.0, 2.0, 4.0], dtype=F64)
    left = t.fn(mids, ps[:-1])
    right = t.fn(mids, ps[1:])
    if name not in ("sigmf", "smf", "zmf"):  # monotone types do not form a partition
        torch.testing.assert_close(left, right, rtol=0, atol=0.05)


def test_init_matches_matlab_genfis1() -> None:
    # MATLAB genparam for range [-10, 10], 4 MFs: half spacing h = 20/6, second centre -10/3
    h, c = 20 / 6, -10 / 3
    r = math.sqrt(2 * math.log(2))
    want = {
        "gbellmf": (h, 2.0, c),
        "gaussmf": (h / r, c),
        "trimf": (c - 2 * h, c, c + 2 * h),
        "trapmf": (c - 1.4 * h, c - 0.6 * h, c + 0.6 * h, c + 1.4 * h),
        "pimf": (c - 1.4 * h, c - 0.6 * h, c + 0.6 * h, c + 1.4 * h),
        "gauss2mf": (0.4 * h / r, c - 0.6 * h, 0.4 * h / r, c + 0.6 * h),
        "dsigmf": (2.0, c - h, 2.0, c + h),
        "psigmf": (2.0, c - h, -2.0, c + h),
    }
    for name, params in want.items():
        assert MF_TYPES[name].init(-10, 10, 4)[1] == pytest.approx(params, rel=1e-14), name


def test_registry_table_has_one_row_per_type_from_the_registry() -> None:
    from anfis_torch.membership import registry_table

    rows = registry_table().splitlines()[2:]
    assert [r.split("|")[1].strip().strip("`") for r in rows] == sorted(MF_TYPES)
    for row in rows:
        name = row.split("|")[1].strip().strip("`")
        cells = [c.strip() for c in row.split("|")[1:-1]]
        params = [p.split()[0] for p in cells[1].split(", ")]
        assert params == list(MF_TYPES[name].param_names)
        mid = MF_TYPES[name].init(0.0, 1.0, 3)[1]
        assert [float(v) for v in cells[2].strip("[]").split()] == pytest.approx(mid, rel=1e-3)


def test_cached_constants_made_in_inference_mode_can_be_saved_by_autograd() -> None:
    from anfis_torch.membership import _constant

    with torch.inference_mode():
        c = _constant(0.125, F64, torch.device("cpu"))  # a value no other code asks for
    assert not c.is_inference()
    x = torch.rand(3, dtype=F64, requires_grad=True)
    (g,) = torch.autograd.grad(torch.logaddexp(x, c).sum(), x)
    assert torch.isfinite(g).all()
