"""Reports: accuracy plots (matplotlib, headless) and Markdown."""

from boresight.report.plots import scatter_panels

__all__ = ["scatter_panels"]
