"""The navigation sensors' sample rows: one home for their layout and the two converters.

A *sample row* is one navigation sample (DVL, gyro, attitude, depth) as 8 float64 numbers, so
that a compiled loop can take a control period's samples as one array: the simulator's sensors
write them (``sim.sensors.sensor_ticks_nb``, a stretch's kit), the engine's quiet tick reads
them (``core.engine.stretch.quiet_tick_nb``), the replay makes them of a recording's samples
(``tools.replay.tick_rows``).

The layout (``rows[:m]``, float64, shape ``(>= m, ROW_COLUMNS)``):

====================  =========================================================================
column                what
====================  =========================================================================
``COL_DEVICE`` (0)    the device code: :data:`KIND_DVL` 0, :data:`KIND_GYRO` 1,
                      :data:`KIND_ATT` 2, :data:`KIND_DEPTH` 3 (the order of ``sim.sensors``'
                      ``SENSORS``)
``COL_T`` (1)         the sample's time, s
2 ..                  the values as the sample carries them:

                      - DVL (``COL_U``, ``COL_V``, ``COL_W``, ``COL_ALTITUDE``, ``COL_VALID``):
                        u, v, w (m/s), the altitude (m), the bottom lock (1.0 valid, 0.0 lost:
                        a lost DVL's sample has NaN velocity and altitude whatever its row says)
                      - gyro (``COL_R``): r (rad/s; a row's gyro sample is always valid)
                      - attitude (``COL_PHI``, ``COL_THETA``, ``COL_PSI``): phi, theta, psi (rad)
                      - depth (``COL_Z``): z (m, the reading as its DepthSample has it)
``COL_TICK`` (7)      free for the writer (the simulator's sensors put the physics tick's index
                      in their call there); never read as a value
====================  =========================================================================

The columns a kind does not use are 0.0 in the rows :func:`sample_row` makes, and never read.
:func:`sample_row` / :func:`rows_of_samples` make rows of samples, :func:`sample_of_row` /
:func:`samples_of_rows` the sample objects of rows (those the simulator's link polls: made by
their slots, :func:`core.messages.slot_maker`). A row made of a sample gives back a sample equal
to it field by field, its floats to the bit.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample, slot_maker

#: the floats of a row
ROW_COLUMNS = 8
#: the columns (see the module's table)
COL_DEVICE, COL_T = 0, 1
COL_U, COL_V, COL_W, COL_ALTITUDE, COL_VALID = 2, 3, 4, 5, 6
COL_R = 2
COL_PHI, COL_THETA, COL_PSI = 2, 3, 4
COL_Z = 2
COL_TICK = 7
#: the device codes of column :data:`COL_DEVICE`
KIND_DVL, KIND_GYRO, KIND_ATT, KIND_DEPTH = 0.0, 1.0, 2.0, 3.0
#: a row saying "a sonar detection delivered in this tick" (column 1 its capture time, s; the
#: detection itself the driver's, handed to :func:`samples_of_rows` as ``frames``); not a
#: sensor's row
KIND_SONAR = 4.0

_NAN = math.nan
_dvl_sample = slot_maker(DvlSample)
_gyro_sample = slot_maker(GyroSample)
_attitude_sample = slot_maker(AttitudeSample)
_depth_sample = slot_maker(DepthSample)


def sample_row(s: Any) -> tuple | None:
    """The row of the sample ``s`` (a tuple of :data:`ROW_COLUMNS` floats), or None when a row
    cannot carry it exactly: a sample of another kind (a frame, the autopilot's state or text,
    a device's refusal), a gyro sample marked invalid (a row's gyro is valid), a DVL sample
    whose lock is not a plain bool, or an invalid one with a velocity or altitude that is a
    number (an invalid row's are NaN). :func:`sample_of_row` of the row is equal to ``s`` field
    by field, its floats to the bit."""
    typ = type(s)
    if typ is GyroSample:
        return (KIND_GYRO, s.t, s.r, 0.0, 0.0, 0.0, 0.0, 0.0) if s.valid is True else None
    if typ is DvlSample:
        if s.valid is True:
            return (KIND_DVL, s.t, s.u, s.v, s.w, s.altitude, 1.0, 0.0)
        if s.valid is False and s.u != s.u and s.v != s.v and s.w != s.w and s.altitude != s.altitude:
            return (KIND_DVL, s.t, _NAN, _NAN, _NAN, _NAN, 0.0, 0.0)
        return None
    if typ is AttitudeSample:
        return (KIND_ATT, s.t, s.phi, s.theta, s.psi, 0.0, 0.0, 0.0)
    if typ is DepthSample:
        return (KIND_DEPTH, s.t, s.z, 0.0, 0.0, 0.0, 0.0, 0.0)
    return None


def rows_of_samples(samples, rows: np.ndarray | None = None) -> tuple[np.ndarray, int] | None:
    """The rows of ``samples`` (:func:`sample_row` each), into ``rows`` (grown if short) or a
    new array.

    Parameters
    ----------
    samples : sequence of samples
    rows : ndarray, shape (n, ROW_COLUMNS), float64, optional
        Written ``rows[:m]`` when it has room for the ``m`` samples; else a new array of
        ``max(16, m)`` rows is made.

    Returns
    -------
    (ndarray, int) or None
        The rows and ``m``; None if a sample has no exact row (:func:`sample_row`: another
        kind, a gyro sample marked invalid, ...).
    """
    m = len(samples)
    if rows is None or rows.shape[0] < m:
        rows = np.zeros((max(16, m), ROW_COLUMNS))
    for j, s in enumerate(samples):
        r = sample_row(s)
        if r is None:
            return None
        rows[j] = r
    return rows, m


def sample_of_row(r: list) -> DvlSample | GyroSample | AttitudeSample | DepthSample:
    """The sample object of one row (a list of its :data:`ROW_COLUMNS` floats), as the
    simulator's sensors make it (a lost DVL's velocity and altitude NaN).

    Raises
    ------
    ValueError
        If the row's device code is not one of the four.
    """
    j = r[0]
    if j == KIND_GYRO:
        return _gyro_sample(r[1], r[2], True)
    if j == KIND_ATT:
        return _attitude_sample(r[1], r[2], r[3], r[4])
    if j == KIND_DEPTH:
        return _depth_sample(r[1], r[2])
    if j == KIND_DVL:
        if r[6]:
            return _dvl_sample(r[1], r[2], r[3], r[4], True, r[5])
        return _dvl_sample(r[1], _NAN, _NAN, _NAN, False, _NAN)
    raise ValueError(f"sample row of kind {j!r}: expected 0 (DVL), 1 (gyro), 2 (attitude) or "
                     f"3 (depth)")


def samples_of_rows(rows: np.ndarray, m: int,
                    depth: Callable[[list], DepthSample] | None = None, frames=()) -> list:
    """The sample objects of ``rows[:m]`` in their order (what the simulator's link polls for
    them; :func:`sample_of_row` each), a :data:`KIND_SONAR` row's the next of ``frames`` (the
    tick's delivered detections, in order), those no row marks after them.

    Parameters
    ----------
    rows : ndarray, shape (>= m, ROW_COLUMNS)
    m : int
    depth : callable, optional
        Makes the depth rows' samples from the row (a list of floats) instead: the simulator's
        depth rows left without the waves' dynamic head (``sim.sensors``).
    frames : sequence, optional
        The detections (``SonarDetection``) the tick's :data:`KIND_SONAR` rows mark, in order.

    Raises
    ------
    ValueError
        If a row's device code is not one of the four nor :data:`KIND_SONAR`, or a
        :data:`KIND_SONAR` row has no detection left in ``frames``.
    """
    frames = list(frames)
    samples: list = []
    append = samples.append
    for r in rows[:m].tolist():
        j = r[0]
        if j == KIND_GYRO:
            append(_gyro_sample(r[1], r[2], True))
        elif j == KIND_ATT:
            append(_attitude_sample(r[1], r[2], r[3], r[4]))
        elif j == KIND_DEPTH:
            append(_depth_sample(r[1], r[2]) if depth is None else depth(r))
        elif j == KIND_DVL:
            if r[6]:
                append(_dvl_sample(r[1], r[2], r[3], r[4], True, r[5]))
            else:
                append(_dvl_sample(r[1], _NAN, _NAN, _NAN, False, _NAN))   # no bottom lock
        elif j == KIND_SONAR:
            if not frames:
                raise ValueError(f"sample row of kind {KIND_SONAR} (a sonar detection at "
                                 f"{r[1]!r} s) without its detection")
            append(frames.pop(0))
        else:
            sample_of_row(r)               # (raises: the error names the code)
    return samples + frames
