"""The installed version of mocaplab."""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("mocaplab")
except _metadata.PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
    __version__ = "0.0.0+unknown"
