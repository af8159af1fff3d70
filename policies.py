"""Policy heads for bounded continuous control, and a numerically exact truncated normal.

The paper ("Truncated Gaussian Policy for Debiased Continuous Control", AAAI 2025) compares
six ways of turning an actor's output into an action in [-1, 1]. Each is one small class
below with the same interface, so the trainer never asks which head it holds:

    head = make_head("sa-tgaussian", act_dim, sigma_init=0.5)
    out = actor(obs)                          # (B, head.n_outputs)
    sample = head.sample(out)                 # what the rollout buffer stores
    # (head.numpy_sampler() gives the same draw in numpy, for the trainer's per-step path)
    action = head.env_action(sample)          # what the env receives, in [-1, 1]
    head.log_prob(out, sample), head.entropy(out)      # (B,), summed over action dims
    head.deterministic(out), head.scale(out), head.action_std(out)

`TruncatedNormal` follows `torch.distributions` conventions and is usable on its own.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn
import scipy.special
from torch.distributions import Beta, Distribution, Normal, constraints
from torch.autograd.function import once_differentiable
from torch.distributions.utils import broadcast_all

from array_ops import TorchOps, ops, stacked
from scale_adjust import check_discount_args, discount_slope, discount_value

__all__ = [
    "TruncatedNormal",
    "Head",
    "GaussianHead",
    "CAPGHead",
    "BetaHead",
    "LogitHead",
    "TGaussianHead",
    "SATGaussianHead",
    "GBoundsHead",
    "HEADS",
    "make_head",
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
        out, d_loc, d_scale, d_value = kernel(loc.detach(), scale.detach(), low, high, value.detach(),
                                              grad=any(ctx.needs_input_grad[1:3]))
        ctx.shapes = (loc.shape, scale.shape, value.shape)
        ctx.save_for_backward(d_loc.to(dtype), d_scale.to(dtype),
                              None if d_value is None else d_value.to(dtype))
        return out.to(dtype)

    @staticmethod
    @once_differentiable  # the derivatives are closed forms, without a graph of their own
    def backward(ctx, grad):
        d_loc, d_scale, d_value = ctx.saved_tensors
        s_loc, s_scale, s_value = ctx.shapes
        gv = None if d_value is None else (grad * d_value).sum_to_size(s_value)
        return (None, (grad * d_loc).sum_to_size(s_loc), (grad * d_scale).sum_to_size(s_scale),
                None, None, gv)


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
    return (torch.where(inside, lp, -math.inf), torch.where(inside, g_mu, zero),
            torch.where(inside, g_sigma, zero), torch.where(inside, g_x, zero))


@_float64
def _k_cdf(loc, scale, low, high, x, grad=True):
    c = _Core(loc, scale, low, high)
    d = c.dist_near(x).clamp(min=0).minimum(c.w)
    xi = c.b - d
    # log F' = log(Phi(x') - Phi(a)) - log Z, both as scaled logs; the leftover
    # (min(x',0)^2 - min(b,0)^2)/2 is formed from d where it would cancel.
    logzs2, _, _ = _log_ndtr_diff_scaled(c.a, xi, c.w - d)
    shift = torch.where(c.tail, d * (2 * c.b - d) / 2, -xi.clamp(max=0) ** 2 / 2)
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
    return out, torch.where(inside, g_mu, zero), torch.where(inside, g_sigma, zero), \
        torch.where(inside, g_x, zero)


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
    y = -b * b / 2 + torch.log(torch.special.erfcx(-b.clamp(max=0) / _SQRT2) / 2) \
        + torch.logaddexp(torch.log(p), torch.log1p(-p) + c.delta)
    x_tail = _ndtri_log(y.clamp(max=-math.log(2)))
    # Interval around 0: invert from whichever end keeps the argument of ndtri below 1/2.
    z = torch.exp(c.logzs)
    b_pos = b.clamp(min=0)
    m_lo = 0.5 * torch.erfc(-a / _SQRT2) + p * z
    m_hi = 0.5 * torch.erfc(b_pos / _SQRT2) + (1 - p) * z
    x_mid = torch.where(m_lo < 0.5, torch.special.ndtri(m_lo.clamp(max=0.5)),
                        -torch.special.ndtri(m_hi.clamp(max=0.5)))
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


def _fast_log_z(ab):
    """log(sqrt(2 pi) Z) from the stacked standardised bounds: the normaliser with the density's
    constant."""
    xp = ops(ab)
    e_a, e_b = xp.erf(ab * xp.const(1 / _SQRT2, ab))
    return xp.log(e_b - e_a) + xp.const(_LOG_Z_SHIFT, ab)


def _fast_standardise(loc, scale, low, high):
    """1/sigma, (alpha, beta) stacked, and log(sqrt(2 pi) Z)."""
    inv = ops(loc).reciprocal(scale)
    ab = (stacked((low, high), loc, max(loc.ndim, scale.ndim)) - loc) * inv
    return inv, ab, _fast_log_z(ab)


def _fast_p(ab, lz):
    """(P_a, P_b) = (phi(alpha), phi(beta)) / Z, stacked."""
    xp = ops(ab)
    return xp.exp(xp.clamp_min(xp.addcmul(-lz, ab, ab, value=-0.5), _fast_floor(ab)))


def _fast_log_prob_std(inv, ab, lz, sigma, xi, inside):
    """log_prob at the standardised point xi = (x - loc)/sigma, and what its derivatives need."""
    xp = ops(ab)
    lp = -xp.addcmul(lz + xp.log(sigma), xi, xi, value=0.5)
    return xp.where(inside, lp, xp.const(-math.inf, lp)), (inv, ab, lz, xi, inside)


def _fast_log_prob(loc, sigma, low, high, x):
    """log_prob on the fast path, and what its derivatives need (see _fast_log_prob_grads)."""
    xp = ops(loc)
    inv, ab, lz = _fast_standardise(loc, sigma, low, high)
    inside = (x >= xp.const(low, x) if type(low) is float else x >= low) & (
        x <= xp.const(high, x) if type(high) is float else x <= high)
    return _fast_log_prob_std(inv, ab, lz, sigma, (x - loc) * inv, inside)


def _fast_log_prob_grads(grad, inv, ab, lz, xi, inside):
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


def _fast_entropy(inv, ab, lz, sigma):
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
        g_loc, g_scale, g = _fast_log_prob_grads(grad, *ctx.saved_tensors)
        s_loc, s_scale, s_x = ctx.shapes
        g_x = (-g * ctx.saved_tensors[3]).sum_to_size(s_x) if ctx.needs_input_grad[4] else None
        return g_loc.sum_to_size(s_loc), g_scale.sum_to_size(s_scale), None, None, g_x


def _std_icdf(ab, u):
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
    return xp.convert(xp.clip(loc + scale * _std_icdf(ab, u), low, high), dtype)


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
    return (*_fast_entropy(inv, ab, lz, scale), None)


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
    half, mid = c.w / 2, (c.a + c.b) / 2
    narrow = (c.w <= 1) & (mid.abs() * c.w <= 2)
    y = half[..., None] * torch.as_tensor(_GL_X, dtype=c.w.dtype)
    f = torch.as_tensor(_GL_W, dtype=c.w.dtype) * torch.exp(
        -(mid[..., None] * y + y * y / 2).clamp(max=700))
    f = f / f.sum(-1, keepdim=True)
    e1 = (f * y).sum(-1)
    return narrow, e1, (f * y * y).sum(-1) - e1 * e1


def _std_variance(c: _Core) -> torch.Tensor:
    """Variance of the standardised distribution, stable in the tail and for narrow bounds."""
    a, b, pa, pb, w = c.a, c.b, c.pa, c.pb, c.w
    e = pa - pb
    # In the tail v1 - 2 w P_a - dm^2 (all ~1/b^2); elsewhere the textbook form, which
    # has no b^2 terms to cancel.
    var = torch.where(c.tail, c.v1 - 2 * w * pa - c.dm ** 2, 1 + a * pa - b * pb - e * e)
    narrow, _, var_gl = _narrow_moments(c)
    return torch.where(narrow, var_gl, var).clamp(min=0)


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

    arg_constraints = {"loc": constraints.real, "scale": constraints.positive,
                       "low": constraints.real, "high": constraints.real}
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

    def rsample(self, sample_shape=torch.Size()):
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


# --------------------------------------------------------------------------------------
# Policy heads
# --------------------------------------------------------------------------------------


def _log_ndtr(x: torch.Tensor) -> torch.Tensor:
    """log Phi(x) with a correct gradient everywhere (torch's float32 one fails below ~-1e4).

    Uses log Phi(x) = -x^2/2 + log(erfcx(-x/sqrt 2)/2) for x < 0. Each branch only ever sees
    arguments for which it is finite, so torch.where passes no NaN gradient; the arguments are
    split with where, not clamp, whose gradient at the split point is no part of its contract
    (it changed in torch 2.14).
    """
    neg = x < 0
    zero = x.new_zeros(())
    xn, xp = torch.where(neg, x, zero), torch.where(neg, zero, x)
    lower = -xn * xn / 2 + torch.log(torch.special.erfcx(-xn / _SQRT2) / 2)
    upper = torch.log1p(-torch.special.erfc(xp / _SQRT2) / 2)
    return torch.where(neg, lower, upper)


def _clipped_normal_std(loc, scale):
    """Std of clip(X, -1, 1), X ~ Normal(loc, scale): point masses at +-1 plus a truncated part."""
    loc64, scale64 = loc.double(), scale.double()
    p_lo = torch.special.ndtr((-1 - loc64) / scale64)
    p_hi = torch.special.ndtr((loc64 - 1) / scale64)
    tn = TruncatedNormal(loc64, scale64, -1.0, 1.0)
    z = (1 - p_lo - p_hi).clamp(min=0)
    m_in, v_in = tn.mean, tn.variance
    mean = p_hi - p_lo + z * m_in
    var = (p_lo * (1 + mean) ** 2 + p_hi * (1 - mean) ** 2 + z * (v_in + (m_in - mean) ** 2))
    return var.clamp(min=0).sqrt().to(loc.dtype)


class Head(nn.Module):
    """What every head provides; the trainer uses only this.

    The actor outputs `n_outputs` numbers per state. A head turns them into its distribution's
    parameters with `params(out, log_std)`, and a standard noise (`noise`: "normal" or "uniform")
    into the stored sample with `transform(params, noise)`. Both are written once for torch
    tensors and numpy arrays, so `sample()` (torch) and `numpy_sampler()` (the rollout's per-step
    draw) are one computation, and a test can hand both the same noise. Heads with a scale hold
    the paper's state-independent learnable log-scale, initialised to log(sigma_init).
    """

    has_log_std = True
    noise = "normal"  # the standard noise transform() takes: "normal" or "uniform" (float64)
    sample_in_float64 = False  # whether the draw runs in float64 (else in the actor output's dtype)

    def __init__(self, act_dim: int, sigma_init: float = 0.5):
        super().__init__()
        if not 0 < sigma_init < math.inf:
            raise ValueError(f"sigma_init must be > 0 and finite (the paper uses 0.5; got {sigma_init})")
        self.act_dim = act_dim
        self.n_outputs = act_dim
        if self.has_log_std:
            self.log_std = nn.Parameter(torch.full((act_dim,), math.log(sigma_init)))

    # -- the one spelling of the distribution's parameters and of the draw
    def params(self, out, log_std):
        raise NotImplementedError

    def transform(self, params, noise):
        raise NotImplementedError

    def _log_std(self):
        return self.log_std if self.has_log_std else None

    def _draw(self, out, log_std, noise):
        if self.sample_in_float64:
            out = ops(out).float64(out)
            log_std = None if log_std is None else ops(log_std).float64(log_std)
        return self.transform(self.params(out, log_std), noise)

    @torch.no_grad()
    def sample(self, out: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """The stored sample for actor outputs `out`; `noise` (of shape out.shape[:-1] + (act_dim,),
        standard normal or uniform as `noise` says) is drawn with torch's generator if not given."""
        if noise is None:
            shape = out.shape[:-1] + (self.act_dim,)
            noise = (torch.randn(shape, dtype=out.dtype, device=out.device) if self.noise == "normal"
                     else torch.rand(shape, dtype=torch.float64, device=out.device))
        x = self._draw(out, self._log_std(), noise)
        return x.to(out.dtype)

    def numpy_sampler(self):
        """sample() for a rollout, in numpy: returns draw(out, rng, noise=None), out the actor's numpy
        output and rng a numpy Generator, the same computation as sample(out) (params, transform).

        The parameters are read now and frozen, as they are during a rollout (the trainer's
        MLP.numpy_forward does the same): at batch 1 torch's per-op overhead (~1.5 us an op here)
        would be most of the cost of a step.
        """
        log_std = self.log_std.detach().numpy().copy() if self.has_log_std else None
        normal, act_dim = self.noise == "normal", self.act_dim

        def draw(out, rng=None, noise=None):
            if noise is None:
                shape = out.shape[:-1] + (act_dim,)
                noise = rng.standard_normal(shape, dtype=out.dtype) if normal else rng.random(shape)
            return self._draw(out, log_std, noise).astype(out.dtype, copy=False)

        return draw

    # -- the rest of the interface
    def env_action(self, sample: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def log_prob(self, out: torch.Tensor, sample: torch.Tensor) -> torch.Tensor:
        """(B,): summed over the action dimensions."""
        raise NotImplementedError

    def entropy(self, out: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def deterministic(self, out: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def scale(self, out: torch.Tensor) -> torch.Tensor:
        """The distribution's scale after any adjustment (for logging), shaped like the action."""
        raise NotImplementedError

    def action_std(self, out: torch.Tensor) -> torch.Tensor:
        """Std of the env action (for logging; no gradient is promised)."""
        raise NotImplementedError


class GaussianHead(Head):
    """Gaussian policy with clipping at the env (the paper's "Gaussian", CleanRL's PPO).

    The log-prob is that of the unclipped sample, as in CleanRL.
    """

    def params(self, out, log_std):
        return out, ops(out).exp(log_std)

    def transform(self, params, noise):
        mu, sigma = params
        return mu + sigma * noise

    def sigma(self, out: torch.Tensor) -> torch.Tensor:
        return self.log_std.exp().expand_as(out)

    def dist(self, out: torch.Tensor) -> Distribution:
        """Per-dimension distribution of the stored sample."""
        return Normal(out, self.sigma(out), validate_args=False)

    def env_action(self, sample):
        return sample.clamp(-1.0, 1.0)

    def log_prob(self, out, sample):
        return self.dist(out).log_prob(sample).sum(-1)

    def entropy(self, out):
        return self.dist(out).entropy().sum(-1)

    def deterministic(self, out):
        return self.env_action(out)

    def scale(self, out):
        return self.sigma(out)

    def action_std(self, out):
        return _clipped_normal_std(out, self.sigma(out))


class CAPGHead(GaussianHead):
    """Clipped-action policy gradient (Fujita & Maeda 2018; the paper's "CAPG").

    Per dimension the likelihood of a clipped action is its probability mass:
    log Phi((l - mu)/sigma) where the sample is <= l, log(1 - Phi((u - mu)/sigma)) where
    it is >= u, the Gaussian log-density in between. Entropy is the unclipped Gaussian's.
    """

    def log_prob(self, out, sample):
        sigma = self.sigma(out)
        inner = Normal(out, sigma, validate_args=False).log_prob(sample)
        # log Phi((l - mu)/sigma) below, log Phi((mu - u)/sigma) = log(1 - Phi((u - mu)/sigma)) above
        clipped = torch.where(sample <= -1.0, -1.0 - out, out - 1.0) / sigma
        return torch.where(sample.abs() >= 1.0, _log_ndtr(clipped), inner).sum(-1)


class GBoundsHead(GaussianHead):
    """The paper's "GBounds" diagnostic: a Gaussian whose env action is the bound on the
    side of the sample, sign(sample), so that aBAR is 100%. Log-prob as the Gaussian's."""

    def env_action(self, sample):
        return torch.where(sample >= 0, 1.0, -1.0).to(sample.dtype)

    def action_std(self, out):
        # 2 sqrt(p (1 - p)) for p = P(sample >= 0), from the smaller of p and 1 - p: the larger
        # rounds to 1 long before the std is 0 (and torch's ndtr, (1 + erf) / 2, loses the tail)
        q = torch.special.erfc(out.abs() / (_SQRT2 * self.sigma(out))) / 2
        return 2 * torch.sqrt(q * (1 - q))


class LogitHead(GaussianHead):
    """Tanh-squashed Gaussian (SAC's squashing; the paper's "Logit", a logit-normal).

    Stores the pre-tanh sample x, so no atanh of a saturated +-1 is ever needed; the
    change of variables a = tanh(x) adds -log(1 - tanh(x)^2) = -2 (log 2 - x - softplus(-2x)).
    No closed-form entropy: entropy() is H[x] + E[log(1 - tanh(x)^2)] and the action std is
    that of tanh(x), both expectations over x ~ N(mu, sigma) by quadrature (_logit_moments,
    deterministic and differentiable); the deterministic action is tanh(mu), the median.
    """

    @staticmethod
    def _log_jac(x):
        return 2 * (math.log(2) - x - TorchOps.softplus(-2 * x))

    def env_action(self, sample):
        return torch.tanh(sample)

    def deterministic(self, out):
        return torch.tanh(out)

    def log_prob(self, out, sample):
        return (self.dist(out).log_prob(sample) - self._log_jac(sample)).sum(-1)

    def entropy(self, out):
        e_log_jac, _ = _logit_moments(out, self.log_std, std=False)
        return (self.dist(out).entropy() + e_log_jac).sum(-1)

    def action_std(self, out):
        return _logit_moments(out, self.log_std, log_jac=False)[1]


# Quadrature for the logit head's expectations over x ~ N(mu, sigma), exact to ~1e-10 for
# log_std in [-5, 2] (tests/test_heads.py, against mpmath): Gauss-Hermite on the functions
# themselves while sigma is small; for wide distributions, where log cosh and tanh look like
# |x| and sign(x) on the distribution's scale, those parts in closed form and the bounded,
# fast-decaying remainders on [0, _GL_END] by Gauss-Legendre, folded at 0.
_GH_X, _GH_W = np.polynomial.hermite_e.hermegauss(32)
_GH_W = _GH_W / _GH_W.sum()
_LOGIT_WIDE = 0.5  # sigma from which the folded rule is the accurate one
_GL_END = 12.0  # the remainders are below e^-24 past it
_FOLD_X, _FOLD_W = np.polynomial.legendre.leggauss(64)
_FOLD_X, _FOLD_W = (_FOLD_X + 1) * _GL_END / 2, _FOLD_W * _GL_END / 2


def _logit_moments(out, log_std, log_jac=True, std=True):
    """E[log(1 - tanh(x)^2)] and std(tanh(x)) for x ~ N(out, exp(log_std)), in float64."""
    mu = out.double()
    sigma = log_std.double().exp().expand_as(mu)
    wide = sigma >= _LOGIT_WIDE
    e_lj = a_std = None
    if not bool(wide.all()):
        x = mu[..., None] + sigma[..., None] * torch.as_tensor(_GH_X)
        w = torch.as_tensor(_GH_W)
        if log_jac:
            e_lj = (w * 2 * (math.log(2) - x - TorchOps.softplus(-2 * x))).sum(-1)
        if std:
            t = torch.tanh(x)
            m = (w * t).sum(-1)
            a_std = (w * (t - m[..., None]) ** 2).sum(-1).clamp(min=0).sqrt()
    if bool(wide.any()):
        s = torch.where(wide, sigma, _LOGIT_WIDE)  # the narrow ones' values are discarded below
        t = torch.as_tensor(_FOLD_X)
        z_p, z_m = (t - mu[..., None]) / s[..., None], (t + mu[..., None]) / s[..., None]
        # the normal density at +t and at -t, times the rule's weights
        w_p, w_m = (torch.as_tensor(_FOLD_W / math.sqrt(2 * math.pi)) * torch.exp(-z * z / 2) / s[..., None]
                    for z in (z_p, z_m))
        r = mu / s
        if log_jac:  # log(1 - tanh^2) = 2 log 2 - 2|x| - 2 softplus(-2|x|), with E|x| closed form
            e_abs = s * math.sqrt(2 / math.pi) * torch.exp(-r * r / 2) + mu * torch.erf(r / _SQRT2)
            rem = ((w_p + w_m) * TorchOps.softplus(-2 * t)).sum(-1)
            e_lj = torch.where(wide, 2 * math.log(2) - 2 * e_abs - 2 * rem, e_lj if e_lj is not None else 0.0)
        if std:  # tanh = sign(x) (1 - 2 expit(-2|x|)), tanh^2 = 1 - sech^2
            mean = torch.erf(r / _SQRT2) - 2 * ((w_p - w_m) * torch.sigmoid(-2 * t)).sum(-1)
            e_sech2 = ((w_p + w_m) * 4 * torch.sigmoid(2 * t) * torch.sigmoid(-2 * t)).sum(-1)
            wide_std = (1 - e_sech2 - mean * mean).clamp(min=0).sqrt()
            a_std = torch.where(wide, wide_std, a_std if a_std is not None else 0.0)
    return (None if e_lj is None else e_lj.to(out.dtype)), (None if a_std is None else a_std.to(out.dtype))


class BetaHead(Head):
    """Beta policy on [-1, 1] (Chou et al. 2017; the paper's "Beta").

    alpha, beta = softplus(.) + 1 from 2 * act_dim actor outputs, offset so that at zero
    output alpha = beta = a0 with std 1/sqrt(2 a0 + 1) = sigma_init on [-1, 1]
    (a0 = 1.5 for 0.5). With alpha, beta >= 1 that std cannot reach 1/sqrt(3), hence
    the error for larger sigma_init. The scale reported for logging is the action std
    (Beta has no scale parameter).

    The stored sample is z = logit(y), y ~ Beta(alpha, beta) and action 2y - 1 = tanh(z/2): y
    itself rounds to 0 or 1 (float32) at saturated outputs, where its density is 0 or infinite,
    while z keeps every draw distinct and its likelihood exact. log_prob is the Beta log-density
    of y at y = expit(z), formed from z (log y = -softplus(-z)), in float64 (float32 lgamma costs
    ~2e-5 at alpha ~ 50); the draw is the inverse CDF of uniforms (scipy's betaincinv: torch has
    none, so torch tensors go through numpy on the CPU).
    """

    has_log_std = False
    noise = "uniform"
    sample_in_float64 = True

    def __init__(self, act_dim, sigma_init=0.5):
        super().__init__(act_dim, sigma_init)
        if sigma_init >= 1 / math.sqrt(3):
            raise ValueError(
                f"the beta head needs sigma_init < 1/sqrt(3) = {1 / math.sqrt(3):.4f}: with "
                f"alpha, beta >= 1 its std on [-1, 1] cannot reach {sigma_init} (use e.g. 0.5)")
        self.n_outputs = 2 * act_dim
        a0 = (1 / sigma_init ** 2 - 1) / 2
        self.offset = math.log(math.expm1(a0 - 1))  # softplus^-1(a0 - 1)

    def params(self, out, log_std=None):
        xp = ops(out)
        conc = xp.softplus(out + self.offset) + 1
        return conc[..., : self.act_dim], conc[..., self.act_dim:]

    def transform(self, params, u):
        if isinstance(u, torch.Tensor):
            x = self.transform(tuple(p.cpu().numpy() for p in params), u.cpu().numpy())
            return torch.from_numpy(x).to(u.device)
        a, b = params
        # the quantile on u's side of the median, taken from whichever tail keeps its digits:
        # 1 - Y ~ Beta(beta, alpha), so logit(Y_u) = -logit of that distribution's (1 - u)-quantile
        lower = u < 0.5
        q = scipy.special.betaincinv(np.where(lower, a, b), np.where(lower, b, a),
                                     np.maximum(np.minimum(u, 1 - u), np.finfo(u.dtype).tiny))
        z = np.log(q) - np.log1p(-q)
        return np.where(lower, z, -z)

    def dist(self, out):
        """Beta distribution of y = (action + 1) / 2, float64."""
        a, b = self.params(out.double())
        return Beta(a, b, validate_args=False)

    def env_action(self, sample):
        return torch.tanh(sample / 2)

    def log_prob(self, out, sample):
        a, b = self.params(out.double())
        z = sample.double()
        log_y, log_1my = -TorchOps.softplus(-z), -TorchOps.softplus(z)
        lbeta = torch.lgamma(a) + torch.lgamma(b) - torch.lgamma(a + b)
        return ((a - 1) * log_y + (b - 1) * log_1my - lbeta).sum(-1).to(out.dtype)

    def entropy(self, out):
        return self.dist(out).entropy().sum(-1).to(out.dtype)

    def deterministic(self, out):
        return (2 * self.dist(out).mean - 1).to(out.dtype)

    def scale(self, out):
        return self.action_std(out)

    def action_std(self, out):
        return (2 * self.dist(out).stddev).to(out.dtype)


def _tanh_truncated_params(out, log_std, adjust):
    """The truncated heads' parameters from the actor output g (eq. 6-8), on [-1, 1].

    mu = tanh(g) rounds to +-1 once |g| > ~9 (float32) or ~19 (float64), long before the policy
    stops telling such locations apart, so the location is carried as s = sign(g) and its distance
    from the nearer bound n = 1 - |mu| = 2 expit(-2|g|), which keeps its digits; mu = s (1 - n).
    sigma' = exp(log_std) d, with d of eq. 8 formed from n (eq. 7; d = 1 for adjust = None).
    Returns (s, n, sn = s n, sigma0 = exp(log_std), d, y, sigma'), y eq. 8's 1 - |mu|^k.
    """
    xp = ops(out)
    s = xp.sign(out)
    n = xp.const(2.0, out) * xp.expit(xp.const(-2.0, out) * xp.abs(out))
    sigma0 = xp.exp(log_std)
    d = y = None
    sigma = sigma0
    if adjust is not None:
        k, d_min = adjust
        d, y = discount_value(n, k, d_min, None if k == 2 else xp.abs(xp.tanh(out)))
        sigma = sigma0 * d
    return s, n, s * n, sigma0, d, y, sigma


def _tanh_truncated_standardise(params):
    """1/sigma' and the standardised bounds (alpha, beta) = (+-1 - mu)/sigma', with the distances
    to the bounds taken as (+-1 - s) + s n (exact) rather than from the rounded mu."""
    s, _, sn, _, _, _, sigma = params
    inv = ops(s).reciprocal(sigma)
    return inv, (stacked((-1.0, 1.0), s, s.ndim) - s + sn) * inv


def _tanh_truncated_chain(params, adjust, g_mu, g_sigma):
    """Derivatives w.r.t. (g, log_std) from those w.r.t. (mu, sigma') (summed over the batch for
    log_std): d mu / d g = 1 - mu^2 = n (2 - n), and for eq. 8 d d / d g = dd/dq * dn/dg with
    dn/dg = -s n (2 - n); every factor is formed from n, so nothing rounds to 0 at saturation."""
    s, n, _, sigma0, d, y, sigma = params
    xp = ops(n)
    sech2 = n * (2 - n)
    g_sigma0 = g_sigma
    if adjust is not None:
        g_mu = g_mu - g_sigma * sigma0 * s * discount_slope(n, y, *adjust)
        g_sigma0 = g_sigma * d
    g_out = g_mu * sech2
    g_log_std = g_sigma0 * sigma0
    g_log_std = g_log_std.reshape(-1, g_log_std.shape[-1]).sum(0)
    return g_out, xp.convert(g_log_std, g_out.dtype)


class _TanhTruncated(torch.autograd.Function):
    """The truncated heads' log-prob (or entropy) in one autograd node, summed over the action
    dimensions: out -> (mu, sigma') of eq. 6-8 (_tanh_truncated_params) -> TruncatedNormal(mu,
    sigma', -1, 1).log_prob(x) (or its entropy), with the closed-form chain back to out and log_std.
    At a minibatch of 64 x 6 the cost is per op, so the chain is one node, computed in numpy for CPU
    tensors (a third of torch's cost per op there, see array_ops). It runs in float64 whatever the
    input dtype: a float32 location has ~3e-8 of resolution near 0.5, which at the scales a policy
    reaches (exp(-10)) would be 1e-3 scales of error in every log-prob. x (the stored sample) gets no
    gradient.
    """

    numpy_on_cpu = True  # the torch path (other devices) is tested on the CPU by turning this off

    @staticmethod
    def forward(ctx, out, log_std, x, adjust, entropy):
        numpy = out.device.type == "cpu" and _TanhTruncated.numpy_on_cpu
        ctx.dtypes = (out.dtype, log_std.dtype)
        out, log_std, x = (None if t is None else t.detach().double() for t in (out, log_std, x))
        if numpy:
            out, log_std, x = (None if t is None else t.numpy() for t in (out, log_std, x))
        xp = ops(out)
        params = _tanh_truncated_params(out, log_std, adjust)
        s, _, sn, _, _, _, sigma = params
        inv, ab = _tanh_truncated_standardise(params)
        lz = _fast_log_z(ab)
        if entropy:
            value, g_mu, g_sigma = _fast_entropy(inv, ab, lz, sigma)
            parts = (g_mu, g_sigma)
        else:
            inside = (x >= xp.const(-1.0, x)) & (x <= xp.const(1.0, x))
            value, parts = _fast_log_prob_std(inv, ab, lz, sigma, ((x - s) + sn) * inv, inside)
        ctx.numpy, ctx.entropy, ctx.adjust = numpy, entropy, adjust
        ctx.saved = (params, parts)  # not tensors: as attributes
        value = value.sum(-1)
        return (torch.from_numpy(value) if numpy else value).to(ctx.dtypes[0])

    @staticmethod
    @once_differentiable  # the derivatives are closed forms, without a graph of their own
    def backward(ctx, grad):
        params, parts = ctx.saved
        grad = grad.detach().double()
        if ctx.numpy:
            grad = grad.numpy()
        grad = grad[..., None]
        if ctx.entropy:
            g_mu, g_sigma = grad * parts[0], grad * parts[1]
        else:
            g_mu, g_sigma, _ = _fast_log_prob_grads(grad, *parts)
        g_out, g_log_std = _tanh_truncated_chain(params, ctx.adjust, g_mu, g_sigma)
        if ctx.numpy:
            g_out, g_log_std = torch.from_numpy(g_out), torch.from_numpy(g_log_std)
        return g_out.to(ctx.dtypes[0]), g_log_std.to(ctx.dtypes[1]), None, None, None


class TGaussianHead(Head):
    """Truncated Gaussian policy (the paper's "TGaussian", eq. 6).

    mu = tanh(g) for bounds [-1, 1] (eq. 6's (u - l)/2 (tanh(g) + 1) + l), action drawn
    from TruncatedNormal(mu, sigma, -1, 1) and sent to the env unchanged. Every quantity is
    formed from g through _tanh_truncated_params, exact where tanh(g) rounds to a bound; the
    draw is the inverse CDF (eq. 5) of uniforms, in float64; log_prob and entropy are one
    autograd node each from the actor output and the log-scale (_TanhTruncated).
    """

    adjust = None  # (k, d_min) of eq. 8 for the scale-adjusted subclass
    noise = "uniform"
    sample_in_float64 = True

    def params(self, out, log_std):
        return _tanh_truncated_params(out, log_std, self.adjust)

    def transform(self, params, u):
        s, _, sn, _, _, _, sigma = params
        xp = ops(u)
        _, ab = _tanh_truncated_standardise(params)
        return xp.clip((s - sn) + sigma * _std_icdf(ab, u), -1.0, 1.0)

    def dist(self, out):
        """TruncatedNormal(tanh(out), sigma', -1, 1); its location rounds as tanh(out) does, while
        the head's own methods stay exact there."""
        sigma = self.params(out, self.log_std)[-1]
        return TruncatedNormal(torch.tanh(out), sigma, -1.0, 1.0, validate_args=False)

    def log_prob(self, out, sample):
        return _TanhTruncated.apply(out, self.log_std, sample, self.adjust, False)

    def entropy(self, out):
        return _TanhTruncated.apply(out, self.log_std, None, self.adjust, True)

    def env_action(self, sample):
        return sample

    def deterministic(self, out):
        return torch.tanh(out)

    def scale(self, out):
        return self.params(out, self.log_std)[-1].expand_as(out)

    def action_std(self, out):
        with torch.no_grad():
            params = self.params(out.double(), self.log_std.double())
            inv, (alpha, beta) = _tanh_truncated_standardise(params)
            alpha, beta, inv = torch.broadcast_tensors(alpha, beta, inv)
            core = _Core(None, params[-1], -1.0, 1.0, alpha, beta, 2 * inv)
            return (params[-1] * _std_variance(core).sqrt()).expand_as(out).to(out.dtype)


class SATGaussianHead(TGaussianHead):
    """Scale-adjusted truncated Gaussian (the paper's "SA-TGaussian", eq. 7-8).

    As TGaussian, with sigma' = sigma * d(mu), d of eq. 8 (scale_adjust), formed from mu's
    distance to the nearer bound; the paper's defaults k = 2, d_min = 0.01.
    """

    def __init__(self, act_dim, sigma_init=0.5, k=2.0, d_min=0.01):
        check_discount_args(k, d_min)
        super().__init__(act_dim, sigma_init)
        self.adjust = (float(k), float(d_min))


HEADS: dict[str, type[Head]] = {
    "gaussian": GaussianHead,
    "capg": CAPGHead,
    "beta": BetaHead,
    "logit": LogitHead,
    "tgaussian": TGaussianHead,
    "sa-tgaussian": SATGaussianHead,
    "gbounds": GBoundsHead,
}


def make_head(name: str, act_dim: int, sigma_init: float = 0.5, k: float = 2.0,
              d_min: float = 0.01) -> Head:
    """Build a head by name (see HEADS); ValueError listing the names for an unknown one.
    k and d_min are eq. 8's and only the scale-adjusted head takes them."""
    if name not in HEADS:
        raise ValueError(f"unknown policy {name!r}; choose one of: {', '.join(HEADS)}")
    if HEADS[name] is SATGaussianHead:
        return SATGaussianHead(act_dim, sigma_init=sigma_init, k=k, d_min=d_min)
    return HEADS[name](act_dim, sigma_init=sigma_init)
