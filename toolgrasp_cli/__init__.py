"""toolgrasp: make objects graspable in a shelf cell by pushing and pulling them with a tool."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("toolgrasp")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
