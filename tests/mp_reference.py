"""Arbitrary-precision reference for the truncated normal (mpmath, 80 digits).

scipy.stats.truncnorm is the reference for log-densities and CDFs; its moments and
entropy lose all precision when both bounds lie deep in one tail, so those, and every
derivative, are checked against this module instead.
"""

import mpmath as mp

mp.mp.dps = 80


def _ab(mu, sg, lo, hi):
    a, b = (lo - mu) / sg, (hi - mu) / sg
    # Phi(b) - Phi(a) for two upper-tail points is 1 - 1 even at 80 digits: flip.
    return (-b, -a) if a > 0 else (a, b)


def _z(a, b):
    return mp.ncdf(b) - mp.ncdf(a)


def log_prob(mu, sg, lo, hi, x):
    a, b = _ab(mu, sg, lo, hi)
    xi = (x - mu) / sg
    return -mp.log(sg) - xi**2 / 2 - mp.log(2 * mp.pi) / 2 - mp.log(_z(a, b))


def cdf(mu, sg, lo, hi, x):
    a, b = (lo - mu) / sg, (hi - mu) / sg
    xi = (x - mu) / sg
    if a > 0:  # upper tail: 1 - F of the mirrored distribution
        return (mp.ncdf(-xi) - mp.ncdf(-b)) / _z(-b, -a) * -1 + 1
    return (mp.ncdf(xi) - mp.ncdf(a)) / _z(a, b)


def _p(mu, sg, lo, hi):
    a, b = _ab(mu, sg, lo, hi)
    z = _z(a, b)
    return a, b, z, mp.npdf(a) / z, mp.npdf(b) / z


def mean(mu, sg, lo, hi):
    a0 = (lo - mu) / sg
    *_, pa, pb = _p(mu, sg, lo, hi)
    e = pa - pb
    return mu + sg * (-e if a0 > 0 else e)


def variance(mu, sg, lo, hi):
    a, b, _, pa, pb = _p(mu, sg, lo, hi)
    return sg**2 * (1 + a * pa - b * pb - (pa - pb) ** 2)


def entropy(mu, sg, lo, hi):
    a, b, z, pa, pb = _p(mu, sg, lo, hi)
    return mp.log(mp.sqrt(2 * mp.pi * mp.e) * sg * z) + (a * pa - b * pb) / 2


def icdf_grad(mu, sg, lo, hi, x):
    """(dx/dmu, dx/dsigma) at fixed F(x) = p: implicit differentiation of the CDF."""
    f = mp.exp(log_prob(mu, sg, lo, hi, x))
    d_mu = mp.diff(lambda m: cdf(m, sg, lo, hi, x), mu)
    d_sg = mp.diff(lambda s: cdf(mu, s, lo, hi, x), sg)
    return -d_mu / f, -d_sg / f


def grad(fn, mu, sg, lo, hi, *rest):
    """(d/dmu, d/dsigma) of fn(mu, sigma, lo, hi, *rest) by mpmath's high-precision diff."""
    return (mp.diff(lambda m: fn(m, sg, lo, hi, *rest), mu), mp.diff(lambda s: fn(mu, s, lo, hi, *rest), sg))


def mpf(*xs):
    return [mp.mpf(float(x)) for x in xs]
