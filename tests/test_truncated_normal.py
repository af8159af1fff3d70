"""TruncatedNormal against scipy (float64) and mpmath (80 digits) on hard parameters."""

import itertools
import math

import mp_reference as R
import mpmath as mp
import numpy as np
import pytest
import scipy.stats as st
import torch
from hypothesis import given, settings
from hypothesis import strategies as hs

from truncated_normal import TruncatedNormal

LOCS = [-10.0, -3.0, -1.0, -0.2, 0.0, 0.3, 1.0, 3.0, 10.0]
SCALES = [1e-4, 1e-3, 1e-2, 0.1, 0.5, 1.0, 10.0, 1e3]
BOUNDS = [(-1.0, 1.0), (4.0, 4.5)]
GRID = list(itertools.product(BOUNDS, LOCS, SCALES))
QS = np.array([0.0, 1e-6, 0.01, 0.1, 0.37, 0.5, 0.9, 0.999, 1 - 1e-6, 1.0])
# Tolerances of the issue: (float32, float64)
TOL = {"log_prob": (1e-5, 1e-10), "cdf": (1e-6, 1e-10), "entropy": (1e-5, 1e-10), "variance": (1e-4, 1e-10)}
DTYPES = [torch.float32, torch.float64]


def tol(name, dtype):
    return TOL[name][0 if dtype == torch.float32 else 1]


def make(mu, sg, lo, hi, dtype, grad=False):
    loc = torch.tensor(mu, dtype=dtype, requires_grad=grad)
    scale = torch.tensor(sg, dtype=dtype, requires_grad=grad)
    return loc, scale, TruncatedNormal(loc, scale, lo, hi, validate_args=True)


def points(lo, hi, dtype):
    """Points across [lo, hi], as representable in dtype (the reference sees the same)."""
    return torch.tensor(lo + (hi - lo) * QS, dtype=dtype).clamp(lo, hi)


@pytest.mark.parametrize("dtype", DTYPES)
def test_log_prob_and_cdf_match_scipy(dtype):
    worst_lp = worst_cdf = 0.0
    for (lo, hi), mu, sg in GRID:
        _, _, d = make(mu, sg, lo, hi, dtype)
        loc, scale = float(torch.tensor(mu, dtype=dtype)), float(torch.tensor(sg, dtype=dtype))
        x = points(lo, hi, dtype)
        xs = x.double().numpy()
        ref = st.truncnorm((lo - loc) / scale, (hi - loc) / scale, loc=loc, scale=scale)
        ref_lp = ref.logpdf(xs)
        # scipy's logpdf is itself imprecise where Z underflows: use mpmath there.
        for i in range(len(xs)):
            if not np.isfinite(ref_lp[i]) or abs((hi - loc) / scale) > 30 and abs((lo - loc) / scale) > 30:
                ref_lp[i] = float(R.log_prob(*R.mpf(loc, scale, lo, hi, xs[i])))
        lp = d.log_prob(x).double().numpy()
        assert np.isfinite(lp).all()
        worst_lp = max(worst_lp, np.max(np.abs(lp - ref_lp) / np.maximum(1, np.abs(ref_lp))))
        ref_cdf = np.array([float(R.cdf(*R.mpf(loc, scale, lo, hi, xi))) for xi in xs])
        worst_cdf = max(worst_cdf, np.max(np.abs(d.cdf(x).double().numpy() - ref_cdf)))
    assert worst_lp <= tol("log_prob", dtype)
    assert worst_cdf <= tol("cdf", dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_moments_and_entropy_match_mpmath(dtype):
    worst = {"entropy": 0.0, "variance": 0.0, "mean": 0.0}
    for (lo, hi), mu, sg in GRID:
        _, _, d = make(mu, sg, lo, hi, dtype)
        args = R.mpf(float(d.loc), float(d.scale), lo, hi)
        worst["entropy"] = max(worst["entropy"], abs(d.entropy().item() - float(R.entropy(*args))))
        ref_var = float(R.variance(*args))
        worst["variance"] = max(worst["variance"], abs(d.variance.item() - ref_var) / ref_var)
        # The mean is judged on the scale of the bounds, where it lives.
        worst["mean"] = max(worst["mean"], abs(d.mean.item() - float(R.mean(*args))) / max(1, abs(hi)))
    assert worst["entropy"] <= tol("entropy", dtype)
    assert worst["variance"] <= tol("variance", dtype)
    assert worst["mean"] <= (1e-6 if dtype == torch.float32 else 1e-12)


def test_scipy_entropy_is_unstable_where_we_are_not():
    """The reason entropy is checked against mpmath: scipy returns NaN/garbage in tails."""
    bad = 0
    for (lo, hi), mu, sg in GRID:
        a, b = (lo - mu) / sg, (hi - mu) / sg
        h = st.truncnorm(a, b, loc=mu, scale=sg).entropy()
        ref = float(R.entropy(*R.mpf(mu, sg, lo, hi)))
        bad += not (np.isfinite(h) and abs(h - ref) < 1e-6)
        ours = (
            TruncatedNormal(
                torch.tensor(mu, dtype=torch.float64), torch.tensor(sg, dtype=torch.float64), lo, hi
            )
            .entropy()
            .item()
        )
        assert abs(ours - ref) < 1e-10
    assert bad > 0


def _rel(x, ref, floor=1.0):
    return abs(x - float(ref)) / max(floor, abs(float(ref)))


def test_gradients_match_mpmath_float64():
    """d/dloc and d/dscale of log_prob, cdf, entropy, mean, variance and rsample."""
    worst = {}

    def upd(name, e):
        worst[name] = max(worst.get(name, 0.0), e)

    for (lo, hi), mu, sg in itertools.product(
        BOUNDS, [-10.0, -1.0, 0.0, 0.3, 1.0, 10.0], [1e-4, 1e-2, 0.5, 10.0, 1e3]
    ):
        m, s, l, h = R.mpf(mu, sg, lo, hi)
        for name, ref_fn in [("entropy", R.entropy), ("mean", R.mean), ("variance", R.variance)]:
            loc, scale, d = make(mu, sg, lo, hi, torch.float64, grad=True)
            value = {"entropy": d.entropy(), "mean": d.mean, "variance": d.variance}[name]
            value.backward()
            g_mu, g_sg = R.grad(ref_fn, m, s, l, h)
            # natural scales: 1 for entropy and mean, var/sigma for the variance
            floor = float(ref_fn(m, s, l, h)) / sg if name == "variance" else 1.0
            upd(name, max(_rel(loc.grad.item(), g_mu, floor), _rel(scale.grad.item(), g_sg, floor)))
        for q in (0.0, 0.1, 0.5, 0.9, 1.0):
            x = lo + (hi - lo) * q
            X = mp.mpf(x)
            for name, ref_fn in [("log_prob", R.log_prob), ("cdf", R.cdf)]:
                loc, scale, d = make(mu, sg, lo, hi, torch.float64, grad=True)
                getattr(d, name)(torch.tensor(x, dtype=torch.float64)).backward()
                g_mu, g_sg = R.grad(ref_fn, m, s, l, h, X)
                # log-prob gradients are ~1/sigma; cdf gradients <= density ~ 1/sigma
                upd(name, max(_rel(loc.grad.item(), g_mu), _rel(scale.grad.item(), g_sg)))
        # rsample: implicit reparameterisation at the quantiles of a few interior points
        for q in (0.2, 0.5, 0.8):
            loc, scale, d = make(mu, sg, lo, hi, torch.float64, grad=True)
            x = d.icdf(torch.tensor(q, dtype=torch.float64))
            x.backward()
            g_mu, g_sg = R.icdf_grad(m, s, l, h, mp.mpf(x.item()))
            upd("icdf", max(_rel(loc.grad.item(), g_mu), _rel(scale.grad.item(), g_sg)))
    assert worst["log_prob"] < 1e-9, worst
    assert worst["entropy"] < 1e-9, worst
    assert worst["cdf"] < 1e-8, worst
    assert worst["mean"] < 1e-7, worst
    assert worst["variance"] < 1e-6, worst
    assert worst["icdf"] < 1e-6, worst


@pytest.mark.parametrize("dtype", DTYPES)
def test_everything_finite_and_samples_inside(dtype):
    """No NaN/inf in any value or gradient w.r.t. loc and scale over the whole grid."""
    torch.manual_seed(0)
    for (lo, hi), mu, sg in GRID:
        outputs = {
            "log_prob": lambda d, lo=lo, hi=hi: d.log_prob(points(lo, hi, dtype)),
            "cdf": lambda d, lo=lo, hi=hi: d.cdf(points(lo, hi, dtype)),
            "icdf": lambda d: d.icdf(torch.tensor(QS, dtype=dtype)),
            "rsample": lambda d: d.rsample((256,)),
            "entropy": lambda d: d.entropy(),
            "mean": lambda d: d.mean,
            "variance": lambda d: d.variance,
        }
        for name, fn in outputs.items():
            loc, scale, d = make(mu, sg, lo, hi, dtype, grad=True)
            out = fn(d)
            assert out.dtype == dtype
            assert torch.isfinite(out).all(), (name, mu, sg, lo)
            out.sum().backward()
            assert torch.isfinite(loc.grad) and torch.isfinite(scale.grad), (name, mu, sg, lo)
            if name in ("icdf", "rsample"):
                assert ((out >= lo) & (out <= hi)).all(), (name, mu, sg, lo)


def test_log_prob_outside_support_is_minus_inf_with_zero_grad():
    loc, scale, d = make(0.0, 1.0, -1.0, 1.0, torch.float32, grad=True)
    d = TruncatedNormal(loc, scale, -1.0, 1.0, validate_args=False)  # query outside on purpose
    lp = d.log_prob(torch.tensor([-1.5, 2.0]))
    assert torch.isneginf(lp).all()
    lp.sum().backward()
    assert loc.grad == 0 and scale.grad == 0


def test_icdf_inverts_cdf():
    for (lo, hi), mu, sg in GRID:
        _, _, d = make(mu, sg, lo, hi, torch.float64)
        p = torch.tensor([0.01, 0.3, 0.5, 0.7, 0.99], dtype=torch.float64)
        x = d.icdf(p)
        assert torch.all(x[1:] >= x[:-1])
        # round trip where the quantiles are resolvable in float64 (not a single point)
        if (x[-1] - x[0]) > 1e-6 * max(1.0, abs(hi)):
            assert torch.allclose(d.cdf(x), p, atol=1e-8), (mu, sg, lo)


KS_CASES = [
    (0.0, 0.5, -1.0, 1.0),
    (1.0, 0.5, -1.0, 1.0),
    (0.9, 0.05, -1.0, 1.0),
    (3.0, 1.0, -1.0, 1.0),
    (10.0, 1e-3, -1.0, 1.0),
    (-10.0, 1.0, 4.0, 4.5),
    (0.0, 1e3, -1.0, 1.0),
    (4.2, 1e-2, 4.0, 4.5),
]


@pytest.mark.parametrize("dtype", DTYPES)
def test_samples_pass_ks_against_exact_cdf(dtype):
    """KS p-values over 8 cases x 5 seeds: they must look uniform (few below 0.01).

    Where the distribution is narrower than float32's resolution near the bound
    (loc=10, scale=1e-3: width ~1e-7 at 1.0), float32 samples are checked on the grid
    of representable values instead, so only float64 runs the KS test there.
    """
    pvals = []
    for case, (mu, sg, lo, hi) in enumerate(KS_CASES):
        if dtype == torch.float32 and mu == 10.0:
            continue
        for seed in range(5):
            # Inverse-CDF sampling is a monotone map of the uniforms, so equal seeds give
            # equal KS p-values across cases: every (case, seed) gets its own seed.
            torch.manual_seed(100 * case + seed)
            d = TruncatedNormal(torch.tensor(mu, dtype=dtype), torch.tensor(sg, dtype=dtype), lo, hi)
            x = d.sample((4000,))
            # reference CDF in standardised distance from the near bound: exact for the
            # float64 tail case, where scipy's own cdf is all 0 or 1
            a, b = (lo - mu) / sg, (hi - mu) / sg
            if mu == 10.0:
                dist = ((hi - x.double()) / sg).numpy()
                c = -b
                pvals.append(
                    st.kstest(
                        dist,
                        lambda y, c=c, w=(hi - lo) / sg: -np.expm1(-c * y - y * y / 2) / -np.expm1(-c * w),
                    ).pvalue
                )
            else:
                pvals.append(st.kstest(x.double().numpy(), st.truncnorm(a, b, loc=mu, scale=sg).cdf).pvalue)
    pvals = np.array(pvals)
    assert (pvals < 0.01).sum() <= 2, pvals
    assert st.kstest(pvals, "uniform").pvalue > 1e-3, pvals


def test_float32_tail_samples_stay_on_the_representable_grid():
    d = TruncatedNormal(torch.tensor(10.0), torch.tensor(1e-3), -1.0, 1.0)
    x = d.sample((1000,))
    assert ((x <= 1.0) & (x >= 1.0 - 1e-5)).all()
    ref = TruncatedNormal(
        torch.tensor(10.0, dtype=torch.float64), torch.tensor(1e-3, dtype=torch.float64), -1.0, 1.0
    )
    assert abs(x.double().mean() - ref.mean) < 1e-6


def test_distribution_conventions():
    loc = torch.zeros(3, 1)
    d = TruncatedNormal(loc, torch.ones(4) * 0.5, -1.0, 1.0)
    assert d.batch_shape == (3, 4) and d.event_shape == ()
    assert d.sample((2,)).shape == (2, 3, 4)
    assert d.log_prob(torch.zeros(5, 1, 1)).shape == (5, 3, 4)
    assert d.support.check(torch.tensor(0.99)).all() and not d.support.check(torch.tensor(1.01)).any()
    e = d.expand((2, 3, 4))
    assert e.batch_shape == (2, 3, 4) and torch.allclose(e.mean, d.mean.expand(2, 3, 4))
    assert torch.equal(
        TruncatedNormal(torch.tensor([2.0, -0.3]), torch.tensor([1.0, 1.0]), -1.0, 1.0).mode,
        torch.tensor([1.0, -0.3]),
    )
    with pytest.raises(ValueError):
        TruncatedNormal(torch.tensor(0.0), torch.tensor(-1.0), -1.0, 1.0, validate_args=True)
    with pytest.raises(ValueError):
        TruncatedNormal(torch.tensor(0.0), torch.tensor(1.0), 1.0, -1.0, validate_args=True)
    with pytest.raises(ValueError):
        TruncatedNormal(torch.tensor(0.0), torch.tensor(1.0), -1.0, 1.0, validate_args=True).log_prob(
            torch.tensor(3.0)
        )


def test_entropy_matches_monte_carlo_of_minus_log_prob():
    torch.manual_seed(1)
    d = TruncatedNormal(
        torch.tensor([0.0, 0.8, 0.99], dtype=torch.float64),
        torch.tensor([0.5, 0.3, 0.05], dtype=torch.float64),
        -1.0,
        1.0,
    )
    x = d.sample((200000,))
    mc = -d.log_prob(x).mean(0)
    se = d.log_prob(x).std(0) / math.sqrt(x.shape[0])
    assert torch.all((mc - d.entropy()).abs() < 4 * se)


def test_rsample_gradient_matches_monte_carlo_of_mean():
    """d E[x]/d(loc, scale) from pathwise samples equals the gradient of the exact mean."""
    torch.manual_seed(2)
    loc = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
    scale = torch.tensor(0.4, dtype=torch.float64, requires_grad=True)
    TruncatedNormal(loc, scale, -1.0, 1.0).rsample((200000,)).mean().backward()
    g_mc = torch.stack([loc.grad, scale.grad])
    loc.grad = scale.grad = None
    TruncatedNormal(loc, scale, -1.0, 1.0).mean.backward()
    assert torch.allclose(g_mc, torch.stack([loc.grad, scale.grad]), atol=5e-3)


def _textbook_log_prob(loc, scale, x, lo=-1.0, hi=1.0):
    """Eq. 2 transcribed literally, as a baseline the implementation must beat."""
    n = torch.distributions.Normal(0.0, 1.0)
    z = n.cdf((hi - loc) / scale) - n.cdf((lo - loc) / scale)
    return n.log_prob((x - loc) / scale) - torch.log(scale) - torch.log(z)


def test_textbook_formula_fails_where_we_do_not():
    bad = 0
    for (lo, hi), mu, sg in GRID:
        x = points(lo, hi, torch.float32)[3:7]
        lp = _textbook_log_prob(torch.tensor(mu), torch.tensor(sg), x, lo, hi)
        bad += int((~torch.isfinite(lp)).any())
        ours = TruncatedNormal(torch.tensor(mu), torch.tensor(sg), lo, hi).log_prob(x)
        assert torch.isfinite(ours).all()
    assert bad >= len(GRID) // 5


@settings(max_examples=150, deadline=None)
@given(
    mu=hs.floats(-10, 10),
    log_sigma=hs.floats(math.log(1e-4), math.log(1e3)),
    lo=hs.floats(-5, 5),
    width=hs.floats(0.05, 5),
    q=hs.floats(0, 1),
)
def test_property_random_parameters(mu, log_sigma, lo, width, q):
    sg = math.exp(log_sigma)
    # the float32 distribution holds float32 bounds: give the float64 reference the same
    lo, hi = float(np.float32(lo)), float(np.float32(lo + width))
    loc = torch.tensor(mu, requires_grad=True)
    scale = torch.tensor(sg, requires_grad=True)
    d = TruncatedNormal(loc, scale, lo, hi)
    x = d.icdf(torch.tensor(q))
    assert lo <= x.item() <= hi
    lp = d.log_prob(x.detach())
    assert torch.isfinite(lp)
    (lp + d.entropy() + d.cdf(x.detach()) + x).backward()
    assert torch.isfinite(loc.grad) and torch.isfinite(scale.grad)
    # float32 log-prob against float64 at the same float32 parameters
    d64 = TruncatedNormal(loc.detach().double(), scale.detach().double(), lo, hi)
    ref = d64.log_prob(x.detach().double())
    assert abs(lp.item() - ref.item()) <= 1e-5 * max(1.0, abs(ref.item()))
    assert 0.0 <= d.cdf(x.detach()).item() <= 1.0
    assert d.variance.item() >= 0


@pytest.mark.parametrize("dtype", DTYPES)
def test_fast_path_agrees_with_general_path(dtype):
    """loc inside the bounds takes the fast kernels; they must equal the general ones."""
    import truncated_normal as P

    torch.manual_seed(3)
    loc = torch.rand(200, dtype=dtype) * 2 - 1
    scale = torch.exp(torch.empty(200, dtype=dtype).uniform_(math.log(1e-4), math.log(1e3)))
    low, high = torch.full_like(loc, -1.0), torch.full_like(loc, 1.0)
    x = TruncatedNormal(loc, scale, -1.0, 1.0).sample()
    u = torch.rand(200, dtype=dtype)
    lp_tol, g_tol = (1e-5, 1e-4) if dtype == torch.float32 else (1e-10, 1e-8)

    def both(fast, general, value):
        lo, sc = loc.clone().requires_grad_(True), scale.clone().requires_grad_(True)
        out_f = fast(lo, sc, value)
        (gf_l, gf_s) = torch.autograd.grad(out_f.sum(), (lo, sc))
        out_g = P._Kernel.apply(general, lo, sc, low, high, value)
        (gg_l, gg_s) = torch.autograd.grad(out_g.sum(), (lo, sc))
        return out_f, out_g, (gf_l, gf_s), (gg_l, gg_s)

    f, g, gf, gg = both(lambda lo, sc, v: P._FastLogProb.apply(lo, sc, low, high, v), P._k_log_prob, x)
    assert torch.allclose(f, g, rtol=lp_tol, atol=lp_tol)
    for a, b in zip(gf, gg):
        # gradients are O(1/scale): judge them on that scale
        assert ((a - b).abs() <= g_tol * (b.abs() + (1 / scale).clamp(min=1))).all()
    f, g, gf, gg = both(
        lambda lo, sc, v: P._Kernel.apply(P._kf_entropy, lo, sc, low, high, v),
        P._k_entropy,
        torch.zeros((), dtype=dtype),
    )
    assert torch.allclose(f, g, atol=lp_tol)
    for a, b in zip(gf, gg):
        # gradients are O(1/scale): judge them on that scale
        assert ((a - b).abs() <= g_tol * (b.abs() + (1 / scale).clamp(min=1))).all()
    f, g, gf, gg = both(
        lambda lo, sc, v: P._Kernel.apply(P._kf_rsample, lo, sc, low, high, v), P._k_rsample, u
    )
    assert torch.allclose(f, g, atol=1e-5 if dtype == torch.float32 else 1e-10)
    for a, b in zip(gf, gg):
        assert torch.allclose(a, b, rtol=1e-3 if dtype == torch.float32 else 1e-6, atol=1e-3)


def test_log_prob_gradients_exact_when_nearly_uniform():
    """scale >> high - low: P_a and P_b are ~1/w and nearly cancel in the textbook derivatives (they were
    1e-4 off, relative to the gradient's size); within 1e-10 of it against mpmath, both paths (loc
    inside the bounds and outside)."""
    worst = 0.0
    for (lo, hi), mu, sg in itertools.product(
        [(4.0, 4.5), (-1.0, 1.0)], [-1.0, 0.0, 0.3, 4.2, 10.0], [1e2, 1e3]
    ):
        m, s, l, h = R.mpf(mu, sg, lo, hi)
        for q in (0.0, 0.1, 0.5, 0.9, 1.0):
            x = lo + (hi - lo) * q
            loc, scale, d = make(mu, sg, lo, hi, torch.float64, grad=True)
            d.log_prob(torch.tensor(x, dtype=torch.float64)).backward()
            g_mu, g_sg = (float(v) for v in R.grad(R.log_prob, m, s, l, h, mp.mpf(x)))
            size = max(abs(g_mu), abs(g_sg))
            worst = max(worst, abs(loc.grad.item() - g_mu) / size, abs(scale.grad.item() - g_sg) / size)
    assert worst < 1e-10, worst
