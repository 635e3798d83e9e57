"""Scrolling error plots: e_x, e_psi, e_z and e_ydot against core time, braille-drawn.

Each trace is a band of rows; each cell holds a 2 x 4 braille dot matrix, so a band of h rows
and w columns draws 2w x 4h dots. Setpoint and gain changes are marked with a vertical line
across every band and labelled in the first. The paper's bound of each error (telemetry
``tuning.bounds``, core.tuning) is shaded behind its trace; the scale (:data:`SCALES`) is the
window's largest error ("auto"), 1.5 times the bound ("bounds"), or the largest error since
the last segment settled ("segment": its first ``settle_s``, 5 s, left out as the segment's
statistics leave it out, so centimetre errors are visible soon after a large transient).
Drawn with Textual's line API (``render_line``
returns Strips): a plot is a dot image, not text to lay out.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np
from rich.segment import Segment
from rich.style import Style
from textual.geometry import Region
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
DIM = Style(color="rgb(150,150,150)")
LABEL_W = 22
BAND_BG = "rgb(28,44,28)"
#: the bound of each trace, by its key in telemetry ``tuning.bounds``
BOUND_AXIS = {"e_x": "x", "e_psi_deg": "psi", "e_z": "z", "e_ydot": "ydot"}
#: the plots' scales, in the order the scale key cycles them
SCALES = ("auto", "bounds", "segment")
BOUNDS_SCALE = 1.5  # "bounds": the half-scale is this times the bound


class ErrorPlots(Widget):
    """Errors against time in a window of ``window_s`` seconds of core time.

    :meth:`add` takes the telemetry ``t`` and ``errors`` dict; :meth:`mark` a change label.
    """

    DEFAULT_CSS = "ErrorPlots { height: 1fr; }"
    #: redraw at most once per this much core time (5 Hz at speed 1); a sample that arrives
    #: sooner is drawn with the next one, or after :attr:`FLUSH_S` of wall time at the latest
    REDRAW_S = 0.2
    FLUSH_S = 0.25

    def __init__(self, window_s: float = 60.0, **kw):
        super().__init__(**kw)
        self.window_s = window_s
        self._drawn_t = -math.inf  # core time of the last redraw
        self._flush_timer = None
        self._built_size = None
        self.t: deque[float] = deque(maxlen=4000)
        self.v = [deque(maxlen=4000) for _ in TRACES]
        self.marks: deque[tuple[float, str]] = deque(maxlen=50)
        self._strips: list[Strip] = []
        self._dirty = True
        #: the bound of each axis (x, psi, z, ydot), shaded; None: no band
        self.bounds: dict | None = None
        #: one of SCALES
        self.scale = "auto"
        #: core time the last segment settled ("segment" scale: its start + settle_s)
        self.segment_t: float | None = None

    def set_view(self, bounds: dict | None = None, scale: str | None = None,
                 segment_t: float | None = None) -> None:
        """Change the band, the scale or the last segment's start; redrawn if one changed."""
        new = (bounds if bounds is not None else self.bounds, scale or self.scale,
               segment_t if segment_t is not None else self.segment_t)
        if new != (self.bounds, self.scale, self.segment_t):
            self.bounds, self.scale, self.segment_t = new
            self._dirty = True
            self._drawn_t = -math.inf
            if self._built_size is not None:
                self._redraw()

    def add(self, t: float, errors: dict) -> None:
        if self.t and t < self.t[-1]:  # core restarted: time went back, start afresh
            self.clear()
        self.t.append(float(t))
        for dq, (key, *_rest) in zip(self.v, TRACES):
            val = errors.get(key) if errors else None
            dq.append(math.nan if val is None else float(val))
        self._dirty = True
        if t - self._drawn_t >= self.REDRAW_S - 1e-6 or t < self._drawn_t:
            self._redraw()
        elif self._flush_timer is None and self.is_mounted:  # if no sample follows soon
            self._flush_timer = self.set_timer(self.FLUSH_S, self._flush)

    def _flush(self) -> None:
        self._flush_timer = None
        if self._dirty:
            self._redraw()

    def _redraw(self) -> None:
        """Rebuild now and repaint only the rows whose Strips changed."""
        if self._flush_timer is not None:
            self._flush_timer.stop()
            self._flush_timer = None
        self._drawn_t = self.t[-1] if self.t else -math.inf
        if self._built_size != self.size or not self._strips:
            self._built_size = None
            self.refresh()  # built lazily in render_line, every row
            return
        old = self._strips
        self._rebuild()
        w = self.size.width
        rows = [y for y in range(max(len(old), len(self._strips)))
                if y >= len(old) or y >= len(self._strips) or old[y] != self._strips[y]]
        if rows:
            self.refresh(*(Region(0, y, w, 1) for y in rows))

    def mark(self, t: float, label: str) -> None:
        self.marks.append((float(t), label))
        self._dirty = True
        self._drawn_t = -math.inf  # the next sample redraws, whatever its time

    def clear(self) -> None:
        self.t.clear()
        for dq in self.v:
            dq.clear()
        self.marks.clear()
        self._built_size = None  # rebuilt at the next paint
        self._drawn_t = -math.inf
        self.refresh()

    def on_resize(self, event) -> None:
        self._built_size = None
        self.refresh()

    def _rebuild(self) -> None:
        self._dirty = False
        self._built_size = self.size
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
        mark_mask = np.zeros(pw, dtype=bool)
        for c in mark_cols:
            if 0 <= c < pw:
                mark_mask[c] = True
        R = band * 4
        bits = np.array(_DOT, dtype=np.int32)  # (4, 2)
        for k, (key, label, unit, min_half) in enumerate(TRACES):
            vals = np.asarray(self.v[k])[sel]
            fin = np.isfinite(vals)
            bound = (self.bounds or {}).get(BOUND_AXIS[key])
            half = max(min_half, float(np.abs(vals[fin]).max()) * 1.1) if fin.any() else min_half
            if self.scale == "bounds" and bound:
                half = BOUNDS_SCALE * bound
            elif self.scale == "segment" and self.segment_t is not None:
                since = fin & (t[sel] >= self.segment_t)
                floor = 0.25 * bound if bound else 0.1 * min_half
                half = max(floor, float(np.abs(vals[since]).max()) * 1.1) if since.any() else half
            dots = np.zeros((R, 2 * pw), dtype=bool)
            if fin.any():
                ys = np.full(len(vals), -1)
                ys[fin] = np.clip(np.rint((half - vals[fin]) / (2 * half) * (R - 1)), 0, R - 1).astype(int)
                # join each sample to the previous finite one: a vertical span in its column
                prev = np.concatenate(([-1], ys[:-1]))
                lo = np.where(prev >= 0, np.minimum(prev, ys), ys)[fin]
                hi = np.where(prev >= 0, np.maximum(prev, ys), ys)[fin]
                col_lo = np.full(2 * pw, R)
                col_hi = np.full(2 * pw, -1)
                np.minimum.at(col_lo, xs[fin], lo)
                np.maximum.at(col_hi, xs[fin], hi)
                rows = np.arange(R)[:, None]
                dots = (rows >= col_lo[None, :]) & (rows <= col_hi[None, :])
            code = (dots.reshape(band, 4, pw, 2) * bits[None, :, None, :]).sum(axis=(1, 3))
            zero_cell = ((R - 1) // 2) // 4
            cur = float(vals[fin][-1]) if fin.any() else None
            for row in range(band):
                if row == 0:
                    txt = f"{label:<6} {'--' if cur is None else f'{cur:+.3f}'} {unit}"
                    segs = [Segment(txt[:LABEL_W].ljust(LABEL_W), TRACE_STYLES[k])]
                elif row == 1:
                    segs = [Segment(f"\u00b1{half:.3g} {unit}".rjust(LABEL_W - 1)[:LABEL_W - 1] + " ", DIM)]
                else:
                    segs = [Segment(" " * LABEL_W)]
                c = code[row]
                chars = np.where(c > 0, 0x2800 + c, 0x20)
                if row == zero_cell:
                    chars = np.where((c == 0) & (np.arange(pw) % 2 == 0), 0xB7, chars)
                chars = np.where(mark_mask & (c == 0), 0x2502, chars)
                cls = np.where(mark_mask, 2, np.where(c > 0, 1, 0))
                line = "".join(map(chr, chars.tolist()))
                cut = np.flatnonzero(np.diff(cls)) + 1
                starts = [0, *cut.tolist()]
                ends = [*cut.tolist(), pw]
                styles = (AXIS_STYLE, TRACE_STYLES[k], MARK_STYLE)
                centre = half - (4 * row + 1.5) / max(R - 1, 1) * 2 * half  # value mid-cell
                if bound and abs(centre) <= bound:  # inside the paper's bound: shaded
                    styles = tuple(st + Style(bgcolor=BAND_BG) for st in styles)
                for s0, e0 in zip(starts, ends):
                    segs.append(Segment(line[s0:e0], styles[int(cls[s0])]))
                strips.append(Strip(segs, W))
        # the last line: change labels, each starting at its mark (one too close to the right
        # edge, a change just made, ends there); a label that would run into the next one is
        # cut short with an ellipsis a space before it, or left out if no two cells are free
        line = [" "] * pw
        labels = sorted(mark_cols.items())
        starts = [max(0, min(c, pw - len(lab[:pw]))) for c, lab in labels]
        for i, (c, lab) in enumerate(labels):
            lab = lab[:pw]
            room = starts[i + 1] - 1 - starts[i] if i + 1 < len(labels) else pw - starts[i]
            if room < len(lab):
                lab = lab[:room - 1] + "\u2026" if room >= 2 else ""
            for j, ch in enumerate(lab):
                line[starts[i] + j] = ch
        strips.append(Strip([Segment("changes".ljust(LABEL_W), DIM), Segment("".join(line), MARK_STYLE)], W))
        self._strips = strips

    def render_line(self, y: int) -> Strip:
        if self._built_size != self.size:  # first draw or new size (both repaint every row)
            self._rebuild()
        if 0 <= y < len(self._strips):
            return self._strips[y]
        return Strip.blank(self.size.width)
