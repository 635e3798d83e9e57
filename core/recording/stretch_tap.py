"""A recorded run's stretch: the lockstep recorder's tap of the compiled quiet ticks (issue 25).

A lockstep run recorded by :class:`core.recording.process.ProcessRecorder` records, per tick,
the link's poll (the tap's, :class:`core.recording.process._Tap`) and the engine's tick
record (``Engine.tick`` -> ``write_tick``), both written into the recorder's ring as numbers
(the ring's layout: core.recording.process). A stretch (:mod:`sim.stretch`) makes neither
object: its ticks are compiled calls on the kits' arrays. This module records them all the
same, exactly, from those arrays:

- per tick, in the driver's compiled loop, after the engine's quiet tick:
  :func:`tap_tick_nb` keeps the tick's numbers in the tap's block (``TapArrays``): its time,
  its sample rows (the simulator's kit's rows of that tick, which ARE the poll's samples:
  ``core.sample_rows.sample_of_row`` makes the same objects of them), the kinds' key (which
  classes the poll has, in order), and the tick record's numbers from the engine kit's arrays
  as the quiet tick leaves them: the samples' counts (``K_N_*``), the estimate (the
  estimator's state ``st[_X:_VAR_PSI + 1]`` and its code: ``WallEstimator._estimate``'s
  fields), the thrust sent and the errors (``K_E_*``, e_psi in degrees by ``math.degrees`` as
  ``Engine.end_stretch`` makes the errors dict);
- at the loop call's end, in Python, :meth:`StretchTap.ticks` keeps the call's ticks (where
  they are in the block) as one entry of the recorder's list, after what it holds (a Python
  tick's poll, record and fix), the next call's ticks going after them in the block; at the
  hand-over the recorder writes its list in order (``_write_ring``, a batch at a time: since
  session 18, where every stretch's end wrote what was held and the stretch, some 240 times a
  120 s image run, each call cold), the entry by :meth:`StretchTap.write` into the ring in
  one compiled call (:func:`ring_rows_nb`): each tick one ``_TICK`` record with its poll's
  fields, the same numbers the per-tick path's ``_write_ring`` packs, so the child writes the
  same messages (the poll's, its samples', the tick's) in the same order. The poll's classes'
  and the mode's names are the recorder's own table (``_name``, told through the pipe in
  their place). A tick the call cannot write (a row key it has no name for yet is named
  first; a poll of more rows than a key holds goes the per-tick way) or a full ring (the loop
  waits for the child, as ever: it never drops) is taken in Python and the call goes on.

The wall-clock stamps: a lossless recording's log times are the core time's
(``log_time_ns``, from the anchor), a stretch's ticks' as any tick's; what differs from a
per-tick run is only the recorder's wall-clock fields (the anchor, the child's status).

A tick the engine's kit breaks (``Engine.finish_tick`` finishes it in Python, or its health
check: ``Engine.stretch_health``) records its poll here (:meth:`StretchTap.poll`: the samples
of its rows, in the recorder's list as the tap would have put them) before the Python part
records anything; its tick record is then the engine's own (``write_tick``), or, for a health
tick that goes on compiled (the driver's next loop call), the tap's as any quiet tick's, that
tick alone (:meth:`StretchTap.ticks`' ``bare_first``: no poll in its row, the poll written
before it). Until session 16 a recorded run's health tick went on in Python (the quiet tick
again, ``Engine.end_stretch``, its record from the engine's objects): 441 of a 120 s run's
ticks, about a third of what recording cost the loop. Since session 17 the check is judged
in the compiled loop as an unrecorded run's (``sim.link.health_ok_nb``) while the recorder
would record nothing of it (:meth:`StretchTap.health_quiet`: its last health every device's
good one, no failure; :func:`tap_quiet_nb` reads its failure flag in the loop): that tick is
then a stretch tick like any, its poll in its row, and the stretch goes on.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from core.engine.stretch import (K_E_PSI, K_E_X, K_E_YDOT, K_E_Z, K_N_ATT, K_N_DEPTH, K_N_DVL,
                                 K_N_GYRO, K_T)
from core.sample_rows import KIND_ATT, KIND_DEPTH, KIND_DVL, KIND_GYRO, samples_of_rows
from core.fusion import _CODE, _X
from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample

#: a tap block's per-tick columns: the tick's time; the kinds' key (:func:`kinds_key`; -1: a
#: poll too long for one); the tick's first row in the block's rows and how many; the
#: samples' counts (DVL, gyro, attitude, depth); the estimate's 13 floats and valid
#: (``core.recording.base.ESTIMATE_FIELDS``' order); tau sent (4); the errors (4: e_x,
#: e_psi_deg, e_z, e_ydot)
T_T, T_KEY, T_AT, T_M = range(4)
T_COUNTS = 4
T_EST = 8
T_VALID = T_EST + 13
T_TAU = T_VALID + 1
T_ERR = T_TAU + 4
TAP_WIDTH = T_ERR + 4
#: the errors' keys of a quiet tick's record (``Engine.end_stretch``'s errors dict, in order)
ERROR_KEYS = ("e_x", "e_psi_deg", "e_z", "e_ydot")
#: the longest poll a kinds' key holds (5 ** 22 < 2 ** 53: exact as a float64)
KEY_ROWS = 22
#: a ring sample's fields per row kind, as the ring holds its class's fields
#: (core.recording.process._LAYOUTS: DVL t u v w valid altitude; gyro t r valid; attitude
#: t phi theta psi; depth t z)
KIND_FIELDS = {KIND_DVL: 6, KIND_GYRO: 3, KIND_ATT: 4, KIND_DEPTH: 2}
#: a row kind's sample class (core.sample_rows.sample_of_row's)
KIND_CLASSES = {KIND_DVL: DvlSample, KIND_GYRO: GyroSample, KIND_ATT: AttitudeSample,
                KIND_DEPTH: DepthSample}

# the ring's record codes and layout (core.recording.process: _TICK, _POLL, _WRAP, _RING_AT,
# the tick head's 36 floats); checked against that module when a tap is made
_TICK, _POLL, _WRAP = 1.0, 2.0, 3.0
_RING_AT8 = 8          # the ring's start in float64s (64 bytes of header before it)
_HEAD_N = 36           # a tick record's head, float64s


def kinds_key(kinds) -> float:
    """The key of a poll's row kinds, in order (each kind 0-3 a base-5 digit, plus one):
    what :func:`tap_tick_nb` computes; -1 for more than :data:`KEY_ROWS` rows."""
    if len(kinds) > KEY_ROWS:
        return -1.0
    key, p = 0.0, 1.0
    for k in kinds:
        key += (float(k) + 1.0) * p
        p *= 5.0
    return key


def kinds_of_key(key: float) -> tuple:
    """The row kinds (floats 0-3, in order) of a :func:`kinds_key`."""
    out, k = [], int(key)
    while k:
        out.append(float(k % 5 - 1))
        k //= 5
    return tuple(out)


def new_tap(ticks: int, rows_per_tick: int, on: bool = True, live: np.ndarray | None = None) -> tuple:
    """A tap's arrays (the driver's loop takes them): the per-tick block (``ticks``,
    :data:`TAP_WIDTH`), the rows (``ticks * rows_per_tick``, 8: room for every row a tick may
    have), its state (on, rows used) and ``live``, the recorder's flag (1.0 while it has no
    failure: ``ProcessRecorder._live``, which its status thread clears; :func:`tap_quiet_nb`).
    ``on`` False: a tap that keeps nothing (an unrecorded run's, the same types for the one
    compiled loop)."""
    state = np.zeros(2)
    state[0] = 1.0 if on else 0.0
    live = np.ones(1) if live is None else live
    if not on:
        return np.zeros((1, TAP_WIDTH)), np.zeros((1, 8)), state, live
    # (np.empty: pages the kernel gives as they are first written)
    return np.empty((ticks, TAP_WIDTH)), np.empty((ticks * rows_per_tick, 8)), state, live


#: the tap of an unrecorded run: keeps nothing
NO_TAP = new_tap(1, 1, on=False)


@njit(cache=True)
def tap_tick_nb(tap, j, t, ek, rows, m, tau):  # pragma: no cover - compiled
    """Tick ``j`` of a stretch kept in the tap (the module docstring): its time ``t``, its rows
    ``rows[:m]``, the tick record's numbers from the engine's kit ``ek`` as its quiet tick left
    them and the thrust ``tau`` (4) it sent. Nothing when the tap is off (``NO_TAP``)."""
    block, trows, state, _ = tap
    if state[0] == 0.0:
        return
    if j == 0:
        state[1] = 0.0
    at = int(state[1])
    r = block[j]
    r[T_T] = t
    r[T_AT] = at
    r[T_M] = m
    key, p = 0.0, 1.0
    for i in range(m):
        trows[at + i, :] = rows[i, :]
        key += (rows[i, 0] + 1.0) * p
        p *= 5.0
    r[T_KEY] = key if m <= KEY_ROWS else -1.0
    state[1] = at + m
    st, ke = ek[0], ek[8]
    r[T_COUNTS] = ke[K_N_DVL]
    r[T_COUNTS + 1] = ke[K_N_GYRO]
    r[T_COUNTS + 2] = ke[K_N_ATT]
    r[T_COUNTS + 3] = ke[K_N_DEPTH]
    for i in range(13):
        r[T_EST + i] = st[_X + i]
    r[T_VALID] = 1.0 if st[_CODE] == 0.0 else 0.0
    for i in range(4):
        r[T_TAU + i] = tau[i]
    r[T_ERR] = ke[K_E_X]
    r[T_ERR + 1] = math.degrees(ke[K_E_PSI])
    r[T_ERR + 2] = ke[K_E_Z]
    r[T_ERR + 3] = ke[K_E_YDOT]


@njit(cache=True)
def tap_quiet_nb(tap) -> bool:  # pragma: no cover - compiled
    """Whether a 4 Hz health check the link's arrays find good (``sim.link.health_ok_nb``)
    records nothing here either: no tap (an unrecorded run's ``NO_TAP``), or the recorder
    still without a failure (its ``live`` flag; the rest of what the recorder's check reads,
    its last health key, the driver asks before the loop: :meth:`StretchTap.health_quiet`)."""
    return tap[2][0] == 0.0 or tap[3][0] != 0.0


@njit(cache=True)
def _sample_fields(mem, b, row) -> int:  # pragma: no cover - compiled
    """A row's sample's fields into ``mem[b:]`` as the ring holds its class's
    (:data:`KIND_FIELDS`; an invalid DVL's velocity and altitude NaN, as its sample has them).
    Returns how many."""
    kind = row[0]
    if kind == KIND_DVL:
        mem[b] = row[1]
        if row[6] != 0.0:
            mem[b + 1], mem[b + 2], mem[b + 3], mem[b + 4], mem[b + 5] = row[2], row[3], row[4], 1.0, row[5]
        else:
            nan = math.nan
            mem[b + 1], mem[b + 2], mem[b + 3], mem[b + 4], mem[b + 5] = nan, nan, nan, 0.0, nan
        return 6
    if kind == KIND_GYRO:
        mem[b], mem[b + 1], mem[b + 2] = row[1], row[2], 1.0
        return 3
    if kind == KIND_ATT:
        mem[b], mem[b + 1], mem[b + 2], mem[b + 3] = row[1], row[2], row[3], row[4]
        return 4
    mem[b], mem[b + 1] = row[1], row[2]
    return 2


@njit(cache=True)
def _place(mem, head, need, size, limit) -> int:  # pragma: no cover - compiled
    """Where a record of ``need`` bytes goes in the ring (``mem`` as :func:`ring_rows_nb`'s, a
    ring of ``size`` bytes, a power of two) written from byte ``head`` on: ``head`` itself, or
    past a wrap mark at the ring's end when it would run past it (a record is never split);
    -1 when it would reach past ``limit`` (the child's tail + ``size``: no room)."""
    off = head & (size - 1)
    skip = size - off if off + need > size else 0
    if head + skip + need > limit:
        return -1
    if skip:
        mem[_RING_AT8 + off // 8] = _WRAP
    return head + skip


@njit(cache=True)
def ring_rows_nb(mem, head, limit, size, block, trows, i0, j, keys, nums, nfields, mode,
                 ekeys, armed, bare_first, out):  # pragma: no cover - compiled
    """The tap's ticks ``i0`` to ``j - 1`` into the ring (``mem``: the shared memory as
    float64, the ring of ``size`` bytes after its header), from byte ``head`` on, no record
    past ``limit`` (the child's tail + ``size``): each one ``_TICK`` record (the tick's
    numbers: code, t, the mode's name ``mode``, the errors' keys' ``ekeys``, the 5 counts, the
    estimate, tau, the errors, none None; then its poll: the classes' name ``nums[i]`` of its
    key ``keys[i]``, t, ``armed`` and each row's sample's fields), a wrap mark where one would
    run past the ring's end (never split). ``bare_first``: tick ``i0``'s poll is recorded
    already (the tick alone: no poll, classes -1). Stops at a tick whose key is not among
    ``keys`` (or -1) or that has no room: ``out`` = (the next tick to write, the head, why: 0
    all written, 1 its key, 2 its room, and its record's bytes)."""
    mask = size - 1
    for i in range(i0, j):
        r = block[i]
        key = r[T_KEY]
        bare = bare_first and i == i0
        num, nf = -1.0, 0
        if not bare:
            found = False
            for q in range(keys.shape[0]):
                if keys[q] == key:
                    num, nf = nums[q], nfields[q]
                    found = True
                    break
            if not found or key < 0.0:
                out[0], out[1], out[2], out[3] = i, head, 1, 0
                return
        need = 8 * (_HEAD_N + nf)
        at = _place(mem, head, need, size, limit)
        if at < 0:
            out[0], out[1], out[2], out[3] = i, head, 2, need
            return
        head = at
        b = _RING_AT8 + (head & mask) // 8
        t = r[T_T]
        mem[b] = _TICK
        mem[b + 1] = t
        mem[b + 2] = mode
        mem[b + 3] = ekeys
        for q in range(4):
            mem[b + 4 + q] = r[T_COUNTS + q]
        mem[b + 8] = 0.0           # (the sonar's count: a stretch's tick has no frame)
        mem[b + 9] = 1.0           # (an estimate)
        for q in range(14):
            mem[b + 10 + q] = r[T_EST + q]
        for q in range(4):
            mem[b + 24 + q] = r[T_TAU + q]
            mem[b + 28 + q] = r[T_ERR + q]
        mem[b + 32] = 0.0          # (no error None)
        if bare:
            mem[b + 33], mem[b + 34], mem[b + 35] = -1.0, 0.0, 0.0
        else:
            mem[b + 33], mem[b + 34], mem[b + 35] = num, t, armed
            at, m = int(r[T_AT]), int(r[T_M])
            c = b + _HEAD_N
            for q in range(m):
                c += _sample_fields(mem, c, trows[at + q])
        head += need
    out[0], out[1], out[2], out[3] = j, head, 0, 0


@njit(cache=True)
def ring_poll_nb(mem, head, limit, size, rows, m, num, nfields, t, armed, out):  # pragma: no cover - compiled
    """A poll's rows ``rows[:m]`` into the ring (``mem`` as :func:`ring_rows_nb`'s) from byte
    ``head`` on, no record past ``limit``: one ``_POLL`` record (code, its classes' name
    ``num``, t, ``armed``, each row's sample's fields: ``nfields`` in all), as the per-tick
    path's ``ProcessRecorder._ring_poll`` packs it, a wrap mark where it would run past the
    ring's end. ``out`` = (1 written or 0 no room, the head, its record's bytes)."""
    need = 8 * (4 + nfields)
    at = _place(mem, head, need, size, limit)
    if at < 0:
        out[0], out[1], out[2] = 0, head, need
        return
    head = at
    b = _RING_AT8 + (head & (size - 1)) // 8
    mem[b], mem[b + 1], mem[b + 2], mem[b + 3] = _POLL, num, t, armed
    c = b + 4
    for q in range(m):
        c += _sample_fields(mem, c, rows[q])
    out[0], out[1], out[2] = 1, head + need, need


def warm() -> None:
    """The tap's compiled writers (:func:`ring_rows_nb`, :func:`ring_poll_nb`) loaded from
    numba's cache now, each called once with the argument types the tap's calls give them and
    nothing to write (no tick; no room), so that neither loads inside the recorded loop: their
    first calls there had cost it ~10 ms and ~1 000 minor faults a run (the cached code mapped
    in; docs/PERFORMANCE.md, rec, session 20). Called before the loop is timed, as the
    engine's kernels are (``core.clock.warm_engine``; ``ProcessRecorder.warm``)."""
    mem, out = np.zeros(_RING_AT8 + 8), np.zeros(4, dtype=np.int64)
    block, trows = np.zeros((1, TAP_WIDTH)), np.zeros((1, 8))
    keys, nums, nf = np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64)
    ring_rows_nb(mem, 0, 0, 64, block, trows, 0, 0, keys, nums, nf, 0.0, 0.0, 0.0, False, out)
    ring_poll_nb(mem, 0, -1, 64, trows, 0, 0.0, 0, 0.0, 0.0, out)


class StretchTap:
    """The lockstep recorder's side of a recorded run's stretches (the module docstring):
    ``arrays`` for the driver's compiled loop (:func:`tap_tick_nb`), and the calls the driver
    makes at a stretch's end (:meth:`ticks`) and at a tick its engine kit breaks
    (:meth:`poll`). Made by ``ProcessRecorder.stretch_tap``; while
    :attr:`open` the engine hands out kits with the recorder on (``Engine._kit_inputs_hold``:
    the recorder's ``stretch_tap_open``)."""

    def __init__(self, recorder, ticks: int, rows_per_tick: int, ring_bytes: int) -> None:
        self.rec = recorder
        # room for two loop calls' ticks: a call's kept while the next one runs (:meth:`ticks`)
        self._full = new_tap(2 * ticks, rows_per_tick, live=recorder._live)
        self._cap, self._cap_rows = 2 * ticks, 2 * ticks * rows_per_tick
        self._per_call, self._per_call_rows = ticks, ticks * rows_per_tick
        self._at = self._rat = 0     # where the next loop call's ticks and rows go in the block
        self._held = 0               # the loop calls kept in the recorder's list, not yet written
        self.arrays = self._full
        self._mem = np.frombuffer(recorder._ring, dtype=np.float64)
        self._keys: dict = {}      # a kinds' key -> (its classes' name, the fields' count)
        self._out = np.zeros(4, dtype=np.int64)
        self._tab = (np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))
        self._ring_bytes = ring_bytes   # (the ring's size, core.recording.process.RING_BYTES)

    def close(self) -> None:
        """The tap done (the run's end): what it keeps written into the ring (the recorder's
        list: :meth:`write`), the ring's view let go (the recorder closes it)."""
        if self._held and self._mem is not None:
            self.rec._write_ring()
        self._mem = None

    def _key(self, key: float) -> tuple | None:
        """A kinds' key's (its classes' name, the fields' count), the name made the first
        time (told to the child through the pipe in its place, before the ticks that use
        it) and the table :func:`ring_rows_nb` looks keys up in remade; None for -1 (a poll
        too long for a key)."""
        got = self._keys.get(key)
        if got is not None or key < 0.0:
            return got
        rec = self.rec
        kinds = kinds_of_key(key)
        classes = tuple(KIND_CLASSES[k] for k in kinds)
        sig = rec._sigs.get(classes, 0)
        if sig == 0:
            sig = rec._signature(classes)
        got = self._keys[key] = (sig[0], sum(KIND_FIELDS[k] for k in kinds))
        ks = list(self._keys)
        self._tab = (np.array(ks, dtype=np.float64), np.array([self._keys[k][0] for k in ks]),
                     np.array([self._keys[k][1] for k in ks], dtype=np.int64))
        return got

    def health_quiet(self) -> bool:
        """Whether the driver's loop may judge the 4 Hz health check compiled (as an
        unrecorded run's, ``sim.stretch._run``): the recorder's own part of the check
        (``_Tap.health_ok``) would add nothing to the link's answer, its last recorded health
        being every device's good one and no failure (:meth:`ProcessRecorder.health_quiet`;
        a failure while the loop runs clears the flag :func:`tap_quiet_nb` reads)."""
        return self.rec.health_quiet()

    def _after_held(self) -> None:
        """Before the tap writes into the ring: what the recorder holds written first (its
        list: in their place before the tap's records), the ring's pages made."""
        rec = self.rec
        if rec._pend:
            rec._write_ring()
        if rec._filling is not None:
            rec._filling.join()
            rec._filling = None

    def ticks(self, j: int, mode: str, armed: bool, bare_first: bool = False) -> None:
        """The ``j`` ticks the driver's loop call just kept (:func:`tap_tick_nb`, in
        :attr:`arrays`) kept in the recorder's list as one entry, in their place after what it
        holds (a Python tick's poll, record and fix), written into the ring with them at the
        hand-over (:meth:`write`, from ``ProcessRecorder._write_ring``: the held entries written
        a batch at a time, warm, rather than at every stretch's end); the next call's ticks go
        after them in the block (:attr:`arrays` moved on; back to its start once all are
        written, or written now when the block has no room for another call's). The child
        told when the recorder's hand-over is due (``HAND_OVER_TICKS``, ``HAND_OVER_S``).
        ``mode``: the engine's (a stretch changes none); ``armed``: the link's;
        ``bare_first``: the first tick is one gone on with after its event, its poll
        recorded then (:meth:`poll`): that tick's record alone."""
        rec = self.rec
        if rec._stopped:   # (as _write_ring counts them: a poll and a tick each)
            rec._dropped_loop += 2 * j
        else:
            rec._pend.append((self, self._at, j, self._rat, mode, armed, bare_first))
            self._held += 1
            self._at += j
            self._rat += int(self._full[2][1])   # (the call's rows: tap_tick_nb's count)
            if self._at + self._per_call > self._cap or self._rat + self._per_call_rows > self._cap_rows:
                rec._write_ring()
                self._held = 0   # (the list written: nothing of the block's left in it)
            if rec.hand_over_due(j):
                rec._hand_over()
                self._held = 0   # (as written, or dropped: --split's bench hand-over)
        # the next call's ticks after those kept, or from the block's start once none is left
        # to write (a call never runs past the block's end: room for one kept at each call)
        if self._held == 0 or rec._stopped:
            self._at = self._rat = 0
        block, trows, state, live = self._full
        self.arrays = (block[self._at:], trows[self._rat:], state, live)

    def write(self, at: int, j: int, rat: int, mode: str, armed: bool, bare_first: bool) -> None:
        """A loop call's ``j`` ticks kept by :meth:`ticks` (from tick ``at`` and row ``rat`` of
        the block) into the ring, as the per-tick path's polls and ticks
        (:func:`ring_rows_nb`); called by ``ProcessRecorder._write_ring`` in the entry's place."""
        rec = self.rec
        self._held -= 1
        if rec._stopped:   # (as _write_ring counts them: a poll and a tick each)
            rec._dropped_loop += 2 * j
            return
        names = rec._names
        m = names.get(mode)
        if m is None:
            m = rec._name(mode)
        ek = names.get(ERROR_KEYS)
        if ek is None:
            ek = rec._name(ERROR_KEYS)
        block, trows = self._full[0][at:at + j], self._full[1][rat:]
        out, mem = self._out, self._mem
        a = 1.0 if armed else 0.0
        i, bare = 0, bare_first
        while i < j:
            keys, nums, nf = self._tab
            ring_rows_nb(mem, rec._head, rec._limit, self._ring_bytes, block, trows, i, j, keys,
                         nums, nf, m, ek, a, bare, out)
            i0 = i
            i, rec._head, why, need = out.tolist()
            bare = bare and i == i0   # (a bare tick not written for want of room: still bare)
            if why == 2:   # no room: the child's tail read again, waited for (never dropped)
                if rec._room(need) < 0:   # (the recording stopped)
                    rec._dropped_loop += 2 * (j - i)
                    return
            elif why == 1 and self._key(float(block[i, T_KEY])) is None:
                # a poll the ring's key cannot say: the per-tick tap's way (a key not yet in
                # the table is named by _key and the call goes on with it)
                r = block[i]
                ra, n = int(r[T_AT]), int(r[T_M])
                rec._pend.append((samples_of_rows(trows[ra:ra + n], n), armed, float(r[T_T])))
                rec._write_ring()
                bare = True

    def poll(self, rows: np.ndarray, m: int, ek: tuple, armed: bool) -> None:
        """The poll of a tick the engine's kit broke (its rows ``rows[:m]``, its time the
        kit's), recorded before the tick's Python part records anything: written into the
        ring at once, after what the recorder holds (its list written first), by
        :func:`ring_poll_nb`, the record the per-tick path's ``_ring_poll`` writes of the
        same samples (its tick's record then goes alone: the engine's ``write_tick``, or the
        tap's bare tick, :meth:`ticks`); a poll too long for a kinds' key kept in the
        recorder's list as the tap keeps a poll."""
        rec = self.rec
        t = float(ek[8][K_T])
        got = self._key(kinds_key(rows[:m, 0].tolist())) if not rec._stopped else None
        if got is None:
            rec._pend.append((samples_of_rows(rows, m), armed, t))
            return
        self._after_held()
        out = self._out
        while True:
            ring_poll_nb(self._mem, rec._head, rec._limit, self._ring_bytes, rows, m, got[0],
                         got[1], t, 1.0 if armed else 0.0, out)
            done, rec._head, need = out[:3].tolist()
            if done:
                return
            if rec._room(need) < 0:   # (the recording stopped while the loop waited)
                rec._dropped_loop += 1
                return
