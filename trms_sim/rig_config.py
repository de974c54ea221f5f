"""``[plant.rig]``: the rig's settings (`RigConfig`), apart from the rig's physics.

What a config file may set of the rig: its parameter set, its input, the hinges it locks,
its sensors and which of its effects act. A pydantic model with no MuJoCo in it, so that the
experiment schema (:mod:`trms_sim.config`) validates it without loading the physics;
:class:`trms_sim.rig.Rig` applies it to a model.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from trms_sim.rig_parameters import (
    DEFAULT_PARAMETERS,
    ENCODER_COUNTS_PER_REV,
    PARAMETER_SETS,
    UFMG_STATIC_FRICTION_RATIO,
    UFMG_STRIBECK_SPEED_RAD_S,
    RigParameters,
)

__all__ = ["RigConfig", "ParameterSetName"]

NonNeg = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0, allow_inf_nan=False)]
ParameterSetName = Literal["measured", "tastemirov2017"]


class RigConfig(BaseModel):
    """``[plant.rig]``: the rig's parameters, inputs, sensors and effects. Defaults: the rig."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    parameters: ParameterSetName = Field(
        DEFAULT_PARAMETERS,
        description="parameter set: measured (Tastemirov et al. 2017 with the yaw cable and "
        "friction measured on a real rig) or tastemirov2017 (as identified)",
    )
    input: Literal["voltage", "thrust"] = Field(
        "voltage",
        description="u: the control voltages [V] in [-2.5, 2.5], or thrust commands [N] "
        "through the inverse static thrust map",
    )
    locked: Literal["none", "yaw", "pitch", "both"] = Field(
        "none", description="hold this hinge at its initial angle (the rig's 1-DOF set-ups)"
    )
    encoder_counts_per_rev: Annotated[int, Field(ge=0, strict=True)] = Field(
        ENCODER_COUNTS_PER_REV,
        description="angle encoders' counts per revolution (x1, x2 quantised to 2π/counts); 0: off",
    )
    rotor_dynamics: bool = Field(
        True,
        description="rotor speed as state (DC motor, inertia, drag); off: the static thrust "
        "map acts at once",
    )
    asymmetric_propellers: bool = Field(
        True, description="direction-dependent c_T, c_Q; off: the + coefficients both ways"
    )
    gyroscopic: bool = Field(
        True,
        description="rotor inertia on the rotor bodies (gyroscopic and inertial reaction "
        "torques on the beam); off: on the rotor hinges only",
    )
    reaction_torque: bool = Field(
        True,
        description="rotor drag acts from the air (the beam feels it); off: from the beam, "
        "so no steady reaction torque",
    )
    voltage_saturation: bool = Field(True, description="clip the inputs at the rig's limits")
    rotor_inertia_factor: Pos = Field(
        1.0, description="scales both rotors' inertia, hence their time constants (sweeps)"
    )
    cable_stiffness_Nm_per_rad: NonNeg | None = Field(
        None, description="cable spring on the x1 hinge (the parameter set's if omitted); 0: none"
    )
    cable_offset_rad: Finite | None = Field(
        None, description="the cable spring's neutral x1 angle (the parameter set's if omitted)"
    )
    coulomb_friction_Nm: tuple[NonNeg, NonNeg] | None = Field(
        None, description="Coulomb friction on the (x1, x2) hinges (the parameter set's if omitted)"
    )
    input_delay_s: NonNeg = Field(
        0.0, description="command delay, rounded to physics steps (no published value)"
    )
    static_friction: Literal["none", "ufmg"] = Field(
        "none",
        description="stick-slip (Stribeck) friction on the hinges: none (Coulomb and viscous "
        "only) or ufmg (the pitch static friction 3.48 f_c and v_s = 0.05 rad/s that "
        "cmarigo/PFC-TRMS identified; none on yaw)",
    )
    static_friction_Nm: tuple[NonNeg, NonNeg] | None = Field(
        None,
        description="static friction levels f_s on the (x1, x2) hinges [N·m], each at least "
        "that hinge's Coulomb friction (equal: no stick-slip); given, it replaces the named "
        "source's levels",
    )
    stribeck_speed_rad_s: Pos | None = Field(
        None,
        description="Stribeck speed v_s [rad/s]: f(v) = f_c + (f_s - f_c) exp(-(v/v_s)^2) "
        "(UFMG's 0.05 if omitted)",
    )

    @field_validator("static_friction_Nm")
    @classmethod
    def _static_not_below_coulomb(
        cls, levels: tuple[float, float] | None, info: ValidationInfo
    ) -> tuple[float, float] | None:
        if levels is None or "parameters" not in info.data:
            return levels
        override = info.data.get("coulomb_friction_Nm")
        p = PARAMETER_SETS[info.data["parameters"]]
        coulomb = (p.fc_phi, p.fc_psi) if override is None else override
        for axis, f_s, f_c in zip(("x1", "x2"), levels, coulomb, strict=True):
            if f_s < f_c:
                raise ValueError(
                    f"the {axis} level {f_s} N·m is below that hinge's Coulomb friction "
                    f"{f_c} N·m (static friction is at least the sliding one)"
                )
        return levels

    @property
    def coulomb_levels(self) -> tuple[float, float]:
        """The Coulomb friction on (x1, x2) [N·m]: the override or the parameter set's."""
        if self.coulomb_friction_Nm is not None:
            return (float(self.coulomb_friction_Nm[0]), float(self.coulomb_friction_Nm[1]))
        p = self.parameter_set
        return (p.fc_phi, p.fc_psi)

    @property
    def static_levels(self) -> tuple[float, float] | None:
        """The static friction levels f_s on (x1, x2) [N·m], or None without stick-slip.

        ``static_friction = "ufmg"``: UFMG's f_s = 3.48 f_cψ on pitch (the parameter set's
        f_cψ), the yaw at its Coulomb level (no stored yaw value).
        """
        if self.static_friction_Nm is not None:
            return (float(self.static_friction_Nm[0]), float(self.static_friction_Nm[1]))
        if self.static_friction == "none":
            return None
        f_c = self.coulomb_levels
        return (f_c[0], max(f_c[1], UFMG_STATIC_FRICTION_RATIO * self.parameter_set.fc_psi))

    @property
    def stribeck_speed(self) -> float:
        """The Stribeck speed v_s [rad/s]."""
        v = self.stribeck_speed_rad_s
        return UFMG_STRIBECK_SPEED_RAD_S if v is None else float(v)

    @property
    def parameter_set(self) -> RigParameters:
        """The named parameter set."""
        return PARAMETER_SETS[self.parameters]

    @property
    def locked_axes(self) -> tuple[bool, bool]:
        """Whether (x1, x2) are locked."""
        return (self.locked in ("yaw", "both"), self.locked in ("pitch", "both"))
