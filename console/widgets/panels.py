"""Text panels: mode bar, estimate, tuning table, link health and loop timing, alerts.

A :class:`TextPanel` re-renders only when its text changed, repaints only the rows that
changed, and asks for a new layout only when its number of rows changes (a line added or
removed, or one that starts or stops wrapping: a wrapped line never hides the next one).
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
    unless the number of rows changed. The height is every row the Text takes, a wrapping
    line's rows included, so a line that wraps never pushes the next one out of the panel
    (the panels format their lines to fit, so none wraps at the sizes the console is laid
    out for). At 10 Hz telemetry most rows of a panel stay as they
    are (headers, tables whose values did not move) and are not repainted.
    """

    DEFAULT_CSS = "TextPanel { height: auto; }"

    #: re-render the app's panels when this one is resized (its show() reads its width)
    WIDTH_AWARE = False

    def __init__(self, **kw):
        super().__init__(**kw)
        self.text = Text()
        self._rows: list[Strip] = []
        self._n_rows = 0  # rows the Text takes at the current width, wrapped lines included
        self._laid_rows = 0  # the row count the layout was last given (or asked for)
        self._render_key: tuple | None = None  # (width, height, visual style) of _rows

    @staticmethod
    def _same(a: Text, b: Text) -> bool:
        return a.plain == b.plain and a.spans == b.spans and a.style == b.style

    def set_text(self, text: Text) -> None:
        if self._same(text, self.text):
            return
        self.text = text
        size = self.size  # (a property computed from the region: read once)
        if not self.is_mounted or not size.width:
            self._render_key = None
            self.refresh(layout=True)
            return
        fresh = self._render_key == (size.width, size.height, self.visual_style)
        old = self._rows
        self._build(size)
        if self._n_rows != self._laid_rows:  # a line more or less, or one (un)wrapping
            self._laid_rows = self._n_rows
            self.refresh(layout=True)
            self.call_after_refresh(self._check_height)
            return
        if not fresh:
            self.refresh()
            return
        w = size.width
        rows = self._rows
        changed = [y for y in range(max(len(rows), len(old)))
                   if y >= len(rows) or y >= len(old) or rows[y] != old[y]]
        if changed:
            self.refresh(*(Region(0, y, w, 1) for y in changed))

    def _check_height(self) -> None:
        """Ask for the layout again if it kept the old height: a layout asked for while one
        is pending is folded into it, and Textual may then keep the widget's cached box
        model (seen when a resize re-renders a panel). Only after a change of row count."""
        h = self.styles.height
        if (h is None or h.is_auto) and self.size.width and self.size.height != max(1, self._n_rows):
            self.refresh(layout=True)

    def _build(self, size=None) -> None:
        """Render the Text to rows, exactly as Textual's Content rendering would.

        Lines that fit the width (nearly all) take a fast path that builds the Segments
        directly, with the combined styles cached per span combination and the per-cell
        selection offsets cached per position; an overflowing (wrapping) line, and the whole
        Text while a selection is active, go through :meth:`Content.render_strips`.
        """
        width, height = size or self.size
        vstyle = self.visual_style
        if self._render_key is None or self._render_key[2] != vstyle:
            self._style_cache: dict = {}
            self._wrapped: dict[int, tuple] = {}  # y -> (line key, its rows)
        self._render_key = (width, height, vstyle)
        if not width:
            self._rows, self._n_rows = [], 0
            return
        selection = self.text_selection
        if selection is not None or self.text.style:
            rows = self._content_rows(self.text, width, None, selection)
            self._rows, self._n_rows = rows[:height], len(rows)
            return
        rows: list[Strip] = []
        for y, line in enumerate(self.text.split("\n", allow_blank=True)):
            if cell_len(line.plain) <= width:
                rows.append(self._fast_line(line, y, vstyle))
            else:  # wraps: Content's own wrapping, with this line's y in the offsets
                key = (line.plain, tuple(line.spans), y, width)
                got = self._wrapped.get(y)
                if got is None or got[0] != key:
                    got = self._wrapped[y] = (key, self._content_rows(Text("\n" * y) + line, width, None, None)[y:])
                rows.extend(got[1])
        self._rows, self._n_rows = rows[:height], len(rows)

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
        size = self.size
        if self._render_key != (size.width, size.height, self.visual_style):
            self._build(size)
        if 0 <= y < len(self._rows):
            return self._rows[y]
        return Strip.blank(size.width, self.visual_style.rich_style)

    def notify_style_update(self) -> None:
        super().notify_style_update()
        self._render_key = None

    def selection_updated(self, selection) -> None:
        self._render_key = None
        self.refresh()

    def get_content_height(self, container, viewport, width: int) -> int:
        """Every row the Text takes at ``width``: a line that wraps never pushes the next
        one out of the panel (layout only: not called per update)."""
        n = 0
        for line in self.text.split("\n", allow_blank=True):
            if width <= 0 or cell_len(line.plain) <= width:
                n += 1
            else:
                n += len(self._content_rows(line, width, None, None))
        self._laid_rows = n
        return max(1, n)

    def on_resize(self, event) -> None:
        if self.WIDTH_AWARE and hasattr(self.app, "_render_all"):
            self.app._render_all()


MODE_STYLES = {"DISARMED": "black on grey70", "SEARCHING": "black on yellow",
               "SERVOING": "black on green", "LOST WALL": "black on dark_orange",
               "FAILSAFE": "white on red", "CORE LOST": "bold white on red"}


class ModeBar(TextPanel):
    """Top line: mode and reason, armed state, core time, fix age and counts, core link.

    It is one row: on a narrow screen the core address goes first, then the fix counts
    shorten ("fixes 50 ok/0 rej"), then go (for a long reason: the reason matters more), and a
    reason that still does not fit is cut with an ellipsis.
    """

    WIDTH_AWARE = True

    def show(self, tel: dict | None, core_state: str, address: str) -> None:
        width = self.size.width or 160
        if core_state == "lost":
            t = Text()
            t.append(" CORE LOST ", style=MODE_STYLES["CORE LOST"])
            last = f" last mode {tel.get('mode')}" if tel else ""
            t.append(f" no telemetry from {address}; reconnecting...{last} ", style="bold red")
        elif tel is None:
            t = Text()
            t.append(" CONNECTING ", style="black on grey70")
            t.append(f" waiting for the core at {address} ")
        else:
            t = self._status(tel, address, width)
        if t.cell_len > width:
            t.truncate(width, overflow="ellipsis")
        self.set_text(t)

    @staticmethod
    def _status(tel: dict, address: str, width: int) -> Text:
        mode = tel.get("mode", "?")
        est = tel.get("estimate") or {}
        ok, rej = tel.get("fixes_accepted", 0), tel.get("fixes_rejected", 0)
        times = f" \u2502 t {fmt(tel.get('t'), '.1f')} s \u2502 fix age {fmt(est.get('fix_age_s'), '.2f')} s"
        armed = "ARMED" if tel.get("armed") else "disarmed"
        head = cell_len(f" {mode}   ") + cell_len(f"\u2502 {armed}") + cell_len(times)
        reason = str(tel.get("mode_reason", ""))
        long_fixes, short_fixes = f" \u2502 fixes {ok} ok / {rej} rejected", f" \u2502 fixes {ok} ok/{rej} rej"
        for core, fixes in ((f" \u2502 core {address}", long_fixes), ("", long_fixes), ("", short_fixes),
                            ("", "")):
            if head + cell_len(reason) + cell_len(fixes) + cell_len(core) <= width:
                break
        room = width - head - cell_len(fixes) - cell_len(core)
        if cell_len(reason) > room:  # the reason shortens last, and keeps its start
            reason = reason[:max(room - 1, 0)] + "\u2026" if room > 1 else ""
        t = Text()
        t.append(f" {mode} ", style=MODE_STYLES.get(mode, "reverse"))
        t.append(f" {reason} ", style="bold")
        t.append("\u2502 ")
        t.append(armed, style="bold green" if tel.get("armed") else "grey70")
        t.append(times)
        t.append(fixes)
        if core:
            t.append(core, style="grey70")
        return t


class EstimatePanel(TextPanel):
    """The fused estimate (x, psi, z, ydot, u, v, w, r, phi, theta) against setpoint and truth.

    Six lines: the attitude shares the header line (NOT VALID takes its place when the
    estimate is not), the rates and the fix age the last; on a narrow screen (under 48
    columns) the rates, attitude and fix age take three shorter lines, so that no line wraps.
    """

    WIDTH_AWARE = True

    def show(self, tel: dict | None) -> None:
        t = Text()
        if not tel or not tel.get("estimate"):
            t.append("no estimate yet", style="dim")
            self.set_text(t)
            return
        w = self.size.width
        wide = w >= 48 or w == 0
        e, sp, tr = tel["estimate"], tel.get("setpoint") or {}, tel.get("truth") or {}
        deg = lambda v: None if v is None else math.degrees(v)  # noqa: E731
        invalid = not e.get("valid")
        t.append(f"{'':11}{'est':>9}{'set':>9}{'true':>9}", style="grey70")
        att = f"phi {fmt(deg(e.get('phi')), '+.1f')}\u00b0  theta {fmt(deg(e.get('theta')), '+.1f')}\u00b0"
        if wide:  # the attitude shares the header line (saves a row at 160x50), or NOT VALID
            t.append("  NOT VALID" if invalid else f"   {att}", style="bold red" if invalid else "")
        t.append("\n")
        rows = (("x", "m", e.get("x"), sp.get("x_d"), tr.get("x")),
                ("psi", "\u00b0", deg(e.get("psi")), sp.get("psi_d_deg"), tr.get("psi_deg")),
                ("z", "m", e.get("z"), sp.get("z_d"), tr.get("z")),
                ("ydot", "m/s", e.get("ydot"), sp.get("ydot_d"), tr.get("ydot")))
        for name, unit, v, s, tv in rows:
            t.append(f"  {name:<5}{unit:<4}{fmt(v, '9.3f')}{fmt(s, '9.3f')}{fmt(tv, '9.3f')}\n")
        uvw = f"  u {fmt(e.get('u'), '+.3f')}  v {fmt(e.get('v'), '+.3f')}  w {fmt(e.get('w'), '+.3f')} m/s"
        r = f"r {fmt(deg(e.get('r')), '+.1f')} \u00b0/s"
        age = f"fix age {fmt(e.get('fix_age_s'), '.2f')} s"
        if wide:
            t.append(f"{uvw}  {r}  {age}")
        else:
            t.append(f"{uvw}\n  {r}  {att}\n  {age}")
            t.append("  NOT VALID" if invalid else "", style="bold red")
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
          Param("kr", "gains", "N m s/rad", 0.1), Param("ki_x", "gains", "N/(m s)", 0.1),
          Param("ki_y", "gains", "N/m", 0.1), Param("ki_z", "gains", "N/(m s)", 0.1))


class TuningTable(TextPanel):
    """Setpoints and gains as the core applies them (from telemetry), the selection and steps.

    One row per setpoint and gain, except the three integral gains (``ki_x ki_y ki_z``), which
    share the last row ("ki x y z", three values; the selected one reversed, its unit and step
    shown): that keeps the right column within 160x50. Narrow (under 48 columns): no 'start'
    column; the units stay whole.
    """

    WIDTH_AWARE = True
    #: parameters that share the last row
    SHARED = ("ki_x", "ki_y", "ki_z")

    @classmethod
    def row_of(cls, index: int) -> int:
        """Display row (0 = the header) of ``PARAMS[index]``."""
        first_shared = len(PARAMS) - len(cls.SHARED)
        return 1 + min(index, first_shared)

    def show(self, tel: dict | None, selected: int, steps: dict[str, float], start: dict) -> None:
        w = self.size.width
        wide = w >= 48 or w == 0  # narrow: no 'start' column
        t = Text()
        head = f"{'setpoint / gain':<21}{'core':>10}" + (f"{'start':>10}" if wide else "") + f"{'step':>9}"
        t.append(head + "\n", style="bold underline")

        def value(p):
            v = ((tel or {}).get(p.table) or {}).get(p.key)
            s0 = start.get(p.key)
            return v, s0, v is not None and s0 is not None and abs(v - s0) > 1e-12

        shared = [i for i, p in enumerate(PARAMS) if p.key in self.SHARED]
        for i, p in enumerate(PARAMS):
            if i in shared:
                continue
            v, s0, changed = value(p)
            mark = "\u25b6 " if i == selected else "  "
            style = "reverse" if i == selected else ""
            t.append(f"{mark}{p.key:<10}{p.unit:>9}", style=style)
            t.append(f"{fmt(v, '10.4g')}", style=(style + " bold yellow") if changed else style)
            t.append((f"{fmt(s0, '10.4g')}" if wide else "") + f"{steps[p.key]:9.3g}", style=style)
            t.append("\n")
        if shared:
            on = selected in shared
            cur = PARAMS[selected] if on else PARAMS[shared[0]]
            # wide: unit, then the three values in the core and start columns; narrow: the
            # values where the unit and core columns are
            t.append(f"{chr(0x25b6) + ' ' if on else '  '}{'ki x y z':<10}"
                     + (f"{cur.unit:>9}  " if wide else " "), style="bold" if on else "")
            for i in shared:
                v, _, changed = value(PARAMS[i])
                style = ("reverse" if i == selected else "") + (" bold yellow" if changed else "")
                t.append(" ")
                t.append(f"{fmt(v, '5.3g')}", style=style.strip())
            t.append(f"{steps[cur.key]:9.3g}", style="bold" if on else "")
        t.rstrip()
        self.set_text(t)


class LinksPanel(TextPanel):
    """Device links (rate, age, decode errors, stale/down) and the core's loop timing.

    Below the link table, three timing lines with the same columns (mean, p99, max in ms):
    the engine's loop period (link time) with its rate, its compute time with the overrun
    count, and the core's wall-clock tick period. A down or stale link's detail is cut to
    the panel's width, so no line wraps (64 columns suffice).
    """

    WIDTH_AWARE = True

    def show(self, tel: dict | None) -> None:
        width = self.size.width or 68
        t = Text()
        t.append(f"{'link':<10}{'Hz':>7}{'age s':>8}{'errors':>8}  state\n", style="bold underline")
        links = (tel or {}).get("links") or {}
        for name, h in links.items():
            bad = h.get("stale") or not h.get("connected", True)
            state = "DOWN" if not h.get("connected", True) else ("STALE" if h.get("stale") else "ok")
            row = (f"{name:<10}{fmt(h.get('rate_hz'), '7.1f')}{fmt(h.get('age_s'), '8.2f')}"
                   f"{h.get('decode_errors', 0):8d}  ")
            t.append(row)
            t.append(state, style="bold red" if bad else "green")
            room = width - cell_len(row) - len(state) - 1
            if h.get("detail") and bad and room > 3:
                detail = str(h["detail"])
                if cell_len(detail) > room:
                    detail = detail[:room - 1] + "\u2026"
                t.append(f" {detail}", style="red")
            t.append("\n")
        lp = (tel or {}).get("loop") or {}
        sv = (tel or {}).get("server") or {}

        def stats(d: dict, key: str) -> str:
            return (f"mean {fmt(d.get(key + '_mean'), '5.2f')}  p99 {fmt(d.get(key + '_p99'), '5.2f')}"
                    f"  max {fmt(d.get(key + '_max'), '5.2f')} ms")

        t.append(f"{'loop period':<14}", style="bold")
        t.append(f"{stats(lp, 'period_ms')}   {fmt(lp.get('rate_hz'), '.1f')} Hz\n")
        t.append(f"{'loop compute':<14}", style="bold")
        t.append(f"{stats(lp, 'compute_ms')}   overruns {lp.get('overruns', 0)}\n")
        t.append(f"{'wall tick':<14}", style="bold")
        t.append(stats(sv, "wall_period_ms"))
        self.set_text(t)
