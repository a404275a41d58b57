"""The numerical kernels the project computes with (OpenBLAS's, and numpy's SIMD loops): one
fixed set on every supported machine, and one BLAS thread inside the estimators and the planner,
so a seed gives the same bits anywhere.

Why: a product's rounding depends on which kernel computes it. On an AVX-512 machine OpenBLAS
picks its SkylakeX kernels, on an AVX2 one its Haswell kernels (an AMD Zen gets Haswell's), and
numpy dispatches float64 ``exp`` and ``log`` to AVX-512 code where it can. The estimates then
differ in their last bits, near-tied candidate pulls flip and the study's table changes; the
BLAS thread count changes how OpenBLAS splits a product, and so its sums, too.

What is pinned (``pin``, which ``tissue_contract/__init__`` runs; every project package imports
``tissue_contract`` first, so the pin comes before numpy loads its libraries):

- ``OPENBLAS_CORETYPE=Haswell``: the AVX2 + FMA kernels of both OpenBLAS builds loaded (numpy's
  and scipy's wheels). Their blocking is compile-time for this core (OpenBLAS's
  ``kernel/setparam-ref.c``), not sized by the machine's caches.
- ``NPY_DISABLE_CPU_FEATURES`` gains numpy's AVX-512 dispatch targets (``X86_V4``,
  ``AVX512_ICL``, ``AVX512_SPR``), so numpy runs its AVX2 (x86-64-v3) loops.
- One BLAS thread while an estimator or the planner computes (``one_blas_thread``).

Pinned only on x86-64 Linux machines with AVX2 and FMA (x86-64-v3: Intel Haswell, AMD Zen and
later): there the numbers are the same bit for bit. Elsewhere, or with
``TISSUE_NATIVE_KERNELS=1``, or when numpy was imported before any project package, the
kernels are the machine's own; ``state()`` says which and why, and the study records it.
torch is used only by training (``tissue-train``), which is not pinned.
"""
from __future__ import annotations

import functools
import os
import platform
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

OPENBLAS_CORE = "Haswell"
NUMPY_DISABLED = ("X86_V4", "AVX512_ICL", "AVX512_SPR")
"""numpy 2.4's dispatch targets above x86-64-v3 (its ``show_config()`` lists them)."""
OPT_OUT = "TISSUE_NATIVE_KERNELS"
"""Set to 1 to compute with the machine's own kernels (numbers may then differ elsewhere)."""
_REQUIRED_FLAGS = ("avx2", "fma")


@dataclass(frozen=True)
class KernelState:
    """Which kernels this process computes with."""

    pinned: bool
    """Whether the fixed kernel set is in force."""
    reason: str
    """Why not, when not (empty when pinned)."""
    openblas: tuple[str, ...] = ()
    """The core each loaded OpenBLAS computes with, e.g. ``Haswell``."""
    numpy_disabled: tuple[str, ...] = ()
    """numpy dispatch targets that are off."""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        cores = ", ".join(self.openblas) or "no OpenBLAS loaded"
        if self.pinned:
            return f"pinned (OpenBLAS {cores}; numpy without {' '.join(self.numpy_disabled)})"
        return f"NOT pinned ({self.reason}; OpenBLAS {cores}): numbers may differ on other machines"


_pin_failure: str | None = None
"""Why ``pin`` could not pin (None: it set the environment)."""


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as info:
            for line in info:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def pin() -> None:
    """Pin the kernels through the environment, if numpy has not loaded its libraries yet.

    Child processes inherit the environment, so a graph's nodes compute with the same kernels.
    """
    global _pin_failure
    if os.environ.get(OPT_OUT, "") not in ("", "0"):
        _pin_failure = f"{OPT_OUT}={os.environ[OPT_OUT]}"
    elif platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        _pin_failure = f"kernels are pinned on x86-64 Linux only, not {platform.system()} " \
                       f"{platform.machine()}"
    elif not set(_REQUIRED_FLAGS) <= _cpu_flags():
        _pin_failure = "this CPU lacks AVX2 or FMA (x86-64-v3)"
    elif "numpy" in sys.modules:
        _pin_failure = "numpy was imported before the project's packages"
    else:
        os.environ["OPENBLAS_CORETYPE"] = OPENBLAS_CORE
        disabled = os.environ.get("NPY_DISABLE_CPU_FEATURES", "").replace(",", " ").split()
        os.environ["NPY_DISABLE_CPU_FEATURES"] = " ".join(
            dict.fromkeys([*disabled, *NUMPY_DISABLED]))
        _pin_failure = None


def _openblas_cores() -> tuple[str, ...]:
    return tuple(str(lib.get("architecture")) for lib in _controller().info()
                 if lib.get("internal_api") == "openblas")


def state() -> KernelState:
    """The kernels in force now, read from the loaded libraries (not from the environment)."""
    from numpy._core._multiarray_umath import __cpu_features__

    cores = _openblas_cores()
    numpy_off = tuple(name for name in NUMPY_DISABLED if not __cpu_features__.get(name, False))
    opted_out = _pin_failure is not None and _pin_failure.startswith(OPT_OUT)
    # Judged by the libraries: a process whose parent pinned them is pinned though it may have
    # imported numpy first.
    if not opted_out and cores and all(core == OPENBLAS_CORE for core in cores) \
            and numpy_off == NUMPY_DISABLED:
        return KernelState(True, "", cores, numpy_off)
    return KernelState(False, _pin_failure or "the libraries did not take the pinned kernels",
                       cores, numpy_off)


_controller_cache: tuple[int, Any] | None = None


def _controller() -> Any:
    """A threadpoolctl controller of the BLAS libraries loaded so far (rebuilt when modules
    were imported since: scipy loads its own OpenBLAS with ``scipy.linalg``)."""
    global _controller_cache
    if _controller_cache is None or _controller_cache[0] != len(sys.modules):
        from threadpoolctl import ThreadpoolController

        _controller_cache = (len(sys.modules), ThreadpoolController())
    return _controller_cache[1]


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Every loaded BLAS on one thread inside the block (13 us a block on this machine): how
    OpenBLAS splits a product over threads changes its sums. The count is restored after."""
    with _controller().limit(limits=1, user_api="blas"):
        yield


F = TypeVar("F", bound=Callable[..., Any])


def single_blas_thread(function: F) -> F:
    """``function`` runs under ``one_blas_thread``: for the estimators' and planner's entries."""
    @functools.wraps(function)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with one_blas_thread():
            return function(*args, **kwargs)
    return wrapper  # type: ignore[return-value]
