"""What the plant needs of an MJCF file: the names it must hold, its parse, and `ModelError`.

The plant (:mod:`trms_sim.plant`) and the rig (:mod:`trms_sim.rig`) find their joints,
actuators and sensors by these names; the recording names its entities after them. A file
is parsed once per process and copied for every further plant (a batch builds K plants of
one file).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from trms_sim.errors import BadInputError

__all__ = [
    "JOINTS",
    "ACTUATORS",
    "SENSORS",
    "RIG_JOINTS",
    "RIG_BODIES",
    "RIG_MOTORS",
    "ModelError",
    "load_model",
    "require_ids",
    "as_index",
]

JOINTS = ("yaw", "pitch")
"""MJCF joint names for x1 and x2."""
ACTUATORS = ("rotor1", "rotor2")
"""MJCF actuator names for u1 and u2."""
SENSORS = (
    "yaw_angle",
    "pitch_angle",
    "yaw_rate",
    "pitch_rate",
    "rotor1_thrust",
    "rotor2_thrust",
)
"""MJCF sensor names, in the order of :data:`~trms_sim.symbols.MEASUREMENT_LABELS`."""
RIG_JOINTS = ("rotor1_spin", "rotor2_spin")
"""The rotor hinges of ``trms_rig.xml``, in the project's order."""
RIG_BODIES = ("rotor1_prop", "rotor2_prop")
"""The rotor bodies."""
RIG_MOTORS = ("rotor1_motor", "rotor2_motor")
"""The DC-motor actuators (ctrl = armature voltage [V])."""


class ModelError(BadInputError, ValueError):
    """The MJCF model is missing something the plant needs, or a plant setting is invalid."""


def as_index(adr: np.ndarray) -> slice | np.ndarray:
    """Return addresses as a slice when they are consecutive, else the array itself.

    Slicing a view is far cheaper than fancy indexing, and the plant's views are read every
    physics step.
    """
    if len(adr) and np.array_equal(adr, np.arange(adr[0], adr[0] + len(adr))):
        return slice(int(adr[0]), int(adr[0]) + len(adr))
    return adr


def require_ids(
    kind: str, names: Sequence[str], model: mujoco.MjModel, obj: mujoco.mjtObj, path: Path
) -> list[int]:
    """Return the ids of the ``kind`` objects ``names`` in ``model``, in that order.

    Raises:
        ModelError: the model has no object of that kind by one of the names.
    """
    ids: list[int] = []
    for name in names:
        i = mujoco.mj_name2id(model, obj, name)
        if i < 0:
            raise ModelError(f"{path}: the model has no {kind} named {name!r} (needs {names})")
        ids.append(i)
    return ids


_PARSED: dict[tuple[str, bytes], mujoco.MjModel] = {}
"""MJCF files parsed in this process, by path and text: a batch builds K plants of one file."""


def load_model(path: Path) -> mujoco.MjModel:
    """Return a new MjModel of the MJCF file ``path``: a copy of its parse, if already parsed.

    The copy is MuJoCo's own (``mj_copyModel``), the same model bit for bit; the parse is
    keyed by the file's path and text, so an edited file is parsed again.

    Raises:
        ModelError: MuJoCo could not load the file.
    """
    try:
        key = (str(path), path.read_bytes())
    except OSError as exc:
        raise ModelError(f"{path}: MuJoCo could not load the model: {exc}") from exc
    parsed = _PARSED.get(key)
    if parsed is None:
        try:
            parsed = mujoco.MjModel.from_xml_path(str(path))
        except Exception as exc:  # MuJoCo raises ValueError with the parser's message.
            raise ModelError(f"{path}: MuJoCo could not load the model: {exc}") from exc
        if len(_PARSED) >= 16:  # a few model files per process; never an unbounded cache
            _PARSED.clear()
        _PARSED[key] = parsed
    return copy.deepcopy(parsed)
