"""Properties every registered controller must have, parameterised over the registry."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.base import Controller, ControllerError, describe_params, make, registry
from trms_sim.loop import run_closed_loop
from trms_sim.model import nominal_model
from trms_sim.plant import MeasurementModel, Plant, SensorModel

KEYS = list(registry())


def test_the_builtins_are_registered_under_their_keys():
    assert {"impc", "dob_mpc"} <= set(KEYS)
    for cls in registry().values():
        assert issubclass(cls, Controller)


@pytest.mark.parametrize("key", KEYS)
def test_every_parameter_is_documented_with_a_description(key):
    rows = describe_params(registry()[key])
    assert rows, f"{key} has no parameters"
    for name, _, desc in rows:
        assert len(desc) >= 10, f"{key}.{name} is undocumented"


@pytest.mark.parametrize("key", KEYS)
def test_unknown_parameters_are_rejected_with_the_list_of_valid_ones(key):
    cls = registry()[key]
    with pytest.raises(ControllerError) as err:
        make(key, nominal_model(), {"no_such_parameter": 1})
    msg = str(err.value)
    assert "no_such_parameter" in msg
    for name in cls.Params.model_fields:
        assert name in msg


@pytest.mark.parametrize("key", KEYS)
def test_every_controller_gives_finite_in_bounds_inputs_on_the_plant(key):
    plant = Plant()
    ctrl = make(key, nominal_model())
    refs = lambda t: np.column_stack([0.4 * np.sin(2 * t), 0.3 * np.cos(3 * t)])  # noqa: E731
    traj = run_closed_loop(plant, ctrl, refs, 1.0, x0=[0.1, -0.2, 0, 0])
    assert traj.status == "ok", traj.failure
    assert np.all(np.isfinite(traj.u_cmd))
    assert np.all(traj.u_cmd >= -15.0 - 1e-12) and np.all(traj.u_cmd <= 15.0 + 1e-12)
    for name, values in traj.telemetry.items():
        assert np.all(np.isfinite(values)), name


@pytest.mark.parametrize("key", KEYS)
def test_the_same_seed_gives_the_same_run_and_reset_starts_again(key):
    mm = MeasurementModel({"x1": SensorModel(1e-3), "x2": SensorModel(1e-3)}, seed=5)
    refs = lambda t: np.column_stack([0.2 + 0 * t, -0.1 + 0 * t])  # noqa: E731
    plant = Plant(measurement=mm)
    ctrl = make(key, nominal_model())
    a = run_closed_loop(plant, ctrl, refs, 0.3)
    b = run_closed_loop(plant, ctrl, refs, 0.3)  # the same objects, reset by the loop
    c = run_closed_loop(Plant(measurement=mm), make(key, nominal_model()), refs, 0.3)
    for other in (b, c):
        assert np.array_equal(a.x, other.x)
        assert np.array_equal(a.u_cmd, other.u_cmd)
        for name in a.telemetry:
            assert np.array_equal(a.telemetry[name], other.telemetry[name]), name


@pytest.mark.parametrize("key", KEYS)
def test_telemetry_keys_are_fixed_after_reset(key):
    ctrl = make(key, nominal_model())
    plant = Plant()
    y = plant.measure()
    ctrl.reset(y)
    keys = list(ctrl.telemetry())
    for k in range(20):
        ctrl.step(k * 1e-3, plant.measure(), np.array([0.1, 0.1]))
        assert list(ctrl.telemetry()) == keys
        plant.step(np.zeros(2))
