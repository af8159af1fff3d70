"""A truncated normal distribution, exact for any finite parameters (paper eq. 2-5).

    from truncated_normal import TruncatedNormal
    d = TruncatedNormal(loc, scale, low, high)       # torch.distributions conventions
    d.rsample(), d.log_prob(x), d.cdf(x), d.icdf(p), d.entropy(), d.mean, d.variance

Three layers, in this order:
- general kernels (`_k_*`): float64, any finite parameters, in a frame where the near bound is the
  upper one, with the normaliser in log space (see _Core);
- fast kernels (`_kf_*` and the standardised `*_std` functions): for loc inside the bounds, a few
  ops in the input's dtype, written once for torch tensors and numpy arrays (array_ops). The
  `*_std` functions take the standardised bounds (alpha, beta) rather than loc: the truncated
  policy heads (policies.py) form those from the actor's output directly;
- the Distribution class, which picks the kernels.
Each `_k_*` / `_kf_*` kernel returns (value, d/dloc, d/dscale, d/dvalue), which _Kernel turns into
one autograd node with a closed-form backward.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch.autograd.function import once_differentiable
from torch.distributions import Distribution, constraints
from torch.distributions.utils import broadcast_all

from array_ops import ops, stacked

__all__ = [
    "TruncatedNormal",
    "entropy_std",
    "icdf_std",
    "log_prob_grads_std",
    "log_prob_std",
    "log_z_std",
    "variance_std",
]


_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
_SQRT2 = math.sqrt(2.0)
_SQRT_2_OVER_PI = math.sqrt(2 / math.pi)
_SQRT_PI = math.sqrt(math.pi)
# exp() of arguments below this underflows to float64 denormals, which are ~100x slower;
# the clamp changes results by less than 1e-300.
_EXP_FLOOR = -700.0
# Below this t = -b/sqrt(2) the direct forms of g and k below lose at most ~1e-12 to
# cancellation; above it their asymptotic series converge to 1e-13 with 12 terms.
_T_SERIES = 10.0
_N_SERIES = 12
_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)


# --------------------------------------------------------------------------------------
# Standard-normal tail helpers, all float64, all finite for finite input.
# Notation: for t >= 0, erfcx(t) = exp(t^2) erfc(t), so for b <= 0 and t = -b/sqrt(2)
#   Phi(b) = exp(-b^2/2) * erfcx(t) / 2          (no underflow however negative b is)
#   M(b)   = phi(b) / Phi(b) = sqrt(2/pi) / erfcx(t)   (inverse Mills ratio)
# --------------------------------------------------------------------------------------


def _log1mexp(x: torch.Tensor) -> torch.Tensor:
    """log(1 - exp(x)) for x <= 0 (Maechler's two-branch form)."""
    return torch.where(x > -math.log(2), torch.log(-torch.expm1(x)), torch.log1p(-torch.exp(x)))


def _series(t: torch.Tensor, coef) -> torch.Tensor:
    """sum_n coef(n) * (-1)^(n+1) * u^n with u = 1/(2 t^2), n = 1.._N_SERIES (Horner)."""
    u = 1 / (2 * t.clamp(min=_T_SERIES) ** 2)
    acc = torch.zeros_like(u)
    for n in range(_N_SERIES, 0, -1):
        acc = (coef(n) * (-1) ** (n + 1) + acc) * u
    return acc


def _dfact(n: int) -> float:
    """(2n - 1)!!"""
    return float(np.prod(np.arange(1, 2 * n, 2, dtype=np.float64)))


def _g(t: torch.Tensor, ex: torch.Tensor) -> torch.Tensor:
    """g(t) = 1 - sqrt(pi) t erfcx(t) = (b + M(b)) / M(b): how far M(b) is above -b."""
    direct = 1 - _SQRT_PI * t * ex
    return torch.where(t < _T_SERIES, direct, _series(t, _dfact))


def _one_plus_bmg(t: torch.Tensor, ex: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """1 + b M(b) g(t), which tends to 1/b^2 in the deep tail (both forms stable)."""
    b = -_SQRT2 * t
    direct = 1 + b * (_SQRT_2_OVER_PI / ex) * g
    # 1 + bMg = (1 - g (1 + 2t^2)) / (1 - g) and the numerator's series is sum 2n (2n-1)!! ...
    series = _series(t, lambda n: 2 * n * _dfact(n)) / (1 - g)
    return torch.where(t < _T_SERIES, direct, series)


def _log_ndtr_diff_scaled(lo: torch.Tensor, hi: torch.Tensor, width: torch.Tensor):
    """log(Phi(hi) - Phi(lo)) + min(hi, 0)^2 / 2 for lo < hi, lo <= 0, width = hi - lo.

    Either the interval contains 0 (a sum of two erf terms of the same sign: no
    cancellation) or it lies in the lower tail, where the log-space difference is taken
    with the exp(-hi^2/2) factor pulled out analytically, so nothing underflows.
    Returns (value, tail mask, pieces of the tail branch reused by the callers).
    """
    tail = hi < 0
    hi_t = hi.clamp(max=0)
    t_lo, t_hi = -lo / _SQRT2, -hi_t / _SQRT2
    ex_lo, ex_hi = torch.special.erfcx(t_lo), torch.special.erfcx(t_hi)
    r_hi = torch.log(ex_hi / 2)
    # delta = log Phi(lo) - log Phi(hi) <= 0 (the clamp absorbs rounding when hi ~ lo)
    delta = (width * (lo + hi_t) / 2 + torch.log(ex_lo / 2) - r_hi).clamp(max=0)
    log_tail = r_hi + _log1mexp(delta)
    z_mid = 0.5 * (torch.erf(hi.clamp(min=0) / _SQRT2) + torch.erf(-lo / _SQRT2)).clamp(min=0)
    return torch.where(tail, log_tail, torch.log(z_mid)), tail, (t_hi, ex_hi, delta, r_hi)


class _Core:
    """Stable intermediates of TruncatedNormal(loc, scale, low, high), float64.

    Works in a canonical frame with the near bound on the upper side: where
    alpha = (l - mu)/sigma > 0 (both bounds above mu) the axis is flipped, x' = -x,
    so that always a < 0 and either a <= 0 <= b or a < b < 0 (lower tail). s = +-1
    records the flip; every quantity below is of the canonical frame.
    """

    def __init__(self, loc, scale, low, high, alpha=None, beta=None, w=None):
        self.loc, self.scale, self.low, self.high = loc, scale, low, high
        if alpha is None:
            alpha, beta = (low - loc) / scale, (high - loc) / scale
            w = (high - low) / scale  # computed directly, not as beta - alpha
        self.flip = alpha > 0
        self.s = torch.where(self.flip, -1.0, 1.0).to(alpha.dtype)
        a = torch.where(self.flip, -beta, alpha)
        b = torch.where(self.flip, -alpha, beta)
        self.a, self.b, self.w = a, b, w
        self.logzs, self.tail, (t, ex, delta, _) = _log_ndtr_diff_scaled(a, b, w)
        self.delta = delta
        b_pos = b.clamp(min=0)
        # P_a = phi(a)/Z, P_b = phi(b)/Z; the exponents have the -b^2/2 of Z cancelled.
        exp_a = torch.where(self.tail, w * (a + b) / 2, -a * a / 2)
        self.pa = torch.exp((exp_a - _LOG_SQRT_2PI - self.logzs).clamp(min=_EXP_FLOOR))
        self.pb = torch.exp((-b_pos * b_pos / 2 - _LOG_SQRT_2PI - self.logzs).clamp(min=_EXP_FLOOR))
        g = _g(t, ex)
        m = _SQRT_2_OVER_PI / ex
        inv_em1 = 1 / torch.expm1(-delta)
        # b + P_b: in the tail both terms are ~|b| and nearly cancel; M(b) (g + 1/(e^-d - 1))
        # is the same number without the cancellation.
        b_plus_pb = torch.where(self.tail, m * (g + inv_em1), b + self.pb)
        self.dm = b_plus_pb - self.pa  # b - E[x'] (standardised): mean distance from near bound
        # v1 = 1 + b (b + P_b) - a P_a, the recurring combination; ~2/b^2 in the deep tail.
        v1_tail = _one_plus_bmg(t, ex, g) + b * m * inv_em1 - a * self.pa
        self.v1 = torch.where(self.tail, v1_tail, 1 + b * b_plus_pb - a * self.pa)

    def dist_near(self, x):
        """Standardised distance (b - x') of x from the near bound, >= 0 inside the support."""
        return torch.where(self.flip, x - self.low, self.high - x) / self.scale

    def from_near(self, d):
        """Inverse of dist_near: the point at standardised distance d from the near bound."""
        return torch.where(self.flip, self.low + self.scale * d, self.high - self.scale * d)

    def log_std_density(self, d):
        """log(phi(x') / Z) at x' = b - d, with the -b^2/2 of Z cancelled analytically."""
        xi = self.b - d
        quad = torch.where(self.tail, d * (self.b - d / 2), -xi * xi / 2)
        return quad - _LOG_SQRT_2PI - self.logzs


def _float64(kernel):
    """Run a kernel of the general path in float64 whatever the input dtype."""

    def run(*ts, **kw):
        return kernel(*[t.to(torch.float64) for t in ts], **kw)

    run.__name__ = kernel.__name__
    return run


class _Kernel(torch.autograd.Function):
    """Runs a float64 kernel that returns a value and its partial derivatives.

    Closed-form derivatives keep gradients finite where autograd through the stable
    forward formulas would meet inf * 0 (and avoid torch.special.log_ndtr's float32
    gradient, which is wrong for very negative arguments). Bounds get no gradient.
    """

    @staticmethod
    def forward(ctx, kernel, loc, scale, low, high, value):
        dtype = loc.dtype
        # grad=False lets a kernel skip derivative work nobody will use (no_grad, logging)
        out, d_loc, d_scale, d_value = kernel(
            loc.detach(), scale.detach(), low, high, value.detach(), grad=any(ctx.needs_input_grad[1:3])
        )
        ctx.shapes = (loc.shape, scale.shape, value.shape)
        ctx.save_for_backward(
            d_loc.to(dtype), d_scale.to(dtype), None if d_value is None else d_value.to(dtype)
        )
        return out.to(dtype)

    @staticmethod
    @once_differentiable  # the derivatives are closed forms, without a graph of their own
    def backward(ctx, grad):
        d_loc, d_scale, d_value = ctx.saved_tensors
        s_loc, s_scale, s_value = ctx.shapes
        gv = None if d_value is None else (grad * d_value).sum_to_size(s_value)
        return (
            None,
            (grad * d_loc).sum_to_size(s_loc),
            (grad * d_scale).sum_to_size(s_scale),
            None,
            None,
            gv,
        )


def _canonical_grads(c: _Core, d_mu_c, d_sigma_c):
    """Map derivatives of a canonical-frame value x' to the original x = s x'."""
    return d_mu_c, c.s * d_sigma_c


@_float64
def _k_log_prob(loc, scale, low, high, x, grad=True):
    c = _Core(loc, scale, low, high)
    inside = (x >= low) & (x <= high)
    d = c.dist_near(x).clamp(min=0)
    lp = c.log_std_density(d) - torch.log(scale)
    xi = c.b - d
    # d/dmu' = (x' + P_b - P_a)/sigma; d/dsigma = (-1 + x'^2 + b P_b - a P_a)/sigma, here with
    # x'^2 - b^2 = -d (2b - d) so the two ~b^2 terms never meet.
    g_mu = c.s * (c.dm - d) / scale
    direct = -1 + xi * xi + c.b * c.pb - c.a * c.pa  # no b^2 terms away from the tail
    g_sigma = torch.where(c.tail, c.v1 - 2 - d * (2 * c.b - d), direct) / scale
    if grad:
        # Nearly uniform (w <= 1): P_a and P_b are ~1/w and their difference is what is left, so
        # the derivatives come from d/dmu' = (x' - E x')/sigma and d/dsigma = (x'^2 - E x'^2)/sigma
        # with the moments of y = x' - mid by Gauss-Legendre, where nothing large cancels.
        narrow, e1, var_y = _narrow_moments(c)
        y_x = c.w / 2 - d
        dy = y_x - e1
        g_mu = torch.where(narrow, c.s * dy / scale, g_mu)
        g_sigma = torch.where(narrow, ((c.a + c.b) * dy + y_x * y_x - var_y - e1 * e1) / scale, g_sigma)
    g_x = -c.s * xi / scale
    zero = torch.zeros_like(lp)
    return (
        torch.where(inside, lp, -math.inf),
        torch.where(inside, g_mu, zero),
        torch.where(inside, g_sigma, zero),
        torch.where(inside, g_x, zero),
    )


@_float64
def _k_cdf(loc, scale, low, high, x, grad=True):
    c = _Core(loc, scale, low, high)
    d = c.dist_near(x).clamp(min=0).minimum(c.w)
    xi = c.b - d
    # log F' = log(Phi(x') - Phi(a)) - log Z, both as scaled logs; the leftover
    # (min(x',0)^2 - min(b,0)^2)/2 is formed from d where it would cancel.
    logzs2, _, _ = _log_ndtr_diff_scaled(c.a, xi, c.w - d)
    shift = torch.where(c.tail, d * (2 * c.b - d) / 2, -(xi.clamp(max=0) ** 2) / 2)
    fc = torch.exp((logzs2 - c.logzs + shift).clamp(min=_EXP_FLOOR)).clamp(max=1.0)
    fc = torch.where(d >= c.w, torch.zeros_like(fc), fc)
    pxi = torch.exp(c.log_std_density(d).clamp(min=_EXP_FLOOR))
    g_mu = -(pxi - c.pa + fc * (c.pa - c.pb)) / scale
    g_sigma = -c.s * (xi * pxi - c.a * c.pa - fc * (c.b * c.pb - c.a * c.pa)) / scale
    g_x = pxi / scale
    out = torch.where(c.flip, 1 - fc, fc)
    inside = (x > low) & (x < high)
    zero = torch.zeros_like(out)
    out = torch.where(x <= low, zero, torch.where(x >= high, torch.ones_like(out), out))
    return (
        out,
        torch.where(inside, g_mu, zero),
        torch.where(inside, g_sigma, zero),
        torch.where(inside, g_x, zero),
    )


def _ndtri_log(y: torch.Tensor) -> torch.Tensor:
    """x with log Phi(x) = y, for y <= log(1/2), float64."""
    direct = torch.special.ndtri(torch.exp(y.clamp(min=_EXP_FLOOR)))
    # Far tail: asymptotic start x^2 ~ -2y - log(-2y) - log(2 pi), then Newton on log Phi.
    yy = y.clamp(max=_EXP_FLOOR)
    s2 = -2 * yy
    x = -torch.sqrt(s2 - torch.log(s2) - 2 * _LOG_SQRT_2PI)
    for _ in range(3):
        ex = torch.special.erfcx(-x / _SQRT2)
        x = x - (-x * x / 2 + torch.log(ex / 2) - yy) * ex / _SQRT_2_OVER_PI
    return torch.where(y > _EXP_FLOOR, direct, x)


def _icdf_canonical(c: _Core, p):
    """Standardised distance d = b - x' of the canonical p-quantile from the near bound."""
    a, b = c.a, c.b
    # Lower tail: Phi(x') = Phi(b) (p + (1 - p) e^delta), inverted in log space (e^delta
    # underflows when the far bound is many scales further out).
    y = (
        -b * b / 2
        + torch.log(torch.special.erfcx(-b.clamp(max=0) / _SQRT2) / 2)
        + torch.logaddexp(torch.log(p), torch.log1p(-p) + c.delta)
    )
    x_tail = _ndtri_log(y.clamp(max=-math.log(2)))
    # Interval around 0: invert from whichever end keeps the argument of ndtri below 1/2.
    z = torch.exp(c.logzs)
    b_pos = b.clamp(min=0)
    m_lo = 0.5 * torch.erfc(-a / _SQRT2) + p * z
    m_hi = 0.5 * torch.erfc(b_pos / _SQRT2) + (1 - p) * z
    x_mid = torch.where(
        m_lo < 0.5, torch.special.ndtri(m_lo.clamp(max=0.5)), -torch.special.ndtri(m_hi.clamp(max=0.5))
    )
    xi = torch.where(c.tail, x_tail, x_mid)
    return (b - xi).clamp(min=0).minimum(c.w)


def _icdf_impl(loc, scale, low, high, p, canonical_p=False, grad=True):
    """Quantile and its implicit-reparameterisation derivatives dx/dloc, dx/dscale."""
    c = _Core(loc, scale, low, high)
    pc = p if canonical_p else torch.where(c.flip, 1 - p, p)
    d = _icdf_canonical(c, pc)
    x = c.from_near(d).clamp(min=low, max=high)
    xi = c.b - d
    # From F(x; mu, sigma) = F(x) held fixed: dx'/dmu' = 1 - r_a - r_b and
    # dx'/dsigma = x' - a r_a - b r_b, with r_a = (1 - F) phi(a)/phi(x'), r_b = F phi(b)/phi(x').
    # F is re-evaluated at the returned point (not taken as p) so the derivative belongs
    # to the sample, and as scaled log-differences the ~b^2 exponents cancel exactly.
    lz_lo, _, _ = _log_ndtr_diff_scaled(c.a, xi, c.w - d)
    lz_hi, _, _ = _log_ndtr_diff_scaled(xi, c.b, d)
    log_rb = lz_lo - c.logzs + (xi.clamp(min=0) ** 2 - c.b.clamp(min=0) ** 2) / 2
    log_ra = lz_hi - c.logzs + (c.w - d) * (xi + c.a) / 2
    ra = torch.exp(log_ra.clamp(_EXP_FLOOR, 700))
    one_m_rb = -torch.expm1(log_rb.clamp(max=700))
    d_mu, d_sigma = _canonical_grads(c, one_m_rb - ra, -d + c.b * one_m_rb - c.a * ra)
    return x, d_mu, d_sigma, None


_k_icdf = _float64(_icdf_impl)


@_float64
def _k_rsample(loc, scale, low, high, u, grad=True):
    # The canonical quantile of a uniform is itself a sample: no 1 - u needed.
    return _icdf_impl(loc, scale, low, high, u, canonical_p=True, grad=grad)


@_float64
def _k_entropy(loc, scale, low, high, _, grad=True):
    c = _Core(loc, scale, low, high)
    a, b, pa, pb = c.a, c.b, c.pa, c.pb
    # H = log sigma + log Z + (1 + log 2 pi)/2 + (a P_a - b P_b)/2, with -b^2/2 of log Z
    # absorbed into b (b + P_b) in the tail.
    b_term = torch.where(c.tail, b * (c.dm + pa), b * pb)
    h = torch.log(scale) + c.logzs + 0.5 + _LOG_SQRT_2PI + (a * pa - b_term) / 2
    h_a = pa / 2 * (a * pa - b * pb - 1 - a * a)
    h_b = pb / 2 * c.v1
    g_mu = -c.s * (h_a + h_b) / scale
    g_sigma = (1 - a * h_a - b * h_b) / scale
    return h, g_mu, g_sigma, None


@_float64
def _k_mean(loc, scale, low, high, _, grad=True):
    c = _Core(loc, scale, low, high)
    e = c.b - c.dm  # E[x'] standardised
    e_a = c.pa * (c.pa - c.pb - c.a)
    e_b = c.pb * c.dm
    d_mu, d_sigma = _canonical_grads(c, 1 - e_a - e_b, e - c.a * e_a - c.b * e_b)
    narrow, e1, _ = _narrow_moments(c)
    dm = torch.where(narrow, c.w / 2 - e1, c.dm)
    return c.from_near(dm), d_mu, d_sigma, None


def _narrow_moments(c: _Core):
    """Mean offset and variance by Gauss-Legendre for narrow intervals.

    There (var ~ w^2/12 << 1) the closed forms subtract O(1/w) terms; around the midpoint
    the density is ~ exp(-mid*y - y^2/2) for |y| <= w/2, smooth enough for 24 nodes.
    Returns (mask where this applies, E[y], Var[y]) with y = x' - mid.
    """
    w, mid = torch.broadcast_tensors(c.w, (c.a + c.b) / 2)
    narrow = (w <= 1) & (mid.abs() * w <= 2)
    e1 = var = torch.zeros_like(mid)
    if narrow.any():  # rare in a policy (scale >= half the interval): the 24 nodes only where needed
        half, mid = w[narrow] / 2, mid[narrow]
        y = half[..., None] * torch.as_tensor(_GL_X, dtype=mid.dtype)
        f = torch.as_tensor(_GL_W, dtype=mid.dtype) * torch.exp(
            -(mid[..., None] * y + y * y / 2).clamp(max=700)
        )
        f = f / f.sum(-1, keepdim=True)
        e1_n = (f * y).sum(-1)
        e1 = e1.masked_scatter(narrow, e1_n)
        var = var.masked_scatter(narrow, (f * y * y).sum(-1) - e1_n * e1_n)
    return narrow, e1, var


def _std_variance(c: _Core) -> torch.Tensor:
    """Variance of the standardised distribution, stable in the tail and for narrow bounds."""
    a, b, pa, pb, w = c.a, c.b, c.pa, c.pb, c.w
    e = pa - pb
    # In the tail v1 - 2 w P_a - dm^2 (all ~1/b^2); elsewhere the textbook form, which
    # has no b^2 terms to cancel.
    var = torch.where(c.tail, c.v1 - 2 * w * pa - c.dm**2, 1 + a * pa - b * pb - e * e)
    narrow, _, var_gl = _narrow_moments(c)
    return torch.where(narrow, var_gl, var).clamp(min=0)


def variance_std(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Variance of the standard normal restricted to [alpha, beta], float64, stable in the tails and for
    narrow intervals (the callers' scale multiplies it by sigma^2)."""
    alpha, beta = torch.broadcast_tensors(alpha.double(), beta.double())
    return _std_variance(_Core(None, None, None, None, alpha, beta, beta - alpha))


@_float64
def _k_variance(loc, scale, low, high, _, grad=True):
    c = _Core(loc, scale, low, high)
    alpha, beta = (low - loc) / scale, (high - loc) / scale
    var = _std_variance(c)
    if not grad:
        zero = torch.zeros_like(var)
        return scale * scale * var, zero, zero, None
    # The closed-form derivatives of the variance cancel to ~b^3 eps in the tail, so they
    # are central differences of the stable forward in standardised coordinates (shift of
    # both bounds for loc, dilation for scale): relative error ~1e-10.
    h = 1e-5 * torch.where(c.tail, c.b.abs(), 1.0).clamp(min=1.0)  # V varies on the scale of max(1, |b|)
    eps = 1e-5

    def at(al, be, w):
        return _std_variance(_Core(loc, scale, low, high, al, be, w))

    d_shift = (at(alpha + h, beta + h, c.w) - at(alpha - h, beta - h, c.w)) / (2 * h)
    up, dn = 1 + eps, 1 - eps
    d_dil = (at(alpha * up, beta * up, c.w * up) - at(alpha * dn, beta * dn, c.w * dn)) / (2 * eps)
    return scale * scale * var, -scale * d_shift, 2 * scale * var - scale * d_dil, None


# Fast path. When every loc lies inside [low, high] (always so for the tanh-bounded
# policies) alpha <= 0 <= beta: Z = (erf(beta/sqrt2) - erf(alpha/sqrt2))/2 is a sum of two
# terms of one sign, nothing is in a tail, and the textbook forms are exact in the input's
# own dtype. At PPO's sizes (a minibatch of 64 x 6, a step of 1 x 6) the cost is per op, not
# per number, so these kernels use few ops (alpha and beta travel stacked as one (2, ...)
# array), and they are written once for torch tensors and numpy arrays (array_ops): the heads
# run them in numpy on the CPU. They take the standardised bounds (alpha, beta) and point xi
# rather than loc: the truncated heads form those from the actor's output directly, without
# the location, which rounds to a bound long before the distances from it do.

_LOG_Z_SHIFT = _LOG_SQRT_2PI - math.log(2)  # log Z + log sqrt(2 pi) = log(erf_b - erf_a) + this
_FLOOR: dict = {}  # by dtype: log of the smallest normal number, + 1


def _fast_floor(like):
    """A floor for exp()'s argument that keeps its result a normal number (denormals are slow)."""
    if like.dtype not in _FLOOR:
        _FLOOR[like.dtype] = math.log(ops(like).tiny(like.dtype)) + 1
    return ops(like).const(_FLOOR[like.dtype], like)


def log_z_std(ab):
    """log(sqrt(2 pi) Z) from the stacked standardised bounds: the normaliser with the density's
    constant."""
    xp = ops(ab)
    e_a, e_b = xp.erf(ab * xp.const(1 / _SQRT2, ab))
    return xp.log(e_b - e_a) + xp.const(_LOG_Z_SHIFT, ab)


def _fast_standardise(loc, scale, low, high):
    """1/sigma, (alpha, beta) stacked, and log(sqrt(2 pi) Z)."""
    inv = ops(loc).reciprocal(scale)
    ab = (stacked((low, high), loc, max(loc.ndim, scale.ndim)) - loc) * inv
    return inv, ab, log_z_std(ab)


def _fast_p(ab, lz):
    """(P_a, P_b) = (phi(alpha), phi(beta)) / Z, stacked."""
    xp = ops(ab)
    return xp.exp(xp.clamp_min(xp.addcmul(-lz, ab, ab, value=-0.5), _fast_floor(ab)))


def log_prob_std(inv, ab, lz, sigma, xi, inside):
    """log_prob at the standardised point xi = (x - loc)/sigma, and what its derivatives need."""
    xp = ops(ab)
    lp = -xp.addcmul(lz + xp.log(sigma), xi, xi, value=0.5)
    return xp.where(inside, lp, xp.const(-math.inf, lp)), (inv, ab, lz, xi, inside)


def _fast_log_prob(loc, sigma, low, high, x):
    """log_prob on the fast path, and what its derivatives need (see log_prob_grads_std)."""
    xp = ops(loc)
    inv, ab, lz = _fast_standardise(loc, sigma, low, high)
    inside = (x >= xp.const(low, x) if type(low) is float else x >= low) & (
        x <= xp.const(high, x) if type(high) is float else x <= high
    )
    return log_prob_std(inv, ab, lz, sigma, (x - loc) * inv, inside)


def log_prob_grads_std(grad, inv, ab, lz, xi, inside):
    """grad times d log_prob / d (loc, sigma), and grad / sigma (d/dx = -that * xi)."""
    xp = ops(ab)
    p = _fast_p(ab, lz)
    p_a, p_b = p
    ap_a, bp_b = ab * p
    g = grad * inv * inside
    # d/dloc = (xi + P_b - P_a)/sigma; d/dsigma = (xi^2 - 1 + beta P_b - alpha P_a)/sigma
    g_loc = g * (xi + p_b - p_a)
    g_sigma = g * (xp.addcmul(bp_b - ap_a, xi, xi) - xp.const(1.0, xi))
    return g_loc, g_sigma, g


def entropy_std(inv, ab, lz, sigma):
    """Entropy and its derivatives w.r.t. (loc, sigma), from the standardised bounds."""
    xp = ops(ab)
    p = _fast_p(ab, lz)
    (alpha, beta), (pa, pb), (apa, bpb) = ab, p, ab * p
    h = xp.log(sigma) + lz + 0.5 + (apa - bpb) / 2
    h_a = pa / 2 * (apa - bpb - 1 - alpha * alpha)
    h_b = pb / 2 * (1 + beta * (beta + pb) - apa)
    return h, -(h_a + h_b) * inv, (1 - alpha * h_a - beta * h_b) * inv


class _FastLogProb(torch.autograd.Function):
    """TruncatedNormal.log_prob on the fast path; derivatives are formed only if backward runs."""

    @staticmethod
    def forward(ctx, loc, scale, low, high, x):
        lp, saved = _fast_log_prob(loc, scale, low, high, x)
        ctx.save_for_backward(*saved)
        ctx.shapes = (loc.shape, scale.shape, x.shape)
        return lp

    @staticmethod
    @once_differentiable  # the derivatives are closed forms, without a graph of their own
    def backward(ctx, grad):
        g_loc, g_scale, g = log_prob_grads_std(grad, *ctx.saved_tensors)
        s_loc, s_scale, s_x = ctx.shapes
        g_x = (-g * ctx.saved_tensors[3]).sum_to_size(s_x) if ctx.needs_input_grad[4] else None
        return g_loc.sum_to_size(s_loc), g_scale.sum_to_size(s_scale), None, None, g_x


def icdf_std(ab, u):
    """Standardised inverse-CDF draw (eq. 5), xi in [alpha, beta], from uniforms u (float64).

    Both bounds and both tails go through one erfc call: e[i] = erfc((+x_i, -x_i)/sqrt2) =
    2 (Phi_c, Phi)(x_i) for x_0 = alpha, x_1 = beta. Runs in u's dtype, float64: near the centre
    the CDF is ~1/2, whose float32 spacing would put an absolute error of ~1e-7 scales on every
    sample.
    """
    xp = ops(u)
    ab = xp.convert(ab, u.dtype)
    e = xp.erfc(ab[:, None] * stacked((1 / _SQRT2, -1 / _SQRT2), u, ab.ndim - 1, axis=1))
    # m_up = 2 (Phi_c(alpha) - u Z) and m_lo = 2 (Phi(alpha) + u Z), the target's upper and
    # lower masses, each from the differences that are accurate near its own bound
    m_up, m_lo = e[0] + u * (e[1] - e[0])
    # ndtri of whichever mass is below 1/2 keeps precision near both bounds; that is the
    # side of the centre the sample lies on
    return xp.copysign(xp.ndtri(xp.minimum(m_up, m_lo) * 0.5), m_lo - m_up)


def _fast_sample(loc, scale, low, high, u):
    """Inverse-CDF draw (eq. 5) for loc inside [low, high], from torch tensors or numpy arrays
    (bounds may be Python floats), computed in u's dtype (float64) and returned in loc's. No
    autograd: callers run it under no_grad (or inside a custom Function's forward)."""
    xp, dtype = ops(u), loc.dtype
    loc, scale = xp.convert(loc, u.dtype), xp.convert(scale, u.dtype)
    ab = (stacked((low, high), u, max(loc.ndim, scale.ndim, u.ndim)) - loc) / scale
    return xp.convert(xp.clip(loc + scale * icdf_std(ab, u), low, high), dtype)


def _kf_rsample(loc, scale, low, high, u, grad=True):
    loc, scale, u = loc.to(torch.float64), scale.to(torch.float64), u.to(torch.float64)
    x = _fast_sample(loc, scale, low, high, u)
    inv = scale.reciprocal()
    alpha, beta, xi = (low - loc) * inv, (high - loc) * inv, (x - loc) * inv
    # implicit reparameterisation, as in _icdf_impl: nothing here is in a tail
    ra = torch.exp((torch.log1p(-u) + (xi - alpha) * (xi + alpha) / 2).clamp(max=80))
    rb = torch.exp((torch.log(u) + (xi - beta) * (xi + beta) / 2).clamp(max=80))
    return x, 1 - ra - rb, xi - alpha * ra - beta * rb, None


def _kf_entropy(loc, scale, low, high, _, grad=True):
    inv, ab, lz = _fast_standardise(loc, scale, low, high)
    return (*entropy_std(inv, ab, lz, scale), None)


class TruncatedNormal(Distribution):
    """Normal(loc, scale) restricted to [low, high] (paper eq. 2-5).

    Exact for any finite parameters, including loc far outside the bounds and scales
    from 1e-4 to 1e3, in float32 and float64: all computations run in float64 in a
    frame where the near bound is the upper one, the normaliser
    Z = Phi(beta) - Phi(alpha) is taken in log space with its exp(-beta^2/2) factor
    cancelled analytically (erfcx), and samples are drawn by inverse CDF (eq. 5)
    measured as a distance from the near bound, so they never leave [low, high].
    Gradients w.r.t. loc and scale are closed-form (rsample uses implicit
    reparameterisation); low and high are treated as constants.

    Args:
        loc: location mu (the mode when inside the bounds).
        scale: scale sigma > 0.
        low: lower bound l.
        high: upper bound u > l.
    """

    # torch.distributions' convention: a class attribute every Distribution reads
    arg_constraints = {  # noqa: RUF012
        "loc": constraints.real,
        "scale": constraints.positive,
        "low": constraints.real,
        "high": constraints.real,
    }
    has_rsample = True

    def __init__(self, loc, scale, low, high, validate_args=None):
        self.loc, self.scale, self.low, self.high = broadcast_all(loc, scale, low, high)
        super().__init__(self.loc.shape, validate_args=validate_args)
        if self._validate_args and not bool((self.low < self.high).all()):
            raise ValueError("TruncatedNormal needs low < high elementwise")

    @constraints.dependent_property(is_discrete=False, event_dim=0)
    def support(self):
        return constraints.interval(self.low, self.high)

    def expand(self, batch_shape, _instance=None):
        new = self._get_checked_instance(TruncatedNormal, _instance)
        batch_shape = torch.Size(batch_shape)
        for name in ("loc", "scale", "low", "high"):
            setattr(new, name, getattr(self, name).expand(batch_shape))
        super(TruncatedNormal, new).__init__(batch_shape, validate_args=False)
        new._validate_args = self._validate_args
        return new

    def _apply(self, kernel, value):
        return _Kernel.apply(kernel, self.loc, self.scale, self.low, self.high, value)

    @property
    def _loc_inside(self) -> bool:
        """Whether the fast path applies (computed once per distribution)."""
        if not hasattr(self, "_inside"):
            self._inside = bool(((self.loc >= self.low) & (self.loc <= self.high)).all())
        return self._inside

    @property
    def _wide(self) -> bool:
        """Whether the bounds are more than a scale apart everywhere; nearer, the fast log-prob's
        derivatives cancel (see _k_log_prob)."""
        if not hasattr(self, "_wide_"):
            self._wide_ = bool(((self.high - self.low) > self.scale).all())
        return self._wide_

    def rsample(self, sample_shape=torch.Size()):  # noqa: B008 (torch.distributions' signature)
        shape = self._extended_shape(sample_shape)
        u = torch.rand(shape, dtype=torch.float64, device=self.loc.device)
        if self._loc_inside:
            if not torch.is_grad_enabled():  # sample(): no autograd node needed
                return _fast_sample(self.loc, self.scale, self.low, self.high, u)
            return self._apply(_kf_rsample, u)
        return self._apply(_k_rsample, u)

    def log_prob(self, value):
        if self._validate_args:
            self._validate_sample(value)
        value = torch.as_tensor(value, dtype=self.loc.dtype)
        if self._loc_inside and self._wide:
            return _FastLogProb.apply(self.loc, self.scale, self.low, self.high, value)
        return self._apply(_k_log_prob, value)

    def cdf(self, value):
        return self._apply(_k_cdf, torch.as_tensor(value, dtype=self.loc.dtype))

    def icdf(self, value):
        return self._apply(_k_icdf, torch.as_tensor(value, dtype=self.loc.dtype))

    def _no_value(self, kernel):
        return self._apply(kernel, torch.zeros((), dtype=self.loc.dtype))

    def entropy(self):
        return self._no_value(_kf_entropy if self._loc_inside else _k_entropy)

    @property
    def mean(self):
        return self._no_value(_k_mean)

    @property
    def variance(self):
        return self._no_value(_k_variance)

    @property
    def mode(self):
        return torch.maximum(torch.minimum(self.loc, self.high), self.low)
