"""The installed package's version (``hilmpc.__version__``), as its metadata gives it."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("hilmpc")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"
