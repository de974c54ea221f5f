"""trms-sim: a MuJoCo testbed for predictive control of the twin-rotor MIMO system."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("trms-sim")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
