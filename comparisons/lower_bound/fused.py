# SPDX-License-Identifier: MIT
"""Compiled interval operations of the certified lower bound (numba kernels).

The interval arithmetic of :mod:`~hevopt.comparisons.lower_bound.interval` is a
chain of numpy passes per operation (four products, their minimum and maximum,
the outward step of each end), each with its temporaries over tables of some
10^5 to 10^6 entries. Here each operation is one compiled loop over the
broadcast operands (numba ``njit``, cached on disk like the other kernels) that
does the same float64 operations in the same order on each element: the same
numbers, bit for bit. The Taylor operations (sum, product, scaling, square,
square root, the chain rule of a composition, the branch choice of
:func:`~hevopt.comparisons.lower_bound.interval.choose`) are each one loop too:
the interval operations of
:class:`~hevopt.comparisons.lower_bound.interval.Taylor`'s methods, in their
order, element by element (nine interval operations and their temporaries in one
pass for a product). ``tests/test_lower_bound.py`` and
``tests/test_lower_bound_fused.py`` check them against the numpy path on random
intervals with infinite, NaN and zero ends, and the whole bound on both paths.

Minima and maxima propagate NaN like ``np.minimum``/``np.maximum`` (a NaN end
means "unknown"). Where the two paths could differ, the sign of a zero minimum,
the outward step removes it: ``0.0 - TINY`` and ``-0.0 - TINY`` are the same
number. The switch is the one of the other kernels
(:func:`~hevopt.comparisons.lower_bound.kernels.available`); operands that are
all scalars take the numpy path (nothing to gain).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from hevopt.comparisons.lower_bound import kernels

WIDEN = 2.0**-51
"""Relative outward step after each operation: at least one unit in the last place
of the result (``2^-52 |x|`` is one ulp or more), doubled for the rounding of the
step itself and for ``tanh``, which libm gives within an ulp."""
TINY = 1e-300  # the step where the result is 0 or subnormal

_LOCK = threading.Lock()
_COMPILED: dict[str, object] = {}


def _clean_py(x0, x1, lo, hi):
    for i in range(lo.size):
        lo[i] = x0[i] - (abs(x0[i]) * WIDEN + TINY)
        hi[i] = x1[i] + (abs(x1[i]) * WIDEN + TINY)


def _add_py(a0, a1, b0, b1, lo, hi):
    for i in range(lo.size):
        s, t = a0[i] + b0[i], a1[i] + b1[i]
        lo[i] = s - (abs(s) * WIDEN + TINY)
        hi[i] = t + (abs(t) * WIDEN + TINY)


def _sub_py(a0, a1, b0, b1, lo, hi):
    for i in range(lo.size):
        s, t = a0[i] - b1[i], a1[i] - b0[i]
        lo[i] = s - (abs(s) * WIDEN + TINY)
        hi[i] = t + (abs(t) * WIDEN + TINY)


def _mul_py(a0, a1, b0, b1, lo, hi):
    for i in range(lo.size):
        p0, p1, p2, p3 = a0[i] * b0[i], a0[i] * b1[i], a1[i] * b0[i], a1[i] * b1[i]
        if math.isnan(p0) or math.isnan(p1) or math.isnan(p2) or math.isnan(p3):
            lo[i], hi[i] = math.nan, math.nan  # as np.minimum / np.maximum propagate it
            continue
        m = min(min(p0, p1), min(p2, p3))
        n = max(max(p0, p1), max(p2, p3))
        lo[i] = m - (abs(m) * WIDEN + TINY)
        hi[i] = n + (abs(n) * WIDEN + TINY)


def _scale_py(c, a0, a1, lo, hi):
    for i in range(lo.size):
        if c[i] == 0:  # an exact zero factor gives 0 even against an unbounded end
            lo[i], hi[i] = 0.0, 0.0
            continue
        if c[i] >= 0:
            m, n = c[i] * a0[i], c[i] * a1[i]
        else:
            m, n = c[i] * a1[i], c[i] * a0[i]
        lo[i] = m - (abs(m) * WIDEN + TINY)
        hi[i] = n + (abs(n) * WIDEN + TINY)


def _square_py(a0, a1, lo, hi):
    for i in range(lo.size):
        lo2, hi2 = a0[i] * a0[i], a1[i] * a1[i]
        unknown = math.isnan(lo2) or math.isnan(hi2)
        if a0[i] < 0 and a1[i] > 0:
            m = 0.0  # the square of an interval around 0 starts at 0
        else:
            m = math.nan if unknown else min(lo2, hi2)
        n = math.nan if unknown else max(lo2, hi2)
        lo[i] = m - (abs(m) * WIDEN + TINY)
        hi[i] = n + (abs(n) * WIDEN + TINY)


def _round_py(x, out, bits, step):
    # bits: out viewed as int32. One float32 step in the direction `step` (+1 up, -1
    # down) is one unit of the magnitude bits, added where the sign bit is clear,
    # subtracted where it is set: np.nextafter's result (also from 0, -0 and inf),
    # without its libm call
    for i in range(x.size):
        y = np.float32(x[i])
        out[i] = y
        if (step < 0 and np.float64(y) > x[i]) or (step > 0 and np.float64(y) < x[i]):
            b = bits[i]
            bits[i] = b + step if b >= 0 else b - step


def round_toward(x: np.ndarray, up: bool):
    """float32 of each entry of ``x`` not below (``up``) or not above it, or None.

    The nearest float32, moved one step where it overshoots: the numpy path's
    operations (:func:`~hevopt.comparisons.lower_bound.nodes.round_down`) in one
    compiled pass. None where the numpy path runs (numba off).
    """
    if not kernels.available():
        return None
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty(x.shape, np.float32)
    flat = out.reshape(-1)
    _kernel("round")(x.reshape(-1), flat, flat.view(np.int32), 1 if up else -1)
    return out


# one element of the interval operations above, for the Taylor operations below: the
# same expressions, compiled into their callers (numba inlines them)
def _clean1(a, b):
    return a - (abs(a) * WIDEN + TINY), b + (abs(b) * WIDEN + TINY)


def _add1(a0, a1, b0, b1):
    s, t = a0 + b0, a1 + b1
    return s - (abs(s) * WIDEN + TINY), t + (abs(t) * WIDEN + TINY)


def _mul1(a0, a1, b0, b1):
    p0, p1, p2, p3 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    if math.isnan(p0) or math.isnan(p1) or math.isnan(p2) or math.isnan(p3):
        return math.nan, math.nan
    m = min(min(p0, p1), min(p2, p3))
    n = max(max(p0, p1), max(p2, p3))
    return m - (abs(m) * WIDEN + TINY), n + (abs(n) * WIDEN + TINY)


def _scale1(c, a0, a1):
    if c == 0:
        return 0.0, 0.0
    m, n = (c * a0, c * a1) if c >= 0 else (c * a1, c * a0)
    return m - (abs(m) * WIDEN + TINY), n + (abs(n) * WIDEN + TINY)


def _square1(a0, a1):
    lo2, hi2 = a0 * a0, a1 * a1
    unknown = math.isnan(lo2) or math.isnan(hi2)
    if a0 < 0 and a1 > 0:
        m = 0.0
    else:
        m = math.nan if unknown else min(lo2, hi2)
    n = math.nan if unknown else max(lo2, hi2)
    return m - (abs(m) * WIDEN + TINY), n + (abs(n) * WIDEN + TINY)


def _pick1(positive, negative, x0, x1, y0, y1):
    # np.where(positive, x, np.where(negative, y, hull)) with np.minimum / np.maximum's
    # hull: NaN if either is, else the second operand where they are equal (so also
    # the sign of a zero)
    if positive:
        return x0, x1
    if negative:
        return y0, y1
    if math.isnan(x0) or math.isnan(y0):
        lo = math.nan
    else:
        lo = x0 if x0 < y0 else y0
    if math.isnan(x1) or math.isnan(y1):
        hi = math.nan
    else:
        hi = x1 if x1 > y1 else y1
    return lo, hi


_ELEMENTS = ("_clean1", "_add1", "_mul1", "_scale1", "_square1", "_pick1")


# Taylor operations (:class:`~hevopt.comparisons.lower_bound.interval.Taylor`): the
# interval operations of its methods in their order, one pass instead of one per
# interval operation. Operands: value, first and second derivative intervals of each
# argument (six ends), as one tuple ``x``; the results' ends likewise, as ``out``.
def _taylor_add_py(x, out):
    a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5 = x
    o0, o1, o2, o3, o4, o5 = out
    for i in range(o0.size):
        o0[i], o1[i] = _add1(a0[i], a1[i], b0[i], b1[i])
        o2[i], o3[i] = _add1(a2[i], a3[i], b2[i], b3[i])
        o4[i], o5[i] = _add1(a4[i], a5[i], b4[i], b5[i])


def _taylor_mul_py(x, out):
    a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5 = x
    o0, o1, o2, o3, o4, o5 = out
    for i in range(o0.size):
        o0[i], o1[i] = _mul1(a0[i], a1[i], b0[i], b1[i])  # v w
        x0, x1 = _mul1(a2[i], a3[i], b0[i], b1[i])  # v' w
        y0, y1 = _mul1(a0[i], a1[i], b2[i], b3[i])  # v w'
        o2[i], o3[i] = _add1(x0, x1, y0, y1)
        c0, c1 = _mul1(a2[i], a3[i], b2[i], b3[i])  # v' w'
        x0, x1 = _mul1(a4[i], a5[i], b0[i], b1[i])  # v'' w
        y0, y1 = _add1(c0, c1, c0, c1)
        x0, x1 = _add1(x0, x1, y0, y1)
        y0, y1 = _mul1(a0[i], a1[i], b4[i], b5[i])  # v w''
        o4[i], o5[i] = _add1(x0, x1, y0, y1)


def _taylor_scale_py(x, out):
    c, a0, a1, a2, a3, a4, a5 = x
    o0, o1, o2, o3, o4, o5 = out
    for i in range(o0.size):
        o0[i], o1[i] = _scale1(c[i], a0[i], a1[i])
        o2[i], o3[i] = _scale1(c[i], a2[i], a3[i])
        o4[i], o5[i] = _scale1(c[i], a4[i], a5[i])


def _taylor_square_py(x, out):
    a0, a1, a2, a3, a4, a5 = x
    o0, o1, o2, o3, o4, o5 = out
    for i in range(o0.size):
        o0[i], o1[i] = _square1(a0[i], a1[i])
        x0, x1 = _mul1(a0[i], a1[i], a2[i], a3[i])  # v v'
        o2[i], o3[i] = _scale1(2.0, x0, x1)
        x0, x1 = _square1(a2[i], a3[i])  # v'^2
        y0, y1 = _mul1(a0[i], a1[i], a4[i], a5[i])  # v v''
        x0, x1 = _add1(x0, x1, y0, y1)
        o4[i], o5[i] = _scale1(2.0, x0, x1)


def _taylor_compose_py(x, out):
    f0, f1, g0, g1, a0, a1, b0, b1 = x
    o0, o1, o2, o3 = out
    # h(x)' = h'(x) x', h(x)'' = h''(x) x'^2 + h'(x) x'' (f: h', g: h'', a: x', b: x'')
    for i in range(o0.size):
        o0[i], o1[i] = _mul1(f0[i], f1[i], a0[i], a1[i])
        x0, x1 = _square1(a0[i], a1[i])
        x0, x1 = _mul1(g0[i], g1[i], x0, x1)
        y0, y1 = _mul1(f0[i], f1[i], b0[i], b1[i])
        o2[i], o3[i] = _add1(x0, x1, y0, y1)


def _taylor_sqrt_py(x, out):
    a0, a1, a2, a3, a4, a5 = x
    o0, o1, o2, o3, o4, o5 = out
    # Taylor.sqrt: the root of the value's ends, h' = 1 / (2 sqrt) and h'' = -1 / (4 x
    # sqrt) at the ends where the value is positive (unbounded elsewhere), each rounded
    # outwards, then the chain rule (as _taylor_compose_py)
    for i in range(o0.size):
        lo, hi = a0[i], a1[i]
        # np.sqrt(np.maximum(x, 0.0)): NaN stays NaN, a zero of either sign gives +0
        r_lo = math.sqrt(lo if lo > 0.0 or lo != lo else 0.0)
        r_hi = math.sqrt(hi if hi > 0.0 or hi != hi else 0.0)
        o0[i], o1[i] = _clean1(r_lo, r_hi)
        if lo > 0:
            f0, f1 = 0.5 / r_hi, 0.5 / r_lo
            g0, g1 = -0.25 / (lo * r_lo), -0.25 / (hi * r_hi)
        else:
            f0, f1, g0, g1 = -math.inf, math.inf, -math.inf, math.inf
        f0, f1 = _clean1(f0, f1)
        g0, g1 = _clean1(g0, g1)
        o2[i], o3[i] = _mul1(f0, f1, a2[i], a3[i])
        x0, x1 = _square1(a2[i], a3[i])
        x0, x1 = _mul1(g0, g1, x0, x1)
        y0, y1 = _mul1(f0, f1, a4[i], a5[i])
        o4[i], o5[i] = _add1(x0, x1, y0, y1)


def _taylor_choose_py(x, out):
    lo, hi, a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5 = x
    o0, o1, o2, o3, o4, o5 = out
    # a where the decider [lo, hi] is >= 0, b where < 0, their hull where undecided
    for i in range(o0.size):
        positive, negative = lo[i] >= 0, hi[i] < 0
        o0[i], o1[i] = _pick1(positive, negative, a0[i], a1[i], b0[i], b1[i])
        o2[i], o3[i] = _pick1(positive, negative, a2[i], a3[i], b2[i], b3[i])
        o4[i], o5[i] = _pick1(positive, negative, a4[i], a5[i], b4[i], b5[i])


def _kernel(name: str):
    """The numba-compiled loop ``name`` (compiled and cached on first use)."""
    if name not in _COMPILED:
        with _LOCK:
            if name not in _COMPILED:
                from numba import njit

                # the element operations first: numba resolves a callee's global name
                # when it compiles the caller
                for element in _ELEMENTS:
                    if element not in _COMPILED:
                        compiled = njit(cache=True, nogil=True, inline="always")(globals()[element])
                        _COMPILED[element] = globals()[element] = compiled
                options = _OPTIONS.get(name, {})
                _COMPILED[name] = njit(cache=True, nogil=True, **options)(globals()[f"_{name}_py"])
    return _COMPILED[name]


_OPTIONS = {"taylor_sqrt": {"error_model": "numpy"}}  # x / 0 is +-inf (unselected), no raise


def apply(name: str, *operands, outputs: int = 2):
    """The ``outputs`` result arrays (``(lo, hi)`` of an interval operation, the six
    ends of a Taylor one) of the compiled operation ``name`` on broadcast operands,
    or None.

    None where the numpy path runs: numba off, or every operand a scalar.
    """
    if not kernels.available():
        return None
    arrays = [np.asarray(x, dtype=float) for x in operands]
    shapes = {a.shape for a in arrays if a.ndim}
    if not shapes:
        return None
    if len(shapes) == 1 and all(a.flags.c_contiguous for a in arrays):
        # the common case (operands of one shape, or scalars): views, no broadcast
        # machinery, which costs more than the loop on a chunk of pieces
        (shape,) = shapes
        size = arrays[0].size if arrays[0].ndim else math.prod(shape)
        flat = [a.reshape(-1) if a.ndim else np.full(size, a) for a in arrays]
    else:
        arrays = np.broadcast_arrays(*arrays)
        shape = arrays[0].shape
        flat = [np.ascontiguousarray(a).reshape(-1) for a in arrays]
    results = [np.empty(flat[0].size) for _ in range(outputs)]
    if name.startswith("taylor_"):
        # a Taylor operation takes its operands' ends and its results' as two tuples
        _kernel(name)(tuple(flat), tuple(results))
    else:
        _kernel(name)(*flat, *results)
    return tuple(x.reshape(shape) for x in results)
