"""The tuning panel: the session's segments side by side, and the step test under way.

The core keeps the journal (:mod:`core.tuning`, telemetry ``tuning``); this panel lays its
rows out as columns, newest on the right, as many as the width holds (12 columns each after
a 15-column label): what started each segment, the setpoints and gains that differ from the
first segment (one row per key), its duration, per axis RMS / max error after the settle
time, settling time, the step's overshoot and rise, effort, saturation and fixes rejected.
The last line is the step test: under way, or its result.
"""
from __future__ import annotations

from rich.cells import cell_len
from rich.text import Text

from console.widgets.panels import TelemetryPanel, fmt

LABEL_W = 15
COL_W = 12
#: (axis, label, display scale, unit) of the error rows
AXIS_ROWS = (("x", "e_x", 100.0, "cm"), ("psi", "e_psi", 1.0, "\u00b0"), ("z", "e_z", 100.0, "cm"),
             ("ydot", "e_ydot", 1000.0, "mm/s"))
STEP_UNITS = {"x_d": "m", "psi_d_deg": "\u00b0", "z_d": "m", "ydot_d": "m/s"}


def _cut(s: str, w: int) -> str:
    return s if cell_len(s) <= w else s[:max(w - 1, 0)] + "\u2026"


def step_line(step: dict | None) -> str:
    """One line on the step test: none yet, under way, or its result."""
    s = step or {}
    state = s.get("state", "idle")
    if state == "idle":
        return "no step test yet: t / T steps the setpoint"
    what = f"step {s.get('key')} {s.get('size', 0):+g} {STEP_UNITS.get(s.get('key'), '')}"
    if state in ("applied", "holding"):
        return f"{what}: holding {fmt(s.get('elapsed_s'), '.1f')} / {fmt(s.get('hold_s'), 'g')} s"
    r = s.get("result") or {}
    head = f"{what}: " + ("ABORTED " + str(s.get("reason", "")) + "; " if state == "aborted" else "")
    return (f"{head}rise {fmt(r.get('rise_s'), '.2f')} s  overshoot {fmt(r.get('overshoot_pct'), '.1f')} %"
            f"  settled {fmt(r.get('settling_s'), '.2f')} s")


class SegmentsPanel(TelemetryPanel):
    """Segments as columns (module docstring); from telemetry ``tuning``."""


    def make_text(self) -> Text:
        tun = (self.telemetry or {}).get("tuning") or {}
        rows = tun.get("segments") or []
        w = self.size.width or 86
        t = Text()
        if not rows:
            t.append("no segments yet", style="dim")
            return t
        ncol = max(1, (w - LABEL_W) // COL_W)
        shown = rows[-ncol:]

        def line(label: str, cells: list[str], style: str = "") -> None:
            t.append(f"{label:<{LABEL_W}}"[:LABEL_W], style="grey70")
            t.append("".join(_cut(c, COL_W - 1).rjust(COL_W - 1) + " " for c in cells).rstrip(), style=style)
            t.append("\n")

        line("segment", [f"#{r['n']}" + ("*" if r.get("open") else "") for r in shown], "bold")
        line("cause", [r.get("cause", "") for r in shown])
        keys = sorted({k for r in shown for k in (r.get("changes") or {})})
        for k in keys:
            line(f" {k}", [fmt((r.get("changes") or {}).get(k), ".4g", "-") for r in shown], "bold yellow")
        line("duration s", [fmt(r.get("duration_s"), ".1f") for r in shown])
        settle = shown[-1].get("settle_s", 0)
        for axis, label, scale, unit in AXIS_ROWS:
            def rm(r, axis=axis, scale=scale):
                a = (r.get("axes") or {}).get(axis) or {}
                if a.get("rms") is None:
                    return "--"
                return f"{a['rms'] * scale:.2g}/{a['max'] * scale:.2g}"
            line(f"{label} {unit}", [rm(r) for r in shown])
        line("settled s", [self._settled(r) for r in shown])
        line("overshoot %", [self._stepped(r, "overshoot_pct", ".1f") for r in shown])
        line("rise 10-90 s", [self._stepped(r, "rise_s", ".2f") for r in shown])
        line("effort %", [fmt(r.get("effort_pct"), ".1f") for r in shown])
        line("saturated %", [fmt(100.0 * r.get("saturation", 0.0), ".1f") for r in shown])
        line("fixes rejected", [str(r.get("fixes_rejected", 0)) for r in shown])
        t.append(_cut(f"rms/max from {settle:g} s in; * open; g: fan", w) + "\n", style="grey50")
        t.append(_cut(step_line(tun.get("step")), w), style="bold cyan")
        return t

    @staticmethod
    def _stepped(r: dict, key: str, spec: str) -> str:
        """The figure of the axis whose setpoint stepped at the segment's start, else -."""
        for axis, a in (r.get("axes") or {}).items():
            if a.get("delta") is not None:
                return f"{axis} {fmt(a.get(key), spec)}"
        return "-"

    @staticmethod
    def _settled(r: dict) -> str:
        """The stepped axis' settling time; else the slowest axis' ('--' while one is out)."""
        axes = r.get("axes") or {}
        for axis, a in axes.items():
            if a.get("delta") is not None:
                return f"{axis} {fmt(a.get('settling_s'), '.1f')}"
        vals = [a.get("settling_s") for a in axes.values()]
        return "--" if not vals or None in vals else f"{max(vals):.1f}"
