"""Pure renderers: state and controller messages -> rich renderables. No I/O, easy to test."""

from __future__ import annotations

import numpy as np
from rich.text import Text

from myod.analysis.measures import principal_signal, spectral_peak

BAR_WIDTH = 12
NARROW_BAR_WIDTH = 7  # below WIDE_COLUMNS: everything essential in 80 columns
WIDE_COLUMNS = 120  # from here the heat map of C stands beside the muscles
TALL_ROWS = 34  # from here the live traces stand under the muscles
TRACE_S = 10.0  # the traces show the last this many seconds
_LEVELS = "▁▂▃▄▅▆▇█"
ABBREVIATIONS = (("shoulder", "sh"), ("front", "fr"), ("back", "bk"), ("lateral", "lat"), ("medial", "med"),
                 ("biarticular", "biart"))


def short_labels(names: list[str], width: int = 9) -> list[str]:
    """Short, unambiguous muscle labels (shoulder_back_med -> sh.bk-med); the full names where shortening
    would make two alike."""
    labels = []
    for name in names:
        label = name
        for long, short in ABBREVIATIONS:
            label = label.replace(long, short)
        labels.append(label.replace("_", ".", 1).replace("_", "-")[:width])
    return labels if len(set(labels)) == len(labels) else list(names)


def bar(value: float | None, low: float, high: float, width: int = BAR_WIDTH) -> Text:
    """A centred bar: the filled part from the middle of [low, high] to value."""
    if value is None:
        return Text("·" * width, style="dim")
    mid = (width - 1) // 2
    half = min(mid, width - 1 - mid)  # cells each side of the middle one
    fraction = min(max((value - (low + high) / 2) / ((high - low) / 2), -1.0), 1.0)
    steps = int(round(fraction * half))
    if steps == 0 and abs(fraction) > 0.02:  # small but not nothing: one cell on its side
        steps = 1 if fraction > 0 else -1
    pos = mid + steps
    cells = ["─"] * width
    a, b = sorted((mid, pos))
    for i in range(a, b + 1):
        cells[i] = "█"
    cells[mid] = "│" if a == b else cells[mid]
    return Text("".join(cells), style="cyan")


def newtons(state: dict, i: int) -> str:
    """`` 123 N`` where the state carries muscle i's tension in newtons (a spring with a force fit)."""
    tension = (state.get("tension_n") or [None] * (i + 1))[i]
    return "" if tension is None else f" {tension:4.0f} N"


def _columns(rows: list[list[Text]], gap: int = 2) -> Text:
    """Rows of cells as one Text, each column as wide as its widest cell (a table without rich's Table:
    rendering that cost a TUI milliseconds a frame, most of its CPU)."""
    widths = [max(cell.cell_len for cell in column) for column in zip(*rows)]
    out = Text()
    for r, row in enumerate(rows):
        if r:
            out.append("\n")
        for c, (cell, width) in enumerate(zip(row, widths)):
            out.append_text(cell)
            if c < len(row) - 1:
                out.append(" " * (width - cell.cell_len + gap))
    return out


def muscles_table(state: dict | None, selected: int | None = None, bar_width: int = BAR_WIDTH,
                  short: bool = False) -> Text:
    """One row a muscle (as aligned text); ``selected`` (the one the jog keys move) is marked. ``short``:
    short labels."""
    title = Text("muscles")
    if not state:
        return Text.assemble(title, "\n", Text("no state yet", style="dim"))
    rows = [[Text(column, style="bold") for column in ("  muscle", "x", "y", "s (tension)", "")]]
    names = short_labels(state["muscles"]) if short else state["muscles"]
    flags = state["flags"]
    for i, name in enumerate(names):
        marks = " ".join(mark for mark, on in (("[red]reflex[/red]", flags["reflex"][i]),
                                               ("[yellow]blocked[/yellow]", flags["release_blocked"][i]),
                                               ("[magenta]over[/magenta]", flags["over_tension"][i]),
                                               ("[red]invalid[/red]", not flags["valid"][i])) if on)
        if not state["connected"][i]:
            marks = "[dim]disconnected[/dim]"
        s = state["s"][i]
        label = Text(f"> {name}", style="bold reverse") if i == selected else Text(f"  {name}")
        rows.append([label, bar(state["x"][i], -2.0, 2.0, bar_width), bar(state["y"][i], -1.0, 1.0, bar_width),
                     Text.assemble(bar(s, -1.0, 1.0, bar_width), "   --" if s is None else f" {s:+.2f}",
                                   newtons(state, i)), Text.from_markup(marks)])
    return Text.assemble(title, "\n", _columns(rows))


def heat_map(controller: dict | None) -> Text:
    """C as coloured cells, a row and a column a muscle, with the colour scale and the largest rotations."""
    title = Text("C (normalised)")
    if not controller or not controller["C"]:
        return Text.assemble(title, "\n", Text("no controller data yet", style="dim"))
    C = controller["C"]
    scale = max(1e-9, max(abs(v) for row in C for v in row))
    labels = [f"{k + 1:>2} {name:<9} " for k, name in enumerate(short_labels(controller["muscles"]))]
    indent = " " * max(len(label) for label in labels)
    out = Text.assemble(title, "\n", indent, *[Text(f"{k + 1:>2}", style="dim") for k in range(len(C[0]))])
    for label, row in zip(labels, C):  # row k: muscle k; column k: muscle k
        out.append("\n" + label.ljust(len(indent)))
        for v in row:
            out.append("  ", style=f"on {_colour(v / scale)}")
    out.append("\n" + indent)
    for cell in _scale_row(len(C[0])):
        out.append_text(cell)
    eig = controller.get("eigenvalues") or []
    pairs = sorted((abs(im) for _, im in eig), reverse=True)
    out.append(f"\nscale: blue -{scale:.2g} .. 0 .. red +{scale:.2g}\n"
               f"largest |Im eig|: {', '.join(f'{p:.3f}' for p in pairs[:3]) or '-'}")
    return out


def _colour(fraction: float) -> str:
    """-1 (full blue) .. 0 (black) .. +1 (full red)."""
    level = int(round(255 * min(1.0, abs(fraction))))
    return f"rgb({level},0,0)" if fraction > 0 else f"rgb(0,0,{level})"


def _scale_row(columns: int) -> list[Text]:
    """The colour scale under the map, from -1 to +1 across the columns."""
    steps = [(-1.0 + 2.0 * k / max(1, columns - 1)) for k in range(columns)]
    return [Text("  ", style=f"on {_colour(f)}") for f in steps]


def state_line(state: dict | None, alive: bool, nobody_at: str | None = None) -> Text:
    """The safety state and why, robot time, kappa (yellow outside its recommended range), tau, counters.
    ``nobody_at``: the endpoint, once no daemon has answered there for a while (what to check is said)."""
    from myod.control.params import outside_recommended

    if not state and nobody_at is not None:
        return Text(f"no daemon answers at {nobody_at}: is myod run running, and on this endpoint "
                    "(myod tui --connect ENDPOINT; the daemon's zenoh.listen)?", style="bold yellow")
    if not state:
        return Text("waiting for state ...", style="dim")
    colour = {"RUNNING": "green", "PAUSED": "yellow"}.get(state["state"], "bold red")
    kappa_style = "bold yellow" if outside_recommended("kappa", state["kappa"]) else ""
    text = Text.assemble((f"{state['state']}", colour), f"  {state['reason']}  ", f"t {state['time']:.2f} s  ",
                         (f"kappa {state['kappa']:.4g}", kappa_style), _against_kappa_c(state),
                         f"  tau {state['tau']:.4g}  ",
                         f"reflexes {state['reflexes']}  overruns {state['overruns']}")
    if not alive:
        text.append("   (daemon gone: showing its last state)", style="bold red")
    return text


def _against_kappa_c(state: dict) -> Text:
    """Where kappa sits against the critical gain, when the daemon knows one (dep.kappa_c, --find-kappa):
    below it the arm stays still (cyan)."""
    kappa_c = state.get("kappa_c")
    if not kappa_c:
        return Text("")
    ratio = state["kappa"] / kappa_c
    return Text(f" ({ratio:.2g}x kappa_c {kappa_c:.2g})", style="cyan" if ratio < 1 else "")


def sparkline(values: np.ndarray, low: float, high: float, width: int) -> Text:
    """``values`` (oldest first) binned into ``width`` cells (as ``np.array_split`` would), each cell's mean
    as a block from low to high; cells without samples (the trace is not full yet) are blank. Cumulative
    sums, not a loop of ``width`` means: the traces are redrawn 20 times a second."""
    values = np.asarray(values, dtype=float)
    if not len(values):
        return Text(" " * width, style="cyan")
    q, extra = divmod(len(values), width)
    edges = np.concatenate([[0], np.cumsum(np.where(np.arange(width) < extra, q + 1, q))])
    finite = np.isfinite(values)
    sums = np.concatenate([[0.0], np.cumsum(np.where(finite, values, 0.0))])
    counts = np.concatenate([[0], np.cumsum(finite)])
    n = counts[edges[1:]] - counts[edges[:-1]]
    mean = (sums[edges[1:]] - sums[edges[:-1]]) / np.maximum(n, 1)
    levels = np.rint((np.clip(mean, low, high) - low) / (high - low) * (len(_LEVELS) - 1)).astype(int)
    return Text("".join(_LEVELS[k] if c else " " for k, c in zip(levels.tolist(), n.tolist())), style="cyan")


def traces(history: list[dict], selected: int, width: int) -> Text:
    """The last TRACE_S seconds of the selected muscle's x, y and s, and the dominant frequency of the
    sensors' common motion (their first principal component), from the view messages in ``history``."""
    if len(history) < 2:
        return Text("traces: waiting for data")
    end = history[-1]["time"]
    recent = [m for m in history if m["time"] > end - TRACE_S and m["muscles"] == history[-1]["muscles"]]
    span = recent[-1]["time"] - recent[0]["time"]
    rate = (len(recent) - 1) / span if span > 0 else 0.0
    x = np.array([m["x"] for m in recent], dtype=float)
    peak = spectral_peak(principal_signal(x), rate) if rate > 0 else None
    rhythm = (f"dominant {peak.frequency_hz:.2f} Hz ({100 * peak.share:.0f} % of the power)"
              if peak is not None and peak.dominant else "no dominant rhythm")
    name = history[-1]["muscles"][selected]
    out = Text(f"last {TRACE_S:g} s of {name} (n/N: another muscle)   {rhythm}")
    cells = max(8, width - 7 - 14 - 6)  # the label and extent columns, the gaps, the widget's edge
    for label, key, low, high in (("x", "x", -2.0, 2.0), ("y", "y", -1.0, 1.0), ("s", "s", -1.0, 1.0)):
        values = np.array([np.nan if m[key][selected] is None else m[key][selected] for m in recent], dtype=float)
        values = np.concatenate([np.full(max(0, round(rate * TRACE_S) - len(values)), np.nan), values])
        finite = values[np.isfinite(values)]
        extent = f"{finite.min():+.2f}..{finite.max():+.2f}" if len(finite) else ""
        out.append(f"\n{label:<7}")
        out.append_text(sparkline(values, low, high, cells))
        out.append("  " + extent)
    return out
