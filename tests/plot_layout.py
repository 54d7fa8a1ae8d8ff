"""Reading a figure of ``runlog.plot_sweep`` back from its PNG."""

from pathlib import Path

from mjx_irl import runlog


def panel_rows(png: Path) -> int:
    """Rows of panels in a PNG of ``runlog.plot_sweep`` with at least ``PANEL_COLUMNS`` panels (full rows wide)."""
    from PIL import Image

    width, height = Image.open(png).size
    panel_width, panel_height = runlog.PANEL_SIZE_INCHES
    return round(height / (panel_height / panel_width * width / runlog.PANEL_COLUMNS))
