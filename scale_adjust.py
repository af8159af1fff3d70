"""Scale adjustment of the SA-TGaussian policy (paper eq. 7-8)."""

from __future__ import annotations

import torch
from torch.autograd.function import once_differentiable

from array_ops import ops

__all__ = ["discount", "check_discount_args"]


def check_discount_args(k: float, d_min: float) -> None:
    """Raise a ValueError naming the fix for k <= 0 or d_min <= 0."""
    if not k > 0:
        raise ValueError(f"k must be > 0 (the paper uses k=2; got k={k})")
    if not d_min > 0:
        raise ValueError(
            f"d_min must be > 0, since the adjusted scale sigma * d must stay positive "
            f"(the paper uses d_min=0.01; got d_min={d_min})"
        )


def discount(
    mu: torch.Tensor,
    low: float | torch.Tensor = -1.0,
    high: float | torch.Tensor = 1.0,
    k: float = 2.0,
    d_min: float = 0.01,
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
    when mu is exactly +-1 (float32 tanh saturates for |x| > ~9).

    Args:
        mu: location, any shape, inside [low, high]; a tensor, or a numpy array (the
            trainer's per-step path).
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
    return _Discount.value(mu, low, high, float(k), float(d_min))[0]  # rollout: no autograd node


class _Discount(torch.autograd.Function):
    """Eq. 8 with a closed-form derivative: few tensor ops, as it runs on every PPO step."""

    @staticmethod
    def value(mu, low, high, k, d_min):
        """d and its intermediates, for a torch tensor or a numpy array mu."""
        half, centre = (high - low) / 2, (high + low) / 2
        dev = mu if isinstance(centre, float) and centre == 0 else mu - centre
        r = abs(dev) if isinstance(half, float) and half == 1 else abs(dev) / half
        # r > 1 by rounding (or mu outside): d = d_min, as at the bound
        y = ops(r).clamp_min(1 - r**k, 0.0)
        return y ** (1 / k) * (1 - d_min) + d_min, dev, r, y, half

    @staticmethod
    def forward(ctx, mu, low, high, k, d_min):
        d, dev, r, y, half = _Discount.value(mu, low, high, k, d_min)
        ctx.save_for_backward(dev, r, y)
        ctx.args = (half, k, d_min)
        return d

    @staticmethod
    def slope(dev, r, y, half, k, d_min):
        """d d / d mu from value()'s intermediates (tensors or numpy arrays).

        It is -(1 - d_min) y^(1/k - 1) r^(k - 1) sign(mu - c) / h, infinite at the bounds
        (and at the centre for k < 1): there it is evaluated at tiny-clamped y and r.
        """
        xp = ops(y)
        tiny = xp.tiny(y.dtype)
        if k == 2:  # the paper's k: y^(-1/2) r sign(mu - c), in fewer ops
            return xp.copysign(r, dev) / xp.sqrt(xp.clamp_min(y, tiny)) * (-(1 - d_min) / half)
        slope = xp.clamp_min(y, tiny) ** (1 / k - 1) * xp.clamp_min(r, tiny) ** (k - 1)
        return slope * xp.sign(dev) * (-(1 - d_min) / half)

    @staticmethod
    @once_differentiable  # the derivatives are closed forms, without a graph of their own
    def backward(ctx, grad):
        dev, r, y = ctx.saved_tensors
        return grad * _Discount.slope(dev, r, y, *ctx.args), None, None, None, None
