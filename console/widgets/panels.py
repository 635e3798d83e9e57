"""Text panels: mode bar, estimate, tuning table, link health and loop timing, alerts.

A :class:`TextPanel` re-renders only when its text changed, and never asks for a new layout,
so 10 Hz telemetry costs one small repaint per panel that changed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from rich.text import Text
from textual.widget import Widget


def fmt(v, spec: str = "+.3f", none: str = "--") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return none
    return format(v, spec)


class TextPanel(Widget):
    """A widget showing one Rich Text, repainted only on change."""

    DEFAULT_CSS = "TextPanel { height: auto; }"

    def __init__(self, **kw):
        super().__init__(**kw)
        self.text = Text()

    def set_text(self, text: Text) -> None:
        if text.plain != self.text.plain or text.spans != self.text.spans:
            relayout = text.plain.count("\n") != self.text.plain.count("\n")
            self.text = text
            self.refresh(layout=relayout)

    def render(self) -> Text:
        return self.text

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
