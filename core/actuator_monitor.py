"""Thrust-response monitor: does the vehicle's surge follow the surge thrust the engine sends?

Eqs. 7-8 can only back the vehicle off the wall through surge (X). A surge thruster that no
longer follows its command (stuck, or far weaker than the model) shows as a vehicle that keeps
closing on the wall while the controller commands full astern; no other rung of the mode
ladder notices it (the wall, the navigation and the links are all fine). This monitor compares
the command with what the DVL measures, through the surge row of the controller's own nominal
model (the M, C, D bars of eq. 8, Fossen's eq. 6.1 at CO):

    M_11 du/dt = X - (C(nu) nu)_1 - (D(nu) nu)_1 + f,

where ``f`` is the surge force the model does not explain (waves, current, model error and an
actuator fault). Over a sliding window of ``window_s`` the mean unexplained force is

    f_bar = M_11 (u(t) - u(t - W)) / W - mean over W of (X - (C nu)_1 - (D nu)_1),

(:func:`unexplained_surge_force`). Wave loads are zero-mean over whole periods and a 2 s window
spans most of one (periods 1.5-3 s): in paper-waves (seeds 1-3) ``f_bar`` stays within
-11..+15 N (99 % within 9 N), in paper-calm within 1 N; a surge thruster stuck at +10 N while
the controller commands -40 N shows as about +50 N (docs/SCENARIOS.md "Campaign").

**Surge not responding** (:attr:`SurgeResponseMonitor.faulty`): for ``detect_s`` without a
break, the window's mean command is astern (away from the wall) by at least ``cmd_min_N``, the
vehicle is pushed ahead at least ``residual_min_N`` harder than that command allows, and its
sonar point closes on the wall at ``closing_min_mps`` or more (:attr:`direction` +1: towards
the wall); or the mirror image, commanded ahead, pushed astern and opening (``direction`` -1:
the vehicle runs away from the wall). **Responding again**: for
``clear_s`` without a break the command is at least ``cmd_min_N`` either way and ``|f_bar|`` is
below half of ``residual_min_N`` (the thrust does what it is told, whatever the heading).

The monitor only watches; the engine decides what to do (core.engine, docs/ARCHITECTURE.md
"Modes").
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numba import njit

from core.blas import gemv
from core.fusion import distance_rate
from core.validate import bounded


@dataclass(frozen=True, slots=True)
class SurgeMonitorConfig:
    """Thresholds of the surge thrust-response monitor (SI).

    Attributes
    ----------
    window_s : float
        Sliding window of the force balance, s (2.0: about one wave period).
    detect_s : float
        The fault condition must hold this long without a break, s (1.0).
    clear_s : float
        The response must look healthy this long without a break to clear, s (1.0).
    cmd_min_N : float
        Mean surge command at least this far astern (and, to clear, this large either way), N
        (10 = a quarter of the reference 40 N limit).
    residual_min_N : float
        Mean unexplained force ahead at least this, N (20 = half the reference limit).
    closing_min_mps : float
        Mean closing speed of the sonar point on the wall at least this, m/s (0.05).
    """

    window_s: float = 2.0
    detect_s: float = 1.0
    clear_s: float = 1.0
    cmd_min_N: float = 10.0
    residual_min_N: float = 20.0
    closing_min_mps: float = 0.05

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "window_s", bounded("window_s", self.window_s, 0.1, 30.0, unit="s"))
        s(self, "detect_s", bounded("detect_s", self.detect_s, 0.0, 30.0, unit="s"))
        s(self, "clear_s", bounded("clear_s", self.clear_s, 0.0, 30.0, unit="s"))
        s(self, "cmd_min_N", bounded("cmd_min_N", self.cmd_min_N, 0.0, 1e4, unit="N"))
        s(self, "residual_min_N", bounded("residual_min_N", self.residual_min_N, 0.0, 1e4,
                                          lo_open=True, unit="N"))
        s(self, "closing_min_mps", bounded("closing_min_mps", self.closing_min_mps, 0.0, 10.0,
                                           unit="m/s"))


@njit(cache=True)
def surge_model_force(X: float, nu: np.ndarray, model: tuple) -> float:
    """The surge force the nominal model says accelerates the vehicle: ``X - (C(nu) nu)_1 -
    (D(nu) nu)_1`` (eq. 8's model, surge row), N. Compiled (numba).

    Parameters
    ----------
    X : float
        Surge thrust sent, N.
    nu : ndarray, shape (6,)
        Body velocity at CO [u, v, w, p, q, r], m/s and rad/s.
    model : tuple
        The nominal model's :attr:`core.control.NominalModel.terms` (M, Dl, Dq, ...).

    Notes
    -----
    Only the surge row is formed (the monitor runs every tick): with ``a = (M_s nu)[0:3]``
    (M symmetrised, as :func:`core.fossen.coriolis_matrix` takes it), ``(C(nu) nu)[0:3] =
    -S(a) nu2 = nu2 x a``, so ``(C nu)_1 = q a_3 - r a_2``; D is diagonal, ``(D nu)_1 =
    (X_u + X_|u|u |u|) u``. :func:`surge_model_force_reference` is the same with the whole
    matrices (tests/test_actuator_fault.py checks that they agree). The product ``M_s nu``
    is numpy's dgemv (:func:`core.blas.gemv`: its fused multiply-adds set the last bit),
    the rest plain floats.
    """
    M, Dl, Dq = model[0], model[1], model[2]
    Ms = 0.5 * (M + M.T)
    a = gemv(Ms[:3], nu)
    u, q, r = nu[0], nu[4], nu[5]
    c1 = q * a[2] - r * a[1]
    d1 = (Dl[0] + Dq[0] * abs(u)) * u
    return X - c1 - d1


def surge_model_force_reference(X: float, nu: np.ndarray, model) -> float:
    """:func:`surge_model_force` from the whole C(nu) and D(nu) (the readable reference)."""
    return float(X - (model.C(nu) @ nu)[0] - (model.D(nu) @ nu)[0])


@njit(cache=True)
def unexplained_surge_force(m11: float, u0: float, u1: float, window_s: float,
                            mean_model_force: float) -> float:
    """``f_bar = M_11 (u1 - u0) / W - mean(X - (C nu)_1 - (D nu)_1)``, N (module docstring):
    the mean surge force over the window that the command and the model do not explain.
    Compiled (numba; :func:`surge_window` calls it; plain floats, Python's bits)."""
    return m11 * (u1 - u0) / window_s - mean_model_force


#: the window's columns in :attr:`SurgeResponseMonitor._buf`: capture time, u, the model's
#: surge force, X, the closing speed
WINDOW_COLUMNS = ("t", "u", "f", "X", "c")
#: the window ring's rows to start with (2 s at 50 Hz is 101 entries; it doubles when full)
WINDOW_ROWS = 128


@njit(cache=True)
def surge_window(ring: np.ndarray, head: int, n: int, sum_f: float, sum_x: float, sum_c: float,
                 t: float, X: float, u: float, v: float, w: float, p: float, q: float, r: float,
                 c: float, M: np.ndarray, Dl: np.ndarray, Dq: np.ndarray, window_s: float,
                 m11: float) -> tuple:
    """One tick of the monitor's sliding window (:meth:`SurgeResponseMonitor.update`'s
    arithmetic), compiled (numba): the tick's model force ``f`` (:func:`surge_model_force` of
    ``nu = (u, v, w, p, q, r)``), the entry ``(t, u, f, X, c)`` appended to the window and its
    sums, the oldest entry dropped while the next one is ``window_s`` old or more (two kept),
    then the window's means and ``f_bar`` (:func:`unexplained_surge_force`) over its span.

    Parameters
    ----------
    ring : ndarray, shape (rows, 5)
        The window: ``n`` entries (:data:`WINDOW_COLUMNS`) from row ``head`` on, wrapping;
        written in place (the caller keeps ``n`` below ``rows``).
    head, n : int
    sum_f, sum_x, sum_c : float
        The sums of the window's f, X and c, N, N, m/s.
    t, X, u, v, w, p, q, r, c : float
        The tick's time (s), surge thrust sent (N), body velocity (m/s, rad/s) and closing
        speed (m/s, 0 when unknown).
    M, Dl, Dq : ndarray
        The nominal model's (:attr:`core.control.NominalModel.terms`).
    window_s, m11 : float
        The window (s) and the model's M_11 (kg).

    Returns
    -------
    tuple
        ``(head, n, sum_f, sum_x, sum_c, full, X_bar, c_bar, f_bar)``: the window's new place
        and sums; ``full`` (its span at least 0.9 ``window_s``) and then the means of X and c
        and ``f_bar``, NaN while not full.

    Notes
    -----
    The same operations in the same order as the Python it replaced (sums added to and taken
    from one by one, means as sum / n): the same bits; ``M_s nu`` is numpy's dgemv
    (:func:`surge_model_force`).
    """
    cap = ring.shape[0]
    nu = np.empty(6)
    nu[0], nu[1], nu[2], nu[3], nu[4], nu[5] = u, v, w, p, q, r
    f = surge_model_force(X, nu, (M, Dl, Dq))
    k = (head + n) % cap
    ring[k, 0], ring[k, 1], ring[k, 2], ring[k, 3], ring[k, 4] = t, u, f, X, c
    n += 1
    sum_f += f
    sum_x += X
    sum_c += c
    while n > 2 and t - ring[(head + 1) % cap, 0] >= window_s:
        sum_f -= ring[head, 2]
        sum_x -= ring[head, 3]
        sum_c -= ring[head, 4]
        head = (head + 1) % cap
        n -= 1
    span = t - ring[head, 0]
    if span < 0.9 * window_s:
        return head, n, sum_f, sum_x, sum_c, False, np.nan, np.nan, np.nan
    return (head, n, sum_f, sum_x, sum_c, True, sum_x / n, sum_c / n,
            unexplained_surge_force(m11, ring[head, 1], u, span, sum_f / n))


#: the monitor's sums, timers and verdict in its state vector
#: :attr:`SurgeResponseMonitor._st` (floats: a time not set is NaN, a flag 0 or 1), which the
#: compiled :func:`surge_step` reads and writes in place; the monitor's attributes of the same
#: names (``_sum_f``, ... ``faulty_since``) read and set them
STATE_SLOTS = ("_head", "_n", "_sum_f", "_sum_x", "_sum_c", "_bad_since", "_good_since",
               "_bad_dir", "command_N", "residual_N", "closing_mps", "faulty", "direction",
               "faulty_since")
(_HEAD, _N, _SUM_F, _SUM_X, _SUM_C, _BAD_SINCE, _GOOD_SINCE, _BAD_DIR, _COMMAND, _RESIDUAL,
 _CLOSING, _FAULTY, _DIRECTION, _FAULTY_SINCE) = range(len(STATE_SLOTS))
#: the thresholds in the last row of the monitor's constants as :func:`surge_step` takes
#: them (:attr:`SurgeResponseMonitor._k`: the rows of the model's M, then its Dl, Dq, then
#: these; one array, so one argument)
CONFIG_SLOTS = ("window_s", "detect_s", "clear_s", "cmd_min_N", "residual_min_N",
                "closing_min_mps")
#: :func:`surge_step`'s verdict codes: nothing, the fault, the recovery
EVENTS = (None, "fault", "recovered")
#: :func:`surge_step`'s codes for what it left to its caller: the ring full, the window to
#: empty (a value not finite)
RING_FULL, RESTART = -1, -2


@njit(cache=True)
def surge_step(ring: np.ndarray, st: np.ndarray, k: np.ndarray, t: float, X: float, u: float,
               v: float, w: float, p: float, q: float, r: float, closing_mps: float) -> int:
    """One tick of the monitor (:meth:`SurgeResponseMonitor.update`), compiled (numba): the
    window stepped (:func:`surge_window`) and the verdict judged (the module docstring's
    rules), the state vector ``st`` (:data:`STATE_SLOTS`) written in place.

    Parameters
    ----------
    ring : ndarray, shape (rows, 5)
        The window (:func:`surge_window`).
    st : ndarray, shape (14,)
        The sums, timers and verdict (:data:`STATE_SLOTS`).
    k : ndarray, shape (9, 6)
        The nominal model's M (rows 0-5; M_11 its first), Dl and Dq
        (:attr:`core.control.NominalModel.terms`), then the thresholds
        (:data:`CONFIG_SLOTS`, :class:`SurgeMonitorConfig`).
    t, X, u, v, w, p, q, r, closing_mps : float
        The tick's time (s), surge thrust sent (N), body velocity (m/s, rad/s) and closing
        speed of the sonar point (m/s, NaN if unknown).

    Returns
    -------
    int
        1 when the surge has just been judged not responding, 2 when it has just been judged
        responding again, 0 otherwise (:data:`EVENTS`); nothing done: :data:`RESTART` when
        the thrust or the velocity is not finite (no DVL velocity: the balance cannot be
        made; the caller empties the window), :data:`RING_FULL` when the ring has no room for
        the entry (the caller enlarges it and calls again).

    Notes
    -----
    The comparisons and sums are Python's, in its order: the same bits as the Python this
    replaced.
    """
    if not (np.isfinite(X) and np.isfinite(u) and np.isfinite(v) and np.isfinite(w)
            and np.isfinite(p) and np.isfinite(q) and np.isfinite(r)):
        return RESTART
    n = int(st[_N])
    if n == ring.shape[0]:
        return RING_FULL
    cfg = k[8]
    window_s, detect_s, clear_s = cfg[0], cfg[1], cfg[2]
    cmd_min, residual_min, closing_min = cfg[3], cfg[4], cfg[5]
    c = closing_mps if np.isfinite(closing_mps) else 0.0
    head, n, sum_f, sum_x, sum_c, full, command, closing, residual = surge_window(
        ring, int(st[_HEAD]), n, st[_SUM_F], st[_SUM_X], st[_SUM_C], t, X, u, v, w, p, q, r,
        c, k[:6], k[6], k[7], window_s, k[0, 0])
    st[_HEAD], st[_N], st[_SUM_F], st[_SUM_X], st[_SUM_C] = head, n, sum_f, sum_x, sum_c
    if not full:
        return 0
    st[_COMMAND], st[_CLOSING], st[_RESIDUAL] = command, closing, residual
    if st[_FAULTY] == 0.0:
        # +1: astern commanded, pushed ahead, closing; -1: the mirror image
        d = 0
        if command <= -cmd_min and residual >= residual_min and closing >= closing_min:
            d = 1
        elif -command <= -cmd_min and -residual >= residual_min and -closing >= closing_min:
            d = -1
        if d == 0 or d != st[_BAD_DIR]:
            st[_BAD_DIR] = d
            st[_BAD_SINCE] = t if d != 0 else np.nan
            return 0
        if t - st[_BAD_SINCE] >= detect_s:
            st[_FAULTY], st[_FAULTY_SINCE], st[_GOOD_SINCE] = 1.0, t, np.nan
            st[_DIRECTION] = d
            return 1
        return 0
    good = abs(command) >= cmd_min and abs(residual) < 0.5 * residual_min
    if not good:
        st[_GOOD_SINCE] = np.nan
        return 0
    if np.isnan(st[_GOOD_SINCE]):
        st[_GOOD_SINCE] = t
    if t - st[_GOOD_SINCE] >= clear_s:
        st[_FAULTY], st[_FAULTY_SINCE], st[_BAD_SINCE] = 0.0, np.nan, np.nan
        st[_DIRECTION], st[_BAD_DIR] = 0.0, 0.0
        return 2
    return 0


@njit(cache=True)
def surge_step_sonar(ring: np.ndarray, st: np.ndarray, k: np.ndarray, t: float, X: float,
                     u: float, v: float, w: float, r: float, phi: float, theta: float,
                     psi: float, lever_x: float) -> int:
    """:func:`surge_step` fed as the engine feeds it on a fresh DVL velocity
    (``core.engine.evasion``), compiled (numba): the body velocity ``(u, v, w, 0, 0, r)`` and
    the closing speed of the sonar point, ``-dx/dt`` of eq. 2 for its velocity ``(u, v +
    lever_x r, w)`` (:func:`core.fusion.distance_rate`, compiled), NaN when ``psi`` is not
    finite. One call a tick instead of two and the Python between them; the same operations
    in the same order (the same bits).

    Parameters
    ----------
    ring, st, k
        The monitor's window, state vector and constants (:func:`surge_step`).
    t, X : float
        The tick's time (s) and the surge thrust sent (N).
    u, v, w, r : float
        The estimate's body velocity (m/s, rad/s), finite.
    phi, theta, psi : float
        Roll, pitch and wall-relative yaw, rad (psi may be NaN: no closing speed).
    lever_x : float
        The sonar's lever arm along x, m.

    Returns
    -------
    int
        :func:`surge_step`'s code.
    """
    closing = np.nan
    if np.isfinite(psi):
        closing = -distance_rate(psi, phi, theta, (u, v + lever_x * r, w))
    return surge_step(ring, st, k, t, X, u, v, w, 0.0, 0.0, r, closing)


class _Slot:
    """A monitor attribute kept in its state vector ``_st`` (:data:`STATE_SLOTS`): a float,
    a time or None (NaN), an int, or a flag, read and set as the Python value."""

    __slots__ = ("i", "kind")

    def __init__(self, name: str, kind: str) -> None:
        self.i, self.kind = STATE_SLOTS.index(name), kind

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        x = obj._st.item(self.i)
        kind = self.kind
        if kind == "f":
            return x
        if kind == "t":
            return None if math.isnan(x) else x
        return int(x) if kind == "i" else x != 0.0

    def __set__(self, obj, value) -> None:
        obj._st[self.i] = (math.nan if value is None else float(value))


class SurgeResponseMonitor:
    """Watches the surge thrust response tick by tick (module docstring).

    Parameters
    ----------
    model : core.control.NominalModel
        The controller's nominal model (its M_11, C and D surge rows).
    config : SurgeMonitorConfig or None

    Attributes (after each :meth:`update`; NaN until the window is full)
    ----------
    command_N : mean surge command over the window, N
    residual_N : ``f_bar``, N (positive: pushed ahead harder than commanded)
    closing_mps : mean closing speed of the sonar point, m/s (positive: towards the wall)
    faulty : bool, surge not responding
    direction : +1 pushed ahead (towards the wall), -1 pushed astern, 0 while not faulty

    The window is a ring of floats (``_buf``), its sums, timers and verdict a vector of
    floats (``_st``, :data:`STATE_SLOTS`: the attributes above and the window's place, sums
    and timers read and set it), both stepped in place by one compiled call a tick
    (:func:`surge_step`), nothing allocated; :meth:`state` gives the window as the deque of
    entries a recording's start state has always held and the rest by name, and
    :meth:`restore` takes them back.
    """

    _head, _n = _Slot("_head", "i"), _Slot("_n", "i")
    _sum_f, _sum_x, _sum_c = _Slot("_sum_f", "f"), _Slot("_sum_x", "f"), _Slot("_sum_c", "f")
    _bad_since, _good_since = _Slot("_bad_since", "t"), _Slot("_good_since", "t")
    _bad_dir, direction = _Slot("_bad_dir", "i"), _Slot("direction", "i")
    command_N, residual_N = _Slot("command_N", "f"), _Slot("residual_N", "f")
    closing_mps, faulty = _Slot("closing_mps", "f"), _Slot("faulty", "b")
    faulty_since = _Slot("faulty_since", "t")

    def __init__(self, model, config: SurgeMonitorConfig | None = None) -> None:
        self.model = model
        self.config = cfg = config or SurgeMonitorConfig()
        self._m11 = float(model.M[0, 0])
        self._k = np.vstack([model.M, model.Dl, model.Dq,
                             [cfg.window_s, cfg.detect_s, cfg.clear_s, cfg.cmd_min_N,
                              cfg.residual_min_N, cfg.closing_min_mps]]).astype(float)
        self._st = np.zeros(len(STATE_SLOTS))
        self.reset()

    def reset(self) -> None:
        """Forget the window and the verdict (arming does so)."""
        self._buf = np.zeros((WINDOW_ROWS, len(WINDOW_COLUMNS)))
        self._restart_window()
        self.command_N = self.residual_N = self.closing_mps = math.nan
        self.faulty = False
        self.direction = 0
        self.faulty_since = None

    _STATE = ("_buf", "_sum_f", "_sum_x", "_sum_c", "_bad_since", "_good_since", "_bad_dir",
              "command_N", "residual_N", "closing_mps", "faulty", "direction", "faulty_since")

    def window(self) -> deque:
        """The window's entries ``(t, u, f, X, c)`` (:data:`WINDOW_COLUMNS`), oldest first."""
        rows = (self._head + np.arange(self._n)) % len(self._buf)
        return deque(map(tuple, self._buf[rows].tolist()))

    def state(self) -> dict:
        """The window (``_buf``: its entries, :meth:`window`), its sums and timers and the
        verdict (a recording's start, :mod:`core.engine.state`)."""
        return {k: (self.window() if k == "_buf" else getattr(self, k)) for k in self._STATE}

    def restore(self, state: dict) -> None:
        """Take back what :meth:`state` gave."""
        for k, v in state.items():
            if k == "_buf":
                self._set_window(v)
            else:
                setattr(self, k, v)

    def _set_window(self, entries) -> None:
        """The window holding ``entries`` (``(t, u, f, X, c)``, oldest first)."""
        n = len(entries)
        ring = np.zeros((max(WINDOW_ROWS, 2 * n), len(WINDOW_COLUMNS)))
        if n:
            ring[:n] = np.array(list(entries), dtype=float).reshape(n, len(WINDOW_COLUMNS))
        self._buf, self._head, self._n = ring, 0, n

    def _restart_window(self) -> None:
        """Empty the window and the timers running on it (the verdict stays)."""
        self._head = self._n = 0
        self._sum_f = self._sum_x = self._sum_c = 0.0
        self._bad_since = self._good_since = None
        self._bad_dir = 0

    def warm(self) -> None:
        """Load the compiled window (:func:`surge_window`) and the engine's step
        (:func:`surge_step_sonar`) from numba's cache: two ticks of a throwaway monitor of
        this model (this one's window untouched). A real-time loop calls
        it before its first tick (:func:`core.clock.warm_engine`), so that the first tick
        with a fresh DVL velocity does not load it mid-trial."""
        spare = SurgeResponseMonitor(self.model, self.config)
        spare.update(0.0, 0.0, (0.0,) * 6, 0.0)
        surge_step_sonar(spare._buf, spare._st, spare._k, 0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                         0.0, 0.0, 0.0)

    def update(self, t: float, X: float, nu, closing_mps: float) -> str | None:
        """Take one tick: the surge thrust ``X`` sent (N), the measured body velocity ``nu``
        (6,: a tuple of floats, as the engine passes it, or an array) and the closing speed
        of the sonar point (m/s, NaN if unknown).

        Returns
        -------
        "fault" when the surge has just been judged not responding, "recovered" when it has
        just been judged responding again, else None.
        """
        u, v, w, p, q, r = nu if type(nu) is tuple else np.asarray(nu, dtype=float).tolist()
        code = surge_step(self._buf, self._st, self._k, t, float(X), u, v, w, p, q, r,
                          closing_mps)
        if code < 0:
            if code == RESTART:   # no DVL velocity: the balance cannot be made; start over
                self._restart_window()
                return None
            self._set_window(self.window())   # (no room for the next entry: the ring doubles)
            code = surge_step(self._buf, self._st, self._k, t, float(X), u, v, w, p, q, r,
                              closing_mps)
        return EVENTS[code]

    def summary(self) -> str:
        """The figures of the verdict, for alerts and mode reasons."""
        return (f"mean X {self.command_N:+.1f} N over {self.config.window_s:g} s, surge force "
                f"unexplained {self.residual_N:+.1f} N, closing {self.closing_mps:+.2f} m/s")
