"""External disturbance torques, applied to the plant by joint name.

A :class:`JointTorque` adds a torque signal [N·m] to one hinge of the MJCF model through
``qfrc_applied``. Controllers never see it; it shows up in the plant's true lumped
disturbance, which is what the observer must estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

from trms_sim.signals import Signal

__all__ = ["JointTorque"]


@dataclass(frozen=True)
class JointTorque:
    """A torque ``signal`` [N·m] on the hinge named ``joint`` (e.g. ``"yaw"`` or ``"pitch"``)."""

    joint: str
    signal: Signal
