"""The shared checks of config quantities (trms_sim/quantities.py), one home for each rule."""

from __future__ import annotations

import pytest

from trms_sim.assets import experiment_path
from trms_sim.config import ConfigError, load_experiment
from trms_sim.quantities import whole_steps


@pytest.mark.parametrize(
    ("period_s", "timestep_s", "steps"),
    [(0.001, 0.001, 1), (0.003, 0.001, 3), (0.01, 0.001, 10), (0.05, 0.0005, 100)],
)
def test_a_whole_multiple_of_the_timestep_gives_its_number_of_steps(period_s, timestep_s, steps):
    # 0.003 / 0.001 is 2.9999999999999996 in floating point: still 3 steps.
    assert whole_steps(period_s, timestep_s) == steps


@pytest.mark.parametrize(
    ("period_s", "timestep_s"),
    [(0.0025, 0.001), (0.0005, 0.001), (0.0, 0.001), (1e308, 1e-10), (0.001 * (1 + 1e-6), 0.001)],
)
def test_a_period_that_is_not_a_whole_multiple_gives_none(period_s, timestep_s):
    assert whole_steps(period_s, timestep_s) is None


def test_the_experiment_schema_refuses_a_control_period_that_is_not_whole_steps():
    path = experiment_path("paper_step")
    with pytest.raises(ConfigError, match="run.control_period_s: 0.0025 s is not a whole multiple"):
        load_experiment(path, ["run.control_period_s=0.0025"])
    exp, _ = load_experiment(path, ["run.control_period_s=0.003"])
    assert exp.control_period_steps == 3
