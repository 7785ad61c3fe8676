# SPDX-License-Identifier: MIT
"""Figures of solutions overlaid and of the fuel-versus-drivability trade-off.

The comparison figures follow the paper's figures 3, 4 and 13-17 (the paper:
:data:`~hevopt.comparisons.PAPER_REFERENCE`, Advances in Mechanical Engineering,
2019, doi:10.1177/1687814018824811): SOC, engine on/off, CVT ratio and its
rate, torque split factor and cumulative fuel, each over the cycle's speed
trace, one line per solution; and the vehicle jerk the ratio trajectory implies
through the driveline inertia (the paper's figures 5 and 6,
:mod:`hevopt.model.driveline`), with the comfort limit the replay used. The
trade-off figure is the paper's figure 11: fuel increase against engine events
and against the ratio-rate criterion.

Figures are drawn on :class:`matplotlib.figure.Figure` objects (no pyplot state),
so they work headless, in threads and in worker processes alike.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hevopt.solution import Solution

_STYLES = {
    "dp": {"color": "tab:blue", "linestyle": "-"},
    "nlp": {"color": "tab:red", "linestyle": "--"},
    "basic": {"color": "tab:gray", "linestyle": "-"},
}
_FALLBACK = ("tab:green", "tab:purple", "tab:orange", "tab:brown")
_LABELS = {"dp": "DP", "nlp": "NLP", "basic": "basic DP"}


def _style(label: str, index: int) -> dict:
    key = label.lower()
    for name, style in _STYLES.items():
        if key == name or key.startswith(name + " "):
            return dict(style)
    return {"color": _FALLBACK[index % len(_FALLBACK)], "linestyle": "-."}


def _name(label: str) -> str:
    return _LABELS.get(label.lower(), label)


def _figure(n_rows: int, title: str) -> tuple[Figure, list]:
    fig = Figure(figsize=(9.0, 2.2 + 2.0 * n_rows), layout="constrained")
    axes = fig.subplots(n_rows + 1, 1, sharex=True, height_ratios=[0.6] + [1.0] * n_rows)
    fig.suptitle(title)
    return fig, list(axes)


def _speed_panel(ax, solutions: Mapping[str, Solution]) -> None:
    first = next(iter(solutions.values()))
    t = np.asarray(first.time_s, dtype=float)
    speed = first.stages.get("speed_mps")
    if speed is not None and t.size == np.asarray(speed).size + 1:
        ax.step(t[:-1], np.asarray(speed) * 3.6, where="post", color="k", linewidth=0.8)
    ax.set_ylabel("speed\nkm/h")
    ax.grid(True, alpha=0.3)


def _stage_line(ax, solution: Solution, key: str, style: dict, label: str, offset=0.0):
    t = np.asarray(solution.time_s, dtype=float)
    y = solution.stages.get(key)
    if y is None or t.size != np.asarray(y).size + 1:
        return
    y = np.asarray(y, dtype=float)
    ax.step(t, np.append(y, y[-1]) + offset, where="post", label=label, linewidth=1.0, **style)


def _node_line(ax, solution: Solution, key: str, style: dict, label: str):
    t = np.asarray(solution.time_s, dtype=float)
    y = solution.nodes.get(key)
    if y is None or t.size != np.asarray(y).size:
        return
    ax.plot(t, y, label=label, linewidth=1.2, **style)


FIGURES = ("soc", "engine", "ratio", "split", "fuel", "jerk")
"""The overlay figures of :func:`comparison_figures`, in the order they are listed."""


def comparison_figures(
    solutions: Mapping[str, Solution],
    out_dir: str | Path,
    *,
    prefix: str = "",
    title: str = "",
    names: Sequence[str] = FIGURES,
) -> dict[str, Path]:
    """Write the overlay figures as PNG.

    Parameters
    ----------
    solutions : mapping of label to Solution
        Replayed solutions of one problem (same time grid), e.g. ``{"dp": ..., "nlp": ...}``.
    out_dir : str or Path
    prefix : str
        Prepended to the file names (e.g. ``"udds_"``).
    title : str
        Figure title prefix (default: the problem's cycle).
    names : sequence of str
        The figures to draw, of :data:`FIGURES` (default: all). Each is drawn on its
        own, so a subset drawn here and the rest elsewhere (another process) give the
        same files as one call.

    Returns
    -------
    dict
        ``{"soc", "engine", "ratio", "split", "fuel", "jerk"}`` (those of ``names``)
        to the PNG paths (``"jerk"`` when the solutions carry the replay's ``jerk_mps3``).
    """
    unknown = [name for name in names if name not in FIGURES]
    if unknown:
        raise ValueError(f"comparison_figures: unknown figure(s) {unknown}; known: {FIGURES}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    solutions = {k: s for k, s in solutions.items() if s.time_s.size and s.stages}
    if not solutions:
        return {}
    if not title:
        first = next(iter(solutions.values()))
        title = str(first.settings.get("problem", {}).get("cycle", ""))
    paths = {}
    for name in FIGURES:
        if name in names:
            path = _DRAW[name](solutions, out / f"{prefix}{name}.png", title)
            if path is not None:
                paths[name] = path
    return paths


def warm_up() -> None:
    """Load what a first figure loads (matplotlib, Agg, the fonts) ahead of the figures.

    For a worker process that will draw figures later: a figure of its own to an
    in-memory PNG, so that the first real figure costs what the others cost.
    """
    from io import BytesIO

    fig, (_, ax) = _figure(1, "warm-up")
    ax.step([0.0, 1.0], [0.0, 1.0], where="post", label="warm-up")
    _finish(fig, ax, BytesIO())


def _soc_figure(solutions: Mapping[str, Solution], path: Path, title: str) -> Path:
    fig, (ax0, ax) = _figure(1, f"{title}: state of charge")
    _speed_panel(ax0, solutions)
    for j, (label, s) in enumerate(solutions.items()):
        _node_line(ax, s, "soc", _style(label, j), _name(label))
    ax.set_ylabel("SOC")
    return _finish(fig, ax, path)


def _engine_figure(solutions: Mapping[str, Solution], path: Path, title: str) -> Path:
    items = list(solutions.items())
    fig, (ax0, ax) = _figure(1, f"{title}: engine on/off")
    _speed_panel(ax0, solutions)
    for j, (label, s) in enumerate(items):
        _stage_line(ax, s, "engine_on", _style(label, j), _name(label), offset=1.2 * j)
    ax.set_yticks([1.2 * j + 0.5 for j in range(len(items))], [_name(k) for k, _ in items])
    ax.set_ylabel("engine (one lane each:\nlow off, high on)")
    return _finish(fig, ax, path)


def _ratio_figure(solutions: Mapping[str, Solution], path: Path, title: str) -> Path:
    fig, (ax0, ax1, ax2) = _figure(2, f"{title}: CVT ratio and its rate")
    _speed_panel(ax0, solutions)
    for j, (label, s) in enumerate(solutions.items()):
        _stage_line(ax1, s, "ratio", _style(label, j), _name(label))
        _stage_line(ax2, s, "ratio_rate_per_s", _style(label, j), _name(label))
    ax1.set_ylabel("ratio i")
    ax2.set_ylabel("di/dt, 1/s")
    ax1.grid(True, alpha=0.3)
    ax1.legend(loc="upper right", fontsize="small")
    return _finish(fig, ax2, path)


def _split_figure(solutions: Mapping[str, Solution], path: Path, title: str) -> Path:
    fig, (ax0, ax) = _figure(1, f"{title}: torque split factor u = T_m / T_in")
    _speed_panel(ax0, solutions)
    for j, (label, s) in enumerate(solutions.items()):
        _stage_line(ax, s, "split", _style(label, j), _name(label))
    ax.set_ylabel("split factor u")
    return _finish(fig, ax, path)


def _fuel_figure(solutions: Mapping[str, Solution], path: Path, title: str) -> Path:
    fig, (ax0, ax) = _figure(1, f"{title}: cumulative fuel")
    _speed_panel(ax0, solutions)
    for j, (label, s) in enumerate(solutions.items()):
        _node_line(ax, s, "fuel_g", _style(label, j), _name(label))
    ax.set_ylabel("fuel, g")
    return _finish(fig, ax, path)


def jerk_figure(
    solutions: Mapping[str, Solution], path: str | Path, *, title: str = ""
) -> Path | None:
    """Vehicle jerk over time, one line per solution, with the comfort limit.

    Parameters
    ----------
    solutions : mapping of label to Solution
        Replayed solutions (``stages["jerk_mps3"]``, ``metrics["jerk_limit_mps3"]``).
    path : str or Path
        PNG file.
    title : str
        Figure title prefix.

    Returns
    -------
    Path or None
        ``None`` when no solution carries a jerk series (nothing is written).
    """
    items = [(k, s) for k, s in solutions.items() if "jerk_mps3" in s.stages]
    if not items:
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax0, ax) = _figure(1, f"{title}: vehicle jerk from the CVT ratio trajectory")
    _speed_panel(ax0, dict(items))
    for j, (label, s) in enumerate(items):
        m = s.metrics
        tag = f"{_name(label)} (max {m.get('jerk_max_mps3', float('nan')):.2f} m/s^3)"
        _stage_line(ax, s, "jerk_mps3", _style(label, j), tag)
    limits = {s.metrics.get("jerk_limit_mps3") for _, s in items} - {None}
    for limit in sorted(limits):
        for sign in (1.0, -1.0):
            ax.axhline(sign * limit, color="k", linestyle=":", linewidth=0.8)
    ax.set_ylabel("jerk, m/s^3\n(dotted: comfort limit)")
    return _finish(fig, ax, path)


def _jerk_figure(solutions: Mapping[str, Solution], path: Path, title: str) -> Path | None:
    return jerk_figure(solutions, path, title=title)


_DRAW = {
    "soc": _soc_figure,
    "engine": _engine_figure,
    "ratio": _ratio_figure,
    "split": _split_figure,
    "fuel": _fuel_figure,
    "jerk": _jerk_figure,
}


def _finish(fig: Figure, ax, path: Path) -> Path:
    ax.set_xlabel("time, s")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.savefig(path, dpi=110)
    return path


def tradeoff_figure(rows: Sequence[Mapping], path: str | Path) -> Path:
    """The paper's figure 11: fuel increase % against engine events and ratio-rate criterion.

    Parameters
    ----------
    rows : sequence of mapping
        Trade-off table rows with ``cycle``, ``alpha_g``, ``beta_g_s2``,
        ``fuel_increase_pct``, ``engine_events``, ``ratio_rate_ms`` and ``success``.
    path : str or Path
        PNG file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(11.0, 4.5), layout="constrained")
    ax_e, ax_r = fig.subplots(1, 2, sharey=True)
    cycles = list(dict.fromkeys(r["cycle"] for r in rows))
    markers = "osD^v<>p*"
    for j, cycle in enumerate(cycles):
        sel = [r for r in rows if r["cycle"] == cycle and r.get("success")]
        if not sel:
            continue
        inc = [r["fuel_increase_pct"] for r in sel]
        style = {"marker": markers[j % len(markers)], "linestyle": "none", "label": cycle}
        ax_e.plot([r["engine_events"] for r in sel], inc, **style)
        ax_r.plot([r["ratio_rate_ms"] for r in sel], inc, **style)
        for r in sel:
            tag = f"{r['alpha_g']:g}/{r['beta_g_s2']:g}"
            ax_e.annotate(tag, (r["engine_events"], r["fuel_increase_pct"]), fontsize=6)
            ax_r.annotate(tag, (r["ratio_rate_ms"], r["fuel_increase_pct"]), fontsize=6)
    ax_e.set_xlabel("engine on/off events")
    ax_r.set_xlabel("ratio-rate criterion (mean square di/dt), 1/s^2")
    ax_e.set_ylabel("fuel increase vs fuel-only DP, %")
    for ax in (ax_e, ax_r):
        ax.grid(True, alpha=0.3)
    ax_e.legend(title="cycle (labels: alpha/beta)", fontsize="small")
    fig.suptitle("Fuel versus drivability (exact DP; labels alpha g / beta g s^2)")
    fig.savefig(path, dpi=110)
    return path
