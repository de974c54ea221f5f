"""Time series of a run as tables with units in the column names, for pandas and polars users.

Two tables per trajectory, because a run has two clocks (:class:`~trms_sim.trajectory.Trajectory`):

* physics rate, one row per physics step: ``t_s``, the true state ``x1_rad`` ... ``x4_rad_s``,
  the reference ``r1_rad``, ``r2_rad``, the inputs ``u1_cmd_N``, ``u1_applied_N`` (and u2;
  ``_V`` on the rig driven by its control voltages), the delivered thrusts ``F1_N``,
  ``F2_N``, the true lumped disturbance ``d1_true_rad_s2``, ``d2_true_rad_s2`` and the
  external torques ``tau1_ext_Nm``, ``tau2_ext_Nm``;
* control rate, one row per controller call: ``t_s``, ``step`` (its physics step), the
  measurement ``y_x1_rad`` ... ``y_F2_N``, ``compute_time_s``, and the controller's telemetry,
  each named after its declared field with ``/`` as ``_`` and its unit
  (``x_hat_x1_rad``, ``d_hat_d1_rad_s2``, ``solver_iterations``).

A unit becomes a name suffix: ``rad/s`` -> ``rad_s``, ``rad/s²`` -> ``rad_s2``, ``N·m`` ->
``Nm``; a dimensionless quantity (unit ``1``) has no suffix. Telemetry declared neither by
its registered controller nor in the ``.npz`` gets the suffix ``unit_unknown``. Every column's
unit is also in its Arrow field metadata (``unit``), and a telemetry column has the type its
field declares (a count stays ``int64``, a flag ``bool``).

Arrow (a core dependency) builds the tables; pandas is needed only for
:func:`trajectory_frames`, and its absence is an error naming the ``export`` extra. This module
reads trajectories and never imports :mod:`trms_sim.trajectory` (so that
``Trajectory.to_pandas`` can call it without a cycle); :mod:`trms_sim.export_files` writes a run
folder's tables.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from trms_sim.errors import BadInputError

if TYPE_CHECKING:
    import pandas
    import pyarrow

    from trms_sim.controller import TelemetryField
    from trms_sim.trajectory import Trajectory

__all__ = [
    "FORMATS",
    "ExportError",
    "unit_suffix",
    "unit_of_name",
    "physics_columns",
    "control_columns",
    "trajectory_tables",
    "trajectory_frames",
]

FORMATS = ("parquet", "csv")
"""The file formats of :func:`trms_sim.export_files.export_run`."""

_UNIT_SUFFIX = {
    "1": "",
    "": "",
    "rad": "rad",
    "rad/s": "rad_s",
    "rad/s²": "rad_s2",
    "rad/s^2": "rad_s2",
    "rad·s": "rad_s_int",
    "N": "N",
    "N·m": "Nm",
    "Nm": "Nm",
    "s": "s",
    "µs": "us",
    "%": "pct",
}


class ExportError(BadInputError, ValueError):
    """Bad input to an export: a folder without trajectories, or pandas not installed."""


def unit_suffix(unit: str) -> str:
    """Return the column-name suffix of a unit (``rad/s`` -> ``rad_s``; ``1`` -> no suffix).

    A unit outside the table is written with its non-alphanumeric characters as ``_``.
    """
    if unit in _UNIT_SUFFIX:
        return _UNIT_SUFFIX[unit]
    return "".join(c if c.isalnum() else "_" for c in unit).strip("_")


_SUFFIX_UNIT = (
    ("_rad_s_int", "rad·s"),
    ("_rad_s2", "rad/s²"),
    ("_rad_s", "rad/s"),
    ("_rad", "rad"),
    ("_Nm", "N·m"),
    ("_N", "N"),
    ("_us", "µs"),
    ("_s", "s"),
    ("_Hz", "Hz"),
    ("_hz", "Hz"),
    ("_V", "V"),
    ("_pct", "%"),
    ("_percent", "%"),
)


def unit_of_name(name: str) -> str:
    """Return the unit a key's name states by its suffix (``amplitude_Nm`` -> ``N·m``).

    The project puts units in key names (``duration_s``); a name without a unit suffix
    (``mass_factor``, ``horizon_steps``, ``seed``) is dimensionless: ``1``.
    """
    for suffix, unit in _SUFFIX_UNIT:
        if name.endswith(suffix):
            return unit
    return "1"


def _name(base: str, unit: str) -> str:
    suffix = unit_suffix(unit)
    return f"{base}_{suffix}" if suffix else base


_STATE_UNITS = ("rad", "rad", "rad/s", "rad/s")
_MEASUREMENT = (
    ("x1", "rad"),
    ("x2", "rad"),
    ("x3", "rad/s"),
    ("x4", "rad/s"),
    ("F1", "N"),
    ("F2", "N"),
)


Series = list[tuple[str, str, np.ndarray]]
"""Columns of a table in order: (name with its unit suffix, unit, values)."""


def _physics_series(traj: Trajectory) -> Series:
    cols: Series = [("t_s", "s", np.asarray(traj.t, dtype=float))]
    for i, unit in enumerate(_STATE_UNITS):
        cols.append((_name(f"x{i + 1}", unit), unit, traj.x[:, i]))
    u_unit = traj.input_unit  # N, or V on the rig driven by its control voltages
    groups = (
        ("r{}_rad", "rad", traj.r),
        (f"u{{}}_cmd_{unit_suffix(u_unit)}", u_unit, traj.u_cmd),
        (f"u{{}}_applied_{unit_suffix(u_unit)}", u_unit, traj.u_applied),
        ("F{}_N", "N", traj.thrust),
        ("d{}_true_rad_s2", "rad/s²", traj.d_true),
        ("tau{}_ext_Nm", "N·m", traj.tau_ext),
    )
    for pattern, unit, values in groups:
        cols += [(pattern.format(i + 1), unit, values[:, i]) for i in range(2)]
    return cols


def physics_columns(traj: Trajectory) -> dict[str, np.ndarray]:
    """Return the physics-rate series of a trajectory, by column name with its unit."""
    return {name: values for name, _, values in _physics_series(traj)}


def _telemetry_fields(traj: Trajectory) -> Mapping[str, TelemetryField]:
    """Return the declaration of each telemetry key: the registered class's, else the file's.

    The class wins (a file written before ``dtype`` was declared reads as float64); the
    declaration saved in the ``.npz`` covers a controller whose plugin is not installed here.
    """
    from trms_sim.controller import ControllerError, registry

    fields = {f.name: f for f in traj.telemetry_fields if f.description != "(undeclared)"}
    try:
        cls = registry().get(str(traj.meta.get("controller_type", "")))
    except ControllerError:  # a broken plugin elsewhere must not stop an export
        cls = None
    if cls is not None:
        fields.update({f.name: f for f in cls.telemetry_fields})
    return fields


def _typed(values: np.ndarray, dtype: str) -> np.ndarray:
    """Return telemetry (floats, NaN where none) as its declared type; NaN becomes masked."""
    values = np.asarray(values, dtype=float)
    if dtype == "float64":
        return values
    missing = ~np.isfinite(values)
    filled = np.where(missing, 0.0, values)
    typed = filled.astype(np.int64) if dtype == "int64" else filled != 0.0
    return np.ma.masked_array(typed, mask=missing) if missing.any() else typed


def _control_series(traj: Trajectory) -> Series:
    idx = np.asarray(traj.ctrl_index)
    cols: Series = [
        ("t_s", "s", np.asarray(traj.t, dtype=float)[idx]),
        ("step", "1", idx.astype(np.int64)),
    ]
    for i, (sym, unit) in enumerate(_MEASUREMENT):
        cols.append((_name(f"y_{sym}", unit), unit, traj.y[:, i]))
    cols.append(("compute_time_s", "s", np.asarray(traj.compute_time_s, dtype=float)))
    fields = _telemetry_fields(traj)
    names = {name for name, _, _ in cols}
    for key, values in traj.telemetry.items():
        base = key.replace("/", "_")
        field = fields.get(key)
        if field is None:
            name, unit, typed = f"{base}_unit_unknown", "", np.asarray(values)
        else:
            name, unit, typed = _name(base, field.unit), field.unit, _typed(values, field.dtype)
        if name in names:  # two keys that differ only by "/" versus "_": keep both
            name = f"telemetry_{name}"
        names.add(name)
        cols.append((name, unit, typed))
    return cols


def control_columns(traj: Trajectory) -> dict[str, np.ndarray]:
    """Return the control-rate series of a trajectory, by column name with its unit.

    Telemetry declared ``int64`` or ``bool`` (:class:`~trms_sim.controller.TelemetryField`)
    has that type, as a masked array where a value is missing.
    """
    return {name: values for name, _, values in _control_series(traj)}


def _table(cols: Series, meta: Mapping[str, Any]) -> pyarrow.Table:
    import pyarrow as pa

    from trms_sim.jsonio import dumps
    from trms_sim.tables import with_units

    table = pa.table({name: pa.array(values) for name, _, values in cols})
    table = with_units(table, {name: unit for name, unit, _ in cols})
    return table.replace_schema_metadata({"trms_run": dumps(dict(meta), indent=None)})


def _facts(traj: Trajectory) -> dict[str, Any]:
    meta = {k: v for k, v in traj.meta.items() if k != "config_toml"}
    return {"status": traj.status, "failure": traj.failure, "dt_s": traj.dt, **meta}


def trajectory_tables(traj: Trajectory) -> dict[str, pyarrow.Table]:
    """Return ``{"physics": table, "control": table}`` as Arrow tables.

    Each field's metadata ``unit`` holds its unit (``rad/s``; ``1`` for a count or a flag,
    empty where unknown); each table's schema metadata ``trms_run`` holds the run facts
    (status, failure, dt_s, and the trajectory's meta without the config text) as JSON.
    """
    facts = _facts(traj)
    return {
        "physics": _table(_physics_series(traj), facts),
        "control": _table(_control_series(traj), facts),
    }


def trajectory_frames(traj: Trajectory) -> dict[str, pandas.DataFrame]:
    """Return ``{"physics": DataFrame, "control": DataFrame}``, columns with their units.

    Raises:
        ExportError: pandas is not installed (``pip install 'trms-sim[export]'``).
    """
    try:
        import pandas  # noqa: F401 - only to say which extra is missing
    except ImportError:
        raise ExportError(
            "Trajectory.to_pandas needs pandas: pip install 'trms-sim[export]'"
        ) from None
    return {k: t.to_pandas() for k, t in trajectory_tables(traj).items()}
