"""Lazy access to the compiled kernels (:mod:`control.kernels`, numba).

A process that never ticks (the API and page process) should not load numba and LLVM (about
140 MB), so the modules of ``control`` do not import :mod:`control.kernels` at import time; they
call :func:`kernels` when a kernel is first needed. The tick calls it often: after the first call
it is one global read (a function-level ``from control import kernels`` costs about 1 µs each time
through importlib's ``_handle_fromlist``).
"""

from __future__ import annotations

from types import ModuleType

__all__ = ["coaching_kernel", "integral_kernel", "kernels"]

_module: ModuleType | None = None


def kernels() -> ModuleType:
    """The module :mod:`control.kernels`, imported (and its kernels compiled or loaded) on first use."""
    global _module
    if _module is None:
        from control import kernels as module

        _module = module
    return _module


_coaching: ModuleType | None = None


def coaching_kernel() -> ModuleType:
    """The module :mod:`control.coaching_kernel` (mode coaching's tick), imported on first use."""
    global _coaching
    if _coaching is None:
        from control import coaching_kernel as module

        _coaching = module
    return _coaching


_integral: ModuleType | None = None


def integral_kernel() -> ModuleType:
    """The module :mod:`control.integral_kernel` (mode integral's trajectory on the tick), imported on first use."""
    global _integral
    if _integral is None:
        from control import integral_kernel as module

        _integral = module
    return _integral
