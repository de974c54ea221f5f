"""Figures of a sweep's results table: metric distributions, and metrics against each key.

Drawn on :class:`matplotlib.figure.Figure` with the Agg canvas: no global backend switch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from trms_sim.config import ConfigError
from trms_sim.sweep.results import read_results

__all__ = ["REPORT_METRICS", "report_plots", "safe_name"]

REPORT_METRICS = (
    ("rmse.x1", "RMSE x1 [rad]"),
    ("rmse.x2", "RMSE x2 [rad]"),
    ("iae.x1", "IAE x1 [rad·s]"),
    ("iae.x2", "IAE x2 [rad·s]"),
    ("overshoot_percent.x1", "overshoot x1 [%]"),
    ("overshoot_percent.x2", "overshoot x2 [%]"),
    ("d_rmse.d1", "d̂ RMSE d1 [rad/s²]"),
    ("d_rmse.d2", "d̂ RMSE d2 [rad/s²]"),
    ("saturation_fraction.u1", "saturated u1 [1]"),
    ("saturation_fraction.u2", "saturated u2 [1]"),
)
"""Metrics the report plots (column, axis label), where the table has finite values."""


def _floats(values: list[Any]) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], dtype=float)


def safe_name(key: str) -> str:
    """Return a varied key as a file-name part (any character but ``[A-Za-z0-9._-]`` is ``_``)."""
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in key)


@dataclass(frozen=True)
class _Table:
    """A sweep's results table as the report reads it: groups, ok runs and chosen metrics."""

    cols: dict[str, list[Any]]
    name: str
    several: bool  # more than one base experiment: groups are experiment/controller
    groups: list[str]
    gidx: np.ndarray  # each run's group index
    ok: np.ndarray  # each run ended ok
    chosen: list[tuple[str, str]]  # (column, axis label) of REPORT_METRICS with finite values


def report_plots(sweep_dir: str | Path, out_dir: str | Path | None = None) -> list[Path]:
    """Plot a sweep's saved table (headless: Agg, no pyplot): PNG files, returned in order written.

    * ``distributions.png``: box plots of each metric per controller (per experiment and
      controller when the sweep has several bases), over the runs that ended ``ok``;
    * ``vs_<key>.png`` per varied key: each metric against the key, one colour per
      controller; runs that diverged or failed are marked with a red x at the top.

    Args:
        sweep_dir: the sweep's output folder (holding ``results.parquet``).
        out_dir: where the PNGs go; ``<sweep_dir>/report`` by default.

    Raises:
        ConfigError: no readable results table in ``sweep_dir``.
    """
    cols, meta = read_results(sweep_dir)
    out = Path(out_dir) if out_dir is not None else Path(sweep_dir) / "report"
    out.mkdir(parents=True, exist_ok=True)
    n = len(cols.get("run_id", []))
    if n == 0:
        raise ConfigError(f"{sweep_dir}: results.parquet has no runs")
    t = _table(cols, meta.get("name", Path(sweep_dir).name))
    if not t.chosen:
        return []
    written = [_distributions(t, out / "distributions.png")]
    for key in meta.get("keys") or []:
        if key in cols:
            scale = meta.get("scales", {}).get(key, "linear")
            written.append(_against(t, key, scale, out / f"vs_{safe_name(key)}.png"))
    return written


def _table(cols: dict[str, list[Any]], name: str) -> _Table:
    """Return the report's view of the results columns ``cols`` of the sweep ``name``."""
    several = len(set(cols["experiment"])) > 1
    groups_of = [
        f"{e}/{c}" if several else c
        for e, c in zip(cols["experiment"], cols["controller"], strict=True)
    ]
    groups = list(dict.fromkeys(groups_of))
    ok = np.array([s == "ok" for s in cols["status"]])
    chosen = [
        (c, label)
        for c, label in REPORT_METRICS
        if c in cols and np.isfinite(_floats(cols[c])[ok]).any()
    ]
    gidx = np.array([groups.index(g) for g in groups_of])
    return _Table(cols, name, several, groups, gidx, ok, chosen)


def _grid(k: int) -> tuple[Figure, list[Any]]:
    """Return a headless figure with k axes, at most 4 a row (the spare ones hidden)."""
    ncols = min(4, k)
    nrows = math.ceil(k / ncols)
    fig = Figure(figsize=(4.2 * ncols, 3.4 * nrows))
    FigureCanvasAgg(fig)  # headless: Agg renders the PNG, no pyplot state involved
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax in axes.flat[k:]:
        ax.set_visible(False)
    return fig, list(axes.flat)


def _distributions(t: _Table, path: Path) -> Path:
    """Write the box plots of each chosen metric per group, over the ok runs, to ``path``."""
    ok, gidx, groups = t.ok, t.gidx, t.groups
    fig, axes = _grid(len(t.chosen))
    for ax, (c, label) in zip(axes, t.chosen, strict=False):
        y = _floats(t.cols[c])
        data = [y[ok & (gidx == g) & np.isfinite(y)] for g in range(len(groups))]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(groups) + 1), groups, rotation=20 if t.several else 0)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    counts = "; ".join(
        f"{g}: {int(np.sum(ok & (gidx == i)))}/{int(np.sum(gidx == i))} ok"
        for i, g in enumerate(groups)
    )
    fig.suptitle(f"{t.name}: metric distributions over the runs that ended ok ({counts})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _against(t: _Table, key: str, scale: str, path: Path) -> Path:
    """Write each chosen metric against the varied ``key`` (its ``scale``) to ``path``."""
    raw = t.cols[key]
    cats: list[str] | None = None
    if scale == "category" or not all(v is None or isinstance(v, int | float) for v in raw):
        cats = list(dict.fromkeys(str(v) for v in raw))
        x = np.array([cats.index(str(v)) for v in raw], dtype=float)
    else:
        x = _floats(raw)
    fig, axes = _grid(len(t.chosen))
    for ax, (c, label) in zip(axes, t.chosen, strict=False):
        _scatter_groups(ax, t, x, _floats(t.cols[c]), jittered=cats is not None)
        if cats is not None:
            ax.set_xticks(range(len(cats)), cats, rotation=20)
        elif scale == "log":
            ax.set_xscale("log")
        ax.set_xlabel(key, fontsize=8)
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", fontsize=8)
    fig.suptitle(f"{t.name}: metrics against {key}")
    fig.tight_layout(rect=(0, 0, 0.92, 1))
    fig.savefig(path, dpi=110)
    return path


def _scatter_groups(ax: Any, t: _Table, x: np.ndarray, y: np.ndarray, *, jittered: bool) -> None:
    """Scatter y against x per group (grid medians joined); mark the runs not ok in red."""
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    ok, groups = t.ok, t.groups
    for g, gname in enumerate(groups):
        sel = ok & (t.gidx == g)
        jitter = 0.08 * (g - (len(groups) - 1) / 2) if jittered else 0.0
        colour = colours[g % len(colours)]
        ax.scatter(x[sel] + jitter, y[sel], s=12, alpha=0.7, label=gname, color=colour)
        fin = sel & np.isfinite(y)
        ux = np.unique(x[fin])
        if 1 < len(ux) <= 30:  # a grid: join the per-value medians
            med = [np.median(y[fin & (x == u)]) for u in ux]
            ax.plot(ux + jitter, med, "-", lw=1, color=colour)
    bad = ~ok
    if bad.any():
        ax.plot(
            x[bad],
            np.ones(int(bad.sum())),
            "x",
            color="red",
            ms=6,
            transform=ax.get_xaxis_transform(),
            clip_on=False,
            label="diverged/failed",
        )
