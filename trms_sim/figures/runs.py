"""Figures of saved runs, in the layout of the paper's Fig. 2–5, built from the ``.npz`` files.

A run folder is one ``<out>/<experiment>/`` written by :func:`trms_sim.experiment.run_experiment`:
one ``<controller>.npz`` trajectory per controller (and ``metrics.json``). Nothing is re-run:
every plotted sample is a sample of a saved trajectory.

Two figures per run folder:

- ``<experiment>_tracking``, the layout of Fig. 2 and Fig. 4: four stacked panels on one time
  axis, x1 with its reference (dashed), u1, x2 with its reference, u2; every controller of the
  folder on the same axes.
- ``<experiment>_disturbance``, the layout of Fig. 3 and Fig. 5: d1 and d2, the plant's true
  lumped disturbance (``d_true``) against each estimating controller's ``d_hat``.

A run that diverged is plotted up to its last step and its failure time is marked with a
dotted vertical line in its colour. Figures use :class:`matplotlib.figure.Figure` directly,
rendered by Agg, so no display and no pyplot state are involved.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from trms_sim.errors import BadInputError
from trms_sim.params import TABLE1
from trms_sim.trajectory import Trajectory

__all__ = [
    "ReportError",
    "RunSet",
    "load_run",
    "display_name",
    "controller_color",
    "failure_time",
    "tracking_figure",
    "disturbance_figure",
    "build_figures",
    "save_figure",
    "write_report",
    "check_runs",
    "config_differences",
    "FIGURE_KINDS",
    "FORMATS",
]

FIGURE_KINDS = ("tracking", "disturbance")
"""The figures built for every run folder, in this order."""
FORMATS = ("png", "svg")
"""The file formats every figure is written in."""

# Known controllers first, in the paper's order; any other label follows, sorted.
_ORDER = ("impc", "dob_mpc", "dob_mpc_offset_free")
_NAMES = {
    "impc": "IMPC",
    "dob_mpc": "DOB-MPC",
    "dob_mpc_offset_free": "DOB-MPC (offset-free)",
}
_COLORS = {"impc": "tab:blue", "dob_mpc": "tab:red", "dob_mpc_offset_free": "tab:green"}
# The offset-free variant often lies on top of the paper variant: dash it so both stay visible.
_STYLES = {"dob_mpc_offset_free": (0, (4, 2))}
_CYCLE = (
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
)
_DPI = 120


class ReportError(BadInputError, ValueError):
    """Bad input to the report; ``str(err)`` is one line that names the offending path."""


@dataclass
class RunSet:
    """The saved outputs of one run folder.

    Attributes:
        name: the experiment name (the folder's name), used in file names and titles.
        path: the folder.
        trajectories: controller label -> trajectory, known controllers first.
        metrics: the folder's ``metrics.json`` document, or None if absent or unreadable.
    """

    name: str
    path: Path
    trajectories: dict[str, Trajectory]
    metrics: dict[str, Any] | None = None

    @property
    def duration_s(self) -> float:
        """The intended run length [s]: the config's ``run.duration_s``, else the longest run."""
        lengths = [tr.n * tr.dt for tr in self.trajectories.values()]
        for tr in self.trajectories.values():
            text = tr.meta.get("config_toml") if isinstance(tr.meta, dict) else None
            if text:
                try:
                    lengths.append(float(tomllib.loads(text)["run"]["duration_s"]))
                except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
                    pass  # an odd config only loses the intended span, not the figure
        return max(lengths) if lengths else 0.0


def display_name(label: str) -> str:
    """Return the legend name of a controller label (``impc`` -> ``IMPC``; others unchanged)."""
    return _NAMES.get(label, label)


def controller_color(label: str, index: int = 0) -> str:
    """Return a fixed colour for a controller label; unknown labels take one by ``index``."""
    return _COLORS.get(label, _CYCLE[index % len(_CYCLE)])


def _sort_key(label: str) -> tuple[int, str]:
    return (_ORDER.index(label) if label in _ORDER else len(_ORDER), label)


def load_run(run_dir: str | Path) -> RunSet:
    """Load every ``.npz`` trajectory of a run folder.

    Args:
        run_dir: an ``<out>/<experiment>/`` folder written by ``trms run``.

    Raises:
        ReportError: the folder is missing, is not a folder, holds no ``.npz`` file, or a
            ``.npz`` file is not a saved trajectory; the message names the path.
    """
    path = Path(run_dir)
    if not path.exists():
        raise ReportError(f"{path}: no such directory")
    if not path.is_dir():
        raise ReportError(f"{path}: not a directory (give an <out>/<experiment>/ run folder)")
    files = sorted(path.glob("*.npz"))
    if not files:
        raise ReportError(f"{path}: no .npz trajectories in it (write them with `trms run`)")
    loaded: dict[str, Trajectory] = {}
    for f in files:
        try:
            loaded[f.stem] = Trajectory.load(f)
        except Exception as exc:  # any unreadable file is bad input, reported by name
            raise ReportError(
                f"{f}: not a saved trajectory ({exc.__class__.__name__}: {exc})".splitlines()[0]
            ) from None
    metrics = None
    mpath = path / "metrics.json"
    if mpath.is_file():
        try:
            metrics = json.loads(mpath.read_text())
        except (OSError, ValueError):
            metrics = None  # the figures need only the trajectories
    name = path.resolve().name
    order = sorted(loaded, key=_sort_key)
    return RunSet(name, path, {k: loaded[k] for k in order}, metrics)


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: value}


def _config_of(text: str | None) -> dict[str, Any] | None:
    if not text:
        return None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return None


def _comparable(cfg: dict[str, Any], label: str) -> dict[str, Any]:
    # What one trajectory was made with: the shared keys, and its own controller's entry only
    # (a folder's config lists every controller; a sweep run's only its own). The name is the
    # folder's and may legitimately differ from the name a trajectory was recorded under.
    own = [c for c in cfg.get("controllers", []) if c.get("label", c.get("type")) == label]
    flat = _flatten({k: v for k, v in cfg.items() if k not in ("controllers", "name")})
    flat.update(_flatten(own[0] if own else {}, f"controllers.{label}"))
    return flat


def config_differences(run: RunSet) -> list[str]:
    """Return one line per trajectory of a folder made with a config unlike the folder's.

    Each ``.npz`` carries the resolved config of the run that made it; the folder's reference is
    its ``config.toml`` (else its first trajectory). Keys are compared one by one, each
    trajectory on the shared keys and its own controller's entry; a line names the file and up
    to three differing keys with both values.
    """
    ref_path = run.path / "config.toml"
    ref_name = str(ref_path)
    ref = None
    if ref_path.is_file():
        try:
            ref = _config_of(ref_path.read_text())
        except OSError:
            ref = None
    lines = []
    for label, tr in run.trajectories.items():
        cfg = _config_of(tr.meta.get("config_toml") if isinstance(tr.meta, dict) else None)
        if cfg is None:
            continue
        if ref is None:
            ref, ref_name = cfg, str(run.path / f"{label}.npz")
            continue
        mine, theirs = _comparable(cfg, label), _comparable(ref, label)
        keys = sorted(k for k in mine.keys() | theirs.keys() if mine.get(k) != theirs.get(k))
        if keys:
            shown = "; ".join(
                f"{k}: {mine.get(k, '(unset)')!r} vs {theirs.get(k, '(unset)')!r}" for k in keys[:3]
            )
            more = f"; and {len(keys) - 3} more keys differ" if len(keys) > 3 else ""
            lines.append(
                f"warning: {run.path / (label + '.npz')} was made with a different config than "
                f"{ref_name}: {shown}{more}"
            )
    return lines


def check_runs(runs: Sequence[RunSet]) -> list[str]:
    """Check run folders reported together; return warning lines, one per problem.

    Warns when a folder's trajectories were made with different configs
    (:func:`config_differences`) and when a folder holds an interrupted run.

    Raises:
        ReportError: two folders with the same name (their figures would overwrite each other
            and their titles could not be told apart).
    """
    seen: dict[str, Path] = {}
    for run in runs:
        if run.name in seen:
            raise ReportError(
                f"{run.path} and {seen[run.name]} are both named {run.name!r}: report them in "
                "separate commands, or rename one folder"
            )
        seen[run.name] = run.path
    lines = []
    for run in runs:
        lines += config_differences(run)
        stopped = (run.metrics or {}).get("interrupted")
        if isinstance(stopped, dict):
            lines.append(
                f"warning: {run.path} is an interrupted run: {stopped.get('controller')} "
                f"stopped at t = {stopped.get('t_s')} s and is left out"
            )
    return lines


def _select(run: RunSet, controllers: Sequence[str] | None) -> dict[str, Trajectory]:
    if controllers is None:
        return dict(run.trajectories)
    missing = [c for c in controllers if c not in run.trajectories]
    if missing:
        raise ReportError(
            f"{run.path}: no {missing[0]}.npz; the folder has {list(run.trajectories)}"
        )
    return {c: run.trajectories[c] for c in controllers}


def failure_time(tr: Trajectory) -> float | None:
    """Return the time a diverged run stopped [s], or None for a run that completed.

    The time is read from the failure message (``"t = 1.234 s: ..."``) when it has one, else it
    is the end of the last saved step.
    """
    if tr.status == "ok":
        return None
    m = re.match(r"\s*t = ([-+0-9.eE]+) s", tr.failure or "")
    if m:
        try:
            return float(m.group(1))
        except ValueError:
            pass
    return float(tr.t[-1] + tr.dt) if tr.n else 0.0


def _mark_failures(axes: Sequence[Axes], trajs: dict[str, Trajectory]) -> None:
    # The failure time is drawn in every panel so a truncated curve is never mistaken for a
    # run that simply ended; only the first panel labels it, to keep one legend entry.
    for i, (label, tr) in enumerate(trajs.items()):
        tf = failure_time(tr)
        if tf is None:
            continue
        for j, ax in enumerate(axes):
            ax.axvline(
                tf,
                color=controller_color(label, i),
                ls=":",
                lw=1.6,
                gid=f"{label}/failure",
                label=f"{display_name(label)} diverged at t = {tf:.3f} s" if j == 0 else None,
            )


def _apply_window(axes: Sequence[Axes], t_range: tuple[float, float] | None, t_end: float) -> None:
    if t_range is None:
        axes[0].set_xlim(0.0, t_end)
        return
    t0, t1 = t_range
    axes[0].set_xlim(t0, t1)
    # Rescale y to the samples inside the window; autoscaling would use the whole run.
    for ax in axes:
        lo, hi = np.inf, -np.inf
        for line in ax.get_lines():
            if line.get_gid() in (None, "limit") or str(line.get_gid()).endswith("/failure"):
                continue
            x = np.asarray(line.get_xdata(), dtype=float)
            y = np.asarray(line.get_ydata(), dtype=float)
            sel = (x >= t0) & (x <= t1) & np.isfinite(y)
            if sel.any():
                lo, hi = min(lo, float(y[sel].min())), max(hi, float(y[sel].max()))
        if np.isfinite(lo):
            pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.05
            ax.set_ylim(lo - pad, hi + pad)


def _new_figure(panels: int, height: float) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=(8.0, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)  # headless: Agg renders PNG; savefig picks SVG by the suffix
    axes = list(np.atleast_1d(fig.subplots(panels, 1, sharex=True)))
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.5)
    return fig, axes


def input_range(tr: Trajectory) -> tuple[tuple[tuple[float, float], tuple[float, float]], str]:
    """Return a run's input limits ((u1_low, u2_low), (u1_high, u2_high)) and their unit.

    From the run's record (``meta["input_limits"]``, ``meta["input_unit"]``: ±2.5 V on the rig
    driven by its voltages); a trajectory saved without them is the paper's, ±15 N (Table 1).
    """
    meta = tr.meta if isinstance(tr.meta, dict) else {}
    lim = meta.get("input_limits")
    if lim is None:
        lo, hi = float(TABLE1.u_min), float(TABLE1.u_max)
        return ((lo, lo), (hi, hi)), "N"
    low = (float(lim[0][0]), float(lim[0][1]))
    high = (float(lim[1][0]), float(lim[1][1]))
    return (low, high), tr.input_unit


def tracking_figure(
    run: RunSet,
    controllers: Sequence[str] | None = None,
    t_range: tuple[float, float] | None = None,
    title: str | None = None,
) -> Figure:
    """Plot the layout of the paper's Fig. 2 / Fig. 4: x1 and r1, u1, x2 and r2, u2 over t.

    Args:
        run: the loaded run folder.
        controllers: labels to plot (default: every ``.npz`` of the folder).
        t_range: (t0, t1) [s] to zoom on; default the whole intended run.
        title: figure title; default names the experiment and the layout.

    Returns:
        The figure. Its lines carry gids: ``reference/x1``, ``<label>/x1``, ``<label>/u1``,
        ``reference/x2``, ``<label>/x2``, ``<label>/u2``, ``limit`` (±u_max), and
        ``<label>/failure`` for a diverged run. Angles in rad, time in s; the plotted u is
        the input the rotors got (``u_applied``), in the plant's own unit with its own limits
        (:func:`input_range`: ±15 N on the paper's plant, ±2.5 V on the rig).
    """
    trajs = _select(run, controllers)
    fig, axes = _new_figure(4, 9.0)
    # The reference is the same for every controller of a folder; take it from the longest
    # run so a diverged one does not cut it short.
    ref = max(trajs.values(), key=lambda tr: tr.n)
    lims, unit = input_range(ref)
    for axis in range(2):
        ax_x, ax_u = axes[2 * axis], axes[2 * axis + 1]
        ax_x.plot(
            ref.t,
            ref.r[:, axis],
            color="k",
            ls="--",
            lw=1.0,
            gid=f"reference/x{axis + 1}",
            label=f"reference $r_{axis + 1}$",
        )
        for i, (label, tr) in enumerate(trajs.items()):
            c = controller_color(label, i)
            name = display_name(label)
            ls = _STYLES.get(label, "-")
            ax_x.plot(
                tr.t, tr.x[:, axis], color=c, ls=ls, lw=1.2, gid=f"{label}/x{axis + 1}", label=name
            )
            ax_u.plot(
                tr.t,
                tr.u_applied[:, axis],
                color=c,
                ls=ls,
                lw=1.0,
                gid=f"{label}/u{axis + 1}",
                label=name,
            )
        lo, hi = lims[0][axis], lims[1][axis]
        if np.isfinite(lo) and np.isfinite(hi):  # a plant without saturation has none to draw
            for lim in (lo, hi):
                ax_u.axhline(lim, color="0.5", ls="-.", lw=0.7, gid="limit")
            margin = 0.05 * (hi - lo)  # 10 % of each half-range, as ±16.5 N about ±15 N
            ax_u.set_ylim(lo - margin, hi + margin)
        ax_x.set_ylabel(f"$x_{axis + 1}$ [rad]")
        ax_u.set_ylabel(f"$u_{axis + 1}$ [{unit}]")
    _mark_failures(axes, trajs)
    axes[-1].set_xlabel("$t$ [s]")
    for ax in (axes[0], axes[2]):
        ax.legend(loc="best", fontsize=8, framealpha=0.85)
    _apply_window(axes, t_range, run.duration_s)
    fig.suptitle(
        title or f"{run.name}: tracking (layout of Fig. 2/4): $x_1$, $u_1$, $x_2$, $u_2$",
        fontsize=10,
    )
    return fig


def disturbance_figure(
    run: RunSet,
    controllers: Sequence[str] | None = None,
    t_range: tuple[float, float] | None = None,
    title: str | None = None,
) -> Figure:
    """Plot the layout of the paper's Fig. 3 / Fig. 5: true and estimated d1, d2 over t.

    The true lumped disturbance is each run's ``d_true`` (physics rate), the estimate its
    controller's ``d_hat`` (control rate), both in rad/s². With one estimating controller the
    true d is black and the estimate dashed in the controller's colour; with several, each run's
    true d is a light solid line and its estimate dashed, both in the controller's colour. A
    folder with no estimating controller shows the true d of every run and says so.

    Args:
        run: the loaded run folder.
        controllers: labels to plot (default: every ``.npz`` of the folder).
        t_range: (t0, t1) [s] to zoom on; default the whole intended run.
        title: figure title; default names the experiment and the layout.

    Returns:
        The figure; line gids ``<label>/d1_true``, ``<label>/d1_hat`` (and d2), and
        ``<label>/failure`` for a diverged run.
    """
    trajs = _select(run, controllers)
    fig, axes = _new_figure(2, 5.5)
    estimators = {k: tr for k, tr in trajs.items() if tr.d_hat is not None}
    shown = estimators or trajs
    single = len(estimators) == 1
    for axis, ax in enumerate(axes):
        for i, (label, tr) in enumerate(trajs.items()):
            if label not in shown:
                continue
            c = controller_color(label, i)
            name = display_name(label)
            true_kw: dict[str, Any] = {"color": "k", "lw": 1.4} if single else {"color": c}
            if not single:
                true_kw.update(lw=2.2, alpha=0.35)
            ax.plot(
                tr.t,
                tr.d_true[:, axis],
                gid=f"{label}/d{axis + 1}_true",
                label=f"true $d_{axis + 1}$" + ("" if single else f" ({name} run)"),
                **true_kw,
            )
            d_hat = tr.d_hat
            if d_hat is not None:
                ax.plot(
                    tr.t_ctrl,
                    d_hat[:, axis],
                    color=c,
                    ls="--",
                    lw=1.2,
                    gid=f"{label}/d{axis + 1}_hat",
                    label=f"estimated $\\hat d_{axis + 1}$ ({name})",
                )
        ax.set_ylabel(f"$d_{axis + 1}$ [rad/s$^2$]")
    if not estimators:
        axes[0].text(
            0.01,
            0.97,
            "no controller in this folder estimates d; true d only",
            transform=axes[0].transAxes,
            va="top",
            fontsize=8,
        )
    _mark_failures(axes, trajs)
    for ax in axes:  # after the failure marks, so the legend names them too
        ax.legend(loc="best", fontsize=8, framealpha=0.85)
    axes[-1].set_xlabel("$t$ [s]")
    _apply_window(axes, t_range, run.duration_s)
    fig.suptitle(
        title or f"{run.name}: lumped disturbance, true vs estimated (layout of Fig. 3/5)",
        fontsize=10,
    )
    return fig


def build_figures(run: RunSet, controllers: Sequence[str] | None = None) -> dict[str, Figure]:
    """Return every figure of a run folder by kind (:data:`FIGURE_KINDS`)."""
    return {
        "tracking": tracking_figure(run, controllers),
        "disturbance": disturbance_figure(run, controllers),
    }


def save_figure(fig: Figure, stem: Path) -> list[Path]:
    """Write a figure as ``<stem>.png`` and ``<stem>.svg``; return the paths written.

    The files carry no creation date and the SVG ids a fixed salt, so regenerating unchanged
    data gives identical files (no churn in the docs).
    """
    import matplotlib

    from trms_sim.errors import OutputError

    try:
        stem.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError as exc:
        raise OutputError(stem.parent, exc) from None
    except OSError as exc:
        raise OutputError(exc.filename or stem.parent, exc) from None
    paths = []
    with matplotlib.rc_context({"svg.hashsalt": "trms-sim"}):
        for ext in FORMATS:
            path = stem.with_name(f"{stem.name}.{ext}")
            meta = {"Date": None} if ext == "svg" else {"Software": None}
            try:
                fig.savefig(path, format=ext, metadata=meta)
            except OSError as exc:
                raise OutputError(path, exc) from None
            paths.append(path)
    return paths


def write_report(
    run_dirs: Sequence[str | Path | RunSet],
    out: str | Path | None = None,
    controllers: Sequence[str] | None = None,
) -> list[Path]:
    """Build and write every figure of every run folder.

    Every folder is loaded (and so validated) before any file is written.

    Args:
        run_dirs: ``<out>/<experiment>/`` folders (or runs already loaded by :func:`load_run`).
        out: where to write; default each run folder itself. Files are named
            ``<experiment>_<kind>.png`` and ``.svg``.
        controllers: labels to plot (default: every ``.npz`` of each folder).

    Returns:
        The paths written, in order.

    Raises:
        ReportError: bad input (see :func:`load_run`), or two folders of the same name.
        OutputError: a figure could not be written (the path and the OS error).
    """
    runs = [d if isinstance(d, RunSet) else load_run(d) for d in run_dirs]
    check_runs(runs)  # two folders of one name would overwrite each other's figures
    written: list[Path] = []
    for run in runs:
        target = Path(out) if out is not None else run.path
        for kind, fig in build_figures(run, controllers).items():
            written += save_figure(fig, target / f"{run.name}_{kind}")
    return written
