"""Run the shipped Monte Carlo studies and write their results into docs/sweeps.md.

``python -m tools.robustness [--out runs] [--workers N]`` runs
``experiments/sweeps/robustness.toml`` (the gust scenario with its reference steps) and
``experiments/sweeps/gust_rejection.toml`` (regulation at x_d under the gusts, with the
offset-free DOB-MPC as a third controller) on a local Dask cluster (runs already done under
``<out>/<study>`` are kept: a sweep resumes), then writes the generated blocks
``<study>-results`` of ``docs/sweeps.md`` and the figures of ``docs/img/<study>/``.

What the block holds, all computed from ``results.parquet``:

* per controller: runs that ended ok, diverged or failed, and the RMSE of x1 and x2 over the
  ok runs (median, 90th percentile, worst);
* paired, point by point (both controllers see the same plant, gusts and seed): on how many
  points DOB-MPC has the lower RMSE, and the median ratio DOB-MPC / IMPC;
* per varied key and controller: Spearman's rank correlation of the RMSE with the key, the
  sensitivity a designer asks for first.
"""

from __future__ import annotations

import argparse
import shutil
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from tools.docgen import markdown_table, replace_block

DOCS = Path(__file__).resolve().parent.parent / "docs"
ROOT = DOCS.parent
STUDIES = {
    name: ROOT / "experiments" / "sweeps" / f"{name}.toml"
    for name in ("robustness", "gust_rejection")
}
CMD = "python -m tools.robustness"
NAMES = {"impc": "IMPC", "dob_mpc": "DOB-MPC", "dob_mpc_offset_free": "DOB-MPC (offset-free)"}
AXES = ("x1", "x2")


def run_study(study: Path, out: Path, workers: int) -> Path:
    """Run (or resume) the sweep ``study`` under ``out``; return its folder."""
    from distributed import Client

    from trms_sim.sweep import load_sweep, run_sweep, start_local_cluster

    sweep = load_sweep(study)
    with start_local_cluster(workers) as cluster, Client(cluster) as client:
        result = run_sweep(sweep, out, client=client)
    return result.results_parquet.parent


def _g(v: float) -> str:
    return "–" if not np.isfinite(v) else f"{v:.4g}"


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    from scipy.stats import spearmanr

    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return float("nan")  # undefined: too few runs, or one side constant
    return float(spearmanr(x[ok], y[ok]).statistic)


def figure_name(key: str) -> str:
    """Return the file name ``trms sweep-report`` gives the plot against ``key``."""
    from trms_sim.figures.sweeps import safe_name

    return f"vs_{safe_name(key)}.png"


def _rmse(cols: dict[str, Any], axis: str) -> np.ndarray:
    return np.asarray(cols[f"rmse.{axis}"], dtype=float)


def _outcome_table(cols: dict[str, Any], labels: list[str]) -> str:
    """Return the table of each controller's runs, outcomes and RMSE quantiles."""
    ctrl, status = np.asarray(cols["controller"]), np.asarray(cols["status"])
    rows = []
    for c in labels:
        sel = ctrl == c
        ok = sel & (status == "ok")
        row = [
            NAMES.get(c, c),
            str(int(sel.sum())),
            str(int(ok.sum())),
            str(int((sel & (status == "diverged")).sum())),
            str(int((sel & (status == "failed")).sum())),
        ]
        for a in AXES:
            v = _rmse(cols, a)[ok]
            row += [_g(np.median(v)), _g(np.percentile(v, 90)), _g(v.max())]
        rows.append(row)
    head = ["controller", "runs", "ok", "diverged", "failed"]
    for a in AXES:
        head += [f"RMSE {a} median [rad]", f"RMSE {a} p90 [rad]", f"RMSE {a} worst [rad]"]
    return markdown_table(head, rows)


def _paired_table(cols: dict[str, Any], labels: list[str]) -> str:
    """Return the table of each controller against the IMPC, paired by point."""
    ctrl, status, point = (np.asarray(cols[k]) for k in ("controller", "status", "point"))
    # Paired by point: every controller of a point faces the same plant, gusts and seed.
    by = {c: {int(p): i for i, p in enumerate(point) if ctrl[i] == c and status[i] == "ok"}
          for c in labels}  # fmt: skip
    prow = []
    for c in labels:
        if c == "impc":
            continue
        common = sorted(set(by["impc"]) & set(by[c]))
        for metric in ("rmse", "iae"):
            for a in AXES:
                v = np.asarray(cols[f"{metric}.{a}"], dtype=float)
                ri = np.array([v[by["impc"][p]] for p in common])
                rc = np.array([v[by[c][p]] for p in common])
                with np.errstate(invalid="ignore", divide="ignore"):  # 0/0: a run at rest
                    ratio = rc / ri
                prow.append(
                    [
                        NAMES.get(c, c),
                        f"{metric.upper()} {a}",
                        str(len(common)),
                        f"{int(np.sum(rc < ri))} ({np.mean(rc < ri):.0%})",
                        _g(np.median(ratio)),
                        f"{_g(ratio.min())}–{_g(ratio.max())}",
                    ]
                )
    return markdown_table(
        [
            "controller",
            "metric",
            "points with both runs ok",
            "points where it is lower than IMPC",
            "median ratio to IMPC",
            "range of the ratio",
        ],
        prow,
    )


def _correlation_table(
    cols: dict[str, Any], labels: list[str], keys: list[str]
) -> tuple[str, dict[str, float]]:
    """Return the table of Spearman's ρ of each RMSE with each varied key; each key's mean |ρ|."""
    ctrl, status = np.asarray(cols["controller"]), np.asarray(cols["status"])
    srows, strength = [], {}
    for k in keys:
        x = np.asarray(cols[k], dtype=float)
        rho = [
            _spearman(x[ok], _rmse(cols, a)[ok])
            for c in labels
            for ok in [(ctrl == c) & (status == "ok")]
            for a in AXES
        ]
        srows.append([f"`{k}`"] + ["–" if not np.isfinite(r) else f"{r:+.2f}" for r in rho])
        finite = [abs(r) for r in rho if np.isfinite(r)]
        strength[k] = float(np.mean(finite)) if finite else -1.0
    shead = ["varied key"] + [f"{NAMES.get(c, c)} ρ(RMSE {a})" for c in labels for a in AXES]
    return markdown_table(shead, srows), strength


def summarise(sweep_dir: Path, study: Path) -> tuple[str, str]:
    """Return the Markdown of a study's results block and its most influential varied key."""
    from trms_sim.sweep import read_results

    cols, meta = read_results(sweep_dir)
    ctrl = np.asarray(cols["controller"])
    labels = list(dict.fromkeys(ctrl.tolist()))  # the study's controllers, in table order
    point = np.asarray(cols["point"])
    keys = list(meta["keys"])
    table1 = _outcome_table(cols, labels)
    table2 = _paired_table(cols, labels)
    table3, strength = _correlation_table(cols, labels, keys)
    # The key the RMSE follows most closely (largest mean |ρ|) gets its scatter plot shown.
    top = max(keys, key=lambda k: strength[k])
    spec = tomllib.loads(study.read_text())["sweep"]
    n_points = len(set(point.tolist()))
    img = f"img/{study.stem}"
    return (
        f"`experiments/sweeps/{study.name}`: {len(ctrl)} runs ({n_points} points × "
        f"{len(labels)} controllers), {spec['mode']} expansion with seed {spec['seed']}."
        "\n\n"
        f"{table1}\n\n"
        "RMSE and IAE are over the whole run of each point. Paired by point against the IMPC "
        "(the controllers of a point face the same plant, gusts and noise):\n\n"
        f"{table2}\n\n"
        "Spearman's rank correlation ρ of each controller's RMSE with each varied key over its "
        "ok runs (+1: the RMSE rises with the key; near 0: the key does not matter):\n\n"
        f"{table3}\n\n"
        f"![distributions]({img}/distributions.png)\n\n"
        f"Against `{top}`, the key with the strongest rank correlation:\n\n"
        f"![{top}]({img}/{figure_name(top)})"
    ), top


def main(argv: list[str] | None = None) -> None:
    """Run the studies (resuming), then rewrite their doc blocks and figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "runs", help="sweep output root")
    ap.add_argument("--workers", type=int, default=2, help="local Dask workers")
    args = ap.parse_args(argv)

    from trms_sim.figures.sweeps import report_plots

    for name, study in STUDIES.items():
        sweep_dir = run_study(study, args.out, args.workers)
        img = DOCS / "img" / name
        text, top = summarise(sweep_dir, study)
        if img.exists():
            shutil.rmtree(img)
        report_plots(sweep_dir, img)
        # Only the figures the block shows are kept in the repository.
        keep = {"distributions.png", figure_name(top)}
        for p in img.iterdir():
            if p.name not in keep:
                p.unlink()
        block = f"{name.replace('_', '-')}-results"
        replace_block(DOCS / "sweeps.md", block, text, CMD)
        print(f"wrote the {block} block of docs/sweeps.md and {img}")


if __name__ == "__main__":
    main()
