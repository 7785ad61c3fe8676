# SPDX-License-Identifier: MIT
"""Enclosures for the certified lower bound: interval Taylor numbers and spline boxes.

The cell bounds of :mod:`~hevopt.comparisons.lower_bound.stage` need, over each
cell, a proved range of the stage cost and of its second derivative along one
direction. Both come from evaluating the model's own expressions (the CVT loss,
the parametric maps, the battery step) on :class:`Taylor` numbers instead of
floats: each carries an interval for its value, its first and its second
derivative with respect to one parameter (the CVT ratio, or the torque fraction
``theta``) over a box of parameters.

Lemma (interval Taylor arithmetic). If ``x`` and ``y`` enclose the values and
first two derivatives of two C2 functions over a box, the results of ``+``,
``-``, ``*``, ``/``, ``sqrt``, ``tanh`` and squaring enclose those of the sum,
difference, product, quotient, ... over the same box. *Proof sketch*: the
chain and product rules (``(fg)'' = f''g + 2f'g' + fg''``, ``h(f)'' = h''(f)
f'^2 + h'(f) f''``) applied to interval arithmetic, which encloses the range of
every elementary operation over its argument intervals (each bound of ``h``,
``h'``, ``h''`` is taken at the ends of monotone pieces). Every computed end is
moved outwards by ``2^-51`` of its size (at least two units in the last place;
``tanh`` is within one ulp in libm, the other operations correctly rounded), so
the float64 rounding of the arithmetic cannot shrink an enclosure.

Lemma (convex hull of a B-spline). A tensor-product B-spline on a box is a
convex combination of the coefficients whose basis functions do not vanish on
the box, so its range there lies between their least and greatest value; its
partial derivatives are B-splines of one degree less whose coefficients are
differences of the original ones (de Boor), so the same holds for them.
:class:`~hevopt.comparisons.lower_bound.bspline_box.SplineBoxes` answers both
for many boxes at once (a table of the coefficient extremes per knot span and a
sparse range-minimum table over the spans). Only a spline of degree >= 2 along
an axis has a bounded second derivative along it; along a lower degree it is
reported unbounded.

Where a second derivative is not bounded (a square root at 0, a reciprocal
around 0, a spline of degree 1) the derivative intervals are infinite, and
where an operation is undefined (``inf - inf``) an end is NaN, which every
consumer reads as unknown (a comparison with NaN is False: not decided, not
bounded, not empty; a spline box with a NaN end is the whole domain). The
cell then falls back to bounds that do not need the missing part.
"""

from __future__ import annotations

import numpy as np

# the outward step (WIDEN: relative, TINY: where the result is 0 or subnormal) is
# defined with the compiled operations that repeat these ones element by element
from hevopt.comparisons.lower_bound.fused import TINY, WIDEN, apply

INF = np.inf


def _clean(lo, hi):
    """Outward-rounded interval (a NaN end stays NaN: unknown, see the module docstring)."""
    # NaN (inf - inf, 0 * inf) means "unknown" from here on: every consumer of an
    # enclosure treats a NaN end as unbounded (comparisons with NaN are False)
    fused = apply("clean", lo, hi)
    if fused is not None:
        return fused
    # the same operations as lo - (|lo| WIDEN + TINY), with one temporary per end
    step_lo, step_hi = np.abs(lo), np.abs(hi)
    if np.ndim(step_lo) == 0 or np.ndim(step_hi) == 0:
        return lo - (step_lo * WIDEN + TINY), hi + (step_hi * WIDEN + TINY)
    np.multiply(step_lo, WIDEN, out=step_lo)
    np.add(step_lo, TINY, out=step_lo)
    np.multiply(step_hi, WIDEN, out=step_hi)
    np.add(step_hi, TINY, out=step_hi)
    return np.subtract(lo, step_lo, out=step_lo), np.add(hi, step_hi, out=step_hi)


def widen(lo, hi):
    """``[lo, hi]`` rounded outwards, as every computed enclosure end (see the module docstring)."""
    return _clean(lo, hi)


def iadd(a, b):
    fused = apply("add", a[0], a[1], b[0], b[1])
    if fused is not None:
        return fused
    return _clean(a[0] + b[0], a[1] + b[1])


def isub(a, b):
    fused = apply("sub", a[0], a[1], b[0], b[1])
    if fused is not None:
        return fused
    return _clean(a[0] - b[1], a[1] - b[0])


def ineg(a):
    return -a[1], -a[0]


def imul(a, b):
    fused = apply("mul", a[0], a[1], b[0], b[1])
    if fused is not None:
        return fused
    with np.errstate(invalid="ignore"):
        p = (a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1])
    shape = np.shape(p[0])
    if len(shape) == 0 or any(np.shape(x) != shape for x in p):
        lo = np.minimum(np.minimum(p[0], p[1]), np.minimum(p[2], p[3]))
        hi = np.maximum(np.maximum(p[0], p[1]), np.maximum(p[2], p[3]))
        return _clean(lo, hi)
    # the same minima and maxima, written into the products (fewer temporaries)
    lo, low_pair = np.minimum(p[0], p[1]), np.minimum(p[2], p[3])
    hi, high_pair = np.maximum(p[0], p[1], out=p[0]), np.maximum(p[2], p[3], out=p[2])
    return _clean(np.minimum(lo, low_pair, out=lo), np.maximum(hi, high_pair, out=hi))


def iscale(a, c):
    """``c a`` for a point value (array) ``c``."""
    c = np.asarray(c, dtype=float)
    fused = apply("scale", c, a[0], a[1])
    if fused is not None:
        return fused
    if c.ndim == 0:  # one factor: the same products without the selections
        if c == 0:
            shape = np.broadcast(a[0], a[1]).shape
            return np.zeros(shape), np.zeros(shape)
        with np.errstate(invalid="ignore"):
            lo, hi = (c * a[0], c * a[1]) if c >= 0 else (c * a[1], c * a[0])
        return _clean(lo, hi)
    with np.errstate(invalid="ignore"):
        lo = np.where(c >= 0, c * a[0], c * a[1])
        hi = np.where(c >= 0, c * a[1], c * a[0])
    lo, hi = _clean(lo, hi)
    # an exact zero factor (an engine-off flag) gives 0 even against an unbounded one
    return np.where(c == 0, 0.0, lo), np.where(c == 0, 0.0, hi)


def isq(a):
    """``a^2`` (not ``a * a``: the square of an interval around 0 starts at 0)."""
    fused = apply("square", a[0], a[1])
    if fused is not None:
        return fused
    lo2, hi2 = a[0] * a[0], a[1] * a[1]
    straddle = (a[0] < 0) & (a[1] > 0)
    lo = np.where(straddle, 0.0, np.minimum(lo2, hi2))
    return _clean(lo, np.maximum(lo2, hi2))


def ihull(a, b):
    return np.minimum(a[0], b[0]), np.maximum(a[1], b[1])


def point(x):
    x = np.asarray(x, dtype=float)
    return x, x


ZERO = (np.float64(0.0), np.float64(0.0))


class Taylor:
    """Value, first and second derivative along one parameter, each as an interval.

    ``v``, ``d``, ``dd`` are pairs ``(lo, hi)`` of broadcastable arrays. Supports
    the arithmetic and the numpy functions the model's expressions use
    (``sqrt``, ``tanh``, ``maximum``/``minimum``), so the model's own methods
    evaluate on it (see the module docstring).
    """

    __array_priority__ = 1000

    def __init__(self, v, d=ZERO, dd=ZERO):
        self.v, self.d, self.dd = v, d, dd

    @classmethod
    def variable(cls, lo, hi) -> Taylor:
        """The parameter itself over ``[lo, hi]`` (derivative 1)."""
        return cls((np.asarray(lo, float), np.asarray(hi, float)), point(1.0), ZERO)

    @classmethod
    def constant(cls, lo, hi=None) -> Taylor:
        """A quantity that does not depend on the parameter, in ``[lo, hi]``."""
        hi = lo if hi is None else hi
        return cls((np.asarray(lo, float), np.asarray(hi, float)), ZERO, ZERO)

    @classmethod
    def of_ends(cls, ends) -> Taylor:
        """From the six ends ``(v_lo, v_hi, d_lo, d_hi, dd_lo, dd_hi)``."""
        return cls(tuple(ends[0:2]), tuple(ends[2:4]), tuple(ends[4:6]))

    def ends(self) -> tuple:
        """The six ends ``(v_lo, v_hi, d_lo, d_hi, dd_lo, dd_hi)``."""
        return (*self.v, *self.d, *self.dd)

    @property
    def lo(self):
        return self.v[0]

    @property
    def hi(self):
        return self.v[1]

    def within(self, low, high) -> Taylor:
        """The same enclosure with its value interval cut to ``[low, high]``.

        For a quantity known to lie there (for example a convex combination of
        two enclosed ones): interval arithmetic overestimates, the fact does not.
        """
        return Taylor((np.maximum(self.v[0], low), np.minimum(self.v[1], high)), self.d, self.dd)

    def second_bounded(self):
        """Where both derivative intervals are finite."""
        return np.isfinite(self.d[0]) & np.isfinite(self.d[1]) & np.isfinite(self.dd[1])

    # arithmetic -----------------------------------------------------------------------
    def __add__(self, other):
        if not isinstance(other, Taylor):
            return Taylor(iadd(self.v, point(other)), self.d, self.dd)
        fused = apply("taylor_add", *self.ends(), *other.ends(), outputs=6)
        if fused is not None:
            return Taylor.of_ends(fused)
        return Taylor(iadd(self.v, other.v), iadd(self.d, other.d), iadd(self.dd, other.dd))

    __radd__ = __add__

    def __neg__(self):
        return Taylor(ineg(self.v), ineg(self.d), ineg(self.dd))

    def __sub__(self, other):
        return self + (-other if isinstance(other, Taylor) else -np.asarray(other, float))

    def __rsub__(self, other):
        return (-self) + other

    def __mul__(self, other):
        if not isinstance(other, Taylor):
            c = np.asarray(other, dtype=float)
            fused = apply("taylor_scale", c, *self.ends(), outputs=6)
            if fused is not None:
                return Taylor.of_ends(fused)
            return Taylor(iscale(self.v, c), iscale(self.d, c), iscale(self.dd, c))
        if other is self:
            return self.square()
        fused = apply("taylor_mul", *self.ends(), *other.ends(), outputs=6)
        if fused is not None:
            return Taylor.of_ends(fused)
        v = imul(self.v, other.v)
        d = iadd(imul(self.d, other.v), imul(self.v, other.d))
        cross = imul(self.d, other.d)
        dd = iadd(iadd(imul(self.dd, other.v), iadd(cross, cross)), imul(self.v, other.dd))
        return Taylor(v, d, dd)

    __rmul__ = __mul__

    def __truediv__(self, other):
        if not isinstance(other, Taylor):
            return self * (1.0 / np.asarray(other, float))
        return self * other.reciprocal()

    def __rtruediv__(self, other):
        return self.reciprocal() * other

    def __pow__(self, exponent):
        if exponent != 2:
            raise ValueError("Taylor: only the square is supported")
        return self.square()

    def square(self):
        fused = apply("taylor_square", *self.ends(), outputs=6)
        if fused is not None:
            return Taylor.of_ends(fused)
        v = isq(self.v)
        d = iscale(imul(self.v, self.d), 2.0)
        dd = iscale(iadd(isq(self.d), imul(self.v, self.dd)), 2.0)
        return Taylor(v, d, dd)

    def _compose(self, f0, f1, f2):
        """``h(self)`` from enclosures ``f0, f1, f2`` of ``h, h', h''`` over ``self.v``."""
        fused = apply("taylor_compose", *f1, *f2, *self.d, *self.dd, outputs=4)
        if fused is not None:
            return Taylor(f0, fused[0:2], fused[2:4])
        d = imul(f1, self.d)
        dd = iadd(imul(f2, isq(self.d)), imul(f1, self.dd))
        return Taylor(f0, d, dd)

    def reciprocal(self):
        lo, hi = self.v
        safe = (lo > 0) | (hi < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            f0 = (np.where(safe, 1.0 / hi, -INF), np.where(safe, 1.0 / lo, INF))
            sq = isq(self.v)
            f1 = (np.where(safe, -1.0 / sq[0], -INF), np.where(safe, -1.0 / sq[1], INF))
            f2 = (np.where(safe, 2.0 / hi**3, -INF), np.where(safe, 2.0 / lo**3, INF))
        return self._compose(_clean(*f0), _clean(*f1), _clean(*f2))

    def sqrt(self):
        fused = apply("taylor_sqrt", *self.ends(), outputs=6)
        if fused is not None:
            return Taylor.of_ends(fused)
        lo, hi = self.v
        positive = lo > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            r_lo, r_hi = np.sqrt(np.maximum(lo, 0.0)), np.sqrt(np.maximum(hi, 0.0))
            f1 = (np.where(positive, 0.5 / r_hi, -INF), np.where(positive, 0.5 / r_lo, INF))
            f2 = (
                np.where(positive, -0.25 / (lo * r_lo), -INF),
                np.where(positive, -0.25 / (hi * r_hi), INF),
            )
        return self._compose(_clean(r_lo, r_hi), _clean(*f1), _clean(*f2))

    def tanh(self):
        t = _clean(*_clean(np.tanh(self.v[0]), np.tanh(self.v[1])))
        f1 = isub(point(1.0), isq(t))
        f2 = imul(iscale(t, -2.0), f1)
        return self._compose(t, f1, f2)

    def evaluate_table(self, table, args) -> Taylor:
        """A tabulated map of Taylor arguments (the hook of ``TableFunction.__call__``)."""
        # the boxes' module builds on this one's Taylor numbers
        from hevopt.comparisons.lower_bound.bspline_box import spline_boxes

        return spline_boxes(table.spline).compose(*[_as(a) for a in args])

    # numpy interoperation ---------------------------------------------------------------
    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        if method != "__call__" or kwargs:
            return NotImplemented
        unary = {np.sqrt: Taylor.sqrt, np.tanh: Taylor.tanh, np.negative: Taylor.__neg__}
        if ufunc in unary:
            return unary[ufunc](inputs[0])
        if ufunc is np.square:
            return inputs[0].square()
        a, b = inputs
        binary = {
            np.add: lambda: _as(a) + b,
            np.subtract: lambda: _as(a) - b,
            np.multiply: lambda: _as(a) * b,
            np.true_divide: lambda: _as(a) / b,
            np.maximum: lambda: maximum(a, b),
            np.fmax: lambda: maximum(a, b),
            np.minimum: lambda: minimum(a, b),
            np.fmin: lambda: minimum(a, b),
        }
        if ufunc in binary:
            return binary[ufunc]()
        return NotImplemented


def _as(x) -> Taylor:
    return x if isinstance(x, Taylor) else Taylor.constant(x)


def choose(decider: Taylor, when_nonnegative, otherwise) -> Taylor:
    """``when_nonnegative`` where ``decider >= 0``, else ``otherwise``, enclosed.

    Where the decider's value interval does not settle the sign, the result is
    the union of both branches for the value and each derivative (valid on every
    smooth piece) and the location of the switch is the caller's business (it
    is a kink); the derivative intervals are left finite for that reason only.
    """
    a, b = _as(when_nonnegative), _as(otherwise)
    fused = apply("taylor_choose", *decider.v, *a.ends(), *b.ends(), outputs=6)
    if fused is not None:
        return Taylor.of_ends(fused)
    pos, neg = decider.lo >= 0, decider.hi < 0

    def pick(x, y):
        lo = np.where(pos, x[0], np.where(neg, y[0], np.minimum(x[0], y[0])))
        hi = np.where(pos, x[1], np.where(neg, y[1], np.maximum(x[1], y[1])))
        return lo, hi

    return Taylor(pick(a.v, b.v), pick(a.d, b.d), pick(a.dd, b.dd))


def maximum(a, b) -> Taylor:
    """``max(a, b)``: a branch choice on ``a - b`` (a kink where they cross)."""
    a, b = _as(a), _as(b)
    out = choose(a - b, a, b)
    out.v = (np.maximum(a.lo, b.lo), np.maximum(a.hi, b.hi))
    return out


def minimum(a, b) -> Taylor:
    """``min(a, b)``: a branch choice on ``b - a``."""
    a, b = _as(a), _as(b)
    out = choose(b - a, a, b)
    out.v = (np.minimum(a.lo, b.lo), np.minimum(a.hi, b.hi))
    return out
