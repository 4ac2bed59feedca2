"""How llrr compiles the loops that run once per sample: :func:`loop_jit`.

numba counts references to every array view it creates (``rec[k]``, ``ws[0:3]``) with atomic increments
and decrements; its pruning pass removes the pairs only within simple control flow, and the closed loop
and the estimators' batch loops branch (saturation, stiction, validity).  Measured with ``perf`` on the
stick-slip closed loop: 34 % of the time in ``NRT_incref``/``NRT_decref`` (numba issue #2350 shows the
same with its ``_nrt=False`` comparison).  These loops allocate nothing (their scratch comes from the
caller), so they are compiled without numba's runtime (``_nrt=False``): no reference counting, the same
machine arithmetic, bit-identical results (``tests/test_jit.py`` compares against the reference-counted
compilation).  ``python benchmarks/call_overhead.py`` and docs/benchmarks.md have the numbers.

A loop compiled this way must not allocate (``np.empty`` inside is a compile error, which the tests
would show) and must not return an array.  ``_nrt`` is a numba target option
(``numba.core.cpu.CPUTargetOptions``) that numba's own ``register_jitable(_nrt=False)`` example uses; if
a numba release drops it, :func:`loop_jit` falls back to the ordinary compilation (slower, same
numbers) and :data:`NRT_FREE` says so.
"""

from __future__ import annotations

from numba import njit

__all__ = ["loop_jit", "NRT_FREE"]


def _nrt_option() -> bool:
    try:
        from numba.core.cpu import CPUTargetOptions
    except ImportError:  # pragma: no cover - a numba without the module
        return False
    return hasattr(CPUTargetOptions, "_nrt")


#: whether :func:`loop_jit` compiles without numba's reference counting (False: an older or newer numba)
NRT_FREE = _nrt_option()


def loop_jit(fn=None, **options):
    """``numba.njit(cache=True, nogil=True)`` without the runtime's reference counting (module docstring)."""
    opts = {"cache": True, "nogil": True, **options}
    if NRT_FREE:
        opts["_nrt"] = False
    deco = njit(**opts)
    return deco if fn is None else deco(fn)
