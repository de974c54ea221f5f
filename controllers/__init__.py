"""Controllers for trms-sim: the paper's IMPC and DOB-MPC, found through entry points.

Use :func:`controllers.base.make` to build one by registry key, and
:func:`controllers.base.registry` to list what is installed (built-ins and third-party alike).
"""

from controllers.base import Controller, ControllerParams, make, registry

__all__ = ["Controller", "ControllerParams", "make", "registry"]
