"""The seven policy heads: log-probs against scipy, bounds, gradients, initial scale, errors."""

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.special
import scipy.stats as st
import torch
from hypothesis import given, settings
from hypothesis import strategies as hs

from array_ops import ops
from policies import HEADS, BetaHead, GaussianHead, Head, _log_ndtr, _TanhTruncated, make_head
from scale_adjust import discount

ACT = 3
OUT = torch.tensor([[0.0, 0.5, -2.0], [3.0, -0.3, 1.2]], dtype=torch.float64)


def head64(name, **kw):
    return make_head(name, ACT, **kw).double()


def outputs(head, base=OUT):
    """Actor outputs of the right width (beta takes two numbers per dimension)."""
    return torch.cat([base, base.flip(-1)], -1) if head.n_outputs == 2 * ACT else base


@pytest.mark.parametrize("name", list(HEADS))
def test_log_prob_matches_scipy(name):
    torch.manual_seed(0)
    head = head64(name)
    with torch.no_grad():
        head.log_std.copy_(torch.tensor([-1.0, -0.3, 0.2])) if hasattr(head, "log_std") else None
    out = outputs(head)
    sample = head.sample(out.expand(500, -1, -1).reshape(-1, out.shape[-1]))
    out_b = out.expand(500, -1, -1).reshape(-1, out.shape[-1])
    lp = head.log_prob(out_b, sample).detach().numpy()
    x, mu = sample.numpy(), out_b.numpy()
    sigma = head.log_std.exp().detach().numpy() if hasattr(head, "log_std") else None
    if name in ("gaussian", "gbounds"):
        ref = st.norm.logpdf(x, mu, sigma)
    elif name == "capg":
        ref = np.where(
            x <= -1,
            st.norm.logcdf((-1 - mu) / sigma),
            np.where(x >= 1, st.norm.logsf((1 - mu) / sigma), st.norm.logpdf(x, mu, sigma)),
        )
    elif name == "beta":  # the Beta density of y at y = expit(z), z the stored sample
        conc = torch.nn.functional.softplus(out_b + head.offset).numpy() + 1
        ref = st.beta.logpdf(scipy.special.expit(x), conc[:, :ACT], conc[:, ACT:])
    elif name == "logit":
        ref = st.norm.logpdf(x, mu, sigma) - np.log1p(-(np.tanh(x) ** 2))
    elif name in ("tgaussian", "sa-tgaussian"):
        loc = np.tanh(mu)
        sc = sigma * (discount(torch.tensor(loc)).numpy() if name == "sa-tgaussian" else 1.0)
        ref = st.truncnorm.logpdf(x, (-1 - loc) / sc, (1 - loc) / sc, loc=loc, scale=sc)
    else:
        pytest.skip(f"no scipy reference for the head {name!r}")
    assert np.allclose(lp, ref.sum(-1), rtol=1e-9, atol=1e-9)


def test_capg_probability_mass_at_bounds():
    """P(a = u) = 1 - Phi((u - mu)/sigma): exp(log_prob) of a clipped action is that mass."""
    torch.manual_seed(1)
    head = make_head("capg", 1).double()
    out = torch.full((200000, 1), 0.8, dtype=torch.float64)
    sample = head.sample(out)
    at_u = head.env_action(sample) == 1.0
    mass = math.exp(head.log_prob(out[:1], torch.ones(1, 1, dtype=torch.float64)).item())
    sigma = head.log_std.exp().item()  # float32 log(0.5), not exactly 0.5
    exact = st.norm.sf((1 - 0.8) / sigma)
    assert mass == pytest.approx(exact, rel=1e-12)
    se = math.sqrt(exact * (1 - exact) / out.shape[0])
    assert abs(at_u.double().mean().item() - exact) < 4 * se


@pytest.mark.parametrize("name", list(HEADS))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_env_actions_in_bounds_and_gradients_finite(name, dtype):
    torch.manual_seed(2)
    head = make_head(name, ACT).to(dtype)
    base = torch.tensor([[0.0, 50.0, -50.0], [1e3, -1e3, 9.5], [-9.5, 1e-6, 20.0]], dtype=dtype)
    for log_std in (-10.0, -2.0, 0.0, 2.0):
        if hasattr(head, "log_std"):
            with torch.no_grad():
                head.log_std.fill_(log_std)
        out = outputs(head, base).clone().requires_grad_(True)
        sample = head.sample(out)
        act = head.env_action(sample)
        assert ((act >= -1) & (act <= 1)).all() and torch.isfinite(act).all()
        det = head.deterministic(out)
        assert ((det >= -1) & (det <= 1)).all()
        head.zero_grad()
        total = head.log_prob(out, sample).sum() + head.entropy(out).sum()
        assert torch.isfinite(total), (name, log_std)
        total.backward()
        grads = [out.grad] + [p.grad for p in head.parameters()]
        assert all(torch.isfinite(g).all() for g in grads), (name, log_std)
        for q in (head.scale(out), head.action_std(out)):
            assert q.shape == (3, ACT) and torch.isfinite(q).all() and (q >= 0).all()


@pytest.mark.parametrize("name", list(HEADS))
def test_initial_scale_is_sigma_init(name):
    head = make_head(name, ACT, sigma_init=0.5)
    out = torch.zeros(1, head.n_outputs)
    assert torch.allclose(head.scale(out), torch.full((1, ACT), 0.5), atol=1e-6)


@pytest.mark.parametrize("name", list(HEADS))
def test_action_std_matches_monte_carlo(name):
    torch.manual_seed(3)
    head = head64(name)
    out = outputs(head)
    n = 100000
    out_b = out.expand(n, -1, -1)
    act = head.env_action(head.sample(out_b))
    mc = act.std(0)
    assert torch.allclose(head.action_std(out), mc, atol=5e-3, rtol=1e-2), (head.action_std(out), mc)


class ClippedLaplaceHead(GaussianHead):
    """A throwaway head for these tests: Laplace(mu, b = exp(log_std)) noise, clipped at the env as the
    Gaussian's, drawn by the inverse CDF of uniforms. It subclasses GaussianHead and defines no action_std."""

    noise = "uniform"
    sample_in_float64 = True

    def transform(self, params, u):
        mu, b = params
        xp = ops(u)
        centred = u - 0.5
        return mu - b * xp.sign(centred) * xp.log1p(-2 * xp.abs(centred))


def clipped_laplace_std(mu: float, b: float) -> float:
    """Std of clip(X, -1, 1), X ~ Laplace(mu, b): point masses at -1 and 1, the density between."""
    lo, hi = st.laplace.cdf(-1, mu, b), st.laplace.sf(1, mu, b)
    m1 = -lo + hi + scipy.integrate.quad(lambda x: x * st.laplace.pdf(x, mu, b), -1, 1, points=[mu])[0]
    m2 = lo + hi + scipy.integrate.quad(lambda x: x * x * st.laplace.pdf(x, mu, b), -1, 1, points=[mu])[0]
    return math.sqrt(m2 - m1 * m1)


def test_a_head_with_a_distribution_of_its_own_gets_the_generic_action_std():
    """A GaussianHead subclass that draws otherwise (Laplace) does not inherit the clipped normal's std (the
    0.458 a Laplace head once logged at sigma 0.5): Head.action_std computes it from the head's own draw."""
    assert not ClippedLaplaceHead.draws_as(GaussianHead)
    assert all(HEADS[n].draws_as(GaussianHead) for n in ("gaussian", "capg"))
    head = ClippedLaplaceHead(4).double()
    with torch.no_grad():
        head.log_std.copy_(torch.tensor([-2.0, -0.7, 0.0, 0.5]))
    out = torch.tensor(
        [[0.0, 0.0, 0.0, 0.0], [0.9, -0.5, 1.5, -3.0], [-1.2, 0.3, 0.99, 0.0]], dtype=torch.float64
    )
    b = head.log_std.exp().detach().numpy()
    exact = np.array([[clipped_laplace_std(m, b[j]) for j, m in enumerate(row)] for row in out.tolist()])
    std = head.action_std(out).numpy()
    np.testing.assert_allclose(std, exact, atol=5e-3)
    clipped_normal = GaussianHead.action_std(HEADS["gaussian"](4).double(), out[:1]).detach().numpy()
    assert np.abs(clipped_normal - exact[:1]).max() > 0.05  # the formula it would have inherited is off


@pytest.mark.parametrize("name", list(HEADS))
def test_generic_action_std_is_each_heads_closed_form(name):
    """Head.action_std, from the draw alone, against each head's own closed form (quadrature for logit)."""
    head = head64(name)
    out = outputs(head)
    if head.has_log_std:
        with torch.no_grad():
            head.log_std.copy_(torch.tensor([-1.5, -0.5, 0.3]))
    generic = Head.action_std(head, out)
    assert generic.shape == head.action_std(out).shape == (len(out), ACT)
    assert torch.allclose(generic, head.action_std(out).detach(), atol=1e-2, rtol=0)


@pytest.mark.parametrize("name", ["logit", "tgaussian", "sa-tgaussian", "gaussian", "beta"])
def test_entropy_matches_monte_carlo(name):
    """Entropy of the stored sample's distribution, against -E[log_prob]."""
    torch.manual_seed(4)
    head = head64(name)
    out = outputs(head)
    n = 100000
    out_b = out.expand(n, -1, -1).reshape(-1, out.shape[-1])
    lp = head.log_prob(out_b, head.sample(out_b)).reshape(n, -1)
    se = lp.std(0) / math.sqrt(n)
    assert torch.all((-lp.mean(0) - head.entropy(out)).abs() < 4 * se + 1e-6)


# The deterministic action (evaluation's) of the heads with a known one: the clipped mode, the
# median tanh(mu), the bound on the mode's side, and Beta's mean (0 at zero output).
DETERMINISTIC = {
    "gaussian": lambda out: out.clamp(-1, 1), "capg": lambda out: out.clamp(-1, 1), "logit": torch.tanh,
    "tgaussian": torch.tanh, "sa-tgaussian": torch.tanh, "gbounds": lambda out: torch.where(out >= 0, 1.0, -1.0),
}  # fmt: skip


@pytest.mark.parametrize("name", list(HEADS))
def test_deterministic_actions(name):
    head = head64(name)
    base = torch.tensor([[0.3, -2.0, 5.0], [0.0, 30.0, -0.7]], dtype=torch.float64)
    out = outputs(head, base)
    det = head.deterministic(out)
    assert det.shape == (2, ACT) and ((det >= -1) & (det <= 1)).all()
    assert torch.equal(det, head.deterministic(out))  # no noise in it
    if name in DETERMINISTIC:
        assert torch.allclose(det, DETERMINISTIC[name](base).to(det.dtype))
    if name == "beta":
        zero = torch.zeros(1, 2 * ACT, dtype=torch.float64)
        assert torch.allclose(head.deterministic(zero), torch.zeros(1, ACT, dtype=torch.float64))


def test_gbounds_actions_are_all_at_the_bounds():
    torch.manual_seed(5)
    head = make_head("gbounds", ACT)
    act = head.env_action(head.sample(torch.randn(1000, ACT)))
    assert (act.abs() == 1).all()


def test_logit_log_prob_never_inverts_a_saturated_action():
    """The stored pre-tanh sample keeps log_prob finite where tanh(x) rounds to +-1."""
    head = make_head("logit", 1)
    out = torch.tensor([[30.0]])
    x = torch.tensor([[30.0]])
    assert torch.tanh(x).item() == 1.0
    assert torch.isfinite(head.log_prob(out, x))


def test_log_ndtr_gradient_correct_in_float32_tail():
    x = torch.tensor([-1e5, -1e3, -40.0, -5.0, 0.0, 5.0], requires_grad=True)
    _log_ndtr(x).sum().backward()
    ref = np.exp(st.norm.logpdf(x.detach().double().numpy()) - st.norm.logcdf(x.detach().double().numpy()))
    assert np.allclose(x.grad.numpy(), ref, rtol=1e-5)
    # ... which torch's own log_ndtr gets wrong at -1e5 in float32 (the reason for _log_ndtr)
    y = torch.tensor([-1e5], requires_grad=True)
    torch.special.log_ndtr(y).backward()
    assert abs(y.grad.item() - 1e5) / 1e5 > 0.5


def test_bad_arguments_give_clear_errors():
    with pytest.raises(ValueError, match="gaussian, capg, beta, logit, tgaussian, sa-tgaussian, gbounds"):
        make_head("normal", 2)
    with pytest.raises(ValueError, match="1/sqrt"):
        make_head("beta", 2, sigma_init=1.0)
    BetaHead(2, sigma_init=0.57)  # just below the limit works
    with pytest.raises(ValueError, match="d_min must be > 0"):
        make_head("sa-tgaussian", 2, d_min=0.0)
    with pytest.raises(ValueError, match="k must be > 0"):
        make_head("sa-tgaussian", 2, k=-1.0)
    with pytest.raises(ValueError, match="sigma_init"):
        make_head("gaussian", 2, sigma_init=0.0)


@settings(max_examples=60, deadline=None)
@given(
    name=hs.sampled_from(list(HEADS)),
    vals=hs.lists(hs.floats(-30, 30), min_size=ACT, max_size=ACT),
    log_std=hs.floats(-8, 2),
)
def test_property_random_outputs(name, vals, log_std):
    head = make_head(name, ACT)
    if hasattr(head, "log_std"):
        with torch.no_grad():
            head.log_std.fill_(log_std)
    out = outputs(head, torch.tensor([vals])).requires_grad_(True)
    s = head.sample(out)
    a = head.env_action(s)
    assert ((a >= -1) & (a <= 1)).all()
    lp = head.log_prob(out, s)
    assert torch.isfinite(lp).all()
    lp.sum().backward()
    assert torch.isfinite(out.grad).all()


def _head_params(head, out):
    """The tensors log_prob is differentiated in: the actor output and the log-scale, if any."""
    return [out] + ([head.log_std] if hasattr(head, "log_std") else [])


@pytest.mark.parametrize("name", list(HEADS))
@pytest.mark.parametrize("log_std,k", [(-4.0, 3.0), (-0.7, 2.0), (1.0, 1.5)])
def test_log_prob_gradients_match_central_differences(name, log_std, k):
    """d log_prob / d (actor output, log-scale) in float64, against central differences. The base
    outputs put mu at 0, inside, and within 1e-4 of a bound (tanh(5) = 1 - 9e-5), where eq. 8's
    slope is steep; k (sa-tgaussian's) covers the paper's 2, which has its own branch, and others
    (k < 1 is left out: d then has a cusp at the centre, where no derivative exists)."""
    torch.manual_seed(6)
    head = head64(name, k=k, d_min=0.05)
    if hasattr(head, "log_std"):
        with torch.no_grad():
            head.log_std.copy_(torch.tensor([log_std, log_std + 0.3, log_std - 0.2]))
    out = outputs(head, torch.tensor([[0.0, 0.5, -2.0], [5.0, -0.3, 1.2]], dtype=torch.float64))
    out.requires_grad_(True)
    sample = head.sample(out.detach())
    params = _head_params(head, out)
    grads = torch.autograd.grad(head.log_prob(out, sample).sum(), params)
    h = 1e-6
    for p, g in zip(params, grads):
        flat, num = p.data.view(-1), torch.empty(p.numel(), dtype=torch.float64)
        for i in range(p.numel()):
            keep = flat[i].item()
            with torch.no_grad():
                flat[i] = keep + h
                up = head.log_prob(out, sample).sum()
                flat[i] = keep - h
                dn = head.log_prob(out, sample).sum()
                flat[i] = keep
            num[i] = (up - dn) / (2 * h)
        assert torch.allclose(g.reshape(-1), num, rtol=1e-6, atol=1e-6), (name, g, num)


@pytest.mark.parametrize("name", ["tgaussian", "sa-tgaussian"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("numpy_on_cpu", [True, False])
def test_fused_truncated_log_prob_equals_its_composition(name, dtype, numpy_on_cpu, monkeypatch):
    """The truncated heads' one-node log-prob against the same chain built from the public pieces
    (tanh, exp, scale_adjust.discount, TruncatedNormal), values and gradients, mu within 5e-3 of a
    bound included; both in numpy (the CPU path) and in torch (the path on other devices). The
    chain runs in float64 on the same inputs: in float32 its x - tanh(g) loses digits the fused node
    keeps (tests/test_saturation.py checks saturated outputs against mpmath)."""
    monkeypatch.setattr(_TanhTruncated, "numpy_on_cpu", numpy_on_cpu)
    torch.manual_seed(7)
    head = make_head(name, 4, k=2.0, d_min=0.01).to(dtype)
    with torch.no_grad():
        head.log_std.copy_(torch.tensor([-6.0, -1.0, 0.0, 2.0]))
    out = torch.tensor([[0.0, 0.7, -3.0, 2.5], [3.0, -3.0, 1e-3, -0.2]], dtype=dtype, requires_grad=True)
    sample = head.sample(out.detach())
    fused = head.log_prob(out, sample)
    g_fused = torch.autograd.grad(fused.sum(), [out, head.log_std])
    out64 = out.detach().double().requires_grad_(True)
    log_std64 = head.log_std.detach().double().requires_grad_(True)
    mu = torch.tanh(out64)
    sigma = log_std64.exp() * (discount(mu, k=2.0, d_min=0.01) if name == "sa-tgaussian" else 1.0)
    from policies import TruncatedNormal

    ref = TruncatedNormal(mu, sigma, -1.0, 1.0).log_prob(sample.double()).sum(-1)
    g_ref = torch.autograd.grad(ref.sum(), [out64, log_std64])
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 1e-10, "atol": 1e-10}
    assert fused.dtype == dtype and torch.allclose(fused.double(), ref, **tol)
    for a, b in zip(g_fused, g_ref):
        assert a.dtype == dtype and torch.isfinite(a).all() and torch.allclose(a.double(), b, **tol), (a, b)


def _ks_reference(name, head, out):
    """scipy's distribution of the stored sample, per dimension, for outputs `out` (1 x n_outputs)."""
    o = out[0].double().numpy()
    if name == "beta":  # z = logit(y): F_z(z) = F_y(expit(z))
        conc = torch.nn.functional.softplus(out[0].double() + head.offset).numpy() + 1

        class LogitBeta:
            def __init__(self, a, b):
                self.cdf = lambda z: st.beta.cdf(scipy.special.expit(z), a, b)

        return [LogitBeta(conc[i], conc[ACT + i]) for i in range(ACT)]
    sigma = head.log_std.detach().double().exp().numpy()
    if name in ("tgaussian", "sa-tgaussian"):
        mu = np.tanh(o)
        if name == "sa-tgaussian":
            sigma = sigma * discount(torch.tensor(mu)).numpy()
        return [
            st.truncnorm((-1 - mu[i]) / sigma[i], (1 - mu[i]) / sigma[i], mu[i], sigma[i]) for i in range(ACT)
        ]
    if name in ("gaussian", "capg", "logit", "gbounds"):  # the stored sample is the unclipped Gaussian's
        return [st.norm(o[i], sigma[i]) for i in range(ACT)]
    pytest.skip(f"no scipy reference for the head {name!r}")


@pytest.mark.parametrize("name", list(HEADS))
def test_numpy_sampler_draws_the_heads_distribution(name):
    """The trainer's per-step sampler (numpy, batch of one) draws what sample() draws: KS against
    scipy per dimension, in float32 as the trainer calls it, with mu near a bound included."""
    head = make_head(name, ACT)
    with torch.no_grad():
        if hasattr(head, "log_std"):
            head.log_std.copy_(torch.tensor([-2.0, -0.7, 0.3]))
    out = outputs(head, torch.tensor([[0.0, 2.5, -0.6]]))
    draw = head.numpy_sampler()
    rng = np.random.default_rng(8)
    one = out.numpy().astype(np.float32)
    x = np.concatenate([draw(one, rng) for _ in range(2000)] + [draw(np.repeat(one, 48000, 0), rng)])
    assert x.dtype == np.float32 and x.shape == (50000, ACT)
    for i, ref in enumerate(_ks_reference(name, head, out)):
        assert st.kstest(x[:, i], ref.cdf).pvalue > 1e-3, (name, i)


@pytest.mark.parametrize("name", list(HEADS))
def test_numpy_sampler_stays_inside_and_finite_at_hard_parameters(name):
    head = make_head(name, ACT)
    rng = np.random.default_rng(9)
    base = torch.tensor([[0.0, 50.0, -50.0], [1e3, -1e3, 9.5], [-9.5, 1e-6, 20.0]])
    for log_std in (-10.0, -2.0, 0.0, 2.0):
        if hasattr(head, "log_std"):
            with torch.no_grad():
                head.log_std.fill_(log_std)
        out = outputs(head, base).numpy()
        x = head.numpy_sampler()(out, rng)
        act = head.env_action(torch.from_numpy(x))
        assert np.isfinite(x).all() and ((act >= -1) & (act <= 1)).all(), (name, log_std)
        if name in ("tgaussian", "sa-tgaussian"):
            assert ((x >= -1) & (x <= 1)).all()


@pytest.mark.parametrize("name", ["tgaussian", "sa-tgaussian"])
@pytest.mark.parametrize("numpy_on_cpu", [True, False])
def test_second_derivatives_refuse_rather_than_mislead(name, numpy_on_cpu, monkeypatch):
    """The closed-form backward has no graph of its own: a second derivative must fail loudly,
    not come out silently wrong."""
    monkeypatch.setattr(_TanhTruncated, "numpy_on_cpu", numpy_on_cpu)
    head = make_head(name, ACT)
    out = torch.zeros(2, ACT, requires_grad=True)
    (g,) = torch.autograd.grad(head.log_prob(out, head.sample(out.detach())).sum(), out, create_graph=True)
    with pytest.raises(RuntimeError, match="does not require grad|once_differentiable"):
        torch.autograd.grad(g.sum(), out)
