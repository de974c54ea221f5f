"""Rerun recordings: real .rrd files written to tmp_path and read back (no mocks).

Tolerances: float64 series round-trip bit-exactly (compared with tolerance 0); times are stored
as integer nanoseconds, so they are compared to 1e-9 s; the 3D rig is stored in float32, so its
quaternions, arrows and beam points are compared to 1e-6 (relative to values of order 1).
"""

from __future__ import annotations

import re
import socket
from pathlib import Path

import numpy as np
import pytest

from tests.support.waiting import HANG_S
from trms_sim import recording as rc
from trms_sim.controller import TelemetryField
from trms_sim.recording.blueprint import styles
from trms_sim.trajectory import Trajectory

DT = 1e-3
N = 2000
# The bodies of models/trms.xml, the model a recording without one draws.
YAW = "world/yaw_frame"
BEAM = "world/yaw_frame/beam"
THRUST = ("world/yaw_frame/beam/thrust/F1", "world/yaw_frame/beam/thrust/F2")
TELEMETRY = (
    TelemetryField("solver/iterations", "1", "iterations"),
    TelemetryField("solver/residual", "rad", "a residual with a unit"),
)
META = {
    "experiment": "fig2_constant_reference",
    "controller": "dob_mpc",
    "seed": 1234,
    "version": "0.1.0",
    "config_toml": '[experiment]\nname = "fig2_constant_reference"\nseed = 1234\n',
}


def make_traj(n: int = N, every: int = 1) -> Trajectory:
    """A trajectory whose every column is a distinct, known function of time."""
    t = np.arange(n) * DT
    ci = np.arange(0, n, every)
    tc = t[ci]

    def cols(base: float, k: int, tt: np.ndarray = t) -> np.ndarray:
        return np.column_stack([np.sin(tt * (j + 1)) + base + 10.0 * j for j in range(k)])

    x_hat = np.column_stack([np.cos(tc * i) + 100.0 * i for i in range(1, 5)])
    d_hat = np.column_stack([0.5 * tc, -0.25 * tc])
    tel = {
        "solver/iterations": (np.arange(len(ci)) % 7).astype(np.int64),
        "solver/residual": tc**2,
    }
    x = np.column_stack([1.2 * np.sin(2 * t), 0.4 * np.cos(3 * t), 2.4 * np.cos(2 * t), -1.2 * t])
    return Trajectory(
        t=t,
        x=x,
        r=cols(1.0, 2),
        u_cmd=cols(2.0, 2),
        u_applied=cols(3.0, 2),
        thrust=np.column_stack([3.0 + np.sin(t), -2.5 + np.cos(t)]),
        d_true=cols(5.0, 2),
        tau_ext=cols(6.0, 2),
        ctrl_index=ci,
        y=cols(7.0, 6, tc),
        compute_time_s=1e-5 + 1e-8 * np.arange(len(ci)),
        telemetry=tel,
        telemetry_fields=TELEMETRY,
        x_hat=x_hat,
        d_hat=d_hat,
        dt=DT,
        control_period_s=DT * every,
        meta=dict(META),
    )


def record(
    path: Path, traj: Trajectory, *, chunk: int = 300, stop: int | None = None, **kw
) -> None:
    """Record `traj` (up to `stop`) in log chunks of `chunk` steps, sending on every call."""
    kw.setdefault("min_send_interval_s", 0.0)
    rec = rc.Recorder(path, recording_name="test", **kw)
    rec.start(traj)
    stop = traj.n if stop is None else stop
    for a in range(0, stop, chunk):
        rec.log(traj, a, min(a + chunk, stop))
    rec.finish(traj.status, traj.failure)
    rec.close()


def expected_series(traj: Trajectory) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Entity path -> (times, values) that a full recording of `traj` must hold."""
    out = {p: (traj.t, getattr(traj, f)[:, j]) for p, f, j, _ in rc.PHYSICS_COLUMNS}
    tc = traj.t_ctrl
    for j, name in enumerate(rc.MEASUREMENT_NAMES):
        out[f"plant/measurement/{name}"] = (tc, traj.y[:, j])
    out["controller/compute_time_s"] = (tc, traj.compute_time_s)
    for i, ent in enumerate(rc.X_HAT_ENTITIES):
        out[ent] = (tc, traj.x_hat[:, i])
    for i, ent in enumerate(rc.D_HAT_ENTITIES):
        out[ent] = (tc, traj.d_hat[:, i])
    for k, v in traj.telemetry.items():
        out[rc.telemetry_entity(k)] = (tc, v.astype(np.float64))
    return out


# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("every", [1, 2])
def test_every_documented_entity_is_present_and_every_series_round_trips_exactly(
    tmp_path: Path, every: int
) -> None:
    traj = make_traj(every=every)
    path = tmp_path / "run.rrd"
    record(path, traj, chunk=300)  # 2000 = 6 x 300 + 200: the last chunk is partial
    got = rc.read_recording(path)
    want = expected_series(traj)
    assert set(got) == set(want)
    for ent, (t_want, v_want) in want.items():
        t_got, v_got = got[ent]
        assert v_got.shape == v_want.shape, ent
        np.testing.assert_allclose(t_got, t_want, rtol=0, atol=1e-9, err_msg=ent)
        np.testing.assert_array_equal(v_got, v_want, err_msg=ent)
    m = len(traj.ctrl_index)
    assert m == N // every
    assert len(got["plant/measurement/x1"][0]) == m
    assert len(got["plant/state/x1"][0]) == N


def test_the_required_entity_paths_exist_in_a_recording_and_in_ENTITIES(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    record(path, make_traj())
    entities = set(rc.list_entities(path))
    required = [f"plant/state/x{i}" for i in range(1, 5)]
    required += [f"plant/measurement/{n}" for n in ("x1", "x2", "x3", "x4", "F1", "F2")]
    required += ["reference/r1", "reference/r2"]
    required += [f"input/{k}/u{i}" for k in ("commanded", "applied") for i in (1, 2)]
    required += ["input/thrust/F1", "input/thrust/F2"]
    required += [f"estimate/x_hat/x{i}" for i in range(1, 5)]
    required += [f"disturbance/{k}/d{i}" for k in ("true", "estimate") for i in (1, 2)]
    required += ["disturbance/external/tau1", "disturbance/external/tau2"]
    required += ["controller/solver/iterations", "controller/solver/residual"]
    required += ["controller/compute_time_s", "meta/config", "meta/run"]
    required += [YAW, BEAM, *THRUST, "world/geom/tower", "world/geom/base"]
    assert not set(required) - entities
    # Every path in the file is documented (telemetry ones by the controller/<name> pattern,
    # the model's bodies and geoms by the world/<body>... patterns).
    undocumented = {
        e for e in entities if e not in rc.ENTITIES and not e.startswith(("controller/", "world/"))
    }
    assert not undocumented


def test_every_documented_entity_is_in_docs_recordings_md() -> None:
    text = (Path(__file__).parents[1] / "docs" / "recordings.md").read_text()
    missing = [p for p in rc.ENTITIES if f"`{p}`" not in text]
    assert not missing


def test_telemetry_fields_map_to_controller_paths() -> None:
    # Estimates come through the StateEstimator protocol, not through telemetry names.
    assert rc.telemetry_entity("x_hat/x3") == "controller/x_hat/x3"
    assert rc.telemetry_entity("solver/iterations") == "controller/solver/iterations"
    assert rc.telemetry_entity("cost (J)") == "controller/cost__J_"


def test_the_default_blueprint_is_in_the_file_with_the_paper_panels(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    record(path, make_traj())
    views = {v["name"]: v for v in rc.read_contents(path).blueprint}
    figure_panels = {
        "x1 with r1 [rad]": {"plant/state/x1", "reference/r1"},
        "u1 [N]": {"input/applied/u1"},
        "x2 with r2 [rad]": {"plant/state/x2", "reference/r2"},
        "u2 [N]": {"input/applied/u2"},
        "d1 true vs estimated [rad/s²]": {"disturbance/true/d1", "disturbance/estimate/d1"},
        "d2 true vs estimated [rad/s²]": {"disturbance/true/d2", "disturbance/estimate/d2"},
        "compute time [s]": {"controller/compute_time_s"},
        "solver/iterations": {"controller/solver/iterations"},
        "solver/residual [rad]": {"controller/solver/residual"},
    }
    for name, paths in figure_panels.items():
        assert name in views, name
        assert views[name]["class"] == "TimeSeries"
        assert paths <= set(views[name]["contents"]), name
    assert views["Rig"]["class"] == "3D"


def test_a_voltage_driven_run_names_its_input_views_and_series_in_volts(tmp_path: Path) -> None:
    # The rig driven by its control voltages records u in V (meta["input_unit"], written by
    # the loop from Plant.input_unit): its u panels and legends must not say N.
    traj = make_traj()
    traj.meta = {**traj.meta, "input_unit": "V"}
    path = tmp_path / "run.rrd"
    record(path, traj)
    views = {v["name"] for v in rc.read_contents(path).blueprint}
    assert {"u1 [V]", "u2 [V]", rc.prediction_view_name("u1", "V")} <= views
    assert not {"u1 [N]", "u2 [N]"} & views
    legend = styles((), x_hat=False, d_hat=False, rotors=True, input_unit="V")
    assert legend["input/applied/u1"][0] == "u1 applied [V]"
    # The thrust a rotor delivers stays a force whatever drives it.
    assert legend["input/thrust/F1"][0] == "F1 [N]"


def test_provenance_config_seed_version_and_outcome_are_stored(tmp_path: Path) -> None:
    traj = make_traj()
    traj.status, traj.failure = "ok", None
    path = tmp_path / "run.rrd"
    record(path, traj)
    prov = rc.read_provenance(path)
    assert prov["config_toml"] == META["config_toml"]
    assert prov["seed"] == 1234
    assert prov["version"] == "0.1.0"
    assert prov["experiment"] == META["experiment"]
    assert prov["controller"] == "dob_mpc"
    assert prov["status"] == "ok"
    assert prov["failure"] is None


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product of (k, 4) xyzw quaternions."""
    px, py, pz, pw = p.T
    qx, qy, qz, qw = q.T
    return np.column_stack(
        [
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
            pw * qw - px * qx - py * qy - pz * qz,
        ]
    )


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate the vector v (3,) by each (k, 4) xyzw quaternion."""
    vq = np.tile(np.append(v, 0.0), (len(q), 1))
    conj = q * np.array([-1.0, -1.0, -1.0, 1.0])
    return _qmul(_qmul(q, vq), conj)[:, :3]


def test_rig_transforms_are_at_50_hz_and_place_the_beam_as_in_the_mjcf(tmp_path: Path) -> None:
    traj = make_traj()
    path = tmp_path / "run.rrd"
    record(path, traj, chunk=333)  # chunk edges that are not multiples of the 20-step stride
    comps = rc.read_contents(path).components
    t_yaw, q_yaw = comps[(YAW, "Transform3D:quaternion")]
    t_beam, q_beam = comps[(BEAM, "Transform3D:quaternion")]
    assert len(t_yaw) == N // 20  # 1 kHz / 50 Hz, with no step lost or doubled at chunk edges
    np.testing.assert_allclose(t_beam, t_yaw, atol=1e-9)
    assert np.max(np.diff(t_yaw)) <= 1 / 50 + 1e-9
    k = np.round(t_yaw / DT).astype(int)
    x1, x2 = traj.x[k, 0], traj.x[k, 1]
    q = _qmul(q_yaw.astype(np.float64), q_beam.astype(np.float64))
    for a in (-0.29, -0.04, 0.25):  # rotor2, rotor1, counterweight along the beam
        want = a * np.column_stack([np.cos(x2) * np.cos(x1), np.cos(x2) * np.sin(x1), np.sin(x2)])
        np.testing.assert_allclose(_rotate(q, np.array([a, 0.0, 0.0])), want, atol=1e-6)
    for i, axis in ((0, 1), (1, 2)):  # F1 along the beam's +y, F2 along its +z
        t_arrow, vec = comps[(THRUST[i], "Arrows3D:vectors")]
        np.testing.assert_allclose(t_arrow, t_yaw, atol=1e-9)
        want = np.zeros((len(k), 3))
        want[:, axis] = traj.thrust[k, i] * rc.THRUST_ARROW_SCALE_M_PER_N
        np.testing.assert_allclose(vec, want, atol=1e-6)


def test_a_higher_rig_rate_gives_at_least_that_rate(tmp_path: Path) -> None:
    path = tmp_path / "run.rrd"
    record(path, make_traj(), rig_rate_hz=60.0)
    t, _ = rc.read_contents(path).components[(YAW, "Transform3D:quaternion")]
    assert 1.0 / np.max(np.diff(t)) >= 60.0 - 1e-9


def test_a_diverged_run_closed_early_still_reads_back_what_was_logged(tmp_path: Path) -> None:
    traj = make_traj(every=2).truncated(700)
    traj.status, traj.failure = "diverged", "x2 left [-1, 1] rad at t = 0.699 s"
    path = tmp_path / "diverged.rrd"
    record(path, traj, chunk=250)
    got = rc.read_recording(path)
    assert len(got["plant/state/x2"][0]) == 700
    assert len(got["plant/measurement/x2"][0]) == 350
    np.testing.assert_array_equal(got["plant/state/x2"][1], traj.x[:, 1])
    prov = rc.read_provenance(path)
    assert prov["status"] == "diverged"
    assert prov["failure"] == traj.failure


def test_a_recorder_closed_without_finish_says_incomplete_and_keeps_the_data(
    tmp_path: Path,
) -> None:
    traj = make_traj()
    path = tmp_path / "crashed.rrd"
    rec = rc.Recorder(path, recording_name="crash", min_send_interval_s=0.0)
    rec.start(traj)
    rec.log(traj, 0, 400)
    rec.log(traj, 400, 512)
    rec.close()
    rec.close()  # idempotent
    assert len(rc.read_recording(path)["input/applied/u1"][0]) == 512
    assert rc.read_provenance(path)["status"] == "incomplete"


def test_throttled_sends_coalesce_log_calls_without_losing_rows(tmp_path: Path) -> None:
    traj = make_traj()
    path = tmp_path / "throttled.rrd"
    record(path, traj, chunk=50, min_send_interval_s=10.0)  # 40 calls, sent at finish
    got = rc.read_recording(path)
    np.testing.assert_array_equal(got["plant/state/x1"][1], traj.x[:, 0])
    assert len(got["controller/solver/residual"][0]) == N


def test_a_gap_between_log_calls_sends_both_sides_and_not_the_gap(tmp_path: Path) -> None:
    traj = make_traj()
    path = tmp_path / "gap.rrd"
    rec = rc.Recorder(path, recording_name="gap", min_send_interval_s=10.0)
    rec.start(traj)
    rec.log(traj, 0, 300)
    rec.log(traj, 600, 900)
    rec.close()
    t, _ = rc.read_recording(path)["plant/state/x3"]
    want = np.r_[traj.t[0:300], traj.t[600:900]]
    np.testing.assert_allclose(t, want, atol=1e-9)


@pytest.mark.parametrize("stride", [5, 7])
def test_a_series_stride_keeps_every_strideth_row(tmp_path: Path, stride: int) -> None:
    traj = make_traj(every=2)
    path = tmp_path / "stride.rrd"
    record(path, traj, chunk=300, series_stride=stride)
    got = rc.read_recording(path)
    k = np.arange(0, N, stride)
    np.testing.assert_allclose(got["plant/state/x1"][0], traj.t[k], atol=1e-9)
    np.testing.assert_array_equal(got["plant/state/x1"][1], traj.x[k, 0])
    calls = np.arange(0, len(traj.ctrl_index), stride)
    np.testing.assert_array_equal(got["plant/measurement/F1"][1], traj.y[calls, 4])
    # The rig keeps its own rate.
    rig_t, _ = rc.read_contents(path).components[(YAW, "Transform3D:quaternion")]
    assert len(rig_t) == N // 20


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_recording_streams_live_and_writes_the_file_at_once(tmp_path: Path) -> None:
    import rerun as rr  # only to stand in for a viewer: a gRPC proxy server that receives

    viewer = rr.RecordingStream("stand_in_viewer")
    url = viewer.serve_grpc(grpc_port=_free_port())
    try:
        traj = make_traj()
        path = tmp_path / "tee.rrd"
        record(path, traj, connect_url=url)
        got = rc.read_recording(path)
        np.testing.assert_array_equal(got["reference/r2"][1], traj.r[:, 1])
    finally:
        viewer.disconnect()


def test_a_recorder_needs_somewhere_to_write() -> None:
    with pytest.raises(ValueError):
        rc.Recorder(None, recording_name="nowhere")


def test_only_the_recording_package_imports_rerun() -> None:
    root = Path(__file__).parents[1]
    pattern = re.compile(r"^\s*(import rerun|from rerun)", re.MULTILINE)
    offenders = [
        str(p.relative_to(root))
        for d in ("trms_sim", "controllers")
        for p in sorted((root / d).rglob("*.py"))
        if "recording" not in p.relative_to(root).parts[:2] and pattern.search(p.read_text())
    ]
    assert not offenders


def test_times_of_a_long_run_stay_exact_to_the_nanosecond(tmp_path: Path) -> None:
    # 1 kHz for 3600 s: float seconds -> integer nanoseconds must not drift.
    traj = make_traj(n=50)
    traj.t = 3600.0 + np.arange(50) * DT
    path = tmp_path / "late.rrd"
    record(path, traj)
    t, _ = rc.read_recording(path)["plant/state/x1"]
    assert np.max(np.abs(t - traj.t)) <= 1e-9


def test_the_rig_columns_have_exactly_the_arrow_types_rerun_itself_writes():
    # The viewer silently skips a component whose physical type differs (seen for the arrows).
    from trms_sim.recording import rerun_column_types

    for name, (ours, theirs) in rerun_column_types().items():
        assert ours == theirs, name


def test_a_controller_without_a_disturbance_estimate_gets_no_estimate_entities(tmp_path: Path):
    # The real IMPC reports no d̂: its recording must hold no disturbance/estimate/* entity.
    # (The blueprint keeps the views' contents: recordings of one application share it.)
    from trms_sim.config import load_experiment
    from trms_sim.experiment import run_controller

    root = Path(__file__).resolve().parent.parent
    exp, _ = load_experiment(root / "experiments" / "paper_step.toml", ["run.duration_s=0.3"])
    impc = next(c for c in exp.controllers if c.type == "impc")
    path = tmp_path / "impc.rrd"
    rec = rc.Recorder(path, recording_name="impc", min_send_interval_s=0.0)
    traj = run_controller(exp, impc, base_dir=root / "experiments", recorder=rec)
    assert traj.d_hat is None and traj.x_hat is not None
    got = rc.read_contents(path)
    assert [e for e in got.entities if e.startswith("disturbance/estimate")] == []
    assert "disturbance/estimate/d1" not in got.static  # no style of a series that is not
    assert {"disturbance/true/d1", "disturbance/true/d2"} <= set(got.scalars)
    # What the controller does report is still there.
    for k in traj.telemetry:
        assert rc.telemetry_entity(k) in got.entities


def test_a_controller_with_a_disturbance_estimate_gets_both_estimate_entities(tmp_path: Path):
    path = tmp_path / "dob.rrd"
    record(path, make_traj())
    got = rc.read_contents(path)
    assert {"disturbance/estimate/d1", "disturbance/estimate/d2"} <= set(got.entities)
    np.testing.assert_array_equal(
        got.scalars["disturbance/estimate/d1"][1], make_traj().d_hat[:, 0]
    )


def test_the_installed_rerun_sdk_is_the_release_the_recorder_is_tested_with():
    import tomllib
    from importlib.metadata import version

    from packaging.requirements import Requirement
    from packaging.version import Version

    root = Path(__file__).resolve().parent.parent
    deps = tomllib.loads((root / "pyproject.toml").read_text())["project"]["dependencies"]
    (req,) = [Requirement(d) for d in deps if Requirement(d).name == "rerun-sdk"]
    # One source of truth: the module states the range that pyproject.toml bounds.
    assert str(req.specifier) == str(Requirement(f"x{rc.RERUN_SDK_VERSIONS}").specifier)
    assert not list(req.specifier.filter([Version("99.0")])), "rerun-sdk needs an upper bound"
    installed = version("rerun-sdk")
    assert Version(installed) in req.specifier, (
        f"rerun-sdk {installed} is installed, but the recorder is tested with rerun-sdk"
        f"{req.specifier} (it writes Rerun's Arrow column metadata itself): "
        f"pip install 'rerun-sdk{req.specifier}', or test and widen the bound"
    )


def test_an_unreachable_viewer_costs_a_warning_never_the_file(tmp_path: Path) -> None:
    traj = make_traj()
    path = tmp_path / "tee.rrd"
    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"  # nothing listens there
    # The flush ends when the gRPC client gives up on the viewer (its own rule: ~10 s without
    # a connection, then the flush fails), not at a deadline of ours. The file's stream, the
    # first sink, is encoded by then; a short deadline (0.5 s, before) could end the flush
    # before that on a loaded machine and cost the file its data. The timeout bounds a hang.
    with pytest.warns(RuntimeWarning, match="Rerun flush failed.*unable to connect"):
        record(path, traj, connect_url=url, flush_timeout_s=HANG_S)
    got = rc.read_recording(path)
    np.testing.assert_array_equal(got["plant/state/x4"][1], traj.x[:, 3])
    np.testing.assert_array_equal(
        got["controller/solver/residual"][1], traj.telemetry["solver/residual"]
    )
