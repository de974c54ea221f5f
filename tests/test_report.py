"""`trms report` and the verdict rules of the reproduction, on short runs in a temp folder.

Tolerances: the plotted data must equal the saved arrays exactly (tolerance 0). The verdict
rules are checked on constructed inputs exactly at their thresholds and one floating-point
step beyond them (numpy.nextafter), for every combination of passing and failing parts.
"""

from __future__ import annotations

import math
from itertools import product
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tools.reproduction.rules import (
    D_REL_TOL,
    MARGIN,
    SIGNIFICANT_FRACTION,
    TRACKING_BOUND,
    claim1_outcome,
    claim2_outcome,
    claim3_outcome,
    compare,
    feasible_objective_stats,
    impc_error_significant,
    input_equivalent_errors,
    tracks,
)
from trms_sim.cli import app
from trms_sim.figures.runs import FIGURE_KINDS, build_figures, failure_time, load_run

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


def below(v: float) -> float:
    return float(np.nextafter(v, -math.inf))


def above(v: float) -> float:
    return float(np.nextafter(v, math.inf))


@pytest.mark.parametrize("margin", [MARGIN, 0.25])
@pytest.mark.parametrize("impc", [0.37, 2.5e-3])
def test_compare_is_better_or_worse_only_beyond_the_margin(margin, impc):
    lo, hi = (1.0 - margin) * impc, (1.0 + margin) * impc
    assert compare(lo, impc, margin) == "similar"  # exactly at the margin is not beyond it
    assert compare(below(lo), impc, margin) == "better"
    assert compare(hi, impc, margin) == "similar"
    assert compare(above(hi), impc, margin) == "worse"
    assert compare(impc, impc, margin) == "similar"
    assert compare(math.nan, impc, margin) == "worse"
    assert compare(impc, math.inf, margin) == "better"
    assert compare(math.nan, math.inf, margin) == "similar"  # both diverged


def test_compare_uses_the_module_margin_by_default():
    impc = 0.37
    assert compare(below((1.0 - MARGIN) * impc), impc) == "better"
    assert compare((1.0 - MARGIN) * impc, impc) == "similar"


# Per part, a DOB-MPC value just past the "better" threshold (passes) or exactly at it (fails).
def _dob(impc: float, passes: bool) -> float:
    return below((1.0 - MARGIN) * impc) if passes else (1.0 - MARGIN) * impc


def _expected(parts: tuple[bool, ...]) -> str:
    return "holds" if all(parts) else "partly holds" if any(parts) else "does not hold"


@pytest.mark.parametrize("parts", list(product([True, False], repeat=3)))
def test_claim1_outcome_counts_the_parts_that_are_better_at_their_threshold(parts):
    impc = {"x1": 0.15, "x2": 0.088}
    far_impc = 0.11
    dob = {a: _dob(impc[a], ok) for a, ok in zip(("x1", "x2"), parts[:2], strict=True)}
    outcome, got = claim1_outcome(dob, impc, _dob(far_impc, parts[2]), far_impc)
    assert outcome == _expected(parts)
    assert [got[k] == "better" for k in ("x1", "x2", "far")] == list(parts)
    assert all(got[k] in ("better", "similar") for k in got)


@pytest.mark.parametrize("parts", list(product([True, False], repeat=4)))
def test_claim2_outcome_passes_a_case_at_the_tolerance_and_fails_it_just_above(parts):
    cases = ("paper_step/d1", "paper_step/d2", "paper_circle/d1", "paper_circle/d2")
    # Per axis: RMS(d) of each case; the error exactly at tol·RMS(d) passes, one float above fails.
    rms = dict(zip(cases, (0.34, 30.0, 0.2, 12.0), strict=True))
    err = {
        c: (D_REL_TOL * rms[c] if ok else above(D_REL_TOL * rms[c]))
        for c, ok in zip(cases, parts, strict=True)
    }
    outcome, ok = claim2_outcome(err, rms)
    assert outcome == _expected(parts)
    assert [ok[c] for c in cases] == list(parts)


def test_claim2_counts_a_non_finite_error_as_not_reconstructed():
    rms = {"a": 1.0, "b": 1.0, "c": 1.0, "e": math.nan}
    outcome, ok = claim2_outcome({"a": math.nan, "b": 0.0, "c": math.inf, "e": 0.0}, rms)
    assert outcome == "partly holds" and ok == {"a": False, "b": True, "c": False, "e": False}


def test_claim2_fails_an_estimate_that_is_identically_zero_on_the_small_axis():
    # The paper plant's d1 is about 1 % of d2. A d̂1 that is identically zero has an error of
    # exactly RMS(d1) (RMSE(0 − d1) = RMS(d1)), computed here from a sampled d1; d̂2 is good.
    t = np.linspace(0.0, 10.0, 10001)
    d1 = 0.34 * math.sqrt(2.0) * np.sin(2.0 * t)
    d2 = 30.0 + 3.0 * np.cos(t)
    zero_err = float(np.sqrt(np.mean((np.zeros_like(d1) - d1) ** 2)))
    rms = {"d1": float(np.sqrt(np.mean(d1**2))), "d2": float(np.sqrt(np.mean(d2**2)))}
    err = {"d1": zero_err, "d2": 0.01 * rms["d2"]}
    assert zero_err == pytest.approx(rms["d1"], rel=1e-12)
    # The former rule (each axis in input units against the whole input-equivalent d) passed
    # it: that is what the audit found.
    b = {"d1": -1.5414, "d2": -11.175}
    former = input_equivalent_errors(err, rms, b)
    assert former["d1"] <= D_REL_TOL and former["d2"] <= D_REL_TOL
    outcome, ok = claim2_outcome(err, rms)
    assert ok == {"d1": False, "d2": True}
    assert outcome == "partly holds"


def test_claim2_passes_an_axis_without_disturbance_only_with_a_zero_error():
    assert claim2_outcome({"d1": 0.0}, {"d1": 0.0}) == ("holds", {"d1": True})
    assert claim2_outcome({"d1": 1e-9}, {"d1": 0.0}) == ("does not hold", {"d1": False})


def test_a_run_tracks_at_the_bound_and_not_just_above_it_nor_when_diverged():
    at = {"x1": TRACKING_BOUND, "x2": 0.1}
    assert tracks(at, "ok") is True
    assert tracks({"x1": above(TRACKING_BOUND), "x2": 0.1}, "ok") is False
    assert tracks({"x1": 0.1, "x2": above(TRACKING_BOUND)}, "ok") is False
    # A diverged run's RMSE is over a truncated run: never "tracks", however small.
    assert tracks({"x1": 0.01, "x2": 0.01}, "diverged") is False
    assert tracks({"x1": math.nan, "x2": 0.1}, "ok") is False
    assert tracks({"x1": 0.1}, "ok") is False


def test_a_diverged_trials_objective_enters_neither_the_best_nor_the_median():
    trials = [
        {"status": "ok", "objective": 0.30, "diverged": False},
        {"status": "ok", "objective": 0.10, "diverged": False},
        {"status": "ok", "objective": 0.20, "diverged": False},
        {"status": "ok", "objective": 0.40, "diverged": False},
        # Truncated runs: a small objective that the old table would have shown beside them.
        {"status": "infeasible", "objective": 0.01, "diverged": True},
        {"status": "infeasible", "objective": 0.05, "diverged": False},  # a bound missed
        {"status": "failed", "objective": None, "diverged": False},
    ]
    st = feasible_objective_stats(trials)
    assert st["best"] == 0.10
    assert st["median"] == pytest.approx((0.20 + 0.30) / 2, rel=1e-15)
    assert (st["feasible"], st["diverged"], st["out_of_bound"], st["failed"]) == (4, 1, 1, 1)
    none = feasible_objective_stats([{"status": "infeasible", "objective": 9.4, "diverged": True}])
    assert math.isnan(none["best"]) and math.isnan(none["median"]) and none["diverged"] == 1


def test_the_page_shows_a_diverged_trial_0_as_diverged_never_its_objective():
    from tools.reproduction.document import _defaults_cell

    cell = _defaults_cell({"defaults_status": "diverged", "defaults_objective": 9.36442039858226})
    assert "diverged" in cell and "9.36" not in cell
    assert _defaults_cell({"defaults_status": "ok", "defaults_objective": 0.2644}) == "0.2644"
    # A record without the status, whose trials were all infeasible: no number either.
    old = {"defaults_objective": 7.99, "status_counts": {"ok": 0, "infeasible": 64, "failed": 0}}
    assert "7.99" not in _defaults_cell(old)


@pytest.mark.parametrize("parts", list(product([True, False], repeat=3)))
def test_claim3_outcome_needs_both_axes_better_and_a_significant_impc_error(parts):
    amp = 0.3
    threshold = SIGNIFICANT_FRACTION * amp
    # The IMPC's x1 error decides significance: at the threshold it is not, just above it is.
    impc = {"x1": above(threshold) if parts[2] else threshold, "x2": 0.5 * threshold}
    dob = {a: _dob(impc[a], ok) for a, ok in zip(("x1", "x2"), parts[:2], strict=True)}
    outcome, got = claim3_outcome(dob, impc, amp)
    # Significance is reported apart: it completes "holds" but never earns "partly holds".
    better = parts[:2]
    expected = (
        "holds" if all(better) and parts[2] else "partly holds" if any(better) else "does not hold"
    )
    assert outcome == expected
    assert [got["x1"] == "better", got["x2"] == "better", got["significant"]] == list(parts)


def test_claim3_is_not_partly_held_by_a_significant_impc_error_alone():
    amp = 0.3
    impc = {"x1": above(SIGNIFICANT_FRACTION * amp), "x2": 0.01}
    worse = {a: 2.0 * v for a, v in impc.items()}  # DOB-MPC worse on both axes
    outcome, parts = claim3_outcome(worse, impc, amp)
    assert parts["significant"] is True
    assert outcome == "does not hold"


def test_claim3_significance_holds_on_either_axis():
    amp, threshold = 0.3, SIGNIFICANT_FRACTION * 0.3
    small = {"x1": threshold, "x2": threshold}
    assert impc_error_significant(small, amp) is False
    assert claim3_outcome(small, small, amp)[1]["significant"] is False
    for axis in ("x1", "x2"):
        impc = dict(small, **{axis: above(threshold)})
        assert impc_error_significant(impc, amp) is True
        assert claim3_outcome(impc, impc, amp)[1]["significant"] is True
    # A diverged IMPC (NaN RMSE) has a significant error.
    assert impc_error_significant({"x1": math.nan, "x2": 0.0}, amp) is True


def test_the_input_equivalent_error_weighs_each_axis_by_its_input_gain():
    # Independent arithmetic: axis i's error in newtons is e_i/|B_ii|, the scale is the RMS of
    # the whole input-equivalent d, sqrt(sum_j (RMS d_j/|B_jj|)^2).
    b = {"d1": -1.5414, "d2": -11.175}
    rms = {"d1": 0.34, "d2": 30.0}
    err = {"d1": 0.15, "d2": 2.0}
    scale = math.hypot(0.34 / 1.5414, 30.0 / 11.175)
    got = input_equivalent_errors(err, rms, b)
    assert got["d1"] == pytest.approx(0.15 / 1.5414 / scale, rel=1e-12)
    assert got["d2"] == pytest.approx(2.0 / 11.175 / scale, rel=1e-12)
    # A small axis is judged against the whole d: the same d1 error passes once d2 is large,
    # where the per-axis ratio 0.15/0.34 = 0.44 would fail it.
    assert got["d1"] < D_REL_TOL < err["d1"] / rms["d1"]
    # Scaling d and the errors together leaves the measure unchanged (it is unitless).
    k = 7.0
    scaled = input_equivalent_errors(
        {a: k * v for a, v in err.items()}, {a: k * v for a, v in rms.items()}, b
    )
    assert scaled == pytest.approx(got, rel=1e-12)
    assert all(math.isnan(v) for v in input_equivalent_errors(err, {"d1": 0, "d2": 0}, b).values())


def test_the_plant_mode_d_truth_recovers_a_known_disturbance_on_the_rigs_own_linear_model():
    # Independent truth: simulate the rig's design model linearised at its trim with scipy,
    # driven by a known d(t) on the two angular accelerations; the truth computed from the
    # sampled trajectory (finite-differenced accelerations, per-period mean) must return it.
    from types import SimpleNamespace

    from scipy.integrate import solve_ivp

    from tools.reproduction.analysis import EXPERIMENTS, design_disturbance
    from trms_sim.config import load_experiment
    from trms_sim.design import design_model

    exp, _ = load_experiment(EXPERIMENTS / "rig_step.toml")
    design = design_model(exp, EXPERIMENTS)
    x_s, u_s = design.trim(np.zeros(2))
    A, B = design.linearize(x_s, u_s)
    assert A.shape == (6, 6)

    def d_of(t):
        return np.array([0.3 * np.sin(1.3 * t), 0.5 * np.cos(0.7 * t)])

    def du_of(t):
        return np.array([0.2 * np.sin(0.9 * t), 0.1 * np.sin(0.4 * t)])

    def f(t, z):
        dz = A @ z + B @ du_of(t)
        dz[2:4] += d_of(t)
        return dz

    dt, period, n = 1e-3, 0.05, 4000
    t = np.arange(n) * dt
    sol = solve_ivp(f, (0.0, t[-1]), np.zeros(6), t_eval=t, rtol=1e-11, atol=1e-13)
    X = sol.y.T + x_s
    tr = SimpleNamespace(
        x=X[:, :4], rotor_speed=X[:, 4:], u_applied=u_s + np.array([du_of(ti) for ti in t]),
        n=n, dt=dt, control_period_s=period,
    )  # fmt: skip
    got = design_disturbance(tr, exp, (0.0, 0.0))
    k = int(round(period / dt))
    # The truth over each step is d's mean over it; over a period, the mean of those.
    step_mean = np.array([d_of(ti + 0.5 * dt) for ti in t[:-1]])
    want = np.full((n, 2), np.nan)
    for i in range(k - 1, n - 1):
        want[i] = step_mean[i - k + 1 : i + 1].mean(axis=0)
    ok = np.isfinite(want[:, 0])
    assert np.isnan(got[-1]).all() and np.isnan(got[: k - 1]).all()
    # Rectangle rule over 1 ms steps of a model with ~0.4 s rotor modes: errors of order
    # dt·|A|·|ẋ| ≈ 1e-3 of d's 0.3-0.5 rad/s².
    np.testing.assert_allclose(got[ok], want[ok], atol=2e-3)


def test_the_rig_column_takes_plant_mode_tunes_from_the_record_and_says_when_it_falls_back(
    tmp_path,
):
    import json

    from tools.reproduction.study import rig_weight_set, rig_weights

    absent = rig_weights(tmp_path / "none.json")
    assert [absent[c].tuned for c in ("impc", "dob_mpc", "lqi")] == [False] * 3
    assert absent["impc"].parameters == {"nominal": "plant"}  # rig_step.toml's impc
    assert all("not tuned" in w.source and "absent" in w.source for w in absent.values())
    assert rig_weight_set(absent).title == "shipped weights (not tuned)"

    record = {
        "tunes": {
            # The paper-form rig tune (no nominal): not a controller that flies the rig.
            "impc_rig": {"controller": "impc", "plant": "rig", "parameters": {"r_weights": [1, 2]}},
            "impc_plant_rig": {
                "controller": "impc",
                "plant": "rig",
                "parameters": {"nominal": "plant", "plant_r_weights": [0.5, 0.25]},
            },
            "dob_mpc_plant_rig": {"controller": "dob_mpc", "plant": "rig", "parameters": None},
            "lqi_plant_rig": {"controller": "lqi", "plant": "rig", "parameters": {"R": [0.1, 0.2]}},
        }
    }
    path = tmp_path / "tuned_rig.json"
    path.write_text(json.dumps(record))
    got = rig_weights(path)
    assert got["impc"].tuned and got["impc"].tune == "impc_plant_rig"
    assert got["impc"].parameters == {"nominal": "plant", "plant_r_weights": [0.5, 0.25]}
    assert got["lqi"].tuned and got["lqi"].parameters == {"R": [0.1, 0.2]}
    # No feasible trial: the shipped weights, and the page says why.
    assert not got["dob_mpc"].tuned and got["dob_mpc"].parameters == {"nominal": "plant"}
    assert "no feasible trial" in got["dob_mpc"].source
    ws = rig_weight_set(got)
    assert ws.form == "plant" and "shipped (not tuned)" in ws.title
    assert [c["label"] for c in ws.controllers()] == ["impc", "dob_mpc", "lqi"]
