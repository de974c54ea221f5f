"""Rerun recordings of closed-loop runs: write, stream live, read back.

This is the only module of the project that imports ``rerun`` (0.41). A :class:`Recorder`
turns the columnar :class:`~trms_sim.trajectory.Trajectory` of a run into a Rerun recording:
scalar time series under the paper's symbols, a moving 3D model of the rig, the run's
provenance, and a default blueprint that lays the paper's Fig. 2-5 out next to the 3D view.
:func:`read_recording` and :func:`read_contents` read an ``.rrd`` file back with
``rerun.chunk.RrdReader``.

Why it is built the way it is (measured on Rerun 0.41, see ``docs/recordings.md``):

* Per-step ``rr.log`` costs ~30 us a call, ten times the physics. Even ``send_columns`` costs
  ~100-200 us of Python per entity per call. So each send builds ONE Arrow record batch per
  clock (physics rate, control rate, rig rate) that holds every entity as a column with Rerun's
  column metadata, and hands it to ``RecordingStream.send_record_batch`` (a columnar send like
  ``send_columns``, one Rust call for all entities).
* Rerun's cost is per chunk (~20-50 us) plus per row, so sends are throttled by WALL time
  (``min_send_interval_s``): a live viewer still sees data arrive several times a second,
  while a run that is faster than real time is not charged per simulated second.
"""

from __future__ import annotations

import functools
import json
import re
import shutil
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from trms_sim.trajectory import Trajectory

__all__ = [
    "ENTITIES",
    "EntitySpec",
    "HeadlessViewer",
    "RecordingContents",
    "Recorder",
    "list_entities",
    "pixels_of_colour",
    "read_contents",
    "read_provenance",
    "read_recording",
    "telemetry_entity",
]

TIMELINE = "time"
"""The one timeline of a recording: simulated time since the run's start (a duration) [s]."""

THRUST_ARROW_SCALE_M_PER_N = 0.04
"""Length of a thrust arrow in the 3D view per newton of rotor thrust [m/N]."""

DEFAULT_GRPC_PORT = 9876
"""Port of a viewer started with ``spawn=True`` (Rerun's default)."""


class EntitySpec(NamedTuple):
    """What one entity path of a recording holds.

    Attributes:
        meaning: plain-language description.
        unit: SI unit of the values ("" if none).
        rate: ``"physics"`` (every physics step), ``"control"`` (every controller call),
            ``"rig"`` (the 3D rig rate, >= 50 Hz) or ``"static"``.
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
        spec = EntitySpec(f"controller's command, held, rotor {i + 1}", "N", "physics", f"u{i + 1}")
        out.append((f"input/commanded/u{i + 1}", "u_cmd", i, spec))
    for i in range(2):
        spec = EntitySpec(
            f"input applied after the plant's limits, rotor {i + 1}", "N", "physics", f"u{i + 1}"
        )
        out.append((f"input/applied/u{i + 1}", "u_applied", i, spec))
    for i in range(2):
        spec = EntitySpec(f"thrust delivered by rotor {i + 1}", "N", "physics", f"F{i + 1}")
        out.append((f"input/thrust/F{i + 1}", "thrust", i, spec))
    for i in range(2):
        spec = EntitySpec(f"true lumped disturbance on x{i + 1}", "rad/s^2", "physics", f"d{i + 1}")
        out.append((f"disturbance/true/d{i + 1}", "d_true", i, spec))
    for i in range(2):
        spec = EntitySpec(f"external torque on x{i + 1}", "N*m", "physics", f"tau{i + 1}")
        out.append((f"disturbance/external/tau{i + 1}", "tau_ext", i, spec))
    return out


PHYSICS_COLUMNS = _physics_columns()

MEASUREMENT_NAMES = ("x1", "x2", "x3", "x4", "F1", "F2")
_MEAS_UNITS = ("rad", "rad", "rad/s", "rad/s", "N", "N")

# Entities of the 3D rig (the beam frame is a child of the yaw frame, so a point p of the beam
# is at Rz(x1) R_{-y}(x2) p in the world, as in models/trms.xml).
RIG_YAW = "world/rig/yaw"
RIG_BEAM = "world/rig/yaw/beam"
RIG_THRUST = ("world/rig/yaw/beam/thrust/F1", "world/rig/yaw/beam/thrust/F2")
_ROTOR_POS = ((-0.04, 0.0, 0.0), (-0.29, 0.0, 0.0))  # rotor sites in the beam frame [m]
_THRUST_DIR = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0))  # thrust direction in the beam frame


def _entities() -> dict[str, EntitySpec]:
    ent: dict[str, EntitySpec] = {p: s for p, _, _, s in PHYSICS_COLUMNS}
    for name, unit in zip(MEASUREMENT_NAMES, _MEAS_UNITS, strict=True):
        ent[f"plant/measurement/{name}"] = EntitySpec(
            f"measurement the controller read: {name}", unit, "control", f"y({name})"
        )
    for i, unit in enumerate(("rad", "rad", "rad/s", "rad/s")):
        ent[f"estimate/x_hat/x{i + 1}"] = EntitySpec(
            f"controller's state estimate (telemetry x_hat/x{i + 1})", unit, "control", f"x̂{i + 1}"
        )
    for i in range(2):
        ent[f"disturbance/estimate/d{i + 1}"] = EntitySpec(
            f"controller's disturbance estimate (telemetry d_hat/d{i + 1})",
            "rad/s^2",
            "control",
            f"d̂{i + 1}",
        )
    ent["controller/compute_time_s"] = EntitySpec(
        "wall time of each controller call", "s", "control"
    )
    ent["controller/<telemetry name>"] = EntitySpec(
        "every other telemetry key, e.g. controller/solver/iterations", "(as reported)", "control"
    )
    ent[RIG_YAW] = EntitySpec("Transform3D: rotation about world z by x1", "", "rig", "x1")
    ent[RIG_BEAM] = EntitySpec("Transform3D: rotation about beam -y by x2", "", "rig", "x2")
    for i in range(2):
        ent[RIG_THRUST[i]] = EntitySpec(
            f"Arrows3D: rotor {i + 1} thrust, {THRUST_ARROW_SCALE_M_PER_N} m per N", "m", "rig", ""
        )
    for p, what in (
        ("world", "view coordinates (right-handed, z up)"),
        ("world/tower", "the tower (cylinder, z from -0.6 to -0.02 m)"),
        ("world/base", "the base plate (box)"),
        ("world/rig/yaw/pivot", "the pivot (sphere)"),
        ("world/rig/yaw/beam/rod", "the beam, -0.29 to 0.25 m along its x (capsule)"),
        ("world/rig/yaw/beam/counterweight", "the beam mass at l_c = 0.25 m (sphere)"),
        ("world/rig/yaw/beam/rotor1", "main rotor disc at -0.04 m, thrust along beam +y"),
        ("world/rig/yaw/beam/rotor2", "tail rotor disc at -0.29 m, thrust along beam +z"),
        ("meta/config", "TextDocument: the resolved config (TOML)"),
        (
            "meta/run",
            "TextDocument: JSON of experiment, controller, seed, version, status, failure",
        ),
    ):
        ent[p] = EntitySpec(what, "", "static")
    return ent


ENTITIES: dict[str, EntitySpec] = _entities()
"""Entity path -> :class:`EntitySpec` for every entity a recording holds (documented in
``docs/recordings.md``). ``controller/<telemetry name>`` stands for one entity per telemetry
key that is not ``x_hat/*`` or ``d_hat/*``; see :func:`telemetry_entity`."""

_SAFE = re.compile(r"[^A-Za-z0-9_\-./]")


def telemetry_entity(name: str) -> str:
    """Return the entity path of a telemetry key.

    ``x_hat/<k>`` -> ``estimate/x_hat/<k>``; ``d_hat/<k>`` -> ``disturbance/estimate/<k>``;
    anything else -> ``controller/<name>``. Characters outside ``[A-Za-z0-9_-./]`` become ``_``
    because Rerun would otherwise need them escaped.
    """
    safe = _SAFE.sub("_", name).strip("/")
    if safe.startswith("x_hat/"):
        return f"estimate/{safe}"
    if safe.startswith("d_hat/"):
        return f"disturbance/estimate/{safe[len('d_hat/') :]}"
    return f"controller/{safe}"


# --------------------------------------------------------------------------------------------
# Arrow helpers: one record batch per clock, each entity a column with Rerun's metadata.


def _field(entity: str, desc: Any, dtype: pa.DataType) -> pa.Field:
    """Return an Arrow field that Rerun reads as component ``desc`` of ``entity``."""
    meta = {
        b"rerun:kind": b"data",
        b"rerun:entity_path": ("/" + entity).encode(),
        b"rerun:archetype": desc.archetype.encode(),
        b"rerun:component": desc.component.encode(),
        b"rerun:component_type": desc.component_type.encode(),
    }
    return pa.field(f"/{entity}:{desc.component}", dtype, metadata=meta)


_TIME_FIELD = pa.field(
    TIMELINE,
    pa.duration("ns"),
    nullable=False,
    metadata={b"rerun:kind": b"index", b"rerun:index_name": TIMELINE.encode()},
)
_SCALAR = rr.Scalars.descriptor_scalars()
_QUAT = rr.Transform3D.descriptor_quaternion()
_VEC = rr.Arrows3D.descriptor_vectors()


def _time_array(t_s: np.ndarray) -> pa.Array:
    """Seconds -> Arrow duration[ns] (rounded, so 1 kHz steps stay exact)."""
    return pa.array(
        np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64), pa.duration("ns")
    )


_F64_LIST = pa.list_(pa.float64())
_OFFSETS = np.arange(1 << 16, dtype=np.int32)


def _f64_list(values: np.ndarray) -> pa.Array:
    """Convert (k,) values to an Arrow list<float64> column, one value per row.

    That is Rerun's own column layout, so Rerun need not rewrap a plain column.
    """
    global _OFFSETS
    values = np.asarray(values, dtype=np.float64)
    k = len(values)
    if k + 1 > len(_OFFSETS):
        _OFFSETS = np.arange(2 * (k + 1), dtype=np.int32)
    return pa.ListArray.from_arrays(pa.array(_OFFSETS[: k + 1]), pa.array(values))


def _fixed_list_type(width: int) -> pa.DataType:
    """Rerun's own column type for a batch of float32 vectors: list<fixed_size_list[width]>."""
    return pa.list_(pa.list_(pa.field("item", pa.float32(), nullable=False), width))


def _fixed_list(values: np.ndarray, width: int) -> pa.Array:
    """(k, width) -> one float32 vector per row, typed exactly as Rerun's ``columns()`` does.

    The viewer matches components by physical type: a bare fixed_size_list with nullable items
    is silently not drawn (seen for Arrows3D), so this mirrors
    ``rr.Arrows3D.columns(vectors=...)`` to the letter.
    """
    global _OFFSETS
    flat = pa.array(np.ascontiguousarray(values, dtype=np.float32).reshape(-1))
    inner = pa.FixedSizeListArray.from_arrays(
        flat, type=pa.list_(pa.field("item", pa.float32(), nullable=False), width)
    )
    k = len(inner)
    if k + 1 > len(_OFFSETS):
        _OFFSETS = np.arange(2 * (k + 1), dtype=np.int32)
    return pa.ListArray.from_arrays(pa.array(_OFFSETS[: k + 1]), inner)


def _quat_z(angle: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotations about +z by ``angle`` [rad], shape (k, 4)."""
    q = np.zeros((len(angle), 4))
    q[:, 2] = np.sin(0.5 * angle)
    q[:, 3] = np.cos(0.5 * angle)
    return q


def _quat_minus_y(angle: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) of rotations about -y by ``angle`` [rad], shape (k, 4)."""
    q = np.zeros((len(angle), 4))
    q[:, 1] = -np.sin(0.5 * angle)
    q[:, 3] = np.cos(0.5 * angle)
    return q


# --------------------------------------------------------------------------------------------
# Colours of the series (RGB). References grey, true signals dark, estimates orange, so that the
# Fig. 3/5 panels read "true vs estimated" at a glance.

_BLUE, _RED, _GREY = (31, 119, 180), (214, 39, 40), (150, 150, 150)
BEAM_COLOUR = (217, 140, 38)
"""The beam's colour in the 3D rig view (RGB)."""
# True values in near-white: Rerun's default theme is dark, and a dark grey line on it (the
# first choice) could hardly be seen, as the headless viewer's screenshots showed.
_LIGHT, _ORANGE, _GREEN, _PURPLE = (230, 230, 230), (255, 127, 14), (44, 160, 44), (148, 103, 189)


def _styles(telemetry_entities: Sequence[str]) -> dict[str, tuple[str, tuple[int, int, int]]]:
    """Entity path -> (legend name, colour) for every scalar entity."""
    st: dict[str, tuple[str, tuple[int, int, int]]] = {}
    for i, col in enumerate((_BLUE, _RED, _BLUE, _RED)):
        st[f"plant/state/x{i + 1}"] = (f"x{i + 1}", col)
        st[f"estimate/x_hat/x{i + 1}"] = (f"x̂{i + 1}", _ORANGE)
    for i in range(2):
        st[f"reference/r{i + 1}"] = (f"r{i + 1}", _GREY)
        st[f"input/commanded/u{i + 1}"] = (f"u{i + 1} commanded", _GREY)
        st[f"input/applied/u{i + 1}"] = (f"u{i + 1} applied", _GREEN)
        st[f"input/thrust/F{i + 1}"] = (f"F{i + 1}", _PURPLE)
        st[f"disturbance/true/d{i + 1}"] = (f"d{i + 1} true", _LIGHT)
        st[f"disturbance/estimate/d{i + 1}"] = (f"d{i + 1} estimated", _ORANGE)
        st[f"disturbance/external/tau{i + 1}"] = (f"tau{i + 1}", _PURPLE)
    for name in MEASUREMENT_NAMES:
        st[f"plant/measurement/{name}"] = (f"{name} measured", _GREY)
    st["controller/compute_time_s"] = ("compute time", _LIGHT)
    for ent in telemetry_entities:
        st.setdefault(ent, (ent.split("/", 1)[1], _BLUE))
    return st


@functools.lru_cache(maxsize=16)
def _styles_batch(telemetry_entities: tuple[str, ...]) -> pa.RecordBatch:
    """One static record batch with every series' legend name, colour and width.

    One batch instead of one ``rr.log`` per entity (~50 calls would cost ~5 ms); cached, since a
    sweep records many runs of the same controller (a RecordBatch is immutable).
    """
    styles = _styles(telemetry_entities)
    d_name = rr.SeriesLines.descriptor_names()
    d_col = rr.SeriesLines.descriptor_colors()
    d_width = rr.SeriesLines.descriptor_widths()
    fields, cols = [], []
    for ent, (name, (r, g, b)) in styles.items():
        rgba = (r << 24) | (g << 16) | (b << 8) | 0xFF
        for desc, typ, val in (
            (d_name, pa.string(), name),
            (d_col, pa.uint32(), rgba),
            # The applied input is wider: inside the bounds it equals the commanded one, and
            # drawn at the same width the commanded line hid it.
            (d_width, pa.float32(), 3.0 if ent.startswith("input/applied/") else 1.5),
        ):
            fields.append(_field(ent, desc, pa.list_(typ)))
            cols.append(pa.array([[val]], pa.list_(typ)))
    return pa.RecordBatch.from_arrays(cols, schema=pa.schema(fields))


def _blueprint(solver_entities: Sequence[str]) -> rrb.Blueprint:
    """Build the default layout: the 3D rig beside tabs for Fig. 2/4, Fig. 3/5, solver."""

    def ts(name: str, *paths: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/", contents=list(paths))

    fig24 = rrb.Vertical(
        ts("x1 with r1 [rad]", "plant/state/x1", "reference/r1"),
        ts("u1 [N]", "input/applied/u1", "input/commanded/u1"),
        ts("x2 with r2 [rad]", "plant/state/x2", "reference/r2"),
        ts("u2 [N]", "input/applied/u2", "input/commanded/u2"),
        name="Fig. 2/4 tracking",
    )
    fig35 = rrb.Vertical(
        ts("d1 true vs estimated [rad/s²]", "disturbance/true/d1", "disturbance/estimate/d1"),
        ts("d2 true vs estimated [rad/s²]", "disturbance/true/d2", "disturbance/estimate/d2"),
        name="Fig. 3/5 disturbances",
    )
    solver_views = [ts("compute time [s]", "controller/compute_time_s")]
    solver_views += [ts(e.split("/", 1)[1], e) for e in solver_entities]
    solver = rrb.Grid(*solver_views, name="Solver")
    states = rrb.Vertical(
        ts("x3 (true, estimated) [rad/s]", "plant/state/x3", "estimate/x_hat/x3"),
        ts("x4 (true, estimated) [rad/s]", "plant/state/x4", "estimate/x_hat/x4"),
        ts("thrust F1, F2 [N]", "input/thrust/**"),
        ts("external torque [N·m]", "disturbance/external/**"),
        name="States & inputs",
    )
    provenance = rrb.TextDocumentView(name="Provenance", origin="meta")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="Rig", origin="world"),
            rrb.Tabs(fig24, fig35, solver, states, provenance, active_tab=0),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=False,
    )


# --------------------------------------------------------------------------------------------


def _viewer_executable() -> str | None:
    """Return the venv's ``rerun`` viewer if ``rerun`` is not on PATH (venv not activated)."""
    if shutil.which("rerun") is not None:
        return None
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else None


class Recorder:
    """Write a run to a Rerun recording (an ``.rrd`` file and/or a live viewer).

    Use::

        rec = Recorder(path, recording_name="fig2-dob_mpc-seed0", spawn=False)
        rec.start(traj.meta, telemetry_names)
        ...  rec.log(traj, start, stop) every ~0.25-1 s of simulated time ...
        rec.finish(traj.status, traj.failure)
        rec.close()

    Args:
        path: the ``.rrd`` file to write, or None for live viewing only.
        recording_name: the name the viewer shows for this recording.
        application_id: Rerun application id; recordings of one id share a blueprint.
        spawn: also start a local viewer and stream to it (port 9876).
        connect_url: also stream to a running viewer at this gRPC URL,
            e.g. ``rerun+http://127.0.0.1:9876/proxy``.
        rig_rate_hz: rate of the 3D rig transforms and thrust arrows [Hz], decimated from the
            physics rows (at least this rate; 50 Hz is the floor the design asks for).
        min_send_interval_s: least WALL time between two sends [s]; ``log`` calls in between
            only extend what is pending. 0 sends on every ``log`` call.
        series_stride: keep every ``series_stride``-th physics step (k % stride == 0) and every
            ``series_stride``-th controller call in the scalar series. 1 (the default) keeps every
            row; larger values trade resolution for recording cost, which grows with the number
            of rows (~0.1 us per entity-row, see docs/recordings.md).
        flush_timeout_s: longest wait for the sinks at :meth:`close` [s]; a live viewer that
            cannot be reached then costs a warning, never a hung run.

    Raises:
        ValueError: no sink (no path, no spawn, no connect_url), rig_rate_hz <= 0 or
            series_stride < 1.
    """

    def __init__(
        self,
        path: Path | None,
        *,
        recording_name: str,
        application_id: str = "trms_sim",
        spawn: bool = False,
        connect_url: str | None = None,
        rig_rate_hz: float = 50.0,
        min_send_interval_s: float = 0.1,
        series_stride: int = 1,
        flush_timeout_s: float = 10.0,
    ) -> None:
        if path is None and not spawn and connect_url is None:
            raise ValueError("Recorder needs a path, spawn=True or a connect_url")
        if not rig_rate_hz > 0:
            raise ValueError(f"rig_rate_hz must be positive, got {rig_rate_hz}")
        self.path = Path(path) if path is not None else None
        self.rig_rate_hz = float(rig_rate_hz)
        self.min_send_interval_s = float(min_send_interval_s)
        if int(series_stride) < 1:
            raise ValueError(f"series_stride must be >= 1, got {series_stride}")
        self.series_stride = int(series_stride)
        self.flush_timeout_s = float(flush_timeout_s)
        # An explicit stream, never the global one, so that recordings never cross (tests and
        # sweeps may hold several at once).
        self._rec = rr.RecordingStream(application_id)
        sinks: list[Any] = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path)))
        urls: list[str] = []
        if spawn:
            # Start the viewer only; the stream is attached below together with the file, since
            # set_sinks replaces whatever sinks a recording had.
            rr.spawn(
                port=DEFAULT_GRPC_PORT,
                connect=False,
                recording=self._rec,
                executable_path=_viewer_executable(),
            )
            urls.append(f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy")
        if connect_url is not None and connect_url not in urls:
            urls.append(connect_url)
        sinks += [rr.GrpcSink(u) for u in urls]
        self._rec.set_sinks(*sinks)
        self._rec.send_recording_name(recording_name)
        self._meta: dict[str, Any] = {}
        self._started = False
        self._finished = False
        self._closed = False
        # Pending rows: physics [_sent, _pending_stop) of the latest trajectory seen.
        self._traj: Trajectory | None = None
        self._sent = 0
        self._pending_stop = 0
        self._last_send = -np.inf
        self._ctrl_schema: tuple[tuple[str, ...], pa.Schema] | None = None
        self._phys_schema = pa.schema(
            [_TIME_FIELD] + [_field(p, _SCALAR, _F64_LIST) for p, _, _, _ in PHYSICS_COLUMNS]
        )
        vec3, vec4 = _fixed_list_type(3), _fixed_list_type(4)
        self._rig_schema = pa.schema(
            [
                _TIME_FIELD,
                _field(RIG_YAW, _QUAT, vec4),
                _field(RIG_BEAM, _QUAT, vec4),
                _field(RIG_THRUST[0], _VEC, vec3),
                _field(RIG_THRUST[1], _VEC, vec3),
            ]
        )

    # ---------------------------------------------------------------------------------------

    def start(self, meta: Mapping[str, Any], telemetry_names: Sequence[str]) -> None:
        """Log the static data: provenance, series styles, the rig geometry and the blueprint.

        Args:
            meta: run facts; ``config_toml`` (the resolved config, TOML text) goes to
                ``meta/config``, everything else (experiment, controller, seed, version, ...)
                to ``meta/run`` as JSON, with ``status: "running"`` until :meth:`finish`.
            telemetry_names: the controller's telemetry keys, for styles and solver panels.
        """
        if self._started:
            raise RuntimeError("Recorder.start called twice")
        self._started = True
        rec = self._rec
        self._meta = {k: v for k, v in meta.items() if k != "config_toml"}
        config = str(meta.get("config_toml", ""))
        rec.log("meta/config", rr.TextDocument(config, media_type=rr.MediaType.TEXT), static=True)
        self._log_run_facts(status="running", failure=None)

        tel_entities = [telemetry_entity(n) for n in telemetry_names]
        if "controller/compute_time_s" in tel_entities:
            raise ValueError("telemetry key 'compute_time_s' collides with the compute time")
        rec.send_record_batch(_styles_batch(tuple(tel_entities)), index=None)
        self._log_rig_geometry()
        solver = [e for e in tel_entities if e.startswith("controller/")]
        # make_default: the layout travels in the file; make_active: a live viewer switches to
        # it for each new run instead of keeping a stale layout from another controller.
        rec.send_blueprint(_blueprint(solver), make_active=True, make_default=True)

    def _log_run_facts(self, status: str, failure: str | None) -> None:
        facts = {**self._meta, "status": status, "failure": failure}
        text = json.dumps(facts, indent=2, sort_keys=True, default=str)
        self._rec.log("meta/run", rr.TextDocument(text, media_type=rr.MediaType.TEXT), static=True)
        # Also as recording properties, which the viewer lists with the recording.
        scalarish = {k: v for k, v in facts.items() if isinstance(v, str | int | float | bool)}
        if scalarish:
            self._rec.send_property("run", rr.AnyValues(**scalarish))

    def _log_rig_geometry(self) -> None:
        rec = self._rec
        s45 = float(np.sqrt(0.5))
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/tower",
            rr.Cylinders3D(
                lengths=[0.58], radii=[0.02], centers=[[0, 0, -0.31]], colors=[(153, 158, 166)]
            ),
            static=True,
        )
        rec.log(
            "world/base",
            rr.Boxes3D(
                half_sizes=[[0.12, 0.12, 0.02]],
                centers=[[0, 0, -0.58]],
                colors=[(153, 158, 166)],
                fill_mode="solid",
            ),
            static=True,
        )
        rec.log(
            "world/rig/yaw/pivot",
            rr.Ellipsoids3D(half_sizes=[[0.025] * 3], colors=[(153, 158, 166)], fill_mode="solid"),
            static=True,
        )
        # Capsules and cylinders extend along their local +z; rotate them onto the beam's axes.
        rec.log(
            "world/rig/yaw/beam/rod",
            rr.Capsules3D(
                lengths=[0.54],
                radii=[0.008],
                translations=[[-0.29, 0, 0]],
                quaternions=[[0, s45, 0, s45]],  # +z -> +x
                colors=[BEAM_COLOUR],
            ),
            static=True,
        )
        rec.log(
            "world/rig/yaw/beam/counterweight",
            rr.Ellipsoids3D(
                half_sizes=[[0.03] * 3],
                centers=[[0.25, 0, 0]],
                colors=[(64, 64, 64)],
                fill_mode="solid",
            ),
            static=True,
        )
        rec.log(
            "world/rig/yaw/beam/rotor1",
            rr.Cylinders3D(
                lengths=[0.008],
                radii=[0.05],
                centers=[[-0.04, 0.03, 0]],
                quaternions=[[-s45, 0, 0, s45]],  # +z -> +y
                colors=[(51, 115, 217, 200)],
            ),
            static=True,
        )
        rec.log(
            "world/rig/yaw/beam/rotor2",
            rr.Cylinders3D(
                lengths=[0.008],
                radii=[0.08],
                centers=[[-0.29, 0, 0.03]],
                colors=[(217, 51, 64, 200)],
            ),
            static=True,
        )
        # The arrows' origins and colours are static; only their vectors change with time.
        for i, colour in enumerate(((51, 115, 217), (217, 51, 64))):
            rec.log(
                RIG_THRUST[i],
                rr.Arrows3D.from_fields(origins=[_ROTOR_POS[i]], colors=[colour], radii=[0.006]),
                static=True,
            )

    # ---------------------------------------------------------------------------------------

    def log(self, traj: Trajectory, start: int, stop: int) -> None:
        """Queue physics rows ``[start, stop)`` and the controller calls among them; send them.

        The rows are sent now if at least ``min_send_interval_s`` of wall time passed since the
        last send, else at a later ``log``, :meth:`finish` or :meth:`close`. Rows passed here must
        not change afterwards (the trajectory of a later call must hold the same values).

        Args:
            traj: the run so far (rows up to ``stop`` filled).
            start: first physics step to send.
            stop: one past the last physics step to send.
        """
        if self._closed:
            raise RuntimeError("Recorder.log after close")
        stop = min(int(stop), traj.n)
        start = int(start)
        if stop <= start:
            return
        if self._traj is not None and start != self._pending_stop:
            self._send()  # not contiguous with what is pending: send that first
            self._sent = start
        elif self._traj is None:
            self._sent = start
        self._traj = traj
        self._pending_stop = stop
        if time.perf_counter() - self._last_send >= self.min_send_interval_s:
            self._send()

    def _send(self) -> None:
        """Send the pending rows as one record batch per clock."""
        traj, a, b = self._traj, self._sent, self._pending_stop
        if traj is None or b <= a:
            return
        rec = self._rec
        s = self.series_stride
        # Physics rate: every scalar as a column of one batch. With a stride, keep the steps
        # k % s == 0, counted from step 0 so that consecutive sends line up.
        rows: slice | np.ndarray = slice(a, b) if s == 1 else np.arange(a + (-a) % s, b, s)
        t = traj.t[rows]
        if len(t):
            cols = [_time_array(t)]
            cols += [_f64_list(getattr(traj, f)[rows, j]) for _, f, j, _ in PHYSICS_COLUMNS]
            rec.send_record_batch(pa.RecordBatch.from_arrays(cols, schema=self._phys_schema))

        # Control rate: the calls whose physics step lies in [a, b) (every s-th call).
        i0, i1 = np.searchsorted(np.asarray(traj.ctrl_index), [a, b], side="left")
        calls: slice | np.ndarray = (
            slice(int(i0), int(i1)) if s == 1 else np.arange(i0 + (-i0) % s, i1, s)
        )
        if len(traj.ctrl_index[calls]):
            rec.send_record_batch(self._control_batch(traj, calls))

        # Rig rate: every `stride`-th physics step, counted from step 0 so sends line up.
        stride = max(1, int(np.floor(1.0 / (self.rig_rate_hz * traj.dt) + 1e-9)))
        ks = np.arange(a + (-a) % stride, b, stride)
        if len(ks):
            x, f = traj.x[ks], traj.thrust[ks]
            vec = [np.outer(f[:, i], _THRUST_DIR[i]) * THRUST_ARROW_SCALE_M_PER_N for i in range(2)]
            rig = [
                _time_array(traj.t[ks]),
                _fixed_list(_quat_z(x[:, 0]), 4),
                _fixed_list(_quat_minus_y(x[:, 1]), 4),
                _fixed_list(vec[0], 3),
                _fixed_list(vec[1], 3),
            ]
            rec.send_record_batch(pa.RecordBatch.from_arrays(rig, schema=self._rig_schema))
        self._sent = b
        self._last_send = time.perf_counter()

    def _control_batch(self, traj: Trajectory, calls: slice | np.ndarray) -> pa.RecordBatch:
        keys = tuple(sorted(traj.telemetry))
        if self._ctrl_schema is None or self._ctrl_schema[0] != keys:
            paths = [f"plant/measurement/{n}" for n in MEASUREMENT_NAMES]
            paths += ["controller/compute_time_s"] + [telemetry_entity(k) for k in keys]
            fields = [_TIME_FIELD] + [_field(p, _SCALAR, _F64_LIST) for p in paths]
            self._ctrl_schema = (keys, pa.schema(fields))
        cols = [_time_array(traj.t[traj.ctrl_index[calls]])]
        cols += [_f64_list(traj.y[calls, j]) for j in range(len(MEASUREMENT_NAMES))]
        cols.append(_f64_list(traj.compute_time_s[calls]))
        cols += [_f64_list(traj.telemetry[k][calls]) for k in keys]
        return pa.RecordBatch.from_arrays(cols, schema=self._ctrl_schema[1])

    # ---------------------------------------------------------------------------------------

    def finish(self, status: str, failure: str | None = None) -> None:
        """Send what is pending and record the run's outcome in ``meta/run``.

        Args:
            status: ``"ok"`` or ``"diverged"`` (any string is stored).
            failure: the cause of a failed run, or None.
        """
        if self._closed:
            raise RuntimeError("Recorder.finish after close")
        self._send()
        if self._started:
            self._log_run_facts(status=status, failure=failure)
        self._finished = True

    def close(self) -> None:
        """Send what is pending, flush and close every sink. Idempotent.

        If :meth:`finish` was never called, ``meta/run`` says ``status: "incomplete"``.
        """
        if self._closed:
            return
        if not self._finished:
            self._send()
            if self._started:
                self._log_run_facts(status="incomplete", failure=None)
        self._closed = True
        try:
            # Bounded: with an unreachable gRPC viewer an unbounded flush never returns.
            self._rec.flush(timeout_sec=self.flush_timeout_s)
        except RuntimeError as exc:  # a live sink failed; the file sink is still written below
            warnings.warn(f"Rerun flush failed: {exc}", RuntimeWarning, stacklevel=2)
        # disconnect() writes what the file sink still holds, its footer, and ends live streams
        # (it waits ~5 s for a viewer that never answered).
        self._rec.disconnect()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Reading back.


@dataclass
class RecordingContents:
    """Everything :func:`read_contents` found in an ``.rrd`` file.

    Attributes:
        scalars: entity path -> (times [s], values); values shape (k,) or (k, ncols).
        components: (entity path, component) -> (times [s], values) for every other temporal
            component, e.g. ``("world/rig/yaw", "Transform3D:quaternion")`` -> (k, 4) xyzw.
        static: entity path -> component -> list of values (the latest static write).
        entities: every entity path (no leading ``/``), sorted, recording properties excluded.
        provenance: ``meta/run`` JSON plus ``config_toml`` (the text of ``meta/config``).
        blueprint: one dict per blueprint view: ``name``, ``class``, ``contents`` (queries).
        application_id: the recording's application id.
        recording_id: the recording's id.
    """

    scalars: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    components: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    static: dict[str, dict[str, list[Any]]] = field(default_factory=dict)
    entities: list[str] = field(default_factory=list)
    provenance: dict[str, Any] = field(default_factory=dict)
    blueprint: list[dict[str, Any]] = field(default_factory=list)
    application_id: str = ""
    recording_id: str = ""


def _list_values(col: pa.Array) -> np.ndarray:
    """Convert a list<...> column to a (k,), (k, n) or (k, n, w) numpy array."""
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
        lengths = col.value_lengths().to_numpy(zero_copy_only=False)
        inner = col.flatten()
        if pa.types.is_fixed_size_list(inner.type):
            w = inner.type.list_size
            flat = inner.flatten().to_numpy(zero_copy_only=False).reshape(-1, w)
        else:
            flat = inner.to_numpy(zero_copy_only=False)
        if len(lengths) and np.all(lengths == 1):
            return flat
        if len(lengths) and np.all(lengths == lengths[0]):
            return flat.reshape(len(lengths), int(lengths[0]), *flat.shape[1:])
        return np.array(col.to_pylist(), dtype=object)
    return col.to_numpy(zero_copy_only=False)


def _concat(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate (times, values) parts in file order and sort by time (stable)."""
    t = np.concatenate([p[0] for p in parts])
    v = np.concatenate([p[1] for p in parts])
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def _last_row(rb: pa.RecordBatch) -> tuple[int, int]:
    """(index, key) of the newest row: row ids start with big-endian nanoseconds."""
    raw = rb.column(0).cast(pa.binary()).to_pylist()
    keys = [int.from_bytes(r, "big") for r in raw]
    i = int(np.argmax(keys))
    return i, keys[i]


def read_contents(path: str | Path) -> RecordingContents:
    """Read an ``.rrd`` file written by :class:`Recorder` (works on files closed early too).

    Args:
        path: the ``.rrd`` file.

    Returns:
        A :class:`RecordingContents` (times in seconds of the ``time`` timeline).
    """
    reader = RrdReader(Path(path))
    out = RecordingContents()
    stores = reader.recordings()
    if stores:
        out.application_id, out.recording_id = stores[0].application_id, stores[0].recording_id
    temporal: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    static_rows: dict[tuple[str, str], tuple[int, list[Any]]] = {}
    entities: set[str] = set()
    for chunk in reader.stream():
        ent = chunk.entity_path.lstrip("/")
        if ent.startswith("__properties"):
            continue
        entities.add(ent)
        rb = chunk.to_record_batch()
        names = rb.schema.names
        if chunk.is_static:
            if rb.num_rows == 0:
                continue
            last, row_key = _last_row(rb)
            for j, f in enumerate(rb.schema):
                if (f.metadata or {}).get(b"rerun:kind") != b"data":
                    continue
                comp = f.metadata.get(b"rerun:component", f.name.encode()).decode()
                key = (ent, comp)
                # Static data can be rewritten (meta/run at finish): the newest write wins.
                if key not in static_rows or row_key >= static_rows[key][0]:
                    static_rows[key] = (row_key, rb.column(j)[last].as_py())
            continue
        if TIMELINE not in names:
            continue
        t = rb.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False) * 1e-9
        for j, f in enumerate(rb.schema):
            if (f.metadata or {}).get(b"rerun:kind") != b"data":
                continue
            comp = f.metadata.get(b"rerun:component", f.name.encode()).decode()
            temporal.setdefault((ent, comp), []).append((t, _list_values(rb.column(j))))
    for (ent, comp), parts in temporal.items():
        tv = _concat(parts)
        if comp == _SCALAR.component:
            out.scalars[ent] = tv
        else:
            out.components[(ent, comp)] = tv
    for (ent, comp), (_, vals) in static_rows.items():
        out.static.setdefault(ent, {})[comp] = vals
    out.entities = sorted(entities)
    text = "TextDocument:text"
    run = out.static.get("meta/run", {}).get(text)
    if run:
        out.provenance.update(json.loads(run[0]))
    cfg = out.static.get("meta/config", {}).get(text)
    if cfg:
        out.provenance["config_toml"] = cfg[0]
    out.blueprint = _read_blueprint(reader)
    return out


def _read_blueprint(reader: RrdReader) -> list[dict[str, Any]]:
    """Return the views of the file's (last) blueprint: name, class, contents queries."""
    stores = reader.blueprints()
    if not stores:
        return []
    views: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=stores[-1]):
        ent = chunk.entity_path.lstrip("/")
        if not ent.startswith("view/"):
            continue
        vid = ent.split("/")[1]
        view = views.setdefault(vid, {"name": None, "class": None, "contents": []})
        rb = chunk.to_record_batch()
        for j, f in enumerate(rb.schema):
            if (f.metadata or {}).get(b"rerun:kind") != b"data":
                continue
            comp = (f.metadata or {}).get(b"rerun:component", b"").decode()
            val = rb.column(j)[rb.num_rows - 1].as_py() if rb.num_rows else None
            val = val[0] if isinstance(val, list) and len(val) == 1 else val
            if comp.endswith(":display_name"):
                view["name"] = val
            elif comp.endswith(":class_identifier"):
                view["class"] = val
            elif comp.endswith(":query"):
                view["contents"] = list(val) if isinstance(val, list) else [val]
    return list(views.values())


def read_recording(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Read every scalar entity of an ``.rrd`` file.

    Args:
        path: the ``.rrd`` file.

    Returns:
        Entity path (no leading ``/``) -> (times [s], values), sorted by time; values have shape
        (k,) for one series or (k, ncols). Units as in :data:`ENTITIES`.
    """
    return read_contents(path).scalars


def list_entities(path: str | Path) -> list[str]:
    """Return every entity path of an ``.rrd`` file (no leading ``/``), sorted."""
    return read_contents(path).entities


def read_provenance(path: str | Path) -> dict[str, Any]:
    """Return the run facts of an ``.rrd`` file: ``meta/run`` JSON plus ``config_toml``."""
    return read_contents(path).provenance


def rerun_column_types() -> dict[str, tuple[pa.DataType, pa.DataType]]:
    """Return, per rig component, (the Arrow type we send, the type Rerun's ``columns()`` makes).

    The viewer draws a component only when its physical type matches, so the two must be
    equal; a test checks it.
    """
    ours_vec = _fixed_list(np.zeros((1, 3)), 3).type
    ours_quat = _fixed_list(np.zeros((1, 4)), 4).type
    theirs_vec = next(iter(rr.Arrows3D.columns(vectors=np.zeros((1, 3))))).as_arrow_array().type
    theirs_quat = (
        next(iter(rr.Transform3D.columns(quaternion=np.zeros((1, 4))))).as_arrow_array().type
    )
    return {
        "Arrows3D:vectors": (ours_vec, theirs_vec),
        "Transform3D:quaternion": (ours_quat, theirs_quat),
    }


# ------------------------------------------------------------------------- headless viewer


def pixels_of_colour(png: bytes, rgb: tuple[int, int, int], tol: int = 40) -> int:
    """Count the pixels of a PNG within ``tol`` (sum of absolute channel differences) of rgb."""
    import io

    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    return int((np.abs(a - np.array(rgb)).sum(axis=-1) < tol).sum())


class HeadlessViewer:
    """The real Rerun viewer without a window, driven through ``rerun.experimental``.

    Rerun's offscreen harness renders with Vulkan (a GPU driver, or Mesa's software lavapipe);
    this opens recordings in it, reports what each view failed to visualise, switches the
    blueprint's tabs and takes screenshots. Used by ``tests/test_viewer.py`` and
    ``docs/generate_viewer.py``. Use as a context manager; the viewer process ends with it.

    Args:
        port: the viewer's gRPC port; None picks a free one.
    """

    def __init__(self, port: int | None = None) -> None:
        import socket

        from rerun.experimental import ViewerClient

        if port is None:
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
        exe = _viewer_executable() or shutil.which("rerun")
        self.client = ViewerClient.spawn(
            headless=True, port=port, hide_welcome_screen=True, executable_path=exe
        )

    def __enter__(self) -> HeadlessViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the viewer process."""
        self.client.quit()

    def open(self, path: str | Path, timeout_s: float = 20.0) -> list[Any]:
        """Open (or show again) an ``.rrd``; return its views once it is the one on screen.

        Raises:
            TimeoutError: the viewer did not show the recording's views in time.
        """
        (store_id,) = self.client.open(str(path)).store_ids
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            state = self.client.get_state()
            if state.active_recording == store_id and state.views:
                return list(state.views)
            time.sleep(0.2)
        raise TimeoutError(f"{path}: the viewer did not show its views within {timeout_s:g} s")

    def pause_at(self, t_s: float) -> None:
        """Pause the time cursor of the recording on screen at simulated time ``t_s`` [s]."""
        self.client.set_time(TIMELINE, duration=float(t_s), play_state="paused")

    def views(self) -> dict[str, Any]:
        """Return the views on screen by name (each has ``view_id``, ``visible``, ``reports``)."""
        return {v.name: v for v in self.client.get_state().views}

    def show_tab(self, name: str) -> None:
        """Make the tab (container) named ``name`` the active one of the blueprint's Tabs."""
        bp = self.client.get_blueprint().blueprint
        containers = {
            path.lstrip("/"): body["ContainerBlueprint"]
            for path, body in bp.items()
            if "ContainerBlueprint" in body
        }
        target = next(p for p, c in containers.items() if c.get("display_name") == name)
        tabs = next(c for c in containers.values() if c.get("container_kind") == "Tabs")
        tabs["active_tab"] = target
        self.client.set_blueprint(bp, of="recording")

    def screenshot(self, view: str | None = None) -> bytes | None:
        """Return a PNG of the whole viewer, or of the visible view named ``view``.

        None when that view is not on screen (yet): it appears a frame after a blueprint
        change, and it can go between reading the state and taking the shot.
        """
        if view is None:
            return self.client.take_screenshot()
        found = self.views().get(view)
        if found is None or not found.visible:
            return None
        try:
            return self.client.take_screenshot(found.view_id)
        except ConnectionError:
            return None

    def wait_drawn(
        self,
        view: str,
        colours: Sequence[tuple[int, int, int]],
        min_pixels: int = 150,
        timeout_s: float = 30.0,
    ) -> list[int]:
        """Poll a view until each colour covers ``min_pixels`` pixels; return the counts.

        Data arrive on demand after a recording opens, so a view fills in over a second or so.
        Whatever is drawn at the deadline is returned (the caller judges it).
        """
        deadline = time.monotonic() + timeout_s
        counts = [0] * len(colours)
        while time.monotonic() < deadline:
            png = self.screenshot(view)
            if png is not None:
                counts = [pixels_of_colour(png, c) for c in colours]
                if min(counts) >= min_pixels:
                    break
            time.sleep(0.5)
        return counts
