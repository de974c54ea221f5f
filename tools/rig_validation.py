"""The rig model against what was measured on real rigs: one row per measurement.

Each row runs the MuJoCo rig open loop (``Plant("trms_rig")`` stepped with constant or
scheduled control voltages, the encoders off so the true angles are read) and compares the
result with a measurement of a real Feedback 33-220, within a tolerance fixed beforehand from
the measurement's own uncertainty or from the spread between rigs (:data:`ROWS`, each with its
reason). ``python -m tools.rig_tables`` writes the table into docs/model.md and
``tests/test_rig_validation.py`` asserts every row (a row that fails is marked so in the table
and is a strict expected failure in the test: the parameters are not tuned to pass).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from trms_sim.plant import Plant
from trms_sim.rig_config import RigConfig
from trms_sim.rig_parameters import DEFAULT_PARAMETERS, PARAMETER_SETS, RigParameters

__all__ = [
    "Row",
    "ROWS",
    "RISE_STEPS_V",
    "open_loop",
    "oscillation",
    "evaluate",
    "rotor_rise_times",
]

UFMG = "cmarigo/PFC-TRMS"
UPV = "UPV identification as issue 22 cites it (not found in a stored source)"
STATIC_CURVE_V = (-0.884, -0.485, 0.0, 0.294, 0.541, 0.754, 1.027)
STATIC_CURVE_DEG = (-10.0, -5.0, 0.0, 5.0, 10.0, 15.0, 20.0)
ENCODER_DEG = 360.0 / 2048


STATIC_VARIANT = "+static"
"""Appended to a set's name (``"measured+static"``): that set with ``static_friction = "ufmg"``."""


def _set(parameters: str) -> RigParameters:
    """Return the parameter set a name (possibly with :data:`STATIC_VARIANT`) runs."""
    return PARAMETER_SETS[parameters.partition(STATIC_VARIANT[0])[0]]


def open_loop(
    parameters: str,
    duration_s: float,
    u: Callable[[float], tuple[float, float]],
    x0: tuple[float, float, float, float],
    *,
    locked: str = "none",
    rotors0: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the rig open loop: return (t [s], x (n, 4), rotor speeds (n, 2) [rad/s]).

    ``parameters`` names the set, or the set with UFMG's static friction (``"measured+static"``).

    ``u(t)`` gives the control voltages (u1 tail, u2 main) [V], held over each 1 ms step.
    """
    name, _, variant = parameters.partition(STATIC_VARIANT[0])
    static = "ufmg" if variant == STATIC_VARIANT[1:] else "none"
    cfg = RigConfig(
        parameters=name, locked=locked, encoder_counts_per_rev=0, static_friction=static
    )
    plant = Plant("trms_rig", rig=cfg)
    plant.reset(x0=x0)
    if any(rotors0):
        plant.data.qvel[plant.rig.spin_dofs] = rotors0  # type: ignore[union-attr]
    n = int(round(duration_s / plant.timestep))
    t = np.arange(n + 1) * plant.timestep
    x = np.empty((n + 1, 4))
    w = np.empty((n + 1, 2))
    qpos, qvel = plant.buffers.qpos, plant.buffers.qvel
    qi, vi = plant.buffers.x12_index, plant.buffers.x34_index
    wi = plant.buffers.rotor_speed_index
    for k in range(n + 1):
        x[k, :2] = qpos[qi]
        x[k, 2:] = qvel[vi]
        w[k] = qvel[wi]
        if k < n:
            plant.step(u(float(t[k])))
    return t, x, w


@dataclass(frozen=True)
class Oscillation:
    """A free oscillation's period [s], damping ratio and centre (the signal's units)."""

    period_s: float
    damping_ratio: float
    centre: float


def oscillation(t: np.ndarray, q: np.ndarray, min_amplitude: float) -> Oscillation:
    """Measure a decaying oscillation as one would on a logged encoder signal.

    The period is the mean time between successive maxima; the centre is the mean of each
    maximum with the minimum before it; the damping ratio comes from the logarithmic
    decrement δ of successive cycles' half peak-to-peak amplitudes, ζ = δ / √(4π² + δ²),
    averaged over the pairs of cycles whose amplitudes both exceed ``min_amplitude`` (as
    cmarigo/PFC-TRMS identifica_dinamica_yaw.m does, so that Coulomb friction's band, which
    dominates the last small cycles, does not count as damping).
    """
    dq = np.diff(q)
    i = np.where((dq[:-1] > 0) & (dq[1:] <= 0))[0] + 1  # maxima
    j = np.where((dq[:-1] < 0) & (dq[1:] >= 0))[0] + 1  # minima
    if len(i) < 3 or len(j) < 3:
        raise ValueError("fewer than three cycles: not an oscillation")
    j = j[j < i[-1]]
    i = np.array([i[np.argmax(i > jk)] for jk in j])  # each minimum and the maximum after it
    amp = (q[i] - q[j]) / 2
    use = np.where((amp[:-1] >= min_amplitude) & (amp[1:] >= min_amplitude))[0]
    if len(use) == 0:
        raise ValueError(f"no two successive cycles above {min_amplitude}")
    period = float(np.mean(np.diff(t[i])[use]))
    centre = float(np.mean(((q[i] + q[j]) / 2)[use]))
    delta = np.log(amp[use] / amp[use + 1])
    zeta = float(np.mean(delta / np.sqrt(4 * math.pi**2 + delta**2)))
    return Oscillation(period, zeta, centre)


@cache
def _pitch_free(parameters: str) -> Oscillation:
    # The beam released 0.2 rad above its rest angle, motors off, yaw free (on its cable).
    rest = _set(parameters).rest_pitch_rad
    t, x, _ = open_loop(parameters, 20.0, lambda _t: (0.0, 0.0), (0.0, rest + 0.2, 0.0, 0.0))
    return oscillation(t, x[:, 1], 0.05)


@cache
def _yaw_free(parameters: str) -> Oscillation:
    # The yaw released 1 rad from the cable's neutral, the beam hanging at rest, motors off;
    # cycles above 0.2 rad, as UFMG's analysis of its free oscillation.
    p = _set(parameters)
    x0 = (p.phi_0 + 1.0, p.rest_pitch_rad, 0.0, 0.0)
    t, x, _ = open_loop(parameters, 90.0, lambda _t: (0.0, 0.0), x0)
    return oscillation(t, x[:, 0], 0.2)


@cache
def _rest_pitch(parameters: str) -> float:
    # Released 0.5 rad below the beam level (near rest, so the swing's centre is not biased
    # by the gravity torque's curvature): the rest angle is where the free oscillation centres.
    t, x, _ = open_loop(parameters, 20.0, lambda _t: (0.0, 0.0), (0.0, -0.5, 0.0, 0.0))
    try:
        return oscillation(t, x[:, 1], 0.01).centre
    except ValueError:  # stopped (static friction): where it stopped, as a protractor reads
        return float(x[-1, 1])


@cache
def _rotor_step(parameters: str, rotor: int, volts: float) -> tuple[float, float]:
    """Both hinges locked, a step 0 → ``volts`` on one rotor: (63.2 % rise time [s], ω_ss)."""
    u = (volts, 0.0) if rotor == 0 else (0.0, volts)
    t, _, w = open_loop(parameters, 15.0, lambda _t: u, (0.0, 0.0, 0.0, 0.0), locked="both")
    ws = float(w[-1, rotor])
    k = int(np.argmax(np.abs(w[:, rotor]) >= 0.632 * abs(ws)))
    return float(t[k]), ws


@cache
def _static_pitch_deg(parameters: str, volts: float) -> float:
    """Yaw locked: the main voltage ramped from 0 to ``volts`` over 30 s, then held 30 s.

    Returns the centre of the remaining oscillation, from the model's own rest angle [deg].
    """
    rest = _set(parameters).rest_pitch_rad

    def u(t: float) -> tuple[float, float]:
        return 0.0, volts * min(t / 30.0, 1.0)

    t, x, _ = open_loop(parameters, 60.0, u, (0.0, rest, 0.0, 0.0), locked="yaw")
    hold = t >= 30.0
    q = x[hold, 1]
    try:
        centre = oscillation(t[hold], q, 0.0).centre
    except ValueError:  # settled (friction): no oscillation left
        centre = float(q[-1])
    return math.degrees(centre - _rest_pitch(parameters))


@cache
def _yaw_breakaway_V(parameters: str, sign: float) -> float:
    """Return the tail voltage at which the yaw leaves rest (main off), ramped at 0.02 V/s.

    The yaw starts at its rest (the cable's neutral, the beam hanging); the breakaway is the
    voltage applied when the yaw has moved one encoder count, as a logged encoder shows it.
    """
    p = _set(parameters)
    rate = 0.02 * sign
    t, x, _ = open_loop(
        parameters, 15.0, lambda t: (rate * t, 0.0), (p.phi_0, p.rest_pitch_rad, 0.0, 0.0)
    )
    moved = np.abs(x[:, 0] - p.phi_0) >= math.radians(ENCODER_DEG)
    if not moved.any():
        return math.copysign(math.inf, sign)
    return float(rate * t[int(np.argmax(moved))])


RISE_STEPS_V = (0.5, 1.0, 1.5, 2.0, 2.5)
"""The step sizes [V] of :func:`rotor_rise_times` (0 → u on one rotor, the beam held)."""


def rotor_rise_times(parameters: str) -> dict[str, tuple[float, ...]]:
    """Return each rotor's 63.2 % rise time [s] for the steps 0 → u of :data:`RISE_STEPS_V`.

    The same experiment as the time-constant rows (both hinges locked), at each step size:
    the model's motor is not first order, so its "time constant" depends on the step.
    """
    return {
        name: tuple(_rotor_step(parameters, rotor, u)[0] for u in RISE_STEPS_V)
        for name, rotor in (("main", 1), ("tail", 0))
    }


@dataclass(frozen=True)
class Row:
    """One validation row.

    Attributes:
        key: a short identifier (the test's id).
        quantity: what is compared.
        unit: its unit.
        measured: the measured value or range, as text.
        low, high: the accepted band for the model's value (measurement ± tolerance).
        tolerance: the tolerance and why it is that.
        source: where the measurement comes from.
        model: computes the model's value for a parameter set (by running the model).
        known_failure: why the default set is known to miss the band ("" if it passes); the
            test expects the failure strictly, so a change that makes it pass shows.
    """

    key: str
    quantity: str
    unit: str
    measured: str
    low: float
    high: float
    tolerance: str
    source: str
    model: Callable[[str], float]
    known_failure: str = ""

    def passes(self, value: float) -> bool:
        """Return whether ``value`` lies in [low, high]."""
        return self.low <= value <= self.high


def _static_pitch_at(volts: float, parameters: str) -> float:
    return _static_pitch_deg(parameters, volts)


def _static_row(volts: float, deg: float, known_failure: str = "") -> Row:
    """One point of UFMG's static pitch curve, angles from rest (the encoder's zero)."""
    tol = ENCODER_DEG + _STICTION_DEG
    return Row(
        key=f"static_pitch_{volts:+.3f}V",
        quantity=f"static pitch at u2 = {volts:+.3f} V (yaw locked), from rest",
        unit="deg",
        measured=f"{deg:+.0f} (operating-point label)",
        low=deg - tol,
        high=deg + tol,
        tolerance=f"±{tol:.2f}°: one encoder count ({ENCODER_DEG:.2f}°) plus the band the "
        f"identified static friction can hold ({_STICTION_DEG:.2f}°)",
        source=f"{UFMG} 03-Identificacao/identifica_fs_multiexperimento.m (OP_ANG, OP_V)",
        model=functools.partial(_static_pitch_at, volts),
        known_failure=known_failure,
    )


# UFMG's static (stick) friction on the pitch hinge, f_s = 3.48 f_cψ (cmarigo/PFC-TRMS
# 01-Modelo/trms_params.m), over the gravity stiffness √(G_y² + G_z²): the angle band in which
# a real beam can stay put at a given voltage.
_STICTION_DEG = math.degrees(3.48 * 4.0548e-4 / math.hypot(0.25254, 0.15032))

_STATIC_MISS = (
    "blocked: the steady thrust of Tastemirov et al.'s main rotor (c_T+, with its motor and "
    "drag) at this voltage holds the beam lower than the label; no published set does better: "
    "the oelisei file's averaged c_T and UFMG's own equilibrium-curve scale of c_T+ (0.91, "
    "cmarigo/PFC-TRMS README, reidentifica_fcpsi_com_fs.m) both put the beam lower still. "
    "The angle is UFMG's operating-point label (the files out_*_op*deg*); the angles its "
    "rig logged at these biases are in binary .mat files no stored text gives, and UFMG's "
    "0.91 suggests they lie below the labels"
)
_STATIC_MISS_NEG = (
    "blocked: the identified reverse thrust c_T− holds the beam slightly above the label, "
    "just beyond the band; no other published c_T− exists (the averaged c_T puts the beam "
    "beyond the band on the other side), and the label's own accuracy is not stated (see "
    "the rows below)"
)
_NO_YAW_STICTION = (
    "blocked: the measured asymmetry is UFMG's yaw breakaway (stiction) torque τ_at acting "
    "with the cable's preload C_c φ_0 at the encoder's zero (ajusta_curva_yaw.m §3: "
    "τ(u*±) = τ_at ∓ C_c φ_0); UFMG printed τ_at but did not store it, and no other source "
    "identifies a yaw static friction. Without it the model's yaw rests at the cable's "
    "neutral and leaves it once the tail thrust beats Coulomb's f_cφ, so both breakaways "
    "are the encoder count's worth of thrust (`static_friction_Nm` can add a yaw level, "
    "but this project has no published value to give it)"
)
_ROTOR_FAST = (
    "blocked: Tastemirov et al.'s motor (back-EMF and quadratic drag) is not first order: its "
    "63.2 % rise time grows as the step shrinks (the rise-time table below), and neither "
    "the UPV figure (no stored source) nor the maker's first-order fit states the step it "
    "was taken on; no published identification of the 33-220's motor gives a slower rotor "
    "in this model's structure"
)

ROWS: tuple[Row, ...] = (
    Row(
        "rest_pitch",
        "rest pitch angle, motors off",
        "rad",
        "−0.663 (−38°, protractor)",
        -0.663 - math.radians(2.0),
        -0.663 + math.radians(2.0),
        "±2°: a protractor's reading",
        f"{UFMG} 03-Identificacao/identifica_dinamica_yaw.m (PSI_REST)",
        _rest_pitch,
        "blocked: the rest is where gravity balances, atan2(−G_y, −G_z), and every published "
        "G_y, G_z (Tastemirov et al.'s; UFMG's copy, whose psi_0 = −atan(G_y/|G_z|) its "
        "confere_params.m checks at −0.5369) puts it above the protractor's reading; no "
        "published gravity terms give −38°, and UFMG's model keeps the identified rest too "
        "(only its yaw inertia uses the protractor's angle)",
    ),
    Row(
        "pitch_period",
        "pitch free-oscillation period, motors off, from rest + 0.2 rad",
        "s",
        "2.35 (UPV); 2.9 (Tastemirov et al.'s I_ψ, G; UFMG found I_ψ optimal on its rig)",
        2.35 - 0.05,
        2.9 + 0.05,
        "the spread between the rigs, plus 0.05 s of reading",
        f"{UPV}; {UFMG} 03-Identificacao/Analises-sensibilidade/sensibilidade_i_psi.m",
        lambda p: _pitch_free(p).period_s,
    ),
    Row(
        "pitch_damping",
        "pitch damping ratio, motors off (cycles above 0.05 rad)",
        "",
        "0.002–0.02",
        0.002,
        0.02,
        "the spread between the rigs",
        "issue 22 (real rigs, UPV and UFMG)",
        lambda p: _pitch_free(p).damping_ratio,
    ),
    Row(
        "yaw_period",
        "yaw free-oscillation period with the cable, motors off, from neutral + 1 rad",
        "s",
        "11.7 (UFMG), 13.1 (UPV)",
        11.7 - 0.3,
        13.1 + 0.3,
        "the spread between the rigs, plus 0.3 s of reading (2.5 %)",
        f"{UFMG} 03-Identificacao/Analises-sensibilidade/ajusta_curva_yaw.m (C_c = 2.10e-2 "
        f"from the free oscillation with I_ef = 7.28e-2: 2π√(I_ef/C_c) = 11.7 s); {UPV}",
        lambda p: _yaw_free(p).period_s,
    ),
    Row(
        "yaw_damping",
        "yaw damping ratio, motors off (cycles above 0.2 rad)",
        "",
        "≈ 0.12",
        0.12 * 0.75,
        0.12 * 1.25,
        "±25 %: the source gives ζ ≈ 0.12 without a spread; 25 % is the ratio of its two "
        "cable identifications' ω_n (√(3.05e-2 / 2.10e-2) = 1.2)",
        f"{UFMG} 03-Identificacao/identifica_dinamica_yaw.m (free oscillation, out_livre.mat)",
        lambda p: _yaw_free(p).damping_ratio,
    ),
    Row(
        "main_time_constant",
        "main rotor time constant (63.2 % of a 0 → 2.5 V step, beam held)",
        "s",
        "1.33 (UPV); 1.1 (maker's first-order fit T11/T10)",
        1.1 * 0.8,
        1.33 * 1.2,
        "the spread between the two, plus 20 %",
        f"{UPV}; the maker's manual as reprinted by Sci. Rep. 2022 Table 2 and JAMRIS 2025",
        lambda p: _rotor_step(p, 1, 2.5)[0],
        _ROTOR_FAST,
    ),
    Row(
        "tail_time_constant",
        "tail rotor time constant (63.2 % of a 0 → 2.5 V step, beam held)",
        "s",
        "0.43 (UPV); 1.0 (maker's first-order fit T21/T20)",
        0.43 * 0.8,
        1.0 * 1.2,
        "the spread between the two, plus 20 %",
        f"{UPV}; the maker's manual as reprinted by Sci. Rep. 2022 Table 2 and JAMRIS 2025",
        lambda p: _rotor_step(p, 0, 2.5)[0],
        _ROTOR_FAST,
    ),
    _static_row(-0.884, -10.0),
    _static_row(-0.485, -5.0, _STATIC_MISS_NEG),
    _static_row(0.0, 0.0),
    _static_row(0.294, 5.0, _STATIC_MISS),
    _static_row(0.541, 10.0, _STATIC_MISS),
    _static_row(0.754, 15.0, _STATIC_MISS),
    _static_row(1.027, 20.0),
    Row(
        "breakaway_positive",
        "yaw breakaway, tail voltage ramped up from rest (main off)",
        "V",
        "+0.106 (another script of the source: 0.07–0.13)",
        0.07,
        0.13,
        "the source's own range",
        f"{UFMG} 03-Identificacao/Analises-sensibilidade/ajusta_curva_yaw.m (U_STAR_POS); "
        "04-Validacao/Malha-aberta/valida_yaw.m",
        lambda p: _yaw_breakaway_V(p, 1.0),
    ),
    Row(
        "breakaway_negative",
        "yaw breakaway, tail voltage ramped down from rest (main off)",
        "V",
        "−0.180",
        -0.180 - 0.03,
        -0.180 + 0.03,
        "±0.03 V, the half-width of the positive side's range",
        f"{UFMG} 03-Identificacao/Analises-sensibilidade/ajusta_curva_yaw.m (U_STAR_NEG)",
        lambda p: _yaw_breakaway_V(p, -1.0),
        _NO_YAW_STICTION,
    ),
)
"""Every validation row, in the table's order."""


def evaluate(parameters: str = DEFAULT_PARAMETERS) -> list[tuple[Row, float, bool]]:
    """Return each row with the model's value for ``parameters`` and whether it passes."""
    out = []
    for row in ROWS:
        v = float(row.model(parameters))
        out.append((row, v, row.passes(v)))
    return out
