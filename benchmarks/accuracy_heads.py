"""Accuracy of the policy heads at saturated actor outputs, against mpmath (issue 11's figures).

Prints one line per figure: the quantity, the worst error found, and the parameters. Only the
heads' public interface is used, so the same script measures another checkout:

    python benchmarks/accuracy_heads.py                 # this tree
    python benchmarks/accuracy_heads.py --repo OTHER    # e.g. a worktree of an earlier commit
"""

import argparse
import math
import os
import sys
from functools import partial

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
parser.add_argument(
    "--repo", default=os.path.join(HERE, ".."), help="the checkout whose policies.py to measure"
)
args = parser.parse_args()
sys.path[:0] = [os.path.abspath(args.repo), os.path.join(HERE, "..", "tests")]

import mp_heads as M
import mp_reference as R
import mpmath as mp
import scipy.special
import scipy.stats as st
import torch

from policies import TruncatedNormal, make_head

SA = (2.0, 0.01)


def head(name, log_std, dtype=torch.float32, act_dim=1):
    h = make_head(name, act_dim).to(dtype)
    if hasattr(h, "log_std"):
        with torch.no_grad():
            h.log_std.fill_(log_std)
    return h


def rel(a, b):
    return abs(float(a) - float(b)) / abs(float(b))


def line(what, value, where):
    print(f"{what:<62} {value:>10.2e}   {where}")


print(f"policies.py from {os.path.abspath(args.repo)}, torch {torch.__version__}\n")
h = head("sa-tgaussian", -5.0)
out = torch.tensor([[9.5]])
exact = M.tanh_truncated(9.5, h.log_std.item(), SA)[1]
line(
    "sa-tgaussian scale() vs exact sigma' (rel)",
    rel(h.scale(out).item(), exact),
    "g 9.5, log_std -5, float32",
)

# the rollout's sampler against the exact distribution
for log_std, dtype in ((-10.0, np.float64), (-5.0, np.float32)):
    h = head("sa-tgaussian", log_std)
    x = h.numpy_sampler()(np.full((200_000, 1), 9.5, dtype), np.random.default_rng(0))[:, 0].astype(
        np.float64
    )
    mu, sigma = M.tanh_truncated(9.5, h.log_std.item(), SA)
    n, sigma = float(1 - mu), float(sigma)
    lo = scipy.special.ndtr(-(2 - n) / sigma)
    z = scipy.special.ndtr(n / sigma) - lo
    cdf = partial(
        lambda v, n, sigma, lo, z: (scipy.special.ndtr(((v - 1) + n) / sigma) - lo) / z,
        n=n,
        sigma=sigma,
        lo=lo,
        z=z,
    )
    p = st.kstest(x, cdf).pvalue
    print(
        f"{'sa-tgaussian numpy sampler, KS p-value at 200k draws':<62} {p:>10.2e}   "
        f"g 9.5, log_std {log_std}, {np.dtype(dtype).name} output"
    )

# gradients of log_prob and entropy w.r.t. the actor output and log_std
for name, adjust in (("sa-tgaussian", SA), ("tgaussian", None)):
    worst, where = 0.0, ""
    for g in (9.5, 12.0, 15.0, 20.0):
        for log_std in (-10.0, -5.0, -1.0):
            for dtype in (torch.float32, torch.float64):
                hh = head(name, log_std, dtype)
                o = torch.tensor([[g]], dtype=dtype, requires_grad=True)
                torch.manual_seed(1)
                s = hh.sample(o.detach())
                for what, fn, ref_fn, rest in (
                    ("log_prob", partial(hh.log_prob, o, s), M.log_prob, (s.item(),)),
                    ("entropy", partial(hh.entropy, o), M.entropy, ()),
                ):
                    got = torch.autograd.grad(fn().sum(), [o, hh.log_std])
                    want = M.grad(ref_fn, g, hh.log_std.item(), *rest, adjust)
                    for gv, wv, wrt in zip(got, want, ("out", "log_std")):
                        if abs(wv) > 1e-3 and rel(gv.item(), wv) > worst:
                            worst, where = (
                                rel(gv.item(), wv),
                                f"{what} d/d{wrt}, g {g}, log_std {log_std}, {dtype}",
                            )
    line(f"{name} gradients vs mpmath where |exact| > 1e-3 (rel)", worst, where)

for name, adjust in (("sa-tgaussian", SA), ("tgaussian", None)):
    worst, where = 0.0, ""
    for g in (9.5, 12.0, 20.0):
        for log_std in (-10.0, -5.0, 0.0):
            for dtype in (torch.float32, torch.float64):
                hh = head(name, log_std, dtype)
                o = torch.tensor([[g]], dtype=dtype)
                torch.manual_seed(2)
                s = hh.sample(o)
                ref = M.log_prob(g, hh.log_std.item(), s.item(), adjust)
                e = abs(hh.log_prob(o, s).item() - float(ref)) / max(1.0, abs(float(ref)))
                if e > worst:
                    worst, where = e, f"g {g}, log_std {log_std}, {dtype}"
    line(f"{name} log_prob at stored samples (mixed abs/rel)", worst, where)

# logit: entropy and action std against quadrature
hh = head("logit", 0.0, torch.float64, act_dim=1)
for log_std in (1.0, 2.0):
    with torch.no_grad():
        hh.log_std.fill_(log_std)
    o = torch.zeros(1, 1, dtype=torch.float64)
    ent, sd = M.logit_moments(0.0, log_std)
    line("logit entropy vs quadrature (abs)", abs(hh.entropy(o).item() - ent), f"mu 0, log_std {log_std}")
    line(
        "logit action std vs quadrature (abs)", abs(hh.action_std(o).item() - sd), f"mu 0, log_std {log_std}"
    )
o, xv = torch.zeros(1, 1, dtype=torch.float64), -10.5
with torch.no_grad():
    hh.log_std.fill_(0.0)
ref = -xv * xv / 2 - math.log(math.sqrt(2 * math.pi)) + 2 * mp.log(mp.cosh(xv))
line(
    "logit log_prob, float64 (abs)",
    abs(hh.log_prob(o, torch.tensor([[xv]], dtype=torch.float64)).item() - float(ref)),
    "x -10.5 (softplus threshold)",
)

hh = head("gbounds", -1.0)
pp = mp.ncdf(2 / mp.exp(mp.mpf(hh.log_std.item())))
line(
    "gbounds action std, float32 (rel)",
    rel(hh.action_std(torch.tensor([[2.0]])).item(), 2 * mp.sqrt(pp * (1 - pp))),
    "g 2, log_std -1",
)

hb = make_head("beta", 1)
ob = torch.tensor([[50.0, -50.0]])
a, b = (float(v) for v in torch.nn.functional.softplus(ob.double() + hb.offset)[0] + 1)
y = 0.98
stored = torch.tensor(
    [[math.log(y / (1 - y)) if hasattr(hb, "transform") else y]]
)  # z = logit(y) or y itself
ref = (a - 1) * mp.log(y) + (b - 1) * mp.log(1 - y) - mp.log(mp.beta(a, b))
line(
    "beta log_prob, float32 (rel)",
    rel(hb.log_prob(ob, stored).item(), ref),
    f"alpha {a:.1f}, beta {b:.3f}, y 0.98",
)

worst = 0.0
for (lo, hi), mu_, sg in ((4.0, 4.5), -1.0, 1e3), ((4.0, 4.5), 0.0, 1e3), ((-1.0, 1.0), 0.0, 1e3):
    for q in (0.0, 0.5, 0.9):
        xq = lo + (hi - lo) * q
        loc = torch.tensor(mu_, dtype=torch.float64, requires_grad=True)
        scale = torch.tensor(sg, dtype=torch.float64, requires_grad=True)
        TruncatedNormal(loc, scale, lo, hi).log_prob(torch.tensor(xq, dtype=torch.float64)).backward()
        m, s_, l_, h_ = R.mpf(mu_, sg, lo, hi)
        gm, gs = (float(v) for v in R.grad(R.log_prob, m, s_, l_, h_, mp.mpf(xq)))
        size = max(abs(gm), abs(gs))
        worst = max(worst, abs(loc.grad.item() - gm) / size, abs(scale.grad.item() - gs) / size)
line("TruncatedNormal float64 log_prob gradient, nearly uniform", worst, "scale 1e3 on [4, 4.5] and [-1, 1]")

import policies

xg = torch.tensor([0.0], requires_grad=True)
policies._log_ndtr(xg).backward()
line("capg _log_ndtr gradient at 0 (abs; exact 0.798)", abs(xg.grad.item() - math.sqrt(2 / math.pi)), "x = 0")
