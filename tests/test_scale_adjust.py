"""Scale-adjustment function d(mu; l, u) of eq. 8."""

import math

import mpmath as mp
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as hs

from scale_adjust import discount

KS = [0.5, 1.0, 2.0, 3.0, 4.0]
DMINS = [0.001, 0.01, 0.5, 2.0]
BOUNDS = [(-1.0, 1.0), (4.0, 4.5), (-3.0, 0.0)]


def slow_discount(mu, lo, hi, k, d_min):
    """Eq. 8 written out with |mu - c| in 50-digit mpmath (independent of the array code; plain
    floats lose 1 - |mu|^k to rounding within an ulp or two of a bound)."""
    with mp.workdps(50):
        mu, lo, hi, k, d_min = (mp.mpf(float(v)) for v in (mu, lo, hi, k, d_min))
        c, h = (hi + lo) / 2, (hi - lo) / 2
        inner = abs(h**k - abs(mu - c) ** k)
        return float(inner ** (1 / k) / h * (1 - d_min) + d_min)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_matches_slow_reference(dtype):
    for lo, hi in BOUNDS:
        mu = torch.linspace(lo, hi, 101, dtype=dtype)
        for k in KS:
            for d_min in DMINS:
                ref = torch.tensor(
                    [slow_discount(m, lo, hi, k, d_min) for m in mu.double().tolist()], dtype=torch.float64
                )
                tol = 1e-5 if dtype == torch.float32 else 1e-12
                assert torch.allclose(discount(mu, lo, hi, k, d_min).double(), ref, atol=tol, rtol=0)


def test_properties():
    for lo, hi in BOUNDS:
        c = (lo + hi) / 2
        mu = torch.linspace(lo, hi, 201, dtype=torch.float64)
        for k in KS:
            for d_min in DMINS:
                d = discount(mu, lo, hi, k, d_min)
                assert discount(
                    torch.tensor(c, dtype=torch.float64), lo, hi, k, d_min
                ).item() == pytest.approx(1.0)
                ends = discount(torch.tensor([lo, hi], dtype=torch.float64), lo, hi, k, d_min)
                assert torch.allclose(ends, torch.full_like(ends, d_min), atol=1e-15)
                assert torch.allclose(d, d.flip(0), atol=1e-12)  # symmetric about c
                assert d.min() >= min(d_min, 1.0) - 1e-12 and d.max() <= max(d_min, 1.0) + 1e-12
                # monotone in |mu - c|: decreasing for d_min < 1, increasing for d_min > 1
                upper = d[100:]
                steps = upper[1:] - upper[:-1]
                assert (steps <= 1e-15).all() if d_min < 1 else (steps >= -1e-15).all()


def test_odd_k_is_symmetric_unlike_eq8_as_printed():
    """Eq. 8 with (mu - c)^k, as printed, gives d = (1 + 0.125)^(1/3) 0.99 + 0.01 > 1 at mu = -0.5 for k = 3;
    with |mu - c| it is symmetric and below 1."""
    mu = torch.tensor([-0.5, 0.5], dtype=torch.float64)
    d = discount(mu, k=3.0)
    assert d[0] == pytest.approx(d[1]) and d.max() < 1


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_value_and_gradient_finite_at_and_near_bounds(dtype):
    g = torch.tensor([-50.0, -9.5, -3.0, 0.0, 1e-8, 3.0, 9.5, 50.0], dtype=dtype, requires_grad=True)
    mu = torch.tanh(g)
    assert (mu.abs() == 1).any()  # float32/64 tanh saturates: the bounds themselves are hit
    for k in KS:
        for d_min in DMINS:
            g.grad = None
            d = discount(torch.tanh(g), -1.0, 1.0, k, d_min)
            d.sum().backward()
            assert torch.isfinite(d).all() and torch.isfinite(g.grad).all(), (k, d_min)
    # directly at mu = +-1 and at the centre, gradient w.r.t. mu itself
    for k in KS:
        mu = torch.tensor([-1.0, 0.0, 1.0], dtype=dtype, requires_grad=True)
        discount(mu, k=k).sum().backward()
        assert torch.isfinite(mu.grad).all()


def test_gradient_matches_analytic_inside():
    mu = torch.tensor([-0.7, -0.2, 0.4, 0.9], dtype=torch.float64, requires_grad=True)
    k, d_min = 2.0, 0.01
    discount(mu, k=k, d_min=d_min).sum().backward()
    m = mu.detach().numpy()
    ref = -(1 - d_min) * m / np.sqrt(1 - m**2)  # d/dmu of sqrt(1 - mu^2)
    assert np.allclose(mu.grad.numpy(), ref, rtol=1e-10)
    # other k take the general branch, and other bounds scale both: against central differences
    h = 1e-6
    for k in (0.5, 2.0, 3.0, 7.0):
        for low, high in ((-1.0, 1.0), (0.0, 4.0)):
            x = (mu.detach() + 1) * (high - low) / 2 + low  # the same points, inside [low, high]
            x.requires_grad_(True)
            discount(x, low, high, k=k, d_min=d_min).sum().backward()
            num = (
                discount(x.detach() + h, low, high, k=k, d_min=d_min)
                - discount(x.detach() - h, low, high, k=k, d_min=d_min)
            ) / (2 * h)
            assert torch.allclose(x.grad, num, rtol=1e-7), (k, low, high)


@pytest.mark.parametrize("k,d_min", [(0.0, 0.01), (-1.0, 0.01), (2.0, 0.0), (2.0, -0.1)])
def test_bad_arguments_raise(k, d_min):
    with pytest.raises(ValueError, match="k must be > 0" if k <= 0 else "d_min must be > 0"):
        discount(torch.zeros(3), k=k, d_min=d_min)


@settings(max_examples=200, deadline=None)
@given(mu=hs.floats(-1, 1), k=hs.floats(0.2, 6), d_min=hs.floats(1e-4, 3))
def test_property_random(mu, k, d_min):
    x = torch.tensor(mu, dtype=torch.float64, requires_grad=True)
    d = discount(x, k=k, d_min=d_min)
    d.backward()
    assert math.isfinite(d.item()) and math.isfinite(x.grad.item())
    assert min(d_min, 1) - 1e-12 <= d.item() <= max(d_min, 1) + 1e-12
    assert d.item() == pytest.approx(slow_discount(mu, -1.0, 1.0, k, d_min), abs=1e-12)


def test_numpy_input_gives_the_tensor_value():
    """The trainer's per-step sampler evaluates eq. 8 on numpy arrays: the same numbers as on tensors."""
    mu = np.linspace(-1, 1, 101)
    for k, d_min in ((2.0, 0.01), (0.5, 0.2), (7.0, 2.0)):
        ref = discount(torch.from_numpy(mu), k=k, d_min=d_min).numpy()
        assert np.allclose(
            discount(mu, k=k, d_min=d_min), ref, rtol=1e-14, atol=0
        )  # pow may differ by an ulp
