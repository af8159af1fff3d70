"""The few array functions the numerical kernels need, spelled once for torch and once for numpy.

The fast kernels of policies.py and scale_adjust.py are written once against these namespaces.
With torch tensors they run wherever torch does; on the CPU, at PPO's sizes (a minibatch of
64 x 6, a rollout step of 1 x 6), the heads run the same arithmetic on numpy arrays (zero-copy
views of the tensors), because the cost there is per operation, not per number: ~0.5 us for a
numpy ufunc against ~1.5 us for a torch op on this machine (and ~2.5 us for a torch op with a
Python scalar, which torch 2.13 converts to a tensor on every call: hence const()).
"""

from __future__ import annotations

import numpy as np
import scipy.special
import torch

__all__ = ["NumpyOps", "TorchOps", "ops", "stacked"]

_CACHE: dict = {}  # constants by value, dtype, device and shape, built on first use


class TorchOps:
    erf, erfc, ndtri = torch.special.erf, torch.special.erfc, torch.special.ndtri
    log, exp, tanh, sqrt, sign = torch.log, torch.exp, torch.tanh, torch.sqrt, torch.sign
    log1p, expm1, expit, abs = torch.log1p, torch.expm1, torch.sigmoid, torch.abs
    reciprocal, where, minimum, copysign, addcmul = (
        torch.reciprocal,
        torch.where,
        torch.minimum,
        torch.copysign,
        torch.addcmul,
    )

    @staticmethod
    def clamp_min(x, value):
        return x.clamp(min=value)

    @staticmethod
    def clamp_max(x, value):
        return x.clamp(max=value)

    @staticmethod
    def clip(x, low, high):
        return torch.clamp(x, low, high)

    @staticmethod
    def convert(x, dtype):
        return x.to(dtype)

    @staticmethod
    def float64(x):
        return x.double()

    @staticmethod
    def softplus(x):
        """log(1 + e^x) to the last digit at every x (F.softplus returns x itself above 20)."""
        return torch.logaddexp(x, x.new_zeros(()))

    @staticmethod
    def tiny(dtype) -> float:
        return torch.finfo(dtype).tiny

    @staticmethod
    def const(value: float, like):
        """value as a cached 0-dim tensor of like's dtype and device."""
        key = (value, like.dtype, like.device)
        if key not in _CACHE:
            _CACHE[key] = torch.tensor(value, dtype=like.dtype, device=like.device)
        return _CACHE[key]

    @staticmethod
    def stack(values, like):
        return torch.stack(
            torch.broadcast_tensors(
                *(torch.as_tensor(v, dtype=like.dtype, device=like.device) for v in values)
            )
        )


class NumpyOps:
    erf, erfc, ndtri = scipy.special.erf, scipy.special.erfc, scipy.special.ndtri
    log, exp, tanh, sqrt, sign = np.log, np.exp, np.tanh, np.sqrt, np.sign
    log1p, expm1, expit, abs = np.log1p, np.expm1, scipy.special.expit, np.abs
    reciprocal, where, minimum, copysign = np.reciprocal, np.where, np.minimum, np.copysign
    clamp_min, clamp_max = np.maximum, np.minimum

    @staticmethod
    def addcmul(x, a, b, value=1.0):
        return x + value * a * b

    @staticmethod
    def clip(x, low, high):
        return np.minimum(np.maximum(x, low), high)  # np.clip costs 4x as much on 6 numbers

    @staticmethod
    def convert(x, dtype):
        return x.astype(dtype, copy=False)

    @staticmethod
    def float64(x):
        return x.astype(np.float64, copy=False)

    @staticmethod
    def softplus(x):
        return np.logaddexp(x, 0.0)

    @staticmethod
    def tiny(dtype) -> float:
        return float(np.finfo(dtype).tiny)

    @staticmethod
    def const(value: float, like):
        return value  # a Python float keeps a float32 array float32

    @staticmethod
    def stack(values, like):
        return np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=like.dtype) for v in values)))


def ops(x):
    """The namespace for x: NumpyOps for a numpy array, TorchOps otherwise."""
    return NumpyOps if isinstance(x, np.ndarray) else TorchOps


def stacked(values, like, nd, axis=0):
    """Stack of `values` (floats or arrays) as an array like `like` (its kind, dtype and device),
    shaped to broadcast along `axis` against nd-dim arrays; cached when the values are floats."""
    floats = all(type(v) is float for v in values)
    key = (values, type(like), like.dtype, getattr(like, "device", None), nd, axis)
    if floats and key in _CACHE:
        return _CACHE[key]
    out = ops(like).stack(values, like)
    lead = (1,) * axis + (len(values),)
    out = out.reshape(lead + (1,) * (nd + len(lead) - axis - out.ndim) + tuple(out.shape[1:]))
    if floats:
        _CACHE[key] = out
    return out
