"""What a recording holds: entity paths, their meaning, unit and rate, and the series colours.

No rerun import here: the schema is plain data that the writer, the reader, the docs test and
the blueprint share.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import NamedTuple

from trms_sim.symbols import MEASUREMENT_LABELS

__all__ = [
    "TIMELINE",
    "THRUST_ARROW_SCALE_M_PER_N",
    "EntitySpec",
    "PHYSICS_COLUMNS",
    "RIG_COLUMNS",
    "MEASUREMENT_NAMES",
    "X_HAT_ENTITIES",
    "D_HAT_ENTITIES",
    "COST_ENTITY",
    "PREDICTION_ENTITIES",
    "ENTITIES",
    "telemetry_entity",
    "series_name",
    "BLUE",
    "RED",
    "GREY",
    "LIGHT",
    "ORANGE",
    "GREEN",
    "PURPLE",
    "PREDICTION_COLOUR",
    "BEAM_COLOUR",
]

TIMELINE = "time"
"""The one timeline of a recording: simulated time since the run's start (a duration) [s]."""

THRUST_ARROW_SCALE_M_PER_N = 0.04
"""Length of a thrust arrow in the 3D view per newton of rotor thrust [m/N]."""


class EntitySpec(NamedTuple):
    """What one entity path of a recording holds.

    Attributes:
        meaning: plain-language description.
        unit: SI unit of the values ("" if none).
        rate: ``"physics"`` (every physics step), ``"control"`` (every controller call),
            ``"rig"`` (the 3D rig rate, >= 50 Hz), ``"prediction"`` (one curve per stored
            prediction, ``recording.prediction_rate_hz``) or ``"static"``.
        symbol: the paper's symbol, or "".
    """

    meaning: str
    unit: str
    rate: str
    symbol: str = ""


def _physics_columns() -> list[tuple[str, str, int, EntitySpec]]:
    """(entity path, Trajectory field, column, spec) of every physics-rate scalar."""
    out: list[tuple[str, str, int, EntitySpec]] = []
    units = ("rad", "rad", "rad/s", "rad/s")
    names = (
        "vertical-axis angle (the paper's 'pitch')",
        "horizontal-axis angle (the paper's 'yaw')",
        "x1 rate",
        "x2 rate",
    )
    for i in range(4):
        spec = EntitySpec(f"true state: {names[i]}", units[i], "physics", f"x{i + 1}")
        out.append((f"plant/state/x{i + 1}", "x", i, spec))
    for i in range(2):
        spec = EntitySpec(f"reference for x{i + 1}", "rad", "physics", f"r{i + 1}")
        out.append((f"reference/r{i + 1}", "r", i, spec))
    for i in range(2):
        spec = EntitySpec(
            f"controller's command, held, rotor {i + 1}", "N (V on the rig)", "physics", f"u{i + 1}"
        )
        out.append((f"input/commanded/u{i + 1}", "u_cmd", i, spec))
    for i in range(2):
        spec = EntitySpec(
            f"input applied after the plant's limits, rotor {i + 1}",
            "N (V on the rig)",
            "physics",
            f"u{i + 1}",
        )
        out.append((f"input/applied/u{i + 1}", "u_applied", i, spec))
    for i in range(2):
        spec = EntitySpec(
            f"thrust actually delivered by rotor {i + 1}", "N", "physics", f"F{i + 1}"
        )
        out.append((f"input/thrust/F{i + 1}", "thrust", i, spec))
    for i in range(2):
        spec = EntitySpec(f"true lumped disturbance on x{i + 1}", "rad/s^2", "physics", f"d{i + 1}")
        out.append((f"disturbance/true/d{i + 1}", "d_true", i, spec))
    for i in range(2):
        spec = EntitySpec(f"external torque on x{i + 1}", "N*m", "physics", f"tau{i + 1}")
        out.append((f"disturbance/external/tau{i + 1}", "tau_ext", i, spec))
    return out


PHYSICS_COLUMNS = _physics_columns()
"""(entity path, Trajectory field, column, spec) of every physics-rate scalar of every run."""

RIG_COLUMNS: list[tuple[str, str, int, EntitySpec]] = [
    *(
        (
            f"plant/rotor/omega{i + 1}",
            "rotor_speed",
            i,
            EntitySpec(f"rotor {i + 1} speed (rig only)", "rad/s", "physics", f"ω{i + 1}"),
        )
        for i in range(2)
    ),
    *(
        (
            f"input/voltage/v{i + 1}",
            "motor_voltage",
            i,
            EntitySpec(f"motor {i + 1} voltage (rig only)", "V", "physics", f"V{i + 1}"),
        )
        for i in range(2)
    ),
]
"""Physics-rate scalars of a plant with rotor dynamics (``plant.model = "trms_rig"``)."""

MEASUREMENT_NAMES = MEASUREMENT_LABELS  # the sensors' labels, defined once in trms_sim.symbols
_MEAS_UNITS = ("rad", "rad", "rad/s", "rad/s", "N", "N")

X_HAT_ENTITIES = tuple(f"estimate/x_hat/x{i + 1}" for i in range(4))
"""Where a :class:`~trms_sim.controller.StateEstimator`'s x̂ goes (Trajectory.x_hat)."""
D_HAT_ENTITIES = tuple(f"disturbance/estimate/d{i + 1}" for i in range(2))
"""Where a StateEstimator's d̂ goes (Trajectory.d_hat), when it has one."""
COST_ENTITY = "controller/cost"
"""A :class:`~trms_sim.controller.Predictive` controller's QP/LQ cost per step."""
PREDICTION_ENTITIES = {
    "x1": "prediction/x1",
    "x2": "prediction/x2",
    "u1": "prediction/u1",
    "u2": "prediction/u2",
}
"""Where the stored predictions go: one curve over future time per prediction."""


def _entities() -> dict[str, EntitySpec]:
    ent: dict[str, EntitySpec] = {p: s for p, _, _, s in PHYSICS_COLUMNS}
    ent.update({p: s for p, _, _, s in RIG_COLUMNS})
    for name, unit in zip(MEASUREMENT_NAMES, _MEAS_UNITS, strict=True):
        ent[f"plant/measurement/{name}"] = EntitySpec(
            f"measurement the controller read: {name}", unit, "control", f"y({name})"
        )
    for i, unit in enumerate(("rad", "rad", "rad/s", "rad/s")):
        ent[X_HAT_ENTITIES[i]] = EntitySpec(
            f"controller's state estimate x̂{i + 1} (StateEstimator.x_hat)",
            unit,
            "control",
            f"x̂{i + 1}",
        )
    for i in range(2):
        ent[D_HAT_ENTITIES[i]] = EntitySpec(
            f"controller's disturbance estimate d̂{i + 1} (StateEstimator.d_hat)",
            "rad/s^2",
            "control",
            f"d̂{i + 1}",
        )
    ent["controller/compute_time_s"] = EntitySpec(
        "wall time of each controller call", "s", "control"
    )
    ent[COST_ENTITY] = EntitySpec(
        "the optimal QP (IMPC) or LQ (DOB-MPC) cost of each step's plan (Prediction.cost)",
        "1",
        "control",
        "J",
    )
    ent["controller/<telemetry name>"] = EntitySpec(
        "every declared telemetry field (Controller.telemetry_fields), e.g. "
        "controller/solver/iterations; its unit is in the series name",
        "(as declared)",
        "control",
    )
    for key, path in PREDICTION_ENTITIES.items():
        unit = "rad" if key.startswith("x") else "N (V on the rig)"
        when = "at t_k + (i+1) Ts" if key.startswith("x") else "held from t_k + i Ts"
        ent[path] = EntitySpec(
            f"predicted {key} over the horizon, {when}: LineStrips2D (time [s], value) logged "
            "at t_k",
            unit,
            "prediction",
            key,
        )
    ent["world/<body>/.../<body>"] = EntitySpec(
        "Transform3D of each body of the LOADED MJCF relative to its parent (MuJoCo's "
        "kinematics of the recorded joint angles, rotor hinges included)",
        "m",
        "rig",
    )
    ent["world/<body>/geom/<geom>"] = EntitySpec(
        "each visual geom of the loaded MJCF (box, sphere, capsule, cylinder, ellipsoid, mesh), "
        "at its pose in its body, in its colour",
        "m",
        "static",
    )
    ent["world/<body>/thrust/F<i>"] = EntitySpec(
        f"Arrows3D: rotor i's thrust at its site, along its actuator's gear, "
        f"{THRUST_ARROW_SCALE_M_PER_N} m per N",
        "m",
        "rig",
    )
    for p, what in (
        ("world", "view coordinates (right-handed, z up)"),
        ("meta/config", "TextDocument: the resolved config (TOML)"),
        (
            "meta/run",
            "TextDocument: JSON of experiment, controller, seed, version, status, failure, "
            "and the provenance block (git commit, library versions, host, start, command, "
            "config hash)",
        ),
    ):
        ent[p] = EntitySpec(what, "", "static")
    return ent


ENTITIES: dict[str, EntitySpec] = _entities()
"""Entity path -> :class:`EntitySpec` for every entity a recording can hold (documented in
``docs/recordings.md``). ``controller/<telemetry name>`` stands for one entity per declared
telemetry field, see :func:`telemetry_entity`; the ``world/<body>...`` rows stand for the
bodies and geoms of the loaded model."""

_SAFE = re.compile(r"[^A-Za-z0-9_\-./]")


def telemetry_entity(name: str) -> str:
    """Return the entity path of a declared telemetry field: ``controller/<name>``.

    Characters outside ``[A-Za-z0-9_-./]`` become ``_`` because Rerun would otherwise need
    them escaped.
    """
    return f"controller/{_SAFE.sub('_', name).strip('/')}"


def safe_name(name: str) -> str:
    """Return ``name`` with every character Rerun would need escaped (and ``/``) as ``_``."""
    return re.sub(r"[^A-Za-z0-9_\-.]", "_", name) or "_"


def series_name(label: str, unit: str) -> str:
    """Return a legend name with its unit, ``"x1 [rad]"`` (no brackets for "" and "1")."""
    return label if unit in ("", "1") else f"{label} [{unit}]"


# ------------------------------------------------------------------------------ colours (RGB)
# References grey, true signals dark, estimates orange, so that the Fig. 3/5 panels read "true
# vs estimated" at a glance.

BLUE, RED, GREY = (31, 119, 180), (214, 39, 40), (150, 150, 150)
"""x1 (and x3), x2 (and x4), references and commands."""
# True values in near-white: Rerun's default theme is dark, and a dark grey line on it (the
# first choice) could hardly be seen, as the headless viewer's screenshots showed.
LIGHT, ORANGE, GREEN, PURPLE = (230, 230, 230), (255, 127, 14), (44, 160, 44), (148, 103, 189)
"""True disturbances; estimates; applied inputs; thrusts."""
PREDICTION_COLOUR = (23, 190, 207)
"""The predictions (cyan): unlike every other series colour, so a screenshot tells it apart."""
BEAM_COLOUR = (217, 140, 38)
"""The beam's colour in the 3D view of the shipped models (their ``beam`` material)."""


def check_no_collision(entities: Sequence[str]) -> None:
    """Raise ValueError when a telemetry entity collides with one the recorder fills itself."""
    own = {"controller/compute_time_s", COST_ENTITY}
    clash = sorted(own & set(entities))
    if clash:
        raise ValueError(f"telemetry field {clash[0]!r} collides with an entity of the recorder")
