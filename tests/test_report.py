"""`trms report` and the verdict rules of the reproduction, on short runs in a temp folder.

Tolerances: the plotted data must equal the saved arrays exactly (tolerance 0); the verdict
rules are checked exactly at their documented thresholds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from trms_sim.cli import app
from trms_sim.report import FIGURE_KINDS, build_figures, failure_time, load_run
from trms_sim.reproduction import (
    D_REL_TOL,
    MARGIN,
    SIGNIFICANT_FRACTION,
    claim1_outcome,
    claim2_outcome,
    claim3_outcome,
    compare,
)

ROOT = Path(__file__).resolve().parent.parent
STEP = ROOT / "experiments" / "paper_step.toml"
runner = CliRunner()


def trms(*args: object):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


@pytest.fixture(scope="module")
def step_run(tmp_path_factory) -> Path:
    """A 0.5 s paper_step run of both controllers, no recording."""
    out = tmp_path_factory.mktemp("runs")
    res = trms("run", STEP, "--out", out, "--duration", "0.5", "--no-record", "--quiet")
    assert res.exit_code == 0, res.output
    return out / "paper_step"


@pytest.fixture(scope="module")
def diverged_run(tmp_path_factory) -> Path:
    """A DOB-MPC-only run that diverges: rotors at 5 % thrust cannot hold the beam."""
    out = tmp_path_factory.mktemp("diverged")
    res = trms(
        "run", STEP, "-c", "dob_mpc", "--out", out, "--duration", "3", "--no-record", "--quiet",
        "--set", "plant.mismatch.thrust_gain_factor=0.05", "--set", "run.max_abs_x2_rad=0.5",
        "--set", "plant.initial_angles_rad=[0.0, 0.45]",
    )  # fmt: skip
    assert res.exit_code == 1, res.output
    return out / "paper_step"


def expected_files(name: str) -> set[str]:
    return {f"{name}_{kind}.{ext}" for kind in FIGURE_KINDS for ext in ("png", "svg")}


def test_report_writes_every_figure_as_non_empty_png_and_svg_and_prints_the_paths(
    step_run, tmp_path
):
    res = trms("report", step_run, "--out", tmp_path)
    assert res.exit_code == 0, res.output
    written = {p.name for p in tmp_path.iterdir()}
    assert written == expected_files("paper_step")
    for name in written:
        path = tmp_path / name
        assert path.stat().st_size > 1000
        assert str(path) in res.output
    assert (tmp_path / "paper_step_tracking.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in (tmp_path / "paper_step_tracking.svg").read_bytes()[:2000]


def test_report_writes_into_the_run_folder_by_default(step_run, tmp_path):
    import shutil

    copy = tmp_path / "paper_step"
    shutil.copytree(step_run, copy)
    assert trms("report", copy).exit_code == 0
    assert expected_files("paper_step") <= {p.name for p in copy.iterdir()}


def test_the_plotted_lines_are_exactly_the_saved_trajectory_arrays(step_run):
    run = load_run(step_run)
    assert list(run.trajectories) == ["impc", "dob_mpc"]
    figs = build_figures(run)
    lines = {
        kind: {ln.get_gid(): ln for ax in fig.axes for ln in ax.get_lines()}
        for kind, fig in figs.items()
    }
    track, dist = lines["tracking"], lines["disturbance"]
    for label, tr in run.trajectories.items():
        for i in range(2):
            x = track[f"{label}/x{i + 1}"]
            u = track[f"{label}/u{i + 1}"]
            assert np.array_equal(x.get_xdata(), tr.t) and np.array_equal(x.get_ydata(), tr.x[:, i])
            assert np.array_equal(u.get_xdata(), tr.t)
            assert np.array_equal(u.get_ydata(), tr.u_applied[:, i])
    ref = run.trajectories["impc"]
    for i in range(2):
        r = track[f"reference/x{i + 1}"]
        assert np.array_equal(r.get_xdata(), ref.t) and np.array_equal(r.get_ydata(), ref.r[:, i])
        assert r.get_linestyle() == "--"
    dob = run.trajectories["dob_mpc"]
    for i in range(2):
        true = dist[f"dob_mpc/d{i + 1}_true"]
        est = dist[f"dob_mpc/d{i + 1}_hat"]
        assert np.array_equal(true.get_xdata(), dob.t)
        assert np.array_equal(true.get_ydata(), dob.d_true[:, i])
        assert np.array_equal(est.get_xdata(), dob.t_ctrl)
        assert np.array_equal(est.get_ydata(), dob.d_hat[:, i])
    # The IMPC estimates no d, so it contributes no line to the disturbance figure.
    assert not any(str(g).startswith("impc/") for g in dist)


def test_the_figures_use_the_paper_symbols_units_and_name_the_controllers(step_run):
    figs = build_figures(load_run(step_run))
    t_axes = figs["tracking"].axes
    assert [ax.get_ylabel() for ax in t_axes] == [
        "$x_1$ [rad]",
        "$u_1$ [N]",
        "$x_2$ [rad]",
        "$u_2$ [N]",
    ]
    assert t_axes[-1].get_xlabel() == "$t$ [s]"
    legend = [t.get_text() for t in t_axes[0].get_legend().get_texts()]
    assert {"IMPC", "DOB-MPC", "reference $r_1$"} <= set(legend)
    d_axes = figs["disturbance"].axes
    assert [ax.get_ylabel() for ax in d_axes] == ["$d_1$ [rad/s$^2$]", "$d_2$ [rad/s$^2$]"]
    legend = [t.get_text() for t in d_axes[0].get_legend().get_texts()]
    assert legend == ["true $d_1$", "estimated $\\hat d_1$ (DOB-MPC)"]


def test_a_diverged_single_controller_run_gets_its_figures_with_the_failure_time_marked(
    diverged_run, tmp_path
):
    res = trms("report", diverged_run, "--out", tmp_path)
    assert res.exit_code == 0, res.output
    assert {p.name for p in tmp_path.iterdir()} == expected_files("paper_step")
    assert "dob_mpc diverged at t = " in res.output
    run = load_run(diverged_run)
    tr = run.trajectories["dob_mpc"]
    assert tr.status == "diverged" and 0 < tr.n < 3000
    tf = failure_time(tr)
    assert tf == pytest.approx(tr.t[-1] + tr.dt, abs=1e-9)
    for fig in build_figures(run).values():
        for ax in fig.axes:
            marks = [ln for ln in ax.get_lines() if ln.get_gid() == "dob_mpc/failure"]
            assert len(marks) == 1 and list(marks[0].get_xdata()) == [tf, tf]
            assert ax.get_xlim() == (0.0, 3.0)  # the intended span, so the cut is visible
        labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        assert f"DOB-MPC diverged at t = {tf:.3f} s" in labels


def test_a_folder_without_an_estimating_controller_still_gets_a_disturbance_figure(tmp_path):
    res = trms("run", STEP, "-c", "impc", "--out", tmp_path, "--duration", "0.3", "--no-record",
               "-q")  # fmt: skip
    assert res.exit_code == 0
    run = load_run(tmp_path / "paper_step")
    fig = build_figures(run)["disturbance"]
    gids = {ln.get_gid() for ax in fig.axes for ln in ax.get_lines()}
    assert gids == {"impc/d1_true", "impc/d2_true"}
    assert any("no controller" in t.get_text() for t in fig.axes[0].texts)


@pytest.mark.parametrize("case", ["missing", "empty", "a_file", "corrupt"])
def test_bad_input_exits_2_with_one_error_line_naming_the_path(case, tmp_path, step_run):
    target = tmp_path / case
    if case == "empty":
        target.mkdir()
    elif case == "a_file":
        target.write_text("not a folder")
    elif case == "corrupt":
        target.mkdir()
        (target / "impc.npz").write_bytes(b"not a zip file")
    res = trms("report", step_run, target, "--out", tmp_path / "figs")
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert str(target) in lines[0]
    assert not (tmp_path / "figs").exists()  # nothing is written when any input is bad


def test_compare_is_better_or_worse_only_beyond_the_stated_margin():
    assert MARGIN == 0.10
    assert compare(0.9, 1.0) == "similar"  # exactly 10 % lower is not "more than 10 %"
    assert compare(0.8999, 1.0) == "better"
    assert compare(1.1, 1.0) == "similar"
    assert compare(1.1001, 1.0) == "worse"
    assert compare(math.nan, 1.0) == "worse" and compare(1.0, math.inf) == "better"


def test_claim1_holds_only_when_dob_mpc_is_better_on_both_axes_and_far_from_x_d():
    impc = {"x1": 1.0, "x2": 1.0}
    good = {"x1": 0.5, "x2": 0.5}
    assert claim1_outcome(good, impc, 0.5, 1.0)[0] == "holds"
    assert claim1_outcome({"x1": 0.5, "x2": 0.9}, impc, 0.5, 1.0)[0] == "partly holds"
    assert claim1_outcome(good, impc, 0.9, 1.0)[0] == "partly holds"
    outcome, parts = claim1_outcome({"x1": 1.04, "x2": 1.02}, impc, 1.19, 1.0)
    assert outcome == "does not hold"
    assert parts == {"x1": "similar", "x2": "similar", "far": "worse"}


def test_claim2_holds_at_the_threshold_and_partly_just_above_it():
    assert D_REL_TOL == 0.10
    at = {"step/d1": 0.10, "step/d2": 0.05, "circle/d1": 0.10, "circle/d2": 0.0}
    assert claim2_outcome(at)[0] == "holds"
    above = dict(at, **{"step/d1": 0.1000001})
    outcome, ok = claim2_outcome(above)
    assert outcome == "partly holds" and ok["step/d1"] is False
    assert claim2_outcome({k: 0.5 for k in at})[0] == "does not hold"
    assert claim2_outcome({"a": math.nan})[0] == "does not hold"


def test_claim3_needs_a_significant_impc_error_above_five_percent_of_the_amplitude():
    assert SIGNIFICANT_FRACTION == 0.05
    amp = 0.3
    at_threshold = {"x1": 0.05 * amp, "x2": 0.001}
    better = {"x1": 0.001, "x2": 0.0001}
    outcome, parts = claim3_outcome(better, at_threshold, amp)
    assert parts["significant"] is False and outcome == "partly holds"
    just_above = {"x1": 0.0151, "x2": 0.001}
    assert claim3_outcome(better, just_above, amp)[0] == "holds"
    worse = {"x1": 0.02, "x2": 0.003}
    assert claim3_outcome(worse, {"x1": 0.0057, "x2": 0.0012}, amp)[0] == "does not hold"
