"""waamopt: optimization-centric planning for robotic wire-arc additive manufacturing (scan-n-print)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("waamopt")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"
