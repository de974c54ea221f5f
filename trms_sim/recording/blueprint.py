"""The default layout of a recording, and the legend names, colours and widths of its series.

The views are the same for every controller, estimates and predictions included: recordings
of one application id share the viewer's blueprint, so an IMPC layout without the d̂ series,
opened first, would hide the DOB-MPC's d̂ in the other recording (seen in the headless viewer).
A controller without an estimate or a plan simply has no such entity.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from trms_sim.recording.encode import arrow_field
from trms_sim.recording.schema import (
    BLUE,
    COST_ENTITY,
    D_HAT_ENTITIES,
    GREEN,
    GREY,
    LIGHT,
    MEASUREMENT_NAMES,
    ORANGE,
    PREDICTION_COLOUR,
    PURPLE,
    RED,
    RIG_COLUMNS,
    TIMELINE,
    X_HAT_ENTITIES,
    series_name,
)

__all__ = ["Series", "styles", "styles_batch", "blueprint", "prediction_view_name"]

Series = tuple[str, str, str]
"""(entity path, legend label, unit) of a scalar series beyond the fixed ones."""


def styles(
    extra: Sequence[Series], *, x_hat: bool, d_hat: bool, rotors: bool, input_unit: str = "N"
) -> dict[str, tuple[str, tuple[int, int, int]]]:
    """Entity path -> (legend name with unit, colour) for every scalar entity of a recording.

    ``input_unit`` is the plant's own input unit (``Trajectory.input_unit``): "V" on the rig
    driven by its control voltages, "N" (thrust) on the paper's plant.
    """
    st: dict[str, tuple[str, tuple[int, int, int]]] = {}
    units = ("rad", "rad", "rad/s", "rad/s")
    for i, col in enumerate((BLUE, RED, BLUE, RED)):
        st[f"plant/state/x{i + 1}"] = (series_name(f"x{i + 1}", units[i]), col)
        if x_hat:
            st[X_HAT_ENTITIES[i]] = (series_name(f"x̂{i + 1}", units[i]), ORANGE)
    for i in range(2):
        st[f"reference/r{i + 1}"] = (series_name(f"r{i + 1}", "rad"), GREY)
        st[f"input/commanded/u{i + 1}"] = (series_name(f"u{i + 1} commanded", input_unit), GREY)
        st[f"input/applied/u{i + 1}"] = (series_name(f"u{i + 1} applied", input_unit), GREEN)
        st[f"input/thrust/F{i + 1}"] = (series_name(f"F{i + 1}", "N"), PURPLE)
        st[f"disturbance/true/d{i + 1}"] = (series_name(f"d{i + 1} true", "rad/s²"), LIGHT)
        if d_hat:
            st[D_HAT_ENTITIES[i]] = (series_name(f"d{i + 1} estimated", "rad/s²"), ORANGE)
        st[f"disturbance/external/tau{i + 1}"] = (series_name(f"tau{i + 1}", "N·m"), PURPLE)
    meas_units = ("rad", "rad", "rad/s", "rad/s", "N", "N")
    for name, unit in zip(MEASUREMENT_NAMES, meas_units, strict=True):
        st[f"plant/measurement/{name}"] = (series_name(f"{name} measured", unit), GREY)
    st["controller/compute_time_s"] = (series_name("compute time", "s"), LIGHT)
    if rotors:
        for path, _, i, spec in RIG_COLUMNS:
            colour = BLUE if i == 0 else RED
            st[path] = (series_name(spec.symbol, spec.unit), colour)
    for path, label, unit in extra:
        colour = PREDICTION_COLOUR if path == COST_ENTITY else BLUE
        st.setdefault(path, (series_name(label, unit), colour))
    return st


@functools.lru_cache(maxsize=16)
def styles_batch(
    extra: tuple[Series, ...], x_hat: bool, d_hat: bool, rotors: bool, input_unit: str = "N"
) -> pa.RecordBatch:
    """One static record batch with every series' legend name, colour and width.

    One batch instead of one ``rr.log`` per entity (~50 calls would cost ~5 ms); cached, since a
    sweep records many runs of the same controller (a RecordBatch is immutable).
    """
    st = styles(extra, x_hat=x_hat, d_hat=d_hat, rotors=rotors, input_unit=input_unit)
    d_name = rr.SeriesLines.descriptor_names()
    d_col = rr.SeriesLines.descriptor_colors()
    d_width = rr.SeriesLines.descriptor_widths()
    fields, cols = [], []
    for ent, (name, (r, g, b)) in st.items():
        rgba = (r << 24) | (g << 16) | (b << 8) | 0xFF
        for desc, typ, val in (
            (d_name, pa.string(), name),
            (d_col, pa.uint32(), rgba),
            # The applied input is wider: inside the bounds it equals the commanded one, and
            # drawn at the same width the commanded line hid it.
            (d_width, pa.float32(), 3.0 if ent.startswith("input/applied/") else 1.5),
        ):
            fields.append(arrow_field(ent, desc, pa.list_(typ)))
            cols.append(pa.array([[val]], pa.list_(typ)))
    return pa.RecordBatch.from_arrays(cols, schema=pa.schema(fields))


def prediction_view_name(key: str, unit: str) -> str:
    """Return the name of the 2D view that draws the prediction of ``key`` (x1, x2, u1, u2)."""
    return f"{key} prediction [{unit}] vs time [s]"


def blueprint(telemetry: Sequence[Series], input_unit: str = "N") -> rrb.Blueprint:
    """Build the default layout: the 3D model beside tabs for Fig. 2/4, Fig. 3/5, solver, rotors.

    The tracking tab has, beside each time series of x1, x2, u1, u2, a 2D view with time on
    its horizontal axis that draws, at the time cursor, the latest stored prediction over the
    next N·Ts next to the actual signal and the reference before it (see ``docs/recordings.md``).

    Args:
        telemetry: (entity, label, unit) of each declared telemetry field, for the solver tab.
        input_unit: the plant's input unit, "V" (the rig's control voltages) or "N" (thrust),
            in the names of the u views.
    """

    def ts(name: str, *paths: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/", contents=list(paths))

    def pred(key: str, unit: str) -> rrb.Spatial2DView:
        return rrb.Spatial2DView(
            name=prediction_view_name(key, unit),
            origin="/",
            contents=[f"prediction/{key}", f"prediction/context/{key}/**"],
        )

    fig24 = rrb.Grid(
        ts("x1 with r1 [rad]", "plant/state/x1", "reference/r1"),
        pred("x1", "rad"),
        ts(f"u1 [{input_unit}]", "input/applied/u1", "input/commanded/u1"),
        pred("u1", input_unit),
        ts("x2 with r2 [rad]", "plant/state/x2", "reference/r2"),
        pred("x2", "rad"),
        ts(f"u2 [{input_unit}]", "input/applied/u2", "input/commanded/u2"),
        pred("u2", input_unit),
        grid_columns=2,
        name="Fig. 2/4 tracking",
    )
    fig35 = rrb.Vertical(
        ts("d1 true vs estimated [rad/s²]", "disturbance/true/d1", D_HAT_ENTITIES[0]),
        ts("d2 true vs estimated [rad/s²]", "disturbance/true/d2", D_HAT_ENTITIES[1]),
        name="Fig. 3/5 disturbances",
    )
    solver_views = [ts("compute time [s]", "controller/compute_time_s")]
    solver_views.append(ts("cost [1]", COST_ENTITY))
    solver_views += [
        ts(series_name(label, unit), e) for e, label, unit in telemetry if e != COST_ENTITY
    ]
    solver = rrb.Grid(*solver_views, name="Solver")
    states = rrb.Vertical(
        ts("x3 (true, estimated) [rad/s]", "plant/state/x3", X_HAT_ENTITIES[2]),
        ts("x4 (true, estimated) [rad/s]", "plant/state/x4", X_HAT_ENTITIES[3]),
        ts("thrust F1, F2 [N]", "input/thrust/**"),
        ts("external torque [N·m]", "disturbance/external/**"),
        name="States & inputs",
    )
    rig = rrb.Vertical(
        ts("rotor speeds ω1, ω2 [rad/s]", "plant/rotor/**"),
        ts("motor voltages V1, V2 [V]", "input/voltage/**"),
        ts("thrust delivered F1, F2 [N]", "input/thrust/**"),
        name="Rotors & motors",
    )
    provenance = rrb.TextDocumentView(name="Provenance", origin="meta")
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="Rig", origin="world"),
            rrb.Tabs(fig24, fig35, solver, states, rig, provenance, active_tab=0),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=False,
    )
