"""hilmpc: model-predictive hardware-in-the-loop control of drilling test stands."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("hilmpc")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
