"""Pure renderers: state and controller messages -> rich renderables. No I/O, easy to test."""

from __future__ import annotations

from rich.table import Table
from rich.text import Text

BAR_WIDTH = 12


def bar(value: float | None, low: float, high: float, width: int = BAR_WIDTH) -> Text:
    """A centred bar: the filled part from the middle of [low, high] to value."""
    if value is None:
        return Text("·" * width, style="dim")
    span = high - low
    pos = int(round((min(max(value, low), high) - low) / span * (width - 1)))
    mid = (width - 1) // 2
    cells = ["─"] * width
    a, b = sorted((mid, pos))
    for i in range(a, b + 1):
        cells[i] = "█"
    cells[mid] = "│" if a == b else cells[mid]
    return Text("".join(cells), style="cyan")


def muscles_table(state: dict | None, selected: int | None = None) -> Table:
    """One row a muscle; ``selected`` (the one the jog keys move) is marked."""
    table = Table(title="muscles", title_justify="left", expand=True, pad_edge=False, box=None)
    for column in ("muscle", "x", "y", "s (tension)", ""):
        table.add_column(column, no_wrap=True)
    if not state:
        table.add_row("[dim]no state yet[/dim]", "", "", "", "")
        return table
    alpha_floor = -1.0
    for i, name in enumerate(state["muscles"]):
        flags = state["flags"]
        marks = " ".join(mark for mark, on in (("[red]reflex[/red]", flags["reflex"][i]),
                                               ("[yellow]blocked[/yellow]", flags["release_blocked"][i]),
                                               ("[magenta]over[/magenta]", flags["over_tension"][i]),
                                               ("[red]invalid[/red]", not flags["valid"][i])) if on)
        if not state["connected"][i]:
            marks = "[dim]disconnected[/dim]"
        s = state["s"][i]
        label = Text(f"> {name}", style="bold reverse") if i == selected else Text(f"  {name}")
        table.add_row(label, bar(state["x"][i], -2.0, 2.0), bar(state["y"][i], -1.0, 1.0),
                      Text.assemble(bar(s, alpha_floor, 1.0), f" {s:+.2f}"), marks)
    return table


def heat_map(controller: dict | None) -> Table:
    table = Table(title="C (normalised)", title_justify="left", box=None, show_header=False, pad_edge=False,
                  padding=(0, 0), collapse_padding=True)
    if not controller or not controller["C"]:
        table.add_column("")
        table.add_row("[dim]no controller data yet[/dim]")
        return table
    C = controller["C"]
    scale = max(1e-9, max(abs(v) for row in C for v in row))
    table.add_column("")
    for _ in C[0]:
        table.add_column("", width=2)
    for name, row in zip(controller["muscles"], C):
        cells = []
        for v in row:
            level = int(round(255 * min(1.0, abs(v) / scale)))
            colour = f"rgb({level},0,0)" if v > 0 else f"rgb(0,0,{level})"
            cells.append(Text("  ", style=f"on {colour}"))
        table.add_row(f"{name[:12]:<13}", *cells)
    eig = controller.get("eigenvalues") or []
    pairs = sorted((abs(im) for _, im in eig), reverse=True)
    table.caption = f"largest |Im eig|: {', '.join(f'{p:.3f}' for p in pairs[:3]) or '-'}"
    return table


def state_line(state: dict | None, alive: bool) -> Text:
    if not state:
        return Text("waiting for state ...", style="dim")
    colour = {"RUNNING": "green", "PAUSED": "yellow"}.get(state["state"], "bold red")
    text = Text.assemble((f"{state['state']}", colour), f"  {state['reason']}   ",
                         f"t {state['time']:.2f} s   kappa {state['kappa']:.4g}   tau {state['tau']:.4g}   "
                         f"reflexes {state['reflexes']}   overruns {state['overruns']}")
    if not alive:
        text.append("   (daemon gone: showing its last state)", style="bold red")
    return text
