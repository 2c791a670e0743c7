"""The array namespaces the rules run on: torch for tensors, numpy for one env on the host.

Every rule of the world (the transition, the separations, the reward, the metrics, the
observations) is written once, against the few operations below, and runs on whichever
arrays it is given: torch tensors (the batched world, the SARL lookahead), or numpy
arrays, on which :class:`~casn_marl.world.host.HostCrowdWorld` steps a single environment
on the CPU: at B = 1 a torch call's dispatch costs more than the handful of numbers it
computes, a numpy call's less, and a step is a few hundred such calls.

The numpy namespace gives the bits of the torch one. Element-wise arithmetic, square
roots, comparisons, ``where``, min/max reductions, gathers and stable sorts are exact in
both. The rest is delegated to torch on zero-copy views of the same memory, with the same
strides (torch itself can give other last bits for a strided operand than for a
contiguous one): the trigonometric functions and ``pow`` (numpy's own differ from torch's
in the last place, for some values), ``remainder`` (numpy's is fmod-based), the 2-norm
(torch's is ``sqrt(fma(y, y, x * x))``, not a plain sum), and float sums of five or more
terms (the two libraries add in other orders).
Array API libraries (``array-api-compat``) cover the naming but not those bits, which is
why this is hand-written.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

__all__ = ["TORCH", "NUMPY", "namespace", "host_memo"]


def _but(shape, dim: int) -> tuple:
    """``shape`` with 1 at ``dim``."""
    return (*shape[:dim], 1, *shape[dim + 1 :])


class _Torch:
    """The rules' operations on torch tensors (the reference: plain torch calls)."""

    where = staticmethod(torch.where)
    atan2 = staticmethod(torch.atan2)
    zeros_like = staticmethod(torch.zeros_like)

    @staticmethod
    def norm(x):
        return torch.linalg.vector_norm(x, dim=-1)

    @staticmethod
    def cos(x):
        return x.cos()

    @staticmethod
    def sin(x):
        return x.sin()

    @staticmethod
    def pow(base: float, exponent):
        return base**exponent

    @staticmethod
    def remainder(x, m):
        return torch.remainder(x, m)

    @staticmethod
    def stack(xs, dim: int):
        return torch.stack(xs, dim=dim)

    @staticmethod
    def cat(xs, dim: int):
        return torch.cat(xs, dim=dim)

    @staticmethod
    def broadcast(*xs):
        return torch.broadcast_tensors(*xs)

    @staticmethod
    def expand(x, shape):
        return x.expand(*shape)

    @staticmethod
    def any(x, dim: int):
        return x.any(dim=dim)

    @staticmethod
    def all(x, dim: int):
        return x.all(dim=dim)

    @staticmethod
    def reshape(x, shape):
        return x.reshape(shape)

    @staticmethod
    def amin(x, dim: int):
        return x.amin(dim=dim)

    @staticmethod
    def amin_inf(x, dim: int):
        # inf where the dim is empty (an env without workers): a sentinel slice.
        pad = list(x.shape)
        pad[dim] = 1
        return torch.cat([x, x.new_full(pad, float("inf"))], dim=dim).amin(dim=dim)

    @staticmethod
    def sum(x, dim: int):
        return x.sum(dim=dim)

    @staticmethod
    def clip(x, low, high):
        return x.clamp(low, high)

    @staticmethod
    def clamp_min(x, low: float):
        return x.clamp_min(low)

    @staticmethod
    def eye(n: int, like):
        return torch.eye(n, dtype=like.dtype, device=like.device)

    @staticmethod
    def one_hot(x, n: int):
        return torch.nn.functional.one_hot(x, n).bool()

    @staticmethod
    def int64(x):
        return x.to(torch.int64)

    @staticmethod
    def like_float(x, like):
        return x.to(like.dtype)

    @staticmethod
    def copy(x):
        return x.clone()

    @staticmethod
    def zeros(shape, like):
        return torch.zeros(shape, dtype=like.dtype, device=like.device)

    @staticmethod
    def arange(n: int, like):
        return torch.arange(n, dtype=like.dtype, device=like.device)

    @staticmethod
    def argsort(x, dim: int):
        # Stable: equal keys keep their order (what numpy's stable sort gives).
        return torch.sort(x, dim=dim, stable=True).indices

    @staticmethod
    def take_along(x, index, dim: int):
        # gather, with ``x`` and ``index`` broadcast against each other but along ``dim``
        # (numpy's take_along_axis).
        dim = dim % x.dim()
        shape = list(torch.broadcast_shapes(_but(x.shape, dim), _but(index.shape, dim)))
        shape[dim] = x.shape[dim]
        x = x.expand(shape)
        shape[dim] = index.shape[dim]
        return x.gather(dim, index.expand(shape))


_HOST_MEMO: dict = {}
_HOST_MEMO_SIZE = 4096


def host_memo(key, build):
    """The numpy array ``build()`` returns, kept read-only under ``key`` (values, never
    identities: a key is built from the inputs' bytes), for host arrays a step rebuilds
    from the same few inputs."""
    out = _HOST_MEMO.get(key)
    if out is None:
        if len(_HOST_MEMO) >= _HOST_MEMO_SIZE:
            _HOST_MEMO.clear()
        out = _HOST_MEMO[key] = build()
        out.flags.writeable = False
    return out


def _t(x):
    # The same strides as the torch path's operand: torch picks its kernel (vectorised or
    # not, with different last bits) by layout, so a contiguous copy could change them.
    return torch.from_numpy(x if x.flags.writeable else x.copy())


@functools.lru_cache(maxsize=256)
def _along(n: int, dim: int, ndim: int):
    """``arange(n)`` laid along ``dim`` of ``ndim`` dims (a fancy index, kept read-only)."""
    out = np.arange(n).reshape((n,) + (1,) * (ndim - 1 - dim))
    out.flags.writeable = False
    return out


class _Numpy:
    """The same operations on numpy arrays, with the bits of :class:`_Torch`."""

    where = staticmethod(np.where)
    zeros_like = staticmethod(np.zeros_like)

    @staticmethod
    def atan2(y, x):
        return torch.atan2(_t(y), _t(x)).numpy()

    @staticmethod
    def norm(x):
        return torch.linalg.vector_norm(_t(x), dim=-1).numpy()

    @staticmethod
    def cos(x):
        return _t(x).cos().numpy()

    @staticmethod
    def sin(x):
        return _t(x).sin().numpy()

    @staticmethod
    def pow(base: float, exponent):
        compute = lambda: (base ** _t(exponent)).numpy()
        if exponent.size == 1:  # one env's step count: torch's own result, memoised
            key = ("pow", base, exponent.dtype.char, exponent.shape, exponent.tobytes())
            return host_memo(key, compute)
        return compute()

    @staticmethod
    def remainder(x, m):
        # torch's remainder (x - floor(x / m) * m), not numpy's fmod-based one.
        return torch.remainder(_t(x), _t(m) if isinstance(m, np.ndarray) else m).numpy()

    @staticmethod
    def stack(xs, dim: int):
        # np.stack's checks cost microseconds; the rules stack arrays of one shape.
        if dim == -1:
            return np.concatenate([x[..., None] for x in xs], axis=-1)
        if dim == -2:
            return np.concatenate([x[..., None, :] for x in xs], axis=-2)
        return np.stack(xs, axis=dim)

    @staticmethod
    def cat(xs, dim: int):
        return np.concatenate(xs, axis=dim)

    @staticmethod
    def broadcast(*xs):
        shape = xs[0].shape
        if all(x.shape == shape for x in xs):  # np.broadcast_arrays costs microseconds
            return xs
        return np.broadcast_arrays(*xs)

    @staticmethod
    def expand(x, shape):
        # np.broadcast_to costs microseconds: skip it when the shape is already right.
        return x if x.shape == tuple(shape) else np.broadcast_to(x, shape)

    # The ufuncs' own reductions: the methods (x.any, x.min) add a wrapper's microsecond.
    @staticmethod
    def any(x, dim: int):
        return np.logical_or.reduce(x, axis=dim)

    @staticmethod
    def all(x, dim: int):
        return np.logical_and.reduce(x, axis=dim)

    @staticmethod
    def reshape(x, shape):
        return x.reshape(shape)

    @staticmethod
    def amin(x, dim: int):
        return np.minimum.reduce(x, axis=dim)

    @staticmethod
    def amin_inf(x, dim: int):
        return np.minimum.reduce(x, axis=dim, initial=np.inf)

    @staticmethod
    def sum(x, dim: int):
        # A float sum's order (numpy's pairwise blocks, torch's vector lanes) sets its last
        # bits, and torch's depends on the layout too: torch sums, on the same strides.
        if x.dtype.kind == "f":
            return _t(x).sum(dim=dim).numpy()
        return x.sum(axis=dim)

    @staticmethod
    def clip(x, low, high):
        # torch's clamp, min(max(x, low), high), without np.clip's dispatch cost.
        if low is not None:
            x = np.maximum(x, low)
        return x if high is None else np.minimum(x, high)

    @staticmethod
    def clamp_min(x, low: float):
        return np.maximum(x, x.dtype.type(low))

    @staticmethod
    def eye(n: int, like):
        return np.eye(n, dtype=like.dtype)

    @staticmethod
    def one_hot(x, n: int):
        return x[..., None] == np.arange(n)

    @staticmethod
    def int64(x):
        return x.astype(np.int64)

    @staticmethod
    def like_float(x, like):
        return x.astype(like.dtype)

    @staticmethod
    def copy(x):
        return x.copy()

    @staticmethod
    def zeros(shape, like):
        return np.zeros(shape, dtype=like.dtype)

    @staticmethod
    def arange(n: int, like):
        return np.arange(n, dtype=like.dtype)

    @staticmethod
    def argsort(x, dim: int):
        return np.argsort(x, axis=dim, kind="stable")

    @staticmethod
    def take_along(x, index, dim: int):
        # np.take_along_axis's fancy index, without its checks (microseconds).
        nd = x.ndim
        dim %= nd
        return x[tuple(index if d == dim else _along(n, d, nd) for d, n in enumerate(x.shape))]


#: The torch namespace (tensors).
TORCH = _Torch()
#: The numpy namespace (host arrays), bit for bit the torch one.
NUMPY = _Numpy()


def namespace(x) -> _Torch | _Numpy:
    """:data:`NUMPY` for a numpy array, else :data:`TORCH`."""
    return NUMPY if isinstance(x, np.ndarray) else TORCH
