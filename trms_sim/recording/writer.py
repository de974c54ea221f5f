"""`Recorder`: write a run to a Rerun recording (an ``.rrd`` file and/or a live viewer).

Rerun's cost is per chunk (~20-50 us) plus per row, so sends are throttled by WALL time
(``min_send_interval_s``): a live viewer still sees data arrive several times a second, while a
run that is faster than real time is not charged per simulated second. Each send is one Arrow
record batch per clock (physics, control, rig, predictions), see
:mod:`trms_sim.recording.encode`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pyarrow as pa
import rerun as rr

from trms_sim.errors import OutputError, ViewerError
from trms_sim.jsonio import dumps
from trms_sim.recording.blueprint import Series, blueprint, styles_batch
from trms_sim.recording.encode import (
    F64_LIST,
    QUAT,
    SCALAR,
    STRIPS,
    TIME_FIELD,
    TRANSLATION,
    VEC,
    arrow_field,
    f64_list,
    fixed_list,
    fixed_list_type,
    strips,
    strips_type,
    time_array,
)
from trms_sim.recording.scene import Scene
from trms_sim.recording.schema import (
    BLUE,
    COST_ENTITY,
    D_HAT_ENTITIES,
    GREEN,
    GREY,
    MEASUREMENT_NAMES,
    PHYSICS_COLUMNS,
    PREDICTION_COLOUR,
    PREDICTION_ENTITIES,
    RED,
    RIG_COLUMNS,
    X_HAT_ENTITIES,
    check_no_collision,
    telemetry_entity,
)
from trms_sim.trajectory import Trajectory

__all__ = ["DEFAULT_GRPC_PORT", "PREDICTION_SPAN", "Recorder", "ViewerError", "scene_of"]

DEFAULT_GRPC_PORT = 9876
"""Port of a viewer started with ``spawn=True`` (Rerun's default)."""

PREDICTION_SPAN = {"x": 1.0, "u": 20.0}
"""The value span [rad, N] that one horizon N·Ts spans on the time axis of the prediction views.

Rerun's 2D views keep the aspect ratio, and 0.1 s of time next to 30 N of thrust would draw as a
vertical line: the views scale time (a display transform only; the stored points stay in
seconds and SI units) and flip the vertical axis (2D views draw +y downwards)."""


def scene_of(model: mujoco.MjModel | None) -> Scene:
    """Return the 3D scene of a loaded model (the shipped ``trms`` model when None)."""
    from trms_sim.assets import model_path
    from trms_sim.mjcf import ACTUATORS, JOINTS, RIG_JOINTS

    if model is None:
        model = mujoco.MjModel.from_xml_path(str(model_path("trms")))
    m = model
    columns: dict[int, tuple[str, int]] = {}
    for i, name in enumerate(JOINTS):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j >= 0:
            columns[int(m.jnt_qposadr[j])] = ("x", i)
    for i, name in enumerate(RIG_JOINTS):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if j >= 0:
            columns[int(m.jnt_qposadr[j])] = ("rotor_angle", i)
    sites: list[tuple[int, np.ndarray] | None] = []
    for name in ACTUATORS:
        a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        if a < 0 or int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_SITE):
            sites.append(None)
            continue
        sites.append((int(m.actuator_trnid[a, 0]), np.array(m.actuator_gear[a, :3])))
    return Scene(m, columns, sites)


def _viewer_executable() -> str | None:
    """Return the venv's ``rerun`` viewer if ``rerun`` is not on PATH (venv not activated)."""
    if shutil.which("rerun") is not None:
        return None
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.exists() else None


_NO_VIEWER_HINT = (
    "stream to a viewer that runs elsewhere with --connect, or open the .rrd files afterwards"
)


def _display_missing() -> str | None:
    """Return why a windowed viewer cannot open here (Linux without a display), or None."""
    if not sys.platform.startswith("linux"):
        return None
    if any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")):
        return None
    return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"


def _spawn_viewer(rec: rr.RecordingStream, connect_timeout_s: float = 2.0) -> None:
    """Start a local viewer on :data:`DEFAULT_GRPC_PORT`, or raise :class:`ViewerError` at once.

    Without this check a viewer that died on start (no display, no GPU) left the run streaming
    into gRPC errors for its whole length, and exiting 0.
    """
    import socket

    why = _display_missing()
    if why is not None:
        raise ViewerError(f"{why}; {_NO_VIEWER_HINT}")
    # Start the viewer only; the stream is attached by the caller together with the file,
    # since set_sinks replaces whatever sinks a recording had. rr.spawn waits (~6 s at most)
    # for the port; a viewer that exited by then leaves nothing listening on it.
    rr.spawn(
        port=DEFAULT_GRPC_PORT,
        connect=False,
        recording=rec,
        executable_path=_viewer_executable(),
    )
    try:
        with socket.create_connection(("127.0.0.1", DEFAULT_GRPC_PORT), connect_timeout_s):
            pass
    except OSError as exc:
        raise ViewerError(
            f"nothing listens on 127.0.0.1:{DEFAULT_GRPC_PORT} after starting it "
            f"({exc.strerror or exc}); {_NO_VIEWER_HINT}"
        ) from None


class Recorder:
    """Write a run to a Rerun recording (an ``.rrd`` file and/or a live viewer).

    Use::

        rec = Recorder(path, recording_name="fig2-dob_mpc-seed0", spawn=False)
        rec.start(traj, plant.model)
        ...  rec.log(traj, start, stop) every ~0.25-1 s of simulated time ...
        rec.finish(traj.status, traj.failure)
        rec.close()

    What the recording holds follows the trajectory's columns: the estimates when the
    controller is a StateEstimator, the cost and the predictions when it is Predictive, the
    rotor speeds and motor voltages on the rig; the 3D view is the model passed to
    :meth:`start`.

    Args:
        path: the ``.rrd`` file to write, or None for live viewing only.
        recording_name: the name the viewer shows for this recording.
        application_id: Rerun application id; recordings of one id share a blueprint.
        spawn: also start a local viewer and stream to it (port 9876).
        connect_url: also stream to a running viewer at this gRPC URL,
            e.g. ``rerun+http://127.0.0.1:9876/proxy``.
        rig_rate_hz: rate of the 3D transforms and thrust arrows [Hz], decimated from the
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
        OutputError: the file cannot be opened here, or (from :meth:`close`) written.
        ViewerError: ``spawn=True`` and no viewer could start (no display, or it exited).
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
        self._open_sinks(spawn, connect_url)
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
        self._tel_keys: tuple[str, ...] = ()
        self._ctrl_schema: pa.Schema | None = None
        self._phys_schema: pa.Schema | None = None
        self._rig_schema: pa.Schema | None = None
        self._scene: Scene | None = None
        self._rotors = False
        self._x_hat = False
        self._d_hat = False

    def _open_sinks(self, spawn: bool, connect_url: str | None) -> None:
        """Open the file and the viewers the recording goes to, before anything is logged.

        The .rrd goes through a binary stream that THIS object writes to the file, not through
        Rerun's FileSink: a FileSink that hits a full disk or a vanished folder only logs an
        error from its writer thread (flush says "File-writer thread shut down prematurely",
        without the OS error), and disconnect() could then hang for ever. Written here, the
        OS error is ours to raise, with the path, and nothing waits on a dead thread.
        """
        self._stream: Any = None
        self._file: Any = None
        if spawn:  # first: a viewer that cannot start must fail before any file is opened
            _spawn_viewer(self._rec)
        if self.path is not None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                # Opened now, so an unwritable folder fails before the run, not after it.
                self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
            except OSError as exc:
                raise OutputError(exc.filename or self.path, exc) from None
            self._stream = rr.binary_stream(recording=self._rec)
        urls: list[str] = []
        if spawn:
            urls.append(f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy")
        if connect_url is not None and connect_url not in urls:
            urls.append(connect_url)
        if urls:
            sinks: list[Any] = [rr.GrpcSink(u) for u in urls]
            if self._stream is not None:
                sinks.insert(0, self._stream)
            # set_sinks replaces the binary stream's own sink, which hands over an empty
            # recording when it is replaced: drop those bytes, nothing was logged yet.
            self._rec.set_sinks(*sinks)
            if self._stream is not None:
                self._stream.read(flush=False)

    # ---------------------------------------------------------------------------------------

    def start(self, traj: Trajectory, model: mujoco.MjModel | None = None) -> None:
        """Log the static data: provenance, series styles, the 3D model and the blueprint.

        Args:
            traj: the run as the loop allocated it (its columns say what the controller and
                the plant report; its ``meta``: ``config_toml``, the resolved config, goes to
                ``meta/config``, everything else to ``meta/run`` as JSON, with
                ``status: "running"`` until :meth:`finish` and the ``provenance`` block, made
                here from ``config_toml`` when ``meta`` has none).
            model: the MuJoCo model the plant loaded, drawn in the 3D view (the shipped
                ``trms`` model when None).

        Raises:
            ValueError: a telemetry field whose entity the recorder fills itself.
        """
        if self._started:
            raise RuntimeError("Recorder.start called twice")
        self._started = True
        rec = self._rec
        meta = traj.meta
        self._meta = {k: v for k, v in meta.items() if k != "config_toml"}
        config = str(meta.get("config_toml", ""))
        if "provenance" not in self._meta:
            from trms_sim.provenance import provenance

            self._meta["provenance"] = provenance(config)
        rec.log("meta/config", rr.TextDocument(config, media_type=rr.MediaType.TEXT), static=True)
        self._log_run_facts(status="running", failure=None)

        self._x_hat = traj.x_hat is not None
        self._d_hat = traj.d_hat is not None
        self._rotors = traj.rotor_speed is not None
        has_cost = traj.cost is not None
        # The cost, when declared as telemetry, is logged once: as the cost column.
        self._tel_keys = tuple(k for k in traj.telemetry if not (has_cost and k == "cost"))
        units = traj.telemetry_units
        tel: list[Series] = [(telemetry_entity(k), k, units.get(k, "")) for k in self._tel_keys]
        check_no_collision([e for e, _, _ in tel])
        extra = list(tel)
        if has_cost:
            extra.append((COST_ENTITY, "cost", "1"))
        rec.send_record_batch(
            styles_batch(tuple(extra), self._x_hat, self._d_hat, self._rotors, traj.input_unit),
            index=None,
        )
        self._scene = scene_of(model)
        self._scene.qpos_columns = {
            adr: (f, c)
            for adr, (f, c) in self._scene.qpos_columns.items()
            if getattr(traj, f, None) is not None
        }
        self._scene.log_static(rec)
        if traj.prediction_t is not None:
            self._log_prediction_styles(traj)
        self._build_schemas(traj)
        # make_default: the layout travels in the file; make_active: a live viewer switches to
        # it for each new run instead of keeping a stale layout from another controller.
        rec.send_blueprint(blueprint(tel, traj.input_unit), make_active=True, make_default=True)

    def _log_prediction_styles(self, traj: Trajectory) -> None:
        rec = self._rec
        horizon_s = float(traj.prediction_Ts or traj.control_period_s) * (
            traj.prediction_u.shape[1] if traj.prediction_u is not None else 1
        )
        for key in PREDICTION_ENTITIES:
            kind = key[0]
            sx = PREDICTION_SPAN[kind] / max(horizon_s, 1e-12)
            flip = rr.Transform3D(scale=[sx, -1.0, 1.0])
            rec.log(f"prediction/{key}", flip, static=True)
            rec.log(f"prediction/context/{key}", flip, static=True)
            rec.log(
                f"prediction/{key}",
                rr.LineStrips2D.from_fields(colors=[PREDICTION_COLOUR], radii=[-2.0]),
                static=True,
            )
            i = int(key[1]) - 1
            actual = (BLUE, RED)[i] if kind == "x" else GREEN
            rec.log(
                f"prediction/context/{key}/actual",
                rr.LineStrips2D.from_fields(colors=[actual], radii=[-1.5]),
                static=True,
            )
            if kind == "x":
                rec.log(
                    f"prediction/context/{key}/reference",
                    rr.LineStrips2D.from_fields(colors=[GREY], radii=[-1.5]),
                    static=True,
                )

    def _build_schemas(self, traj: Trajectory) -> None:
        phys = [p for p, _, _, _ in PHYSICS_COLUMNS]
        if self._rotors:
            phys += [p for p, _, _, _ in RIG_COLUMNS]
        self._phys_schema = pa.schema(
            [TIME_FIELD] + [arrow_field(p, SCALAR, F64_LIST) for p in phys]
        )
        paths = [f"plant/measurement/{n}" for n in MEASUREMENT_NAMES]
        paths.append("controller/compute_time_s")
        if self._x_hat:
            paths += list(X_HAT_ENTITIES)
        if self._d_hat:
            paths += list(D_HAT_ENTITIES)
        paths += [telemetry_entity(k) for k in self._tel_keys]
        self._ctrl_schema = pa.schema(
            [TIME_FIELD] + [arrow_field(p, SCALAR, F64_LIST) for p in paths]
        )
        assert self._scene is not None
        vec3, vec4 = fixed_list_type(3), fixed_list_type(4)
        rig_fields = [TIME_FIELD]
        for b in self._scene.moving_bodies:
            path = self._scene.body_paths[b]
            rig_fields += [arrow_field(path, TRANSLATION, vec3), arrow_field(path, QUAT, vec4)]
        for arrow in self._scene.arrows:
            if arrow is not None:
                rig_fields.append(arrow_field(arrow[0], VEC, vec3))
        self._rig_schema = pa.schema(rig_fields)

    def _log_run_facts(self, status: str, failure: str | None) -> None:
        facts = {**self._meta, "status": status, "failure": failure}
        text = dumps(facts, indent=2, sort_keys=True, default=str)
        self._rec.log("meta/run", rr.TextDocument(text, media_type=rr.MediaType.TEXT), static=True)
        # Also as recording properties, which the viewer lists with the recording.
        scalarish = {k: v for k, v in facts.items() if isinstance(v, str | int | float | bool)}
        if scalarish:
            self._rec.send_property("run", rr.AnyValues(**scalarish))  # type: ignore[arg-type]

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
        if not self._started:
            raise RuntimeError("Recorder.log before start")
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
            cols = [time_array(t)]
            cols += [f64_list(getattr(traj, f)[rows, j]) for _, f, j, _ in PHYSICS_COLUMNS]
            if self._rotors:
                cols += [f64_list(getattr(traj, f)[rows, j]) for _, f, j, _ in RIG_COLUMNS]
            rec.send_record_batch(pa.RecordBatch.from_arrays(cols, schema=self._phys_schema))

        # Control rate: the calls whose physics step lies in [a, b) (every s-th call).
        i0, i1 = (int(v) for v in np.searchsorted(traj.ctrl_index, [a, b], side="left"))
        calls: slice | np.ndarray = slice(i0, i1) if s == 1 else np.arange(i0 + (-i0) % s, i1, s)
        if len(traj.ctrl_index[calls]):
            rec.send_record_batch(self._control_batch(traj, calls))
        if traj.cost is not None:
            # The cost where it has a value: every call when the controller declares it as
            # telemetry (both built-in ones do), else where a plan was read.
            c = traj.cost[i0:i1]
            ok = np.flatnonzero(np.isfinite(c))
            if len(ok):
                rec.send_columns(
                    COST_ENTITY,
                    indexes=[rr.TimeColumn("time", duration=traj.t_ctrl[i0:i1][ok])],
                    columns=rr.Scalars.columns(scalars=c[ok]),
                )
        if traj.prediction_t is not None:
            self._send_predictions(traj, a, b)

        # Rig rate: every `stride`-th physics step, counted from step 0 so sends line up.
        stride = max(1, int(np.floor(1.0 / (self.rig_rate_hz * traj.dt) + 1e-9)))
        ks = np.arange(a + (-a) % stride, b, stride)
        if len(ks):
            rec.send_record_batch(self._rig_batch(traj, ks))
        self._sent = b
        self._last_send = time.perf_counter()

    def _rig_batch(self, traj: Trajectory, ks: np.ndarray) -> pa.RecordBatch:
        scene = self._scene
        assert scene is not None
        columns = {f: getattr(traj, f) for f, _ in scene.qpos_columns.values()}
        poses = scene.body_poses(columns, ks)
        cols = [time_array(traj.t[ks])]
        for body in scene.moving_bodies:
            tr, q = poses[body]
            cols += [fixed_list(tr, 3), fixed_list(q, 4)]
        for vec in scene.arrow_vectors(traj.thrust[ks]):
            if vec is not None:
                cols.append(fixed_list(vec, 3))
        return pa.RecordBatch.from_arrays(cols, schema=self._rig_schema)

    def _send_predictions(self, traj: Trajectory, a: int, b: int) -> None:
        """Send the plans made in physics steps [a, b): one strip per plan, at its time t_k.

        Beside each plan go the actual signal over the horizon before t_k and the reference
        over the horizon before and after t_k (known from the start), so a 2D view shows, at
        any time cursor, the latest plan next to what happened and what was asked.
        """
        pt, pu, py = traj.prediction_t, traj.prediction_u, traj.prediction_y
        assert pt is not None and pu is not None and py is not None
        t_a, t_b = a * traj.dt - 0.5 * traj.dt, b * traj.dt - 0.5 * traj.dt
        lo, hi = (int(v) for v in np.searchsorted(pt, [t_a, t_b]))
        if hi <= lo:
            return
        ts = float(traj.prediction_Ts or traj.control_period_s)
        horizon = pu.shape[1]
        tk = pt[lo:hi]
        steps = np.arange(horizon)
        t_out = tk[:, None] + ts * (steps + 1)[None, :]  # y[i] at t_k + (i+1) Ts
        # u[i] held over [t_k + i Ts, t_k + (i+1) Ts): a staircase of 2N points.
        t_u = np.repeat(tk[:, None] + ts * steps[None, :], 2, axis=1)
        t_u[:, 1::2] += ts
        k_idx = np.round(tk / traj.dt).astype(int)
        back = max(1, int(round(horizon * ts / traj.dt)))
        n_ctx = min(back + 1, horizon + 1)
        offsets = np.round(np.linspace(-back, 0, n_ctx)).astype(int)
        past = np.clip(k_idx[:, None] + offsets[None, :], 0, traj.n - 1)
        both = np.round(np.linspace(-back, back, 2 * n_ctx - 1)).astype(int)
        around = np.clip(k_idx[:, None] + both[None, :], 0, traj.n - 1)
        fields = [TIME_FIELD]
        cols = [time_array(tk)]
        stype = strips_type()
        for key, path in PREDICTION_ENTITIES.items():
            i = int(key[1]) - 1
            if key[0] == "x":
                pts = np.stack([t_out, py[lo:hi, :, i]], axis=-1)
                act = np.stack([traj.t[past], traj.x[past, i]], axis=-1)
                ref = np.stack([traj.t[around], traj.r[around, i]], axis=-1)
                extra = [("actual", act), ("reference", ref)]
            else:
                vals = np.repeat(pu[lo:hi, :, i], 2, axis=1)
                pts = np.stack([t_u, vals], axis=-1)
                act = np.stack([traj.t[past], traj.u_applied[past, i]], axis=-1)
                extra = [("actual", act)]
            fields.append(arrow_field(path, STRIPS, stype))
            cols.append(strips(pts))
            for name, arr in extra:
                fields.append(arrow_field(f"prediction/context/{key}/{name}", STRIPS, stype))
                cols.append(strips(arr))
        self._rec.send_record_batch(pa.RecordBatch.from_arrays(cols, schema=pa.schema(fields)))

    def _control_batch(self, traj: Trajectory, calls: slice | np.ndarray) -> pa.RecordBatch:
        cols = [time_array(traj.t[traj.ctrl_index[calls]])]
        cols += [f64_list(traj.y[calls, j]) for j in range(len(MEASUREMENT_NAMES))]
        cols.append(f64_list(traj.compute_time_s[calls]))
        if self._x_hat and traj.x_hat is not None:
            cols += [f64_list(traj.x_hat[calls, j]) for j in range(4)]
        if self._d_hat and traj.d_hat is not None:
            cols += [f64_list(traj.d_hat[calls, j]) for j in range(2)]
        cols += [f64_list(traj.telemetry[k][calls]) for k in self._tel_keys]
        return pa.RecordBatch.from_arrays(cols, schema=self._ctrl_schema)

    # ---------------------------------------------------------------------------------------

    def finish(self, status: str, failure: str | None = None) -> None:
        """Send what is pending and record the run's outcome in ``meta/run``.

        Args:
            status: ``"ok"``, ``"diverged"`` or ``"failed"`` (any string is stored).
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
            try:
                # Bounded: with an unreachable gRPC viewer an unbounded flush never returns.
                self._rec.flush(timeout_sec=self.flush_timeout_s)
            except RuntimeError as exc:  # a live sink failed; the file is still written below
                warnings.warn(f"Rerun flush failed: {exc}", RuntimeWarning, stacklevel=2)
            if self._stream is not None:
                self._write_file()
        finally:
            # Ends live streams (it waits up to ~5 s for a viewer that never answered); with
            # only the binary stream there is nothing to wait for.
            self._rec.disconnect()

    def abandon(self) -> None:
        """Drop a recording that will not be kept (an interrupted run), quietly. Idempotent.

        Live viewers keep what they were sent; the file is closed and removed. The stream is
        drained after the disconnect (which hands the batcher's last messages to it): bytes
        left in a binary stream make Rerun print ``WARN re_sdk::binary_stream_sink: Dropping
        data`` when the process exits, after the line that said what was interrupted.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self._rec.disconnect()
        finally:
            if self._stream is not None:
                with contextlib.suppress(Exception):  # nothing of it is kept either way
                    self._stream.read(flush=True)
            if self._file is not None:
                with contextlib.suppress(OSError):
                    self._file.close()
            if self.path is not None:
                with contextlib.suppress(OSError):
                    self.path.unlink(missing_ok=True)

    def _write_file(self) -> None:
        """Write the encoded recording to ``path``; an OS error becomes an OutputError."""
        assert self.path is not None and self._file is not None
        try:
            # The flush above already moved every message into the stream (it is a sink of
            # the same batcher), so no second wait here: a live sink that failed it must not
            # cost the file its data.
            data = self._stream.read(flush=False) or b""
            self._file.write(data)
            self._file.flush()
            # Writing through a file whose folder was removed meanwhile succeeds and loses
            # everything: no link left means no recording.
            if os.fstat(self._file.fileno()).st_nlink == 0:
                raise FileNotFoundError(errno.ENOENT, "the file (or its folder) was removed")
            self._file.close()
        except OSError as exc:
            with contextlib.suppress(OSError):
                self._file.close()
            # A half-written .rrd is not a recording: do not leave one that looks whole.
            with contextlib.suppress(OSError):
                self.path.unlink(missing_ok=True)
            raise OutputError(self.path, exc) from None

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
