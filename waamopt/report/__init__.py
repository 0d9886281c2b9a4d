"""Reports of a plan: PNG plots (`write_plots`) and a self-contained 3D HTML animation (`write_view`)."""

from .plots import write_plots
from .view import ViewInfo, write_view

__all__ = ["ViewInfo", "write_plots", "write_view"]
