"""The CPU kernels numpy, torch, MKL and OpenBLAS run, pinned so that results do not
depend on the machine.

numpy, torch, MKL and OpenBLAS pick their floating-point kernels at run time from
the CPU's instruction sets. Kernels for different instruction sets round
differently: on an x86-64 CPU with AVX-512, numpy's ``exp``, ``log``, ``power``,
``arctan2``, ``arcsin`` and most of its other transcendental functions use SVML
kernels whose last bit differs from the AVX2 and generic ones, and torch's AVX-512
kernels differ from its AVX2 ones. A per-slot NSGA-II, an IPOPT solve or a rounded
offloading turns such a last-bit difference into a different decision, so the
same ``uavopt compare`` gave different tables on an AVX-512 and an AVX2 machine
(NSGA-II return -255.9 against -253.4 on calibrated-v1, seeds 0-2).

:func:`pin_kernels` caps every one of them at AVX2 (x86-64 only), through the
environment variables these libraries read when they load, so it must run before
numpy is imported: importing this module calls it, and ``import uavopt`` imports it
first thing. Then every x86-64 machine with AVX2 and FMA (Intel since 2013, AMD
since 2015) runs the same kernels and, for the same package versions, gives the same
numbers. Machines without AVX2, other
architectures (ARM) and other package versions round differently.

What is set (each only where the user has not set it already):

- ``NPY_DISABLE_CPU_FEATURES``: numpy's AVX-512 dispatch targets, so that numpy uses
  its AVX2 kernels;
- ``ATEN_CPU_CAPABILITY=avx2`` (torch's own kernels), ``MKL_CBWR=AVX2`` (MKL's code
  path, torch's BLAS), ``ONEDNN_MAX_CPU_ISA=AVX2`` (oneDNN), ``OPENBLAS_CORETYPE=
  Haswell`` (numpy's OpenBLAS): only on a CPU with AVX2 and FMA, read from
  ``/proc/cpuinfo`` (Linux), since they would fail on one without.

``UAVOPT_NATIVE_KERNELS=1`` keeps every library's own choice (faster on AVX-512
machines for large arrays, not reproducible across machines). A program that
imports numpy before uavopt keeps numpy's own choice (:func:`numpy_pinned` says
whether numpy runs the pinned kernels); the ``uavopt`` command always pins.

This module imports nothing heavy (no numpy).
"""

import os
import platform
from importlib import metadata

__all__ = ["NATIVE_ENV", "kernel_env", "numpy_pinned", "pin_kernels"]

#: set to 1 to keep the libraries' own kernel choice
NATIVE_ENV = "UAVOPT_NATIVE_KERNELS"

#: numpy's AVX-512 dispatch targets by numpy version (2.4 renamed them to the
#: x86-64 micro-architecture levels); naming one numpy does not dispatch makes it
#: emit an ImportWarning, hence the split
_NUMPY_AVX512_NEW = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
_NUMPY_AVX512_OLD = ("AVX512F", "AVX512CD", "AVX512_KNL", "AVX512_KNM", "AVX512_SKX",
                     "AVX512_CLX", "AVX512_CNL", "AVX512_ICL", "AVX512_SPR")  # fmt: skip

#: the settings for a CPU with AVX2 and FMA (values as each library spells them)
_AVX2_ENV = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "AVX2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "OPENBLAS_CORETYPE": "Haswell",
}


def _is_x86_64() -> bool:
    return platform.machine().lower() in ("x86_64", "amd64")


def _numpy_avx512_names() -> tuple[str, ...]:
    """numpy's AVX-512 dispatch targets for the installed numpy (read from its
    metadata, without importing it)."""
    try:
        major, minor = (int(p) for p in metadata.version("numpy").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return _NUMPY_AVX512_NEW
    return _NUMPY_AVX512_NEW if (major, minor) >= (2, 4) else _NUMPY_AVX512_OLD


def _cpu_has_avx2_fma() -> bool:
    """Whether ``/proc/cpuinfo`` lists both ``avx2`` and ``fma`` (False where it
    cannot be read, e.g. off Linux)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return {"avx2", "fma"} <= flags
    except OSError:
        pass
    return False


def kernel_env() -> dict[str, str]:
    """The environment :func:`pin_kernels` sets on this machine (before the user's
    own settings, which win): empty off x86-64 or with ``UAVOPT_NATIVE_KERNELS=1``."""
    if os.environ.get(NATIVE_ENV, "") not in ("", "0") or not _is_x86_64():
        return {}
    env = {"NPY_DISABLE_CPU_FEATURES": " ".join(_numpy_avx512_names())}
    if _cpu_has_avx2_fma():
        env.update(_AVX2_ENV)
    return env


def pin_kernels() -> dict[str, str]:
    """Set :func:`kernel_env` in ``os.environ`` where a variable is unset (child
    processes inherit it). Returns what was set. numpy reads its variable when it is
    first imported, torch, MKL, oneDNN and OpenBLAS when they load: call this first."""
    done = {}
    for key, value in kernel_env().items():
        if key not in os.environ:
            os.environ[key] = value
            done[key] = value
    return done


def numpy_pinned() -> bool:
    """Whether numpy runs without its AVX-512 kernels in this process (True where
    the CPU has none; False on an AVX-512 CPU where numpy was imported before
    :func:`pin_kernels` or ``UAVOPT_NATIVE_KERNELS=1`` is set)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features
    return not any(features.get(name, False) for name in _numpy_avx512_names())


pin_kernels()
