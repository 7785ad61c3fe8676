# SPDX-License-Identifier: MIT
"""One function per tabulated map, the same on numpy and on CasADi.

A table (1-D: full-load curve, OCV, resistance; 2-D: fuel map, EM loss map) is
fitted once by a tensor-product **cubic interpolating B-spline** with not-a-knot
end conditions (degree ``min(3, n - 1)`` along an axis of ``n`` points). Why this
choice:

* it passes through every sample, so the table's own values are reproduced to
  round-off, and it reproduces any polynomial of degree <= 3 per axis exactly
  (a fuel map sampled from a Willans-type parametric map comes back unchanged);
* it is C2, which the NLP's exact Hessians need (a monotone PCHIP is only C1,
  and has no tensor-product form in two arguments);
* its knots and coefficients are handed unchanged to scipy (numpy side) and to
  ``casadi.Function.bspline`` (CasADi side), so both solvers see one function.

Between coarse samples a cubic can overshoot the straight line between them;
:meth:`TableFunction.fit_report` measures that (spline against the piecewise
linear interpolant at the cell midpoints) so a user sees it when a vehicle is
loaded.

Outside the table (policy ``extrapolation``):

* ``"infeasible"`` (default): the point lies outside the component's envelope;
  :meth:`TableFunction.margins` returns one margin per axis side (``>= 0``
  inside) that the model adds to the stage margins. The value there is the
  linear extension below, so that an NLP iterate outside stays finite and smooth.
* ``"linear"``: first-order extension from the edge, ``f(c) + grad f(c) . (x - c)``
  (plus the mixed term in 2-D), ``c`` the clamped point: C1 across the edge.
* ``"clamp"``: the edge value ``f(c)``, chosen explicitly.

``interpolation="linear"`` keeps piecewise (bi)linear interpolation on the numpy
side (an explicit DP-only choice); the CasADi side still evaluates the spline, so
the two solvers then see different maps and
:func:`hevopt.model.maps.vehicle_maps_differ_between_backends` says so.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hevopt import backend as bk

INTERPOLATIONS = ("spline", "linear")
"""``spline``: cubic B-spline on both backends; ``linear``: (bi)linear on numpy only."""

EXTRAPOLATIONS = ("infeasible", "clamp", "linear")
"""What a table means outside its grid (see the module docstring)."""


def fit_spline(axes: list[np.ndarray], values: np.ndarray, name: str) -> bk.TensorBSpline:
    """Tensor-product interpolating B-spline through ``values`` on the grid ``axes``.

    One 1-D not-a-knot fit per axis (degree ``min(3, n - 1)``), applied to the
    coefficient array axis by axis: the tensor product of the 1-D interpolation
    operators interpolates the grid.
    """
    # imported here: scipy.interpolate costs 0.2 s at start-up, and only tabulated maps
    # with spline interpolation need it (the default vehicle's maps are analytic)
    from scipy.interpolate import make_interp_spline

    coefficients = np.asarray(values, dtype=float)
    knots, degrees = [], []
    for axis, x in enumerate(axes):
        k = min(3, x.size - 1)
        fitted = make_interp_spline(x, coefficients, k=k, axis=axis)
        # scipy moves the fitted axis to the front of the coefficient array
        coefficients = np.moveaxis(fitted.c, 0, axis)
        knots.append(fitted.t)
        degrees.append(k)
    return bk.TensorBSpline(knots, coefficients, degrees, name)


class TableFunction:
    """A tabulated map as one function of 1 or 2 arguments on both backends.

    Parameters
    ----------
    axes : list of 1-D arrays
        Strictly increasing breakpoints, one array per argument (1 or 2).
    values : ndarray
        Samples, shape ``(len(axes[0]), ...)``.
    name : str
    interpolation : {"spline", "linear"}
    extrapolation : {"infeasible", "clamp", "linear"}
    """

    def __init__(
        self,
        axes,
        values,
        name: str,
        interpolation: str = "spline",
        extrapolation: str = "infeasible",
    ):
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"{name}: interpolation must be one of {INTERPOLATIONS}")
        if extrapolation not in EXTRAPOLATIONS:
            raise ValueError(f"{name}: extrapolation must be one of {EXTRAPOLATIONS}")
        self.axes = [np.asarray(a, dtype=float) for a in axes]
        self.values = np.asarray(values, dtype=float)
        self.name = name
        self.interpolation = interpolation
        self.extrapolation = extrapolation
        self.spline = fit_spline(self.axes, self.values, name)
        self._partials: dict[tuple[int, ...], bk.TensorBSpline] = {}
        if extrapolation != "clamp":
            for axis in range(len(self.axes)):
                self._partials[(axis,)] = self.spline.derivative(axis)
            if len(self.axes) == 2:
                self._partials[(0, 1)] = self._partials[(0,)].derivative(1)
        self._report: dict[str, Any] | None = None

    @property
    def lower(self) -> tuple[float, ...]:
        return tuple(float(a[0]) for a in self.axes)

    @property
    def upper(self) -> tuple[float, ...]:
        return tuple(float(a[-1]) for a in self.axes)

    def __call__(self, *args):
        if len(args) != len(self.axes):
            raise TypeError(f"{self.name}: takes {len(self.axes)} argument(s)")
        for a in args:
            # an enclosure type (the lower bound's interval arithmetic) evaluates the
            # spline itself from its coefficients: hand the table over
            hook = getattr(a, "evaluate_table", None)
            if hook is not None:
                return hook(self, args)
        symbolic = bk.is_symbolic(*args)
        if self.interpolation == "linear" and not symbolic:
            return linear_interpolate(self.axes, self.values, args, self.extrapolation == "clamp")
        value = self.spline(*args)
        if self.extrapolation == "clamp":
            return value
        if symbolic:
            return value + self._extension(args)
        # numpy: the extension is 0 inside, so evaluate it only where a point is outside
        arrays = np.broadcast_arrays(*[np.asarray(a, dtype=float) for a in args])
        outside = np.zeros(arrays[0].shape, dtype=bool)
        for a, lo, hi in zip(arrays, self.lower, self.upper, strict=True):
            outside |= (a < lo) | (a > hi)
        if not outside.any():
            return value
        value = np.array(value, dtype=float)
        value[outside] += self._extension([a[outside] for a in arrays])
        return value

    def _extension(self, args):
        """``grad f(c) . (x - c)`` (+ the mixed term in 2-D), ``c`` the clamped point."""
        offsets = [
            a - bk.fmin(bk.fmax(a, lo), hi)
            for a, lo, hi in zip(args, self.lower, self.upper, strict=True)
        ]
        total = 0.0
        for axes, partial in self._partials.items():
            term = partial(*args)
            for axis in axes:
                term = term * offsets[axis]
            total = total + term
        return total

    def margins(self, args, prefix: str, labels: tuple[str, ...]) -> dict[str, Any]:
        """Envelope margins ``x - x_0 >= 0``, ``x_n - x >= 0`` per axis (``infeasible`` only).

        Names are ``{prefix}_{label}_low`` and ``{prefix}_{label}_high``; under the
        ``clamp`` and ``linear`` policies a point outside the table is accepted and
        no margin is returned.
        """
        if self.extrapolation != "infeasible":
            return {}
        out = {}
        for arg, label, lo, hi in zip(args, labels, self.lower, self.upper, strict=True):
            out[f"{prefix}_{label}_low"] = arg - lo
            out[f"{prefix}_{label}_high"] = hi - arg
        return out

    def fit_report(self, names: tuple[str, ...] | None = None) -> dict[str, Any]:
        """How the spline relates to the table (numbers plain floats, ready for JSON).

        ``samples``: the spline against the table's own values at its grid points
        (an interpolant: round-off). ``between_samples``: the spline against the
        piecewise (bi)linear interpolant at every cell midpoint (and, in 2-D, the
        midpoints of the cell edges), i.e. how far the smooth curve bends away from
        the straight lines between coarse samples. Each has ``max_abs``,
        ``max_rel`` (``max_abs`` over the largest ``|value|`` of the table) and
        ``at`` (the argument values where ``max_abs`` occurs, keyed by ``names``).
        """
        if self._report is None:
            names = names or tuple(f"x{d}" for d in range(len(self.axes)))
            grid = np.meshgrid(*self.axes, indexing="ij")
            on_samples = self.spline(*grid) - self.values
            mids = [np.concatenate([x, 0.5 * (x[1:] + x[:-1])]) for x in self.axes]
            fine = np.meshgrid(*mids, indexing="ij")
            between = self.spline(*fine) - linear_interpolate(self.axes, self.values, fine)
            scale = float(np.max(np.abs(self.values))) or 1.0
            self._report = {
                "interpolation": self.interpolation,
                "extrapolation": self.extrapolation,
                "spline_degrees": list(self.spline.degrees),
                "grid_points": [int(x.size) for x in self.axes],
                "samples": _worst(on_samples, grid, names, scale),
                "between_samples": _worst(between, fine, names, scale),
                "backends_differ": self.interpolation == "linear",
            }
        return self._report


def linear_interpolate(axes, values, args, clamp: bool = False):
    """Piecewise (bi)linear interpolation on a grid (numpy); linear beyond the edge cells.

    ``clamp=True`` holds the edge value outside the grid instead.
    """
    arrays = np.broadcast_arrays(*[np.asarray(a, dtype=float) for a in args])
    weights = []
    for a, x in zip(arrays, axes, strict=True):
        i = np.clip(np.searchsorted(x, a, side="right") - 1, 0, x.size - 2)
        t = (a - x[i]) / (x[i + 1] - x[i])
        weights.append((i, np.clip(t, 0.0, 1.0) if clamp else t))
    z = np.asarray(values)
    if len(arrays) == 1:
        ((i, t),) = weights
        return (1 - t) * z[i] + t * z[i + 1]
    (i, tx), (j, ty) = weights
    return (
        (1 - tx) * (1 - ty) * z[i, j]
        + tx * (1 - ty) * z[i + 1, j]
        + (1 - tx) * ty * z[i, j + 1]
        + tx * ty * z[i + 1, j + 1]
    )


def _worst(deviation, points, names, scale) -> dict[str, Any]:
    index = np.unravel_index(int(np.argmax(np.abs(deviation))), deviation.shape)
    worst = float(np.abs(deviation[index]))
    return {
        "max_abs": worst,
        "max_rel": worst / scale,
        "at": {n: float(p[index]) for n, p in zip(names, points, strict=True)},
    }
