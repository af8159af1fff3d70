"""Accuracy of truncated_normal.TruncatedNormal on the hard grid, against 80-digit mpmath.

Prints the worst error of log_prob, cdf, entropy and variance per dtype beside the tolerance
the tests enforce, and two baselines on the same grid: eq. 2 transcribed literally, and the
same with Phi clamped at 1e-6 (torchrl's TruncatedNormal does this).

    python benchmarks/accuracy_truncnorm.py
"""

import itertools
import os
import sys

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.join(HERE, ".."), os.path.join(HERE, "..", "tests")]
import mp_reference as R

from policies import TruncatedNormal

LOCS = [-10.0, -3.0, -1.0, -0.2, 0.0, 0.3, 1.0, 3.0, 10.0]
SCALES = [1e-4, 1e-3, 1e-2, 0.1, 0.5, 1.0, 10.0, 1e3]
BOUNDS = [(-1.0, 1.0), (4.0, 4.5)]
QS = [0.05, 0.3, 0.5, 0.7, 0.95]


def baseline_log_prob(loc, scale, x, lo, hi, clamp):
    n = torch.distributions.Normal(torch.zeros((), dtype=loc.dtype), torch.ones((), dtype=loc.dtype))
    cdf = (lambda v: n.cdf(v).clamp(1e-6, 1 - 1e-6)) if clamp else n.cdf
    z = cdf((hi - loc) / scale) - cdf((lo - loc) / scale)
    return n.log_prob((x - loc) / scale) - torch.log(scale) - torch.log(z)


def main():
    print(
        f"{len(BOUNDS) * len(LOCS) * len(SCALES)} parameter sets x {len(QS)} points "
        "(bounds [-1, 1] and [4, 4.5], loc -10..10, scale 1e-4..1e3)"
    )
    for dtype, tol in ((torch.float32, (1e-5, 1e-6, 1e-5, 1e-4)), (torch.float64, (1e-10,) * 4)):
        worst = {"log_prob": 0.0, "cdf": 0.0, "entropy": 0.0, "variance": 0.0}
        bad = {"textbook": [0, 0.0], "clamped Phi (torchrl)": [0, 0.0]}
        for (lo, hi), mu, sg in itertools.product(BOUNDS, LOCS, SCALES):
            loc, scale = torch.tensor(mu, dtype=dtype), torch.tensor(sg, dtype=dtype)
            d = TruncatedNormal(loc, scale, lo, hi)
            m, s, l, h = R.mpf(float(loc), float(scale), lo, hi)
            x = torch.tensor([lo + (hi - lo) * q for q in QS], dtype=dtype)
            ref = np.array([float(R.log_prob(m, s, l, h, R.mp.mpf(float(v)))) for v in x])
            lp = d.log_prob(x).double().numpy()
            worst["log_prob"] = max(worst["log_prob"], np.max(np.abs(lp - ref) / np.maximum(1, np.abs(ref))))
            ref_c = np.array([float(R.cdf(m, s, l, h, R.mp.mpf(float(v)))) for v in x])
            worst["cdf"] = max(worst["cdf"], np.max(np.abs(d.cdf(x).double().numpy() - ref_c)))
            worst["entropy"] = max(worst["entropy"], abs(d.entropy().item() - float(R.entropy(m, s, l, h))))
            rv = float(R.variance(m, s, l, h))
            worst["variance"] = max(worst["variance"], abs(d.variance.item() - rv) / rv)
            for name, clamp in (("textbook", False), ("clamped Phi (torchrl)", True)):
                b = baseline_log_prob(loc, scale, x, lo, hi, clamp).double().numpy()
                finite = np.isfinite(b).all()
                bad[name][0] += not finite
                if finite:
                    bad[name][1] = max(bad[name][1], np.max(np.abs(b - ref) / np.maximum(1, np.abs(ref))))
        n = len(BOUNDS) * len(LOCS) * len(SCALES)
        print(f"\n{dtype}:")
        for (k, v), t in zip(worst.items(), tol):
            print(
                f"  {k:9s} worst error {v:9.2e}   (tolerance {t:g}{' relative' if k != 'cdf' and k != 'entropy' else ''})"
            )
        for name, (nonfinite, err) in bad.items():
            print(
                f"  baseline {name}: NaN/inf on {nonfinite}/{n} parameter sets, "
                f"worst log_prob error elsewhere {err:.2e}"
            )


if __name__ == "__main__":
    main()
