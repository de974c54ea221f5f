"""Experiment configs: validation, one-line errors naming file and key, overrides."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from trms_sim.config import (
    ConfigError,
    apply_overrides,
    build_signal,
    dump_toml,
    load_experiment,
    parse_experiment,
)
from trms_sim.experiment import build_plant, build_references

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"
SHIPPED = sorted(EXPERIMENTS.glob("*.toml"))


def base() -> dict:
    return {"run": {"duration_s": 1.0}, "controllers": [{"type": "dob_mpc"}]}


def test_there_are_the_two_paper_scenarios_and_at_least_three_more():
    names = {p.stem for p in SHIPPED}
    assert {"paper_step", "paper_circle", "gust", "mismatch", "noisy_sensors"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_experiment_validates(path):
    exp, resolved = load_experiment(path)
    assert exp.name == path.stem
    assert exp.description
    # A comparison runs the paper's two controllers (on the real rig with the LQI baseline
    # beside them, issue 23); an open-loop experiment plays inputs.
    types = {c.type for c in exp.controllers}
    if exp.plant.model == "trms_rig" and types != {"open_loop"}:
        assert types == {"impc", "dob_mpc", "lqi"}
        # Only controllers that fly the rig: the MPCs designed on it, not on eq. (3).
        for c in exp.controllers:
            assert c.type == "lqi" or c.parameters.get("nominal") == "plant", c
    else:
        assert types in ({"impc", "dob_mpc"}, {"open_loop"})
    # The resolved config round-trips through TOML to the same experiment.
    import tomllib

    again = parse_experiment(tomllib.loads(dump_toml(resolved)), "resolved")
    assert again == exp


def test_the_paper_step_references_are_the_papers():
    exp, _ = load_experiment(EXPERIMENTS / "paper_step.toml")
    r = build_references(exp)(np.array([0.0, 1.999, 2.0, 2.999, 3.0, 5.999, 6.0, 7.0, 9.9]))
    s = math.pi / 6
    assert np.allclose(r[:, 0], [0, 0, s, s, s, s, -s, -s, -s], atol=1e-15)
    assert np.allclose(r[:, 1], [0, 0, 0, 0, s, s, s, -s, -s], atol=1e-15)
    assert exp.run.duration_s == 10.0


def test_the_paper_circle_references_are_0p3_cos_and_sin_of_0p4_t():
    exp, _ = load_experiment(EXPERIMENTS / "paper_circle.toml")
    t = np.linspace(0, 20, 2001)
    r = build_references(exp)(t)
    assert np.allclose(r[:, 0], 0.3 * np.cos(0.4 * t), atol=1e-12)
    assert np.allclose(r[:, 1], 0.3 * np.sin(0.4 * t), atol=1e-12)


@pytest.mark.parametrize(
    "patch, key, allowed",
    [
        ({"run": {"duration_s": 1.0, "bogus": 1}}, "run.bogus", "duration_s"),
        ({"plant": {"mismatch": {"mass": 1.2}}}, "plant.mismatch.mass", "mass_factor"),
        (
            {"references": {"x1": {"type": "step", "parameters": {}}}},
            "references.x1",
            "step_schedule",
        ),
        (
            {"references": {"x1": {"type": "sinusoid", "parameters": {"amplitude": 1}}}},
            "references.x1.parameters.amplitude",
            "amplitude_rad",
        ),
        ({"env": {"gain": 1.0}}, "env.gain", "error_scale_rad, tracking_weights, effort_weights"),
    ],
)
def test_an_unknown_key_names_the_file_the_key_and_what_is_allowed(patch, key, allowed):
    data = base() | patch
    with pytest.raises(ConfigError) as err:
        parse_experiment(data, "exp.toml")
    msg = str(err.value)
    assert msg.startswith(f"exp.toml: {key}")
    assert allowed in msg
    assert "\n" not in msg


@pytest.mark.parametrize(
    "patch, key, words",
    [
        ({"run": {"duration_s": -1.0}}, "run.duration_s", "greater than 0"),
        ({"run": {"duration_s": float("nan")}}, "run.duration_s", "finite"),
        ({"run": {"duration_s": "ten"}}, "run.duration_s", "valid number"),
        (
            {"run": {"duration_s": 1.0, "control_period_s": 0.0025}},
            "run.control_period_s",
            "whole multiple",
        ),
        ({"plant": {"mismatch": {"mass_factor": 0}}}, "plant.mismatch.mass_factor", "greater"),
        ({"plant": {"initial_angles_rad": [0.0]}}, "plant.initial_angles_rad", ""),
        (
            {"plant": {"measurement": {"x1": {"noise_std": -1}}}},
            "plant.measurement.x1.noise_std",
            "greater than or equal to 0",
        ),
        (
            {
                "disturbances": [
                    {"type": "step", "joint": "roll", "parameters": {"amplitude_Nm": 0.1}}
                ]
            },
            "disturbances[0].joint",
            "yaw",
        ),
        (
            {"references": {"x1": {"type": "sinusoid", "parameters": {"amplitude_rad": 0.3}}}},
            "references.x1.parameters",
            "exactly one of frequency_hz and angular_frequency_rad_s",
        ),
        (
            {"env": {"effort_weights": [-1.0, 0.0]}},
            "env.effort_weights[0]",
            "greater than or equal to 0",
        ),
        ({"env": {"tracking_weights": [1.0]}}, "env.tracking_weights", ""),
    ],
)
def test_a_bad_value_names_the_file_and_the_key(patch, key, words):
    with pytest.raises(ConfigError) as err:
        parse_experiment(base() | patch, "exp.toml")
    msg = str(err.value)
    assert key in msg and msg.startswith("exp.toml: ")
    assert words in msg
    assert "\n" not in msg


def test_an_unknown_controller_lists_the_available_ones():
    with pytest.raises(
        ConfigError,
        match=r"controllers\[0\]\.type: unknown controller 'lqr'.*"
        r"available: .*dob_mpc.*impc",
    ):
        parse_experiment(base() | {"controllers": [{"type": "lqr"}]}, "exp.toml")


def test_unknown_controller_parameters_are_rejected_with_the_valid_ones():
    data = base() | {"controllers": [{"type": "dob_mpc", "parameters": {"horizon": 5}}]}
    with pytest.raises(ConfigError, match=r"controllers\[0\]\.parameters: .*horizon.*valid"):
        parse_experiment(data, "exp.toml")


def test_duplicate_controller_labels_are_rejected():
    data = base() | {"controllers": [{"type": "dob_mpc"}, {"type": "dob_mpc"}]}
    with pytest.raises(ConfigError, match="labels must be unique"):
        parse_experiment(data, "exp.toml")


def test_a_missing_file_and_invalid_toml_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: no such file"):
        load_experiment(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\nduration_s = 1")
    with pytest.raises(ConfigError, match=r"bad\.toml: invalid TOML"):
        load_experiment(bad)


def test_overrides_use_toml_values_and_address_list_items_by_index_or_type():
    data = base() | {"controllers": [{"type": "impc"}, {"type": "dob_mpc"}]}
    out = apply_overrides(
        data,
        [
            "run.duration_s=2.5",
            "controllers.1.parameters.horizon_steps=20",
            "controllers.impc.parameters.q_weights=[1.0, 2.0]",
            "plant.model=trms",
            'description="a b"',
        ],
    )
    assert out["run"]["duration_s"] == 2.5
    assert out["controllers"][1]["parameters"] == {"horizon_steps": 20}
    assert out["controllers"][0]["parameters"] == {"q_weights": [1.0, 2.0]}
    assert out["plant"]["model"] == "trms"
    assert out["description"] == "a b"
    assert data["run"]["duration_s"] == 1.0  # the input is not modified
    with pytest.raises(ConfigError, match="expected key=value"):
        apply_overrides(data, ["run.duration_s"])
    with pytest.raises(ConfigError, match="no item 'lqr'"):
        apply_overrides(data, ["controllers.lqr.parameters.x=1"])
    with pytest.raises(ConfigError, match="is not a table"):
        apply_overrides(data, ["run.duration_s.x=1"])


def test_a_table_reference_reads_its_csv_relative_to_the_config(tmp_path):
    (tmp_path / "ref.csv").write_text("t_s,angle\n0,0\n1,0.5\n2,0.5\n")
    cfg = tmp_path / "exp.toml"
    cfg.write_text(
        '[run]\nduration_s = 2\n[[controllers]]\ntype = "dob_mpc"\n'
        '[references.x1]\ntype = "table"\nparameters = { file = "ref.csv", column = "angle" }\n'
    )
    exp, resolved = load_experiment(cfg)
    r = build_references(exp, tmp_path)(np.array([0.0, 0.5, 1.0, 3.0]))
    assert np.allclose(r[:, 0], [0, 0.25, 0.5, 0.5], atol=1e-15)
    assert Path(resolved["references"]["x1"]["parameters"]["file"]).is_absolute()


def test_every_disturbance_type_builds_a_finite_signal():
    from trms_sim.config import DISTURBANCE_MODELS, DISTURBANCE_TYPES

    examples = {
        "constant": {"value_Nm": 0.1},
        "step": {"amplitude_Nm": 0.1, "start_s": 0.5},
        "pulse": {"amplitude_Nm": 0.1, "start_s": 0.5, "duration_s": 0.2},
        "sinusoid": {"amplitude_Nm": 0.1, "frequency_hz": 1.0},
        "square": {"amplitude_Nm": 0.1, "period_s": 0.5},
        "chirp": {"amplitude_Nm": 0.1, "f0_hz": 0.1, "f1_hz": 2.0, "duration_s": 1.0},
        "prbs": {"amplitude_Nm": 0.1, "clock_period_s": 0.05},
        "random_gust": {"std_Nm": 0.1, "correlation_time_s": 0.2},
        "discrete_gust": {"amplitude_Nm": 0.1, "start_s": 0.2, "duration_s": 0.3},
    }
    t = np.linspace(0, 2, 201)
    for typ, model in zip(DISTURBANCE_TYPES, DISTURBANCE_MODELS, strict=True):
        if typ == "table":
            continue
        comp = model.model_validate({"type": typ, "joint": "pitch", "parameters": examples[typ]})
        values = build_signal(comp, "Nm", Path("."), seed=3).sample(t)
        assert values.shape == t.shape and np.all(np.isfinite(values))
        assert np.max(np.abs(values)) > 0


def test_the_measurement_and_gust_seeds_derive_from_the_run_seed():
    data = base() | {
        "plant": {"measurement": {"x1": {"noise_std": 0.01}}},
        "disturbances": [
            {
                "type": "random_gust",
                "joint": "yaw",
                "parameters": {"std_Nm": 0.1, "correlation_time_s": 0.1},
            }
        ],
    }
    taus = []
    for seed in (0, 0, 1):
        d = apply_overrides(data, [f"run.seed={seed}"])
        plant = build_plant(parse_experiment(d))
        plant.reset()
        ys = [plant.measure()[0] for _ in range(5)]
        taus.append((ys, plant.disturbances[0].signal.sample(np.arange(5) * 0.01).tolist()))
    assert taus[0] == taus[1]
    assert taus[0][0] != taus[2][0] and taus[0][1] != taus[2][1]


def test_every_config_key_is_documented_and_the_docs_block_is_current():
    from tools.schema_table import schema_markdown
    from trms_sim.config import Experiment, model_in

    def walk(model):
        for name, fld in model.model_fields.items():
            assert fld.description, f"{model.__name__}.{name} has no description"
            sub = model_in(fld.annotation)
            if sub is not None and "parameters" not in sub.__name__:
                walk(sub)

    walk(Experiment)
    docs = (EXPERIMENTS.parent / "docs" / "experiments.md").read_text()
    assert schema_markdown() in docs, "run `python -m tools.schema_table` to regenerate"
