"""The heads at saturated actor outputs (tanh(g) rounds to +-1; |g| up to 20), where a policy goes
late in training: every path's scale, the log-prob, its gradients, the entropy, the std and the
sampler, against mpmath, in float32 and float64; and the same noise through torch and numpy."""

import math

import mp_heads as M
import mpmath as mp
import numpy as np
import pytest
import scipy.special
import scipy.stats as st
import torch

from policies import HEADS, LogitHead, make_head

G = [-20.0, -15.0, -12.0, -9.5, -3.0, 0.0, 0.5, 5.0, 9.5, 12.0, 20.0]
LOG_STDS = [-10.0, -5.0, -1.0, 0.0, 2.0]
TRUNCATED = [("tgaussian", None), ("sa-tgaussian", (2.0, 0.01)), ("sa-tgaussian", (3.0, 0.05))]
DTYPES = [torch.float32, torch.float64]


def truncated_head(name, adjust, log_std, dtype):
    k, d_min = adjust or (2.0, 0.01)
    head = make_head(name, 1, k=k, d_min=d_min).to(dtype)
    with torch.no_grad():
        head.log_std.fill_(log_std)
    return head


def rel(a, b):
    return abs(float(a) - float(b)) / abs(float(b))


@pytest.mark.parametrize("name,adjust", TRUNCATED)
@pytest.mark.parametrize("dtype", DTYPES)
def test_truncated_heads_match_mpmath_at_saturation(name, adjust, dtype):
    """sigma' from every path within 1e-5 relative; log_prob at stored samples within 1e-5 (mixed
    absolute/relative); its gradients w.r.t. the actor output and log_std, and the entropy's, within 1%
    wherever the exact value exceeds 1e-3; the entropy within 1e-5; the action std within 1e-5."""
    torch.manual_seed(0)
    np_dtype = np.float32 if dtype == torch.float32 else np.float64
    for log_std in LOG_STDS:
        head = truncated_head(name, adjust, log_std, dtype)
        out = torch.tensor(G, dtype=dtype)[:, None]
        exact = [M.tanh_truncated(g, head.log_std.item(), adjust)[1] for g in G]
        # the scale as logged, as the rollout's sampler and as the update's log-prob form it
        paths = {
            "scale()": head.scale(out)[:, 0].detach(),
            "numpy params": head.params(out.numpy(), head.log_std.detach().numpy())[-1],
            "float64 draw params": head.params(out.double().numpy(), head.log_std.detach().double().numpy())[
                -1
            ],
        }
        for path, sigma in paths.items():
            sigma = np.broadcast_to(np.asarray(sigma, dtype=np.float64).reshape(-1), (len(G),))
            for g, s, e in zip(G, sigma, exact):
                assert rel(s, e) < 1e-5, (path, g, log_std, s, float(e))
        sample = head.sample(out.expand(-1, 2).reshape(-1, 1)).reshape(len(G), 2)
        assert sample.dtype == dtype and ((sample >= -1) & (sample <= 1)).all()
        for i, g in enumerate(G):
            o = out[i : i + 1].clone().requires_grad_(True)
            ls = head.log_std.item()
            for x in sample[i].tolist():
                x = np_dtype(x)
                lp = head.log_prob(o, torch.tensor([[x]], dtype=dtype))
                d_out, d_ls = torch.autograd.grad(lp.sum(), [o, head.log_std])
                ref = M.log_prob(g, ls, x, adjust)
                assert abs(lp.item() - float(ref)) <= 1e-5 * max(1.0, abs(float(ref))), (g, log_std, x)
                for got, want in zip((d_out.item(), d_ls.item()), M.grad(M.log_prob, g, ls, x, adjust)):
                    assert math.isfinite(got)
                    if abs(want) > 1e-3:
                        assert rel(got, want) < 0.01, (g, log_std, x, got, float(want))
            h = head.entropy(o)
            d_out, d_ls = torch.autograd.grad(h.sum(), [o, head.log_std])
            ref = M.entropy(g, ls, adjust)
            assert abs(h.item() - float(ref)) <= 1e-5 * max(1.0, abs(float(ref))), (g, log_std)
            for got, want in zip((d_out.item(), d_ls.item()), M.grad(M.entropy, g, ls, adjust)):
                assert math.isfinite(got)
                if abs(want) > 1e-3:
                    assert rel(got, want) < 0.01, ("entropy", g, log_std, got, float(want))
            assert rel(head.action_std(out[i : i + 1]).item(), M.std(g, ls, adjust)) < 1e-5, (g, log_std)


def exact_truncated_cdf(g, log_std, adjust):
    """CDF of the head's distribution at float64 points, from mpmath's (mu, sigma') and the distances
    from the near bound (x - 1 is exact in float64 near 1), with scipy's ndtr: independent of the heads."""
    mu, sigma = M.tanh_truncated(g, log_std, adjust)
    n, sigma = float(1 - abs(mu)), float(sigma)
    sign = 1.0 if g >= 0 else -1.0
    a, b = -(2 - n) / sigma, n / sigma  # in the frame where the near bound is the upper one
    lo, z = scipy.special.ndtr(a), scipy.special.ndtr(b) - scipy.special.ndtr(a)
    return lambda x: (
        (scipy.special.ndtr(((sign * np.asarray(x) - 1) + n) / sigma) - lo) / z * sign + (sign < 0)
    )


@pytest.mark.parametrize("name,adjust", TRUNCATED[:2])
@pytest.mark.parametrize(
    "g,log_std,dtype",
    [
        (9.5, -10.0, np.float64),
        (15.0, -10.0, np.float64),
        (-12.0, -10.0, np.float64),
        (9.5, -5.0, np.float32),
        (-12.0, -5.0, np.float32),
    ],
)
def test_rollout_sampler_passes_ks_at_saturation(name, adjust, g, log_std, dtype):
    """200,000 draws of the trainer's per-step sampler against the exact distribution. (float32
    samples lie on float32's grid, ~6e-8 apart near 1: tested where that is below 1e-3 scales.)"""
    head = truncated_head(name, adjust, log_std, torch.float32)
    draw = head.numpy_sampler()
    x = draw(np.full((200_000, 1), g, dtype), np.random.default_rng(1))[:, 0]
    assert x.dtype == dtype and ((x >= -1) & (x <= 1)).all()
    cdf = exact_truncated_cdf(g, head.log_std.item(), adjust)
    assert st.kstest(x.astype(np.float64), cdf).pvalue > 1e-3


@pytest.mark.parametrize("name", list(HEADS))
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_torch_and_numpy_draw_the_same_samples_from_the_same_noise(name, dtype):
    """sample() (torch) and numpy_sampler() (the rollout) are one computation: handed the same noise
    they give the same samples, at saturated outputs as well."""
    head = make_head(name, 3).to(torch.float32 if dtype == np.float32 else torch.float64)
    if head.has_log_std:
        with torch.no_grad():
            head.log_std.copy_(torch.tensor([-10.0, -1.0, 2.0]))
    base = np.array([[0.0, 9.5, -12.0], [20.0, -0.3, 3.0], [-20.0, 1e-6, 15.0]], dtype)
    out = np.concatenate([base, base[:, ::-1]], -1) if head.n_outputs == 6 else base
    rng = np.random.default_rng(2)
    noise = rng.standard_normal((3, 3), dtype) if head.noise == "normal" else rng.random((3, 3))
    from_numpy = head.numpy_sampler()(out, noise=noise)
    from_torch = head.sample(torch.from_numpy(out), noise=torch.from_numpy(noise)).numpy()
    assert from_numpy.dtype == from_torch.dtype == dtype
    tol = {"rtol": 1e-6, "atol": 1e-7} if dtype == np.float32 else {"rtol": 1e-10, "atol": 1e-12}
    assert np.allclose(from_numpy, from_torch, **tol), (from_numpy, from_torch)
    # ... and a different noise gives different samples (the noise is really used)
    other = head.numpy_sampler()(out, noise=noise[::-1].copy())
    assert not np.allclose(other, from_numpy)


@pytest.mark.parametrize("mu", [0.0, 0.7, -3.0, 8.0])
def test_logit_entropy_and_std_match_quadrature(mu):
    """logit's entropy and action std to 1e-6 for log_std in [-5, 2] (32-point Gauss-Hermite alone was
    off by 0.079 and 0.041 at log_std 2)."""
    head = make_head("logit", 6).double()
    log_stds = [-5.0, -2.0, -0.7, math.log(0.5), 1.0, 2.0]  # both sides of the rules' switch at 0.5
    with torch.no_grad():
        head.log_std.copy_(torch.tensor(log_stds))
    out = torch.full((1, 6), mu, dtype=torch.float64)
    entropy = head.entropy(out)
    std = head.action_std(out)[0].detach()
    refs = [M.logit_moments(mu, ls) for ls in log_stds]
    assert abs(entropy.item() - sum(r[0] for r in refs)) < 1e-6
    assert np.allclose(std.numpy(), [r[1] for r in refs], rtol=0, atol=1e-6)


def test_logit_entropy_gradient_matches_central_differences():
    head = make_head("logit", 4).double()
    with torch.no_grad():
        head.log_std.copy_(torch.tensor([-2.0, -0.6, 0.5, 2.0]))
    out = torch.tensor([[0.3, -4.0, 1.5, 0.0]], dtype=torch.float64, requires_grad=True)
    g_out, g_ls = torch.autograd.grad(head.entropy(out).sum(), [out, head.log_std])
    h = 1e-6
    for i in range(4):
        for p, g in ((out, g_out[0]), (head.log_std, g_ls)):
            flat = p.data.view(-1)
            keep = flat[i].item()
            with torch.no_grad():
                flat[i] = keep + h
                up = head.entropy(out).item()
                flat[i] = keep - h
                dn = head.entropy(out).item()
                flat[i] = keep
            assert abs(g[i].item() - (up - dn) / (2 * h)) < 1e-6


def test_logit_log_jacobian_exact_in_float64():
    """log(1 - tanh(x)^2) to the last digits, also where softplus's threshold used to drop a term."""
    x = torch.tensor([-30.0, -15.0, -10.5, 0.0, 10.5, 30.0], dtype=torch.float64)
    got = LogitHead._log_jac(x)
    for xi, v in zip(x.tolist(), got.tolist()):
        ref = float(-2 * mp.log(mp.cosh(xi)))
        assert abs(v - ref) <= 1e-14 * max(1.0, abs(ref)), xi


def test_gbounds_std_from_the_smaller_tail():
    head = make_head("gbounds", 1)
    with torch.no_grad():
        head.log_std.fill_(-1.0)
    out = torch.tensor([[2.0], [-2.0], [0.3]])
    got = head.action_std(out)[:, 0]
    for o, v in zip([2.0, -2.0, 0.3], got.tolist()):
        p = mp.ncdf(o / mp.exp(mp.mpf(head.log_std.item())))
        assert rel(v, 2 * mp.sqrt(p * (1 - p))) < 1e-5, o


@pytest.mark.parametrize("dtype", DTYPES)
def test_beta_likelihood_consistent_at_saturated_outputs(dtype):
    """Stored samples z = logit(y) whose y rounds to 1 (float32 beyond z ~ 17, float64 ~ 37) keep an
    exact likelihood; alpha ~ 51 costs float32 nothing (lgamma runs in float64)."""
    head = make_head("beta", 1).to(dtype)
    out = torch.tensor([[50.0, -50.0]], dtype=dtype)
    a, b = (float(v) for v in head.params(out.double(), None))
    with mp.workdps(40):
        lbeta = mp.log(mp.beta(a, b))
        for z in [0.0, 5.0, 17.0, 25.0, 40.0, -3.0]:
            y = mp.mpf(1) / (1 + mp.exp(-z))
            ref = (a - 1) * mp.log(y) + (b - 1) * mp.log(1 - y) - lbeta
            got = head.log_prob(out, torch.tensor([[z]], dtype=dtype)).item()
            assert abs(got - float(ref)) <= 1e-6 * max(1.0, abs(float(ref))), (z, got, float(ref))
    draws = head.numpy_sampler()(np.repeat(out.numpy(), 100_000, 0), np.random.default_rng(3))
    assert np.isfinite(head.log_prob(out.expand(100_000, -1), torch.from_numpy(draws)).numpy()).all()
    assert len(np.unique(draws)) > 99_000  # no draws collapsed onto a clamp point
