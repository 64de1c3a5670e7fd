"""The package's version, in a module of its own so that any layer can record it."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vertexpulse")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0+unknown"

__all__ = ["__version__"]
