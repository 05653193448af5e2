"""The package's version, as installed."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("sb3-policy-shaping")
except PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0.0.0"
