"""The recordings in the real Rerun viewer: every view of the blueprint draws its data.

The viewer runs headless (Rerun's offscreen harness) on Vulkan, here Mesa's software lavapipe
(`.ci/run` installs it where it is missing), driven by ``trms_sim.recording.HeadlessViewer``:
it opens a real `trms run` recording, reports per view what failed to visualise, and takes
screenshots of single views, whose pixels are checked for the colours the recording gives its
series.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from trms_sim import recording as rc
from trms_sim.cli import app

ROOT = Path(__file__).resolve().parent.parent
MIN_PIXELS = 150
"""A series counts as drawn when at least this many pixels carry its colour."""


@pytest.fixture(scope="module")
def recordings(tmp_path_factory) -> dict[str, Path]:
    """A real `trms run` of the step scenario, long enough for both reference steps."""
    out = tmp_path_factory.mktemp("viewer")
    res = CliRunner().invoke(
        app,
        ["run", str(ROOT / "experiments" / "paper_step.toml"), "--out", str(out)]
        + ["--set", "run.duration_s=3.5"],
    )
    assert res.exit_code == 0, res.output
    run = out / "paper_step"
    return {"impc": run / "impc.rrd", "dob_mpc": run / "dob_mpc.rrd"}


@pytest.fixture(scope="module")
def viewer():
    with rc.HeadlessViewer() as v:
        yield v


@pytest.mark.parametrize("controller", ["impc", "dob_mpc"])
def test_every_view_of_the_blueprint_visualises_without_an_error(viewer, recordings, controller):
    views = viewer.open(recordings[controller])
    paper = {
        "Rig",
        "x1 with r1 [rad]",
        "u1 [N]",
        "x2 with r2 [rad]",
        "u2 [N]",
        "d1 true vs estimated [rad/s²]",
        "d2 true vs estimated [rad/s²]",
        "Provenance",
    }
    assert paper <= {v.name for v in views}
    failing = {v.name: v.reports for v in views if v.reports}
    assert not failing


def test_the_tracking_tab_draws_states_references_inputs_and_the_rig(viewer, recordings):
    viewer.open(recordings["dob_mpc"])
    x1 = viewer.wait_drawn("x1 with r1 [rad]", [rc._BLUE, rc._GREY], MIN_PIXELS)
    x2 = viewer.wait_drawn("x2 with r2 [rad]", [rc._RED, rc._GREY], MIN_PIXELS)
    u1 = viewer.wait_drawn("u1 [N]", [rc._GREEN, rc._GREY], MIN_PIXELS)
    (beam,) = viewer.wait_drawn("Rig", [rc.BEAM_COLOUR], MIN_PIXELS)
    assert min(x1) >= MIN_PIXELS, f"x1 / r1 pixels {x1}"
    assert min(x2) >= MIN_PIXELS, f"x2 / r2 pixels {x2}"
    assert min(u1) >= MIN_PIXELS, f"u1 applied / commanded pixels {u1}"
    assert beam >= MIN_PIXELS, f"beam pixels {beam}"


def test_the_disturbance_tab_draws_the_true_and_the_estimated_disturbance(viewer, recordings):
    viewer.open(recordings["dob_mpc"])
    viewer.show_tab("Fig. 3/5 disturbances")
    for name in ("d1 true vs estimated [rad/s²]", "d2 true vs estimated [rad/s²]"):
        true, est = viewer.wait_drawn(name, [rc._LIGHT, rc._ORANGE], MIN_PIXELS)
        assert true >= MIN_PIXELS and est >= MIN_PIXELS, f"{name}: pixels true {true}, d̂ {est}"
