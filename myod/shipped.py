"""Where the shipped configs, DBC files and scenarios are: ``configs/`` of a checkout (``myod/configs``
links to it), or the copy inside an installed wheel. Found the same way in both, from any directory."""

from pathlib import Path

SHIPPED = (Path(__file__).resolve().parent / "configs").resolve()
