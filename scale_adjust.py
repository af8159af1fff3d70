"""Scale adjustment of the SA-TGaussian policy (paper eq. 7-8).

Two ways in. `discount(mu, low, high, k, d_min)` is eq. 8 as a differentiable function of the
location. `discount_value` and `discount_slope` take the location's distance from its nearer bound
instead, as a fraction q = (h - |mu - c|) / h of the half-width: the truncated heads form that
distance from the actor's output (1 - |tanh g| = 2 / (1 + e^(2|g|))) without ever rounding mu to a
bound, which is where eq. 8 matters most. Both run on torch tensors and numpy arrays alike.
"""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from array_ops import ops

__all__ = ["D_MIN", "K", "check_discount_args", "discount", "discount_slope", "discount_value"]

# The paper's eq. 8 settings (Experimental Setup): every default of k and d_min in the project is these.
K = 2.0
D_MIN = 0.01


def check_discount_args(k: float, d_min: float) -> None:
    """Raise a ValueError naming the fix for k or d_min that is not a positive finite number."""
    if not 0 < k < float("inf"):
        raise ValueError(f"k must be > 0 and finite (the paper uses k=2; got k={k})")
    if not 0 < d_min < float("inf"):
        raise ValueError(
            f"d_min must be > 0 and finite, since the adjusted scale sigma * d must stay positive "
            f"(the paper uses d_min=0.01; got d_min={d_min})"
        )


def discount_value(q, k: float, d_min: float, r=None):
    """d of eq. 8 from q = (h - |mu - c|) / h, mu's distance from its nearer bound in half-widths.

    With r = |mu - c| / h = 1 - q, eq. 8 is d = (1 - r^k)^(1/k) (1 - d_min) + d_min. Near a bound
    q is small and 1 - r^k = -expm1(k log1p(-q)) keeps its digits (k = 2: q (2 - q)); near the
    centre r is small and 1 - r^k is exact as written, given r itself (1 - q has lost r's digits
    there, which matters for k < 1). q < 0 (mu outside, or rounding) gives d_min, as at the bound.
    Returns (d, y) with y = 1 - r^k, which discount_slope reuses. k and d_min are taken as checked
    (check_discount_args).
    """
    xp = ops(q)
    if k == 2:  # the paper's k, in fewer ops
        y = q * (2 - q)
    else:
        # Each branch only sees arguments where it is finite and warning-free.
        near = -xp.expm1(k * xp.log1p(-xp.clamp_max(q, 0.5)))
        r = xp.clamp_min(1 - q, 0.0) if r is None else r
        y = xp.where(q < 0.5, near, 1 - r**k)
    y = xp.clamp_min(y, 0.0)
    return (xp.sqrt(y) if k == 2 else y ** (1 / k)) * (1 - d_min) + d_min, y


def discount_slope(q, y, k: float, d_min: float, r=None):
    """dd/dq from discount_value's (q, y): (1 - d_min) y^(1/k - 1) r^(k - 1), r = 1 - q.

    It is infinite at the bounds (and at the centre for k < 1): there it is evaluated at
    tiny-clamped y and r, so that multiplied by a vanishing dq/d(input) it gives 0, not NaN.
    """
    xp = ops(y)
    tiny = xp.tiny(y.dtype)
    if k == 2:
        return (1 - q) / xp.sqrt(xp.clamp_min(y, tiny)) * (1 - d_min)
    r = 1 - q if r is None else r
    return xp.clamp_min(y, tiny) ** (1 / k - 1) * xp.clamp_min(r, tiny) ** (k - 1) * (1 - d_min)


def discount(
    mu: torch.Tensor,
    low: float | torch.Tensor = -1.0,
    high: float | torch.Tensor = 1.0,
    k: float = K,
    d_min: float = D_MIN,
) -> torch.Tensor:
    """Scale discount d(mu; l, u) of eq. 8, so that sigma' = sigma * d (eq. 7).

    With c = (u + l) / 2 and h = (u - l) / 2 this is

        d = (1 - |mu - c|^k / h^k)^(1/k) * (1 - d_min) + d_min,

    a "super-ellipse" equal to 1 at the centre and to d_min at both bounds.
    Eq. 8 as printed raises (mu - c) itself to the power k, which for odd k makes
    d exceed 1 on the lower side; Figure 3 shows curves symmetric about c, so the
    absolute value |mu - c| is used. d_min > 1 (the paper's ablation uses 2.0) is
    allowed: the scale then grows towards the bounds.

    The value is exact for every mu in [l, u]. The derivative of the root is
    infinite at the bounds (and, for k < 1, at the centre); there the gradient is
    that of the root clamped to a tiny positive argument, so it stays finite even
    when mu is exactly +-1. A mu that came from tanh(g) has lost its distance from
    the bound once tanh rounds (|g| > ~9 in float32): the heads use discount_value
    on the distance formed from g instead.

    Args:
        mu: location, any shape, inside [low, high]; a tensor, or a numpy array.
        low: lower action bound l.
        high: upper action bound u.
        k: kurtosis exponent, > 0.
        d_min: discount at the bounds, > 0.

    Returns:
        d with the shape of mu (broadcast with low, high).
    """
    check_discount_args(k, d_min)
    if torch.is_grad_enabled() and getattr(mu, "requires_grad", False):
        return _Discount.apply(mu, low, high, float(k), float(d_min))
    return _Discount.value(mu, low, high, float(k), float(d_min))[0]


class _Discount(torch.autograd.Function):
    """Eq. 8 of mu with a closed-form derivative."""

    @staticmethod
    def value(mu, low, high, k, d_min):
        """d, and what the slope needs, for a torch tensor or a numpy array mu."""
        half, centre = (high - low) / 2, (high + low) / 2
        dev = mu - centre
        q = (half - abs(dev)) / half  # the difference is exact where it matters, near a bound
        r = abs(dev) / half
        d, y = discount_value(q, k, d_min, r)
        return d, dev, q, r, y, half

    @staticmethod
    def forward(ctx, mu, low, high, k, d_min):
        d, dev, q, r, y, half = _Discount.value(mu, low, high, k, d_min)
        ctx.save_for_backward(dev, q, r, y)
        ctx.args = (half, k, d_min)
        return d

    @staticmethod
    @once_differentiable  # the derivatives are closed forms, without a graph of their own
    def backward(ctx, grad):
        dev, q, r, y = ctx.saved_tensors
        half, k, d_min = ctx.args
        # dq/dmu = -sign(mu - c) / h
        slope = -discount_slope(q, y, k, d_min, r) * torch.sign(dev) / half
        return grad * slope, None, None, None, None
