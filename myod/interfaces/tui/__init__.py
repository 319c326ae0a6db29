"""``myod tui``: the terminal user interface (textual)."""
