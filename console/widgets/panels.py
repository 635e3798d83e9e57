"""Text panels: mode bar, estimate, tuning table, link health and loop timing, alerts.

A :class:`TextPanel` re-renders only when its text changed, repaints only the rows that
changed, and asks for a new layout only when its number of lines changes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from rich.cells import cell_len
from rich.segment import Segment
from rich.text import Text
from textual.content import Content
from textual.geometry import Region
from textual.strip import Strip
from textual.style import Style as TStyle
from textual.visual import RenderOptions
from textual.widget import Widget


def fmt(v, spec: str = "+.3f", none: str = "--") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return none
    return format(v, spec)


class TextPanel(Widget):
    """A widget showing one Rich Text, repainting only the rows that changed.

    The Text is rendered with Textual's own Content rendering (the same wrapping, styles and
    selection offsets as a plain ``render()``), straight to Strips kept by the widget; a new
    Text re-renders once and refreshes only the rows whose Strips differ, with no new layout
    unless the number of lines changed. At 10 Hz telemetry most rows of a panel stay as they
    are (headers, tables whose values did not move) and are not repainted.
    """

    DEFAULT_CSS = "TextPanel { height: auto; }"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.text = Text()
        self._rows: list[Strip] = []
        self._render_key: tuple | None = None  # (width, height, visual style) of _rows

    @staticmethod
    def _same(a: Text, b: Text) -> bool:
        return a.plain == b.plain and a.spans == b.spans and a.style == b.style

    def set_text(self, text: Text) -> None:
        if self._same(text, self.text):
            return
        relayout = text.plain.count("\n") != self.text.plain.count("\n")
        self.text = text
        if relayout or self._render_key is None or not self.is_mounted:
            self._render_key = None
            self.refresh(layout=relayout)
            return
        old = self._rows
        self._build()
        w = self.size.width
        rows = self._rows
        changed = [y for y in range(max(len(rows), len(old)))
                   if y >= len(rows) or y >= len(old) or rows[y] != old[y]]
        if changed:
            self.refresh(*(Region(0, y, w, 1) for y in changed))

    def _build(self) -> None:
        """Render the Text to rows, exactly as Textual's Content rendering would.

        Lines that fit the width (nearly all) take a fast path that builds the Segments
        directly, with the combined styles cached per span combination and the per-cell
        selection offsets cached per position; an overflowing (wrapping) line, and the whole
        Text while a selection is active, go through :meth:`Content.render_strips`.
        """
        width, height = self.size
        vstyle = self.visual_style
        if self._render_key is None or self._render_key[2] != vstyle:
            self._style_cache: dict = {}
            self._wrapped: dict[int, tuple] = {}  # y -> (line key, its rows)
        self._render_key = (width, height, vstyle)
        if not width:
            self._rows = []
            return
        selection = self.text_selection
        if selection is not None or self.text.style:
            self._rows = self._content_rows(self.text, width, height, selection)
            return
        rows: list[Strip] = []
        for y, line in enumerate(self.text.split("\n", allow_blank=True)):
            if len(rows) >= height:
                break
            if cell_len(line.plain) <= width:
                rows.append(self._fast_line(line, y, vstyle))
            else:  # wraps: Content's own wrapping, with this line's y in the offsets
                key = (line.plain, tuple(line.spans), y, width)
                got = self._wrapped.get(y)
                if got is None or got[0] != key:
                    got = self._wrapped[y] = (key, self._content_rows(Text("\n" * y) + line, width, None, None)[y:])
                rows.extend(got[1])
        self._rows = rows[:height]

    def _content_rows(self, text: Text, width: int, height: int | None, selection) -> list[Strip]:
        sel_style = (None if selection is None else
                     TStyle.from_styles(self.screen.get_component_styles("screen--selection")))
        content = Content.from_rich_text(text, console=self.app.console)
        opts = RenderOptions(self._get_style, self.styles, selection, sel_style)
        return content.render_strips(width, height, self.visual_style, opts)

    def _fast_line(self, line: Text, y: int, vstyle: TStyle) -> Strip:
        """One line that fits: the Segments ``Content.render`` + ``to_strip`` would give."""
        plain = line.plain
        cache = self._style_cache
        spans = line.spans
        segs: list[Segment] = []
        if not spans:
            bounds = [(0, len(plain), ())]
        else:
            cuts = sorted({0, len(plain), *(sp.start for sp in spans), *(sp.end for sp in spans)})
            bounds = [(a, b, tuple(i for i, sp in enumerate(spans) if sp.start <= a < sp.end))
                      for a, b in zip(cuts, cuts[1:]) if b > a]
        for a, b, active in bounds:
            key = (tuple(spans[i].style for i in active) if spans else None, a, y)
            rs = cache.get(key)
            if rs is None:
                if spans:
                    tstyle = TStyle.combine([vstyle, *(self._span_style(spans[i].style) for i in active)])
                else:
                    tstyle = vstyle
                rs = cache[key] = (vstyle + tstyle).rich_style_with_offset(a, y)
            segs.append(Segment(plain[a:b], rs))
        return Strip(segs, cell_len(plain))

    def _span_style(self, style) -> TStyle:
        cache = self._style_cache
        k = ("span", style)
        ts = cache.get(k)
        if ts is None:
            rich = self.app.console.get_style(style) if isinstance(style, str) else style
            ts = cache[k] = TStyle.from_rich_style(rich, self.app.ansi_theme)
        return ts

    def render(self) -> Text:
        return self.text  # for text selection (get_selection); drawing is render_line's

    def render_line(self, y: int) -> Strip:
        if self._render_key != (self.size.width, self.size.height, self.visual_style):
            self._build()
        if 0 <= y < len(self._rows):
            return self._rows[y]
        return Strip.blank(self.size.width, self.visual_style.rich_style)

    def notify_style_update(self) -> None:
        super().notify_style_update()
        self._render_key = None

    def selection_updated(self, selection) -> None:
        self._render_key = None
        self.refresh()

    def get_content_height(self, container, viewport, width: int) -> int:
        return max(1, self.text.plain.count("\n") + 1)


MODE_STYLES = {"DISARMED": "black on grey70", "SEARCHING": "black on yellow",
               "SERVOING": "black on green", "LOST WALL": "black on dark_orange",
               "FAILSAFE": "white on red", "CORE LOST": "bold white on red"}


class ModeBar(TextPanel):
    """Top line: mode and reason, armed state, core time, fix age and counts, core link."""

    def show(self, tel: dict | None, core_state: str, address: str) -> None:
        t = Text()
        if core_state == "lost":
            t.append(" CORE LOST ", style=MODE_STYLES["CORE LOST"])
            last = f" last mode {tel.get('mode')}" if tel else ""
            t.append(f" no telemetry from {address}; reconnecting...{last} ", style="bold red")
        elif tel is None:
            t.append(" CONNECTING ", style="black on grey70")
            t.append(f" waiting for the core at {address} ")
        else:
            mode = tel.get("mode", "?")
            t.append(f" {mode} ", style=MODE_STYLES.get(mode, "reverse"))
            t.append(f" {tel.get('mode_reason', '')} ", style="bold")
            t.append("\u2502 ")
            t.append("ARMED" if tel.get("armed") else "disarmed",
                     style="bold green" if tel.get("armed") else "grey70")
            est = tel.get("estimate") or {}
            t.append(f" \u2502 t {fmt(tel.get('t'), '.1f')} s \u2502 fix age {fmt(est.get('fix_age_s'), '.2f')} s")
            t.append(f" \u2502 fixes {tel.get('fixes_accepted', 0)} ok / {tel.get('fixes_rejected', 0)} rejected")
            t.append(f" \u2502 core {address}", style="grey70")
        self.set_text(t)


class EstimatePanel(TextPanel):
    """The fused estimate (x, psi, z, ydot, u, v, w, r, phi, theta) against setpoint and truth."""

    def show(self, tel: dict | None) -> None:
        t = Text()
        if not tel or not tel.get("estimate"):
            t.append("no estimate yet", style="dim")
            self.set_text(t)
            return
        e, sp, tr = tel["estimate"], tel.get("setpoint") or {}, tel.get("truth") or {}
        deg = lambda v: None if v is None else math.degrees(v)  # noqa: E731
        t.append(f"{'':10}{'est':>9}{'set':>9}{'true':>9}", style="grey70")
        t.append("" if e.get("valid") else "  NOT VALID", style="bold red")
        t.append("\n")
        rows = (("x", "m", e.get("x"), sp.get("x_d"), tr.get("x")),
                ("psi", "\u00b0", deg(e.get("psi")), sp.get("psi_d_deg"), tr.get("psi_deg")),
                ("z", "m", e.get("z"), sp.get("z_d"), tr.get("z")),
                ("ydot", "m/s", e.get("ydot"), sp.get("ydot_d"), tr.get("ydot")))
        for name, unit, v, s, tv in rows:
            t.append(f"  {name:<4}{unit:<4}{fmt(v, '9.3f')}{fmt(s, '9.3f')}{fmt(tv, '9.3f')}\n")
        t.append(f"  u {fmt(e.get('u'), '+.3f')}  v {fmt(e.get('v'), '+.3f')}  w {fmt(e.get('w'), '+.3f')} m/s"
                 f"  r {fmt(deg(e.get('r')), '+.1f')} \u00b0/s\n")
        t.append(f"  phi {fmt(deg(e.get('phi')), '+.1f')}\u00b0  theta {fmt(deg(e.get('theta')), '+.1f')}\u00b0"
                 f"  fix age {fmt(e.get('fix_age_s'), '.2f')} s")
        self.set_text(t)


@dataclass(frozen=True, slots=True)
class Param:
    """One tunable value: telemetry table and key, unit, default step."""

    key: str
    table: str  # "setpoint" or "gains"
    unit: str
    step: float


PARAMS = (Param("x_d", "setpoint", "m", 0.1), Param("psi_d_deg", "setpoint", "deg", 1.0),
          Param("z_d", "setpoint", "m", 0.05), Param("ydot_d", "setpoint", "m/s", 0.005),
          Param("kx", "gains", "1/s", 0.05), Param("kz", "gains", "1/s", 0.05),
          Param("kpsi", "gains", "1/s", 0.05), Param("ku", "gains", "N s/m", 0.1),
          Param("kv", "gains", "N s/m", 0.1), Param("kw", "gains", "N s/m", 0.1),
          Param("kr", "gains", "N m s/rad", 0.1))


class TuningTable(TextPanel):
    """Setpoints and gains as the core applies them (from telemetry), the selection and steps."""

    def show(self, tel: dict | None, selected: int, steps: dict[str, float], start: dict) -> None:
        wide = self.size.width >= 48 or self.size.width == 0  # narrow: no 'start' column
        t = Text()
        head = f"{'setpoint / gain':<{21 if wide else 16}}{'core':>10}" + (f"{'start':>10}" if wide else "") + f"{'step':>9}"
        t.append(head + "\n", style="bold underline")
        for i, p in enumerate(PARAMS):
            v = ((tel or {}).get(p.table) or {}).get(p.key)
            s0 = start.get(p.key)
            mark = "\u25b6 " if i == selected else "  "
            changed = v is not None and s0 is not None and abs(v - s0) > 1e-12
            style = "reverse" if i == selected else ""
            unit = p.unit if wide else p.unit[:4]
            t.append(f"{mark}{p.key:<10}{unit:>{9 if wide else 4}}", style=style)
            t.append(f"{fmt(v, '10.4g')}", style=(style + " bold yellow") if changed else style)
            t.append((f"{fmt(s0, '10.4g')}" if wide else "") + f"{steps[p.key]:9.3g}", style=style)
            t.append("\n")
        t.rstrip()
        self.set_text(t)

    def on_resize(self, event) -> None:
        app = self.app
        if hasattr(app, "_render_all"):
            app._render_all()


class LinksPanel(TextPanel):
    """Device links (rate, age, decode errors, stale/down) and the core's loop timing."""

    def show(self, tel: dict | None) -> None:
        t = Text()
        t.append(f"{'link':<10}{'Hz':>7}{'age s':>8}{'errors':>8}  state\n", style="bold underline")
        links = (tel or {}).get("links") or {}
        for name, h in links.items():
            bad = h.get("stale") or not h.get("connected", True)
            state = "DOWN" if not h.get("connected", True) else ("STALE" if h.get("stale") else "ok")
            t.append(f"{name:<10}{fmt(h.get('rate_hz'), '7.1f')}{fmt(h.get('age_s'), '8.2f')}"
                     f"{h.get('decode_errors', 0):8d}  ")
            t.append(state, style="bold red" if bad else "green")
            if h.get("detail") and bad:
                t.append(f" {h['detail']}"[:30], style="red")
            t.append("\n")
        lp = (tel or {}).get("loop") or {}
        sv = (tel or {}).get("server") or {}
        t.append("loop ", style="bold")
        t.append(f"{fmt(lp.get('rate_hz'), '.1f')} Hz  period mean {fmt(lp.get('period_ms_mean'), '.2f')}"
                 f" p99 {fmt(lp.get('period_ms_p99'), '.2f')} ms  compute p99 {fmt(lp.get('compute_ms_p99'), '.2f')} ms"
                 f"  overruns {lp.get('overruns', 0)}\n")
        t.append("wall ", style="bold")
        t.append(f"tick period mean {fmt(sv.get('wall_period_ms_mean'), '.2f')} p99 "
                 f"{fmt(sv.get('wall_period_ms_p99'), '.2f')} max {fmt(sv.get('wall_period_ms_max'), '.1f')} ms")
        self.set_text(t)
