"""mpmath references for the policy heads as functions of the actor output g and log_std.

The truncated heads' mu = tanh(g) and sigma' = exp(log_std) d(mu) (eq. 6-8) are formed here at
mp_reference's 80 digits, so no rounding of tanh(g) to a bound enters the reference.
"""

import mp_reference as R
import mpmath as mp


def tanh_truncated(g, log_std, adjust):
    """(mu, sigma') of the tgaussian (adjust None) or sa-tgaussian (adjust (k, d_min)) head; g and log_std
    are Python or mpmath numbers (mpf keeps mp.diff's perturbations, which float() would round away)."""
    g, log_std = mp.mpf(g), mp.mpf(log_std)
    mu, sigma = mp.tanh(g), mp.exp(log_std)
    if adjust is not None:
        k, d_min = (mp.mpf(v) for v in adjust)
        sigma *= (1 - abs(mu) ** k) ** (1 / k) * (1 - d_min) + d_min
    return mu, sigma


def log_prob(g, log_std, x, adjust):
    mu, sigma = tanh_truncated(g, log_std, adjust)
    return R.log_prob(mu, sigma, -1, 1, mp.mpf(float(x)))


def entropy(g, log_std, adjust):
    mu, sigma = tanh_truncated(g, log_std, adjust)
    return R.entropy(mu, sigma, -1, 1)


def std(g, log_std, adjust):
    mu, sigma = tanh_truncated(g, log_std, adjust)
    return mp.sqrt(R.variance(mu, sigma, -1, 1))


def grad(fn, g, log_std, *rest):
    """(d/dg, d/dlog_std) of fn(g, log_std, *rest)."""
    g, log_std = mp.mpf(float(g)), mp.mpf(float(log_std))
    return (mp.diff(lambda v: fn(v, log_std, *rest), g), mp.diff(lambda v: fn(g, v, *rest), log_std))


def logit_moments(mu, log_std):
    """(entropy of tanh(x), std of tanh(x)) for x ~ N(mu, exp(log_std)), by mpmath quadrature."""
    with mp.workdps(30):
        mu, s = mp.mpf(float(mu)), mp.exp(mp.mpf(float(log_std)))
        pts = [mu - 40 * s, mu + 40 * s]
        if pts[0] < 0 < pts[1]:
            pts.insert(1, mp.mpf(0))
        pdf = lambda x: mp.npdf(x, mu, s)
        e_lj = mp.quad(lambda x: -2 * mp.log(mp.cosh(x)) * pdf(x), pts)
        m = mp.quad(lambda x: mp.tanh(x) * pdf(x), pts)
        var = mp.quad(lambda x: (mp.tanh(x) - m) ** 2 * pdf(x), pts)
        h_x = mp.log(s * mp.sqrt(2 * mp.pi * mp.e))
        return float(h_x + e_lj), float(mp.sqrt(var))
