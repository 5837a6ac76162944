"""Array backends: the model runs on numpy arrays or on torch tensors (CPU or CUDA).

The physics in :mod:`uavopt` is written once against a numpy-style namespace ``xp``:
``np`` for numpy arrays, ``torch`` for tensors (torch mirrors the numpy names used
here). The few calls whose spelling differs go through the helpers below. The
backend is chosen by the inputs: numpy in, numpy out; tensors in, tensors out, on
their device. Random draws always come from a ``numpy.random.Generator`` and are
moved to the device, so one seed gives the same numbers on every backend.

torch is imported only when a tensor is seen, so numpy users never pay for it.
"""

import sys
from typing import Any

import numpy as np

__all__ = [
    "all_finite",
    "arange",
    "as_int64",
    "asarray",
    "asfloat",
    "bincount",
    "clip_min",
    "errstate",
    "eye",
    "is_integer",
    "is_torch",
    "namespace",
    "pad_last",
    "take_along",
    "take_rows",
    "to_backend",
    "to_numpy",
]


def is_torch(x: Any) -> bool:
    """True for a ``torch.Tensor`` (without importing torch)."""
    if type(x) is np.ndarray:  # the hot case, decided without a module lookup
        return False
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def namespace(x: Any) -> Any:
    """``np`` or ``torch``, the namespace that operates on ``x``."""
    if is_torch(x):
        return sys.modules["torch"]
    return np


def asfloat(x: Any, like: Any = None) -> Any:
    """``x`` as a float64 array of the backend of ``like`` (or of ``x`` itself)."""
    ref = x if like is None else like
    if is_torch(ref):
        torch = sys.modules["torch"]
        return torch.as_tensor(x, dtype=torch.float64, device=ref.device)
    return np.asarray(x, dtype=float)


def asarray(x: Any, like: Any) -> Any:
    """``x`` on the backend and device of ``like``, keeping its dtype."""
    if is_torch(like):
        torch = sys.modules["torch"]
        if is_torch(x):
            return x.to(like.device)
        return torch.as_tensor(np.asarray(x), device=like.device)
    return to_numpy(x)


def is_integer(x: Any) -> bool:
    """True for an array or tensor of an integer dtype (bool excluded)."""
    if is_torch(x):
        torch = sys.modules["torch"]
        return not x.is_floating_point() and not x.is_complex() and x.dtype != torch.bool
    return np.issubdtype(np.asarray(x).dtype, np.integer)


def all_finite(x: Any) -> bool:
    """True when every entry is finite."""
    return bool(namespace(x).isfinite(x).all())


def as_int64(x: Any) -> Any:
    """``x`` (bool or integer) as int64 on its backend."""
    if is_torch(x):
        return x.to(sys.modules["torch"].int64)
    return np.asarray(x).astype(np.int64, copy=False)


def clip_min(x: Any, lo: float) -> Any:
    """max(x, lo) elementwise (numpy's ``maximum`` is much faster than its ``clip``)."""
    if is_torch(x):
        return x.clamp(min=lo)
    return np.maximum(x, lo)


def pad_last(x: Any, width: int) -> Any:
    """``x (..., k)`` with zero columns appended up to ``(..., width)`` (numpy or torch,
    ``x``'s dtype and device; ``x`` itself when it is that wide already)."""
    if x.shape[-1] == width:
        return x
    zeros = asfloat(np.zeros((*x.shape[:-1], width - x.shape[-1])), x)
    return namespace(x).concatenate([x, zeros], axis=-1)


def eye(n: int, like: Any) -> Any:
    """``(n, n)`` bool identity on the backend and device of ``like``."""
    if is_torch(like):
        torch = sys.modules["torch"]
        return torch.eye(n, dtype=torch.bool, device=like.device)
    return np.eye(n, dtype=bool)


def arange(n: int, like: Any) -> Any:
    """``[0, n)`` as int64 on the backend and device of ``like``."""
    if is_torch(like):
        torch = sys.modules["torch"]
        return torch.arange(n, dtype=torch.int64, device=like.device)
    return np.arange(n, dtype=np.int64)


def take_along(x: Any, idx: Any, axis: int) -> Any:
    """``np.take_along_axis`` for both backends."""
    if is_torch(x):
        return sys.modules["torch"].take_along_dim(x, idx, dim=axis)
    return np.take_along_axis(x, idx, axis=axis)


def take_rows(x: Any, idx: Any) -> Any:
    """Rows ``x[idx]`` of a 2-D ``x`` (entries of a 1-D one) for an integer array
    ``idx`` of any shape."""
    if is_torch(x):
        return x[idx]
    return np.take(x, idx, axis=0)


def bincount(bins: Any, weights: Any, minlength: int) -> Any:
    """Weighted bin counts of 1-D ``bins`` (a scatter-add without a loop)."""
    if is_torch(bins):
        return sys.modules["torch"].bincount(bins, weights, minlength=minlength)
    return np.bincount(bins, weights=weights, minlength=minlength)


def errstate(**kwargs: str) -> Any:
    """``np.errstate`` for numpy; torch never warns on inf or NaN."""
    return np.errstate(**kwargs)


def to_numpy(x: Any) -> Any:
    """A numpy copy of a tensor (detached, on the CPU); numpy input passes through."""
    if is_torch(x):
        return x.detach().cpu().numpy()
    return np.asarray(x)


def to_backend(x: Any, device: Any = None) -> Any:
    """``x`` on the backend of ``device``: ``None`` is numpy, otherwise a torch
    device (``"cpu"``, ``"cuda"``, a ``torch.device``). Keeps integer and bool
    dtypes; floats become float64."""
    if device is None:
        return to_numpy(x)
    import torch

    if is_torch(x):
        return x.to(device)
    arr = np.asarray(x)
    t = torch.as_tensor(arr, device=device)
    return t.to(torch.float64) if t.is_floating_point() else t
