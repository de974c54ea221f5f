"""Regenerate the rig's blocks in docs/model.md: ``python -m tools.rig_tables``.

Four blocks: the parameter sets (every value with its source), the Simulink library's slips
against the Euler–Lagrange form, the validation against measurements of real rigs
(:mod:`tools.rig_validation`, open-loop MuJoCo runs; the slowest block, about two minutes),
and the rig's linearisation at the level trim.
"""

from __future__ import annotations

import math
from dataclasses import fields
from pathlib import Path

import numpy as np
from scipy.optimize import brentq

from tools.docgen import markdown_table, matrix_markdown, replace_block
from tools.rig_equations import consistent_rhs, simulink_rhs
from trms_sim.plant import Plant
from trms_sim.rig_model import BEAM_MASS_KG, beam_inertia_about_pivot
from trms_sim.rig_parameters import (
    DEFAULT_PARAMETERS,
    ENCODER_COUNTS_PER_REV,
    PARAMETER_SETS,
    RIG_CONTROL_LIMIT_V,
    TRMS_PARAMS,
    UFMG_STATIC_FRICTION_RATIO,
    UFMG_STRIBECK_SPEED_RAD_S,
    RigParameters,
    RotorParams,
)

DOCS = Path(__file__).resolve().parent.parent / "docs"
CMD = "python -m tools.rig_tables"

_BODY = (
    ("I_psi", "I_ψ", "kg·m²", "pitch inertia of the whole assembly (rotors included)"),
    ("I_phi", "I_φ", "kg·m²", "yaw inertia, constant part"),
    ("I_c", "I_c", "kg·m²", "yaw inertia, cos²ψ part"),
    ("H_z", "H_z", "kg·m²", "product of inertia (beam tensor's I_yz)"),
    ("H_y", "H_y", "kg·m²", "product of inertia (beam tensor's I_xy)"),
    ("G_z", "G_z", "N·m", "gravity: m g z_c (centre of mass below the beam)"),
    ("G_y", "G_y", "N·m", "gravity: m g x_c (centre of mass toward the main rotor)"),
    ("fv_psi", "f_vψ", "N·m·s/rad", "pitch hinge viscous friction (`damping`)"),
    ("fc_psi", "f_cψ", "N·m", "pitch hinge Coulomb friction (`frictionloss`)"),
    ("fv_phi", "f_vφ", "N·m·s/rad", "yaw hinge viscous friction (`damping`)"),
    ("fc_phi", "f_cφ", "N·m", "yaw hinge Coulomb friction (`frictionloss`)"),
    ("C_c", "C_c", "N·m/rad", "cable stiffness (yaw `stiffness`)"),
    ("phi_0", "φ_0", "rad", "cable neutral (yaw `springref`)"),
)
_ROTOR = (
    ("R_ohm", "R", "Ω", "armature resistance"),
    ("k_t_Nm_per_A", "k_t", "N·m/A", "torque constant"),
    ("k_e_V_s_per_rad", "k_e", "V·s/rad", "back-EMF constant"),
    ("k_u", "k_u", "V/V", "drive gain, armature volts per control volt"),
    ("inertia_kg_m2", "I_m, I_t", "kg·m²", "rotor inertia about its spin axis"),
    ("viscous_Nm_s_per_rad", "f_vm, f_vt", "N·m·s/rad", "rotor bearing friction (hinge `damping`)"),
    ("c_T_pos", "c_T+", "N·s²/rad²", "thrust coefficient, ω ≥ 0"),
    ("c_T_neg", "c_T−", "N·s²/rad²", "thrust coefficient, ω < 0"),
    ("c_Q_pos", "c_Q+", "N·m·s²/rad²", "drag (reaction) coefficient, ω ≥ 0"),
    ("c_Q_neg", "c_Q−", "N·m·s²/rad²", "drag (reaction) coefficient, ω < 0"),
    ("arm_m", "l_m, l_t", "m", "lever arm from the pivot"),
)
_SIGNED = (
    'the ± split from cmarigo/PFC-TRMS 01-Modelo/trms_params.m (CT_m_pos, … "por sinal"), '
    "whose averages are the oelisei file's (a + b)/2"
)


def g(x: float, digits: int = 5) -> str:
    """Format a number with ``digits`` significant digits."""
    return f"{x:.{digits}g}"


def parameter_table() -> str:
    """Return the parameter sets' table (Markdown) and the derived quantities under it."""
    d, t = PARAMETER_SETS[DEFAULT_PARAMETERS], PARAMETER_SETS["tastemirov2017"]
    rows = []
    for attr, sym, unit, what in _BODY:
        a, b = getattr(d, attr), getattr(t, attr)
        src = d.source(attr) if a != b else t.source(attr)
        rows.append((sym, what, unit, g(a), g(b), src if a != b else TRMS_PARAMS))
    for attr, sym, unit, what in _ROTOR:
        for r_d, r_t, which in ((d.tail, t.tail, "tail"), (d.main, t.main, "main")):
            a, b = getattr(r_d, attr), getattr(r_t, attr)
            src = TRMS_PARAMS + ("; " + _SIGNED if attr.startswith("c_") else "")
            rows.append((f"{sym} ({which})", what, unit, g(a), g(b), src))
    rows.append(
        ("control range", "the I/O card's control voltages", "V", f"±{g(RIG_CONTROL_LIMIT_V)}",
         f"±{g(RIG_CONTROL_LIMIT_V)}", "oelisei/TRMS Model/load_TRMS_Linear_Model.m; "
         "cmarigo/PFC-TRMS 3D/trms_app.m (\"manual 33-949S, p. 7\")")
    )  # fmt: skip
    rows.append(
        ("encoders", "counts per revolution (x1, x2)", "", str(ENCODER_COUNTS_PER_REV),
         str(ENCODER_COUNTS_PER_REV), "issue 22 (the maker's figure; **no stored source "
         "confirms it**)")
    )  # fmt: skip
    ratio, v_s = UFMG_STATIC_FRICTION_RATIO, UFMG_STRIBECK_SPEED_RAD_S
    rows.append(
        ("f_sψ (option)", 'pitch static friction, `static_friction = "ufmg"` (off by default)',
         "N·m", g(ratio * d.fc_psi), g(ratio * t.fc_psi),
         f"cmarigo/PFC-TRMS 01-Modelo/trms_params.m (f_s = {g(ratio)}·f_cpsi, "
         "identifica_fs_multiexperimento.m)")
    )  # fmt: skip
    rows.append(
        ("v_s (option)", "its Stribeck speed", "rad/s", g(v_s), g(v_s),
         "cmarigo/PFC-TRMS 01-Modelo/trms_params.m (v_s; sensibilidade_fs_vs.m)")
    )  # fmt: skip
    rows.append(
        ("m", "pitching mass (only m·r_c enters)", "kg", g(BEAM_MASS_KG), g(BEAM_MASS_KG),
         "**not identified**; any value gives the same motion (tests/test_rig.py)")
    )  # fmt: skip
    table = markdown_table(
        [
            "symbol",
            "what",
            "unit",
            f"`{DEFAULT_PARAMETERS}` (default)",
            "`tastemirov2017`",
            "source",
        ],
        rows,  # fmt: skip
    )
    return "\n\n".join([table, _derived(d, t)])


def _derived(d: RigParameters, t: RigParameters) -> str:
    """Quantities that follow from the sets: rest angle, periods, the tensor, the rotors."""
    tail, main = RotorParams.of(d.tail, "rotor1"), RotorParams.of(d.main, "rotor2")
    rest = d.rest_pitch_rad
    k = d.pitch_stiffness_Nm_per_rad
    tensor = beam_inertia_about_pivot(
        d,
        (d.tail.inertia_kg_m2, d.main.inertia_kg_m2),
        (d.tail.inertia_kg_m2 / 2, d.main.inertia_kg_m2 / 2),
    )
    excess = tensor[2, 2] - tensor[0, 0] - tensor[1, 1]
    lines = [
        ("rest elevation ψ_r = atan2(−G_y, −G_z)", f"{g(rest, 4)} rad ({g(math.degrees(rest), 3)}°)"),  # noqa: E501
        ("gravity stiffness √(G_y² + G_z²)", f"{g(k, 4)} N·m/rad"),
        ("pitch period 2π√(I_ψ / √(G_y² + G_z²))", f"{g(2 * math.pi * math.sqrt(d.I_psi / k), 4)} s"),  # noqa: E501
        ("yaw inertia at rest I_φ + I_c cos²ψ_r", f"{g(d.yaw_inertia(rest), 4)} kg·m²"),
        *(
            (f"yaw period 2π√(I / C_c), `{p.name}`",
             f"{g(2 * math.pi * math.sqrt(p.yaw_inertia(rest) / p.C_c), 4)} s")
            for p in (d, t)
        ),
        *(
            (f"yaw damping ratio f_vφ / (2√(C_c I)), `{p.name}`",
             g(p.fv_phi / (2 * math.sqrt(p.C_c * p.yaw_inertia(rest))), 3))
            for p in (d, t)
        ),
        ("beam tensor about the pivot (beam frame)", "[" + "; ".join(
            " ".join(f"{v:.5g}" for v in row) for row in tensor) + "] kg·m²"),
        ("I_zz − I_xx − I_yy of that tensor (> 0: no rigid body has it)", f"{g(excess, 4)} kg·m²"),
        *(
            (f"{r.published.name} rotor at ±2.5 V: steady ω, thrust",
             f"{g(r.steady_speed(r.voltage_limit_V), 4)} / "
             f"{g(r.steady_speed(-r.voltage_limit_V), 4)} rad/s, "
             f"{g(r.static_thrust(r.voltage_limit_V), 4)} / "
             f"{g(r.static_thrust(-r.voltage_limit_V), 4)} N")
            for r in (main, tail)
        ),
        *(
            (f"{r.published.name} rotor time constant at rest, at +2.5 V",
             f"{g(r.time_constant_s(0.0), 3)} s, "
             f"{g(r.time_constant_s(r.steady_speed(r.voltage_limit_V)), 3)} s")
            for r in (main, tail)
        ),
    ]  # fmt: skip
    return markdown_table(["derived quantity (default set)", "value"], lines)


def simulink_block() -> str:
    """Return where the Simulink library's pitch equation departs from the Euler–Lagrange one."""
    p = PARAMETER_SETS["tastemirov2017"]

    def den(psi: float) -> float:
        h = p.H_z * math.cos(psi) + p.H_y * math.sin(psi)
        dd = p.I_phi + (p.I_c - p.main.inertia_kg_m2) * math.cos(psi) ** 2
        return p.I_psi - p.tail.inertia_kg_m2 - h / dd

    psi_s = brentq(den, 0.5, 1.2)
    main = RotorParams.of(p.main, "rotor2")
    torque = p.main.arm_m * main.static_thrust(main.voltage_limit_V)
    full = p.rest_pitch_rad + math.asin(torque / p.pitch_stiffness_Nm_per_rad)

    rows = []
    for x, u in (
        (np.array([0.0, -0.2, 0.0, 0.0, 0.0, 150.0]), (0.0, 1.0)),
        (np.array([0.3, 0.3, 0.5, 0.2, 150.0, 220.0]), (1.0, 1.8)),
        (np.array([0.3, 0.8, 0.2, 0.1, 100.0, 270.0]), (0.5, 2.5)),
    ):
        a = simulink_rhs(p, x, u, phi_zero=0.0)[3]
        b = consistent_rhs(p, x, u)[3]
        rows.append((f"ψ = {x[1]:g}, ψ̇ = {x[3]:g}, φ̇ = {x[2]:g}, ω = ({x[4]:g}, {x[5]:g}), u = {u}",
                     g(a, 4), g(b, 4)))  # fmt: skip
    table = markdown_table(
        ["state (x1 … ω2) and control voltages", "ψ̈ Simulink [rad/s²]", "ψ̈ Euler–Lagrange"], rows
    )
    return (
        f"With the `tastemirov2017` values, the Simulink denominator I_ψ − I_t − h/D is zero at "
        f"ψ = {psi_s:.4f} rad, below the {full:.3f} rad at which full main voltage holds the "
        "beam (signed coefficients): the beam can reach the singularity. The Euler–Lagrange "
        "denominator I_ψ − I_t − h²/D stays between "
        f"{g(min(_el_den(p, s) for s in np.linspace(-math.pi, math.pi, 721)), 4)} and "
        f"{g(max(_el_den(p, s) for s in np.linspace(-math.pi, math.pi, 721)), 4)} kg·m². "
        "Pitch accelerations of the two forms (the Simulink with its averaged coefficients and "
        "tanh friction, the Euler–Lagrange with the signed ones, no Coulomb):\n\n" + table
    )


def _el_den(p: RigParameters, psi: float) -> float:
    h = p.H_z * math.cos(psi) + p.H_y * math.sin(psi)
    dd = p.I_phi + (p.I_c - p.main.inertia_kg_m2) * math.cos(psi) ** 2
    return p.I_psi - p.tail.inertia_kg_m2 - h * h / dd


def validation_block() -> str:
    """Return the validation table: every row of :mod:`tools.rig_validation`, both sets."""
    from tools.rig_validation import RISE_STEPS_V, ROWS, STATIC_VARIANT, rotor_rise_times

    rows = []
    n_pass = 0
    for row in ROWS:
        a = float(row.model(DEFAULT_PARAMETERS))
        b = float(row.model("tastemirov2017"))
        c = float(row.model(DEFAULT_PARAMETERS + STATIC_VARIANT))
        ok_a, ok_b, ok_c = row.passes(a), row.passes(b), row.passes(c)
        n_pass += ok_a
        band = f"[{g(row.low, 4)}, {g(row.high, 4)}]"
        rows.append(
            (row.quantity, row.unit, row.measured, band, row.tolerance, row.source,
             g(a, 4), "pass" if ok_a else "**fail**", g(b, 4), "pass" if ok_b else "**fail**",
             g(c, 4), "pass" if ok_c else "**fail**")
        )  # fmt: skip
    table = markdown_table(
        [
            "quantity",
            "unit",
            "measured",
            "accepted band",
            "tolerance (why)",
            "source",
            f"model `{DEFAULT_PARAMETERS}`",
            "",
            "model `tastemirov2017`",
            "",
            f'`{DEFAULT_PARAMETERS}` with `static_friction = "ufmg"`',
            "",
        ],
        rows,  # fmt: skip
    )
    misses = "\n".join(f"- **{r.key}**: {r.known_failure}." for r in ROWS if r.known_failure)
    rise = rotor_rise_times(DEFAULT_PARAMETERS)
    rise_table = markdown_table(
        ["rotor", *(f"0 → {g(u)} V" for u in RISE_STEPS_V)],
        [(name, *(g(t, 3) for t in rise[name])) for name in ("main", "tail")],
    )
    return (
        f"{n_pass} of {len(ROWS)} rows within their band on the default set. Each row is a "
        "test (`tests/test_rig_validation.py`); a row the default set misses is a strict "
        "expected failure, for the reason under the table. The last column is the default set "
        "with UFMG's stick-slip friction on pitch (not the default; not tested):\n\n"
        + table
        + "\n\nWhy the misses (*blocked*: no published identified value reproduces the "
        "measurement, so passing would need a value of this project's own fitting):\n\n"
        + misses
        + "\n\nThe rotors' 63.2 % rise time [s] against the step size on the default set (the "
        "time-constant rows' experiment, both hinges locked):\n\n"
        + rise_table
        + "\n\nNo measured steady rotor speed or thrust at full voltage was found in a stored "
        "source (the tachometer logs of cmarigo/PFC-TRMS are binary `.mat` files); the "
        "model's values are in the derived-quantity table above, not validated."
    )


def linearisation_block() -> str:
    """Return the rig's linearisation at the level trim (beam level, rotors steady)."""
    plant = Plant("trms_rig")
    assert plant.rig is not None
    x = np.array([0.03011, 0.0, 0.0, 0.0])
    u = np.array([0.577, 1.458])
    A, B = plant.linearize(x, u)
    A, B = (np.where(np.abs(m) < 1e-8, 0.0, m) for m in (A, B))
    fmt = "{:.4g}"
    w = [r.steady_speed(r.k_u * ui) for r, ui in zip(plant.rig.rotors, u, strict=True)]
    acc = consistent_rhs(PARAMETER_SETS[DEFAULT_PARAMETERS], np.concatenate([x, w]), u)
    return f"""At the level trim of the default set: x = (φ_0, 0, 0, 0) with the control voltages
u = (0.577, 1.458) V (the beam level, the tail thrust balancing the main rotor's reaction;
issue 22's trim), the rotors at their steady speeds ω = ({g(w[0], 4)}, {g(w[1], 4)}) rad/s.
What is left of ẋ there (the trim's residual, from the independent model):
{", ".join(g(v, 3) for v in acc[2:])} (rad/s², rad/s²).
`Plant.linearize` (x = (x1, x2, x3, x4, ω1, ω2), input the control voltages [V]; Coulomb
friction left out; round-off below 1e-8 shown as 0):

{matrix_markdown(A, fmt)}

{matrix_markdown(B, fmt)}
"""


def main() -> None:
    """Write the blocks into docs/model.md."""
    replace_block(DOCS / "model.md", "rig-parameters", parameter_table(), CMD)
    replace_block(DOCS / "model.md", "rig-simulink", simulink_block(), CMD)
    replace_block(DOCS / "model.md", "rig-validation", validation_block(), CMD)
    replace_block(DOCS / "model.md", "rig-linearisation", linearisation_block(), CMD)


if __name__ == "__main__":
    main()


__all__ = ["parameter_table", "simulink_block", "validation_block", "linearisation_block", "main"]
_ = fields  # (kept for readers: RigParameters' fields are the table's rows)
