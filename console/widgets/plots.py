"""Scrolling error plots: e_x, e_psi, e_z and e_ydot against core time, braille-drawn.

Each trace is a band of rows; each cell holds a 2 x 4 braille dot matrix, so a band of h rows
and w columns draws 2w x 4h dots. Setpoint and gain changes are marked with a vertical line
across every band and labelled in the first.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
from rich.segment import Segment
from rich.style import Style
from textual.strip import Strip
from textual.widget import Widget

#: (telemetry key in "errors", label, unit, minimum half-scale)
TRACES = (("e_x", "e_x", "m", 0.05), ("e_psi_deg", "e_psi", "\u00b0", 2.0),
          ("e_z", "e_z", "m", 0.05), ("e_ydot", "e_ydot", "m/s", 0.01))
_DOT = ((0x01, 0x08), (0x02, 0x10), (0x04, 0x20), (0x40, 0x80))  # [row][col] braille bits
TRACE_STYLES = (Style(color="rgb(255,200,0)"), Style(color="rgb(0,220,255)"),
                Style(color="rgb(120,255,120)"), Style(color="rgb(255,120,255)"))
AXIS_STYLE = Style(color="rgb(70,70,70)")
MARK_STYLE = Style(color="rgb(255,60,60)")
LABEL_STYLE = Style(color="white", bold=True)
DIM = Style(color="rgb(150,150,150)")
LABEL_W = 22


class ErrorPlots(Widget):
    """Errors against time in a window of ``window_s`` seconds of core time.

    :meth:`add` takes the telemetry ``t`` and ``errors`` dict; :meth:`mark` a change label.
    """

    DEFAULT_CSS = "ErrorPlots { height: 1fr; }"

    def __init__(self, window_s: float = 60.0, **kw):
        super().__init__(**kw)
        self.window_s = window_s
        self.t: deque[float] = deque(maxlen=4000)
        self.v = [deque(maxlen=4000) for _ in TRACES]
        self.marks: deque[tuple[float, str]] = deque(maxlen=50)
        self._strips: list[Strip] = []
        self._dirty = True

    def add(self, t: float, errors: dict) -> None:
        if self.t and t < self.t[-1]:  # core restarted: time went back, start afresh
            self.clear()
        self.t.append(float(t))
        for dq, (key, *_rest) in zip(self.v, TRACES):
            val = errors.get(key) if errors else None
            dq.append(math.nan if val is None else float(val))
        self._dirty = True
        self.refresh()

    def mark(self, t: float, label: str) -> None:
        self.marks.append((float(t), label))
        self._dirty = True

    def clear(self) -> None:
        self.t.clear()
        for dq in self.v:
            dq.clear()
        self.marks.clear()
        self._dirty = True

    def on_resize(self, event) -> None:
        self._dirty = True

    def _rebuild(self) -> None:
        self._dirty = False
        W, H = self.size.width, self.size.height
        pw = W - LABEL_W
        if pw < 4 or H < len(TRACES) + 1:
            self._strips = []
            return
        band = (H - 1) // len(TRACES)  # one line kept for the change labels
        t = np.asarray(self.t)
        t1 = t[-1] if len(t) else 0.0
        t0 = t1 - self.window_s
        sel = t >= t0
        xs = np.clip(((t[sel] - t0) / self.window_s * (2 * pw - 1)).astype(int), 0, 2 * pw - 1)
        mark_cols = {}
        for tm, lab in self.marks:
            if tm >= t0:
                mark_cols[int((tm - t0) / self.window_s * (pw - 1))] = lab
        strips: list[Strip] = []
        for k, (key, label, unit, min_half) in enumerate(TRACES):
            vals = np.asarray(self.v[k])[sel]
            fin = np.isfinite(vals)
            half = max(min_half, float(np.nanmax(np.abs(vals[fin]))) * 1.1 if fin.any() else min_half)
            dots = np.zeros((band * 4, 2 * pw), dtype=bool)
            if fin.any():
                ys = np.clip(((half - vals) / (2 * half) * (band * 4 - 1)).round().astype(int), 0, band * 4 - 1)
                prev = None
                for x, y, ok in zip(xs.tolist(), ys.tolist(), fin.tolist()):
                    if not ok:
                        prev = None
                        continue
                    if prev is not None and prev[0] <= x:
                        lo, hi = sorted((prev[1], y))
                        dots[lo:hi + 1, x] = True
                    dots[y, x] = True
                    prev = (x, y)
            zero_row = (band * 4 - 1) // 2
            cur = vals[fin][-1] if fin.any() else None
            for row in range(band):
                segs: list[Segment] = []
                if row == 0:
                    txt = f"{label:<6} {'--' if cur is None else f'{cur:+.3f}'} {unit}"
                    segs.append(Segment(txt[:LABEL_W].ljust(LABEL_W), TRACE_STYLES[k]))
                elif row == band - 1 or row == 1:
                    s = f"\u00b1{half:.3g} {unit}" if row == 1 else ""
                    segs.append(Segment(s.rjust(LABEL_W - 1)[:LABEL_W - 1] + " ", DIM))
                else:
                    segs.append(Segment(" " * LABEL_W))
                cells = dots[row * 4:(row + 1) * 4].reshape(4, pw, 2)
                code = np.zeros(pw, dtype=np.int32)
                for dr in range(4):
                    for dc in range(2):
                        code |= cells[dr, :, dc] * _DOT[dr][dc]
                zrow = zero_row // 4 == row
                for c in range(pw):
                    if c in mark_cols:
                        segs.append(Segment("\u2502" if not code[c] else chr(0x2800 + int(code[c])),
                                            MARK_STYLE))
                    elif code[c]:
                        segs.append(Segment(chr(0x2800 + int(code[c])), TRACE_STYLES[k]))
                    else:
                        segs.append(Segment("\u00b7" if zrow and c % 2 == 0 else " ", AXIS_STYLE))
                strips.append(Strip(Segment.simplify(segs), W))
        # the last line: change labels, each starting at its mark
        line = [" "] * pw
        for c, lab in sorted(mark_cols.items()):
            for i, ch in enumerate(lab):
                if c + i < pw:
                    line[c + i] = ch
        strips.append(Strip([Segment("changes".ljust(LABEL_W), DIM), Segment("".join(line), MARK_STYLE)], W))
        self._strips = strips

    def render_line(self, y: int) -> Strip:
        if self._dirty:
            self._rebuild()
        if 0 <= y < len(self._strips):
            return self._strips[y]
        return Strip.blank(self.size.width)
