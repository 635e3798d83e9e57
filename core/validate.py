"""Validators of operator parameters and file values: the one home of every check.

Each validator takes the key (the name the operator or the file used) and the value, and
returns the value in its canonical type or raises :class:`ParameterError` with a one-line
message that starts with the key: ``x_d: '3.1' is not a number``,
``kx: 7 is out of bounds (0, 5]``. Files wrap that message with the file and table
(``scenario.toml: [gains] kx: ...``), see :func:`core.linkfile.load_linkfile`,
:func:`sim.scenario.load_scenario`, :func:`core.defaults.apply_defaults`.

Numbers are real numbers: ``int`` or ``float`` (numpy's too), finite; a bool or a string is
refused. Text typed at an edge (a console entry, a command-line flag) is converted by
:func:`parse_number` first, which is the only place a string becomes a number.
"""
from __future__ import annotations

import math
import re
from typing import Any, Iterable

import numpy as np

_REAL = (int, float, np.integer, np.floating)
_BOOL = (bool, np.bool_)


class ParameterError(ValueError):
    """A value that cannot be used; the message names the key and says why."""


def _shown(value: Any) -> str:
    """The value as the message shows it: its repr, cut to 40 characters (a file may hold a
    400-digit integer or a megabyte string)."""
    r = repr(value)
    return r if len(r) <= 40 else r[:37] + "..."


def number(key: str, value: Any) -> float:
    """A finite real number as float (not a bool, not a string, not NaN or inf)."""
    if isinstance(value, _BOOL) or not isinstance(value, _REAL):
        raise ParameterError(f"{key}: {_shown(value)} is not a number")
    try:
        v = float(value)
    except OverflowError:  # an int beyond the float range (TOML integers have no limit)
        raise ParameterError(f"{key}: {_shown(value)} is not a finite number") from None
    if not math.isfinite(v):
        raise ParameterError(f"{key}: {_shown(value)} is not a finite number")
    return v


def _bounds_text(lo: float, hi: float, lo_open: bool, hi_open: bool, unit: str) -> str:
    u = f" {unit.strip()}" if unit.strip() else ""
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}{u}"


def bounded(key: str, value: Any, lo: float, hi: float, lo_open: bool = False, unit: str = "",
            *, hi_open: bool = False) -> float:
    """A finite number in ``[lo, hi]``; ``lo_open`` / ``hi_open`` exclude that end.

    Message: ``key: v is out of bounds [lo, hi] unit`` (``(`` / ``)`` for an open end).
    """
    v = number(key, value)
    ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        raise ParameterError(f"{key}: {v:g} is out of bounds "
                             f"{_bounds_text(lo, hi, lo_open, hi_open, unit)}")
    return v


def positive(key: str, value: Any, unit: str = "") -> float:
    """A finite number > 0."""
    v = number(key, value)
    if not v > 0.0:
        u = f" {unit.strip()}" if unit.strip() else ""
        raise ParameterError(f"{key}: {v:g} is not > 0{u}")
    return v


def integer(key: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """A whole number (an int, or a float with no fraction) in ``[lo, hi]`` when given."""
    if isinstance(value, _BOOL) or not isinstance(value, _REAL):
        raise ParameterError(f"{key}: {_shown(value)} is not an integer")
    v = number(key, value)
    if v != int(v):
        raise ParameterError(f"{key}: {_shown(value)} is not an integer")
    n = int(value) if isinstance(value, (int, np.integer)) else int(v)
    if (lo is not None and n < lo) or (hi is not None and n > hi):
        lo_t = "-inf" if lo is None else f"{lo:d}"
        hi_t = "inf" if hi is None else f"{hi:d}"
        raise ParameterError(f"{key}: {n} is out of bounds [{lo_t}, {hi_t}]")
    return n


def flag(key: str, value: Any) -> bool:
    """A bool (true or false; not 0 or 1)."""
    if not isinstance(value, _BOOL):
        raise ParameterError(f"{key}: {_shown(value)} is not true or false")
    return bool(value)


def text(key: str, value: Any, nonempty: bool = False) -> str:
    """A string; with ``nonempty`` one that is not empty or blank (a port, a host, a path)."""
    if not isinstance(value, str):
        raise ParameterError(f"{key}: {_shown(value)} is not a string")
    if nonempty and not value.strip():
        raise ParameterError(f"{key}: {_shown(value)} is empty")
    return value


def vector(key: str, value: Any, n: int) -> tuple[float, ...]:
    """``n`` finite numbers (a list or tuple, not a string) as a tuple of float; an element's
    message names it ``key[i]``."""
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, np.ndarray)):
        raise ParameterError(f"{key}: expected a sequence of {n} numbers, got {_shown(value)}")
    if len(value) != n:
        raise ParameterError(f"{key}: expected {n} numbers, got {len(value)}")
    return tuple(number(f"{key}[{i}]", x) for i, x in enumerate(value))


def choice(key: str, value: Any, options: Iterable[Any]) -> Any:
    """One of ``options`` (compared with ``==``, so 2 and 2.0 are the same number)."""
    opts = tuple(options)
    if isinstance(value, _BOOL) or value not in opts:
        raise ParameterError(f"{key}: {_shown(value)} is not one of {', '.join(repr(o) for o in opts)}")
    return value


def parse_number(key: str, value: Any) -> float:
    """A number typed as text at an edge (console entry, flag): a string is converted
    (surrounding blanks ignored), anything else must already be a number; then as
    :func:`number`."""
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise ParameterError(f"{key}: {_shown(value)} is not a number") from None
    return number(key, value)


def writable_file(key: str, path: Any) -> str:
    """A path an output can be written to, checked before the work that produces it (an
    unwritable ``--csv`` used to be reported only after the run): a file that is not a
    directory, in a directory that exists, writable where it or its directory exists."""
    import os
    p = text(key, path, nonempty=True)
    parent = os.path.dirname(os.path.abspath(p))
    if os.path.isdir(p):
        raise ParameterError(f"{key}: {p!r} is a directory")
    if not os.path.isdir(parent):
        raise ParameterError(f"{key}: cannot write {p!r}: no directory {parent!r}")
    if not os.access(p if os.path.exists(p) else parent, os.W_OK):
        raise ParameterError(f"{key}: cannot write {p!r}: permission denied")
    return p


def frame_every(key: str, value: Any) -> int:
    """How often a recording keeps a sonar frame: every Nth, a whole number >= 0 (1 = every
    frame, the default; 0 = none). Text typed at an edge (a flag) is parsed here."""
    if isinstance(value, str):
        try:
            value = int(value.strip())
        except ValueError:
            raise ParameterError(f"{key}: {_shown(value)} is not a whole number "
                                 "(every Nth frame; 0 = none)") from None
    return integer(key, value, 0, None)


# ---------------------------------------------------------------------------- messages
#: a JSON string (its escapes included), or an unterminated one to the end of the text
_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"?', re.S)
#: every byte but the four brackets (deleted by ``bytes.translate``)
_NOT_BRACKETS = bytes(b for b in range(256) if b not in b"[]{}")
#: an opening bracket -> +1, a closing one -> -1 (as int8)
_BRACKET_STEP = bytes.maketrans(b"[{]}", b"\x01\x01\xff\xff")


def json_nesting_exceeds(body: bytes, limit: int) -> bool:
    """Whether the JSON text ``body`` nests arrays and objects more than ``limit`` deep.

    Read before the text is decoded, so that a hostile message (``[`` a thousand times) is
    refused for what it is without the decoder building and unwinding a thousand lists. The
    depth is the largest count of ``[`` and ``{`` open at once, brackets inside strings (their
    escapes read as JSON reads them; an unterminated string runs to the end) not counted; a
    closing bracket closes whichever is open (a mismatch is the decoder's to refuse). Any text
    the decoder would nest deeper than ``limit`` is found, whatever follows the point where
    it does; a text with no more than ``limit`` opening brackets is answered by counting them.

    Parameters
    ----------
    body : bytes
        The message as received (UTF-8 JSON; no byte of a multi-byte UTF-8 character is a
        bracket or a quote).
    limit : int
        The deepest nesting allowed (>= 0).

    Returns
    -------
    bool
        True when some point of ``body`` is inside more than ``limit`` arrays and objects.
    """
    if body.count(b"[") + body.count(b"{") <= limit:
        return False
    if b'"' in body:
        body = _JSON_STRING.sub(b"", body)
    steps = body.translate(_BRACKET_STEP, _NOT_BRACKETS)
    if len(steps) <= limit:
        return False
    if steps[:limit + 1] == b"\x01" * (limit + 1):   # opened limit + 1 deep at once
        return True
    return int(np.frombuffer(steps, np.int8).cumsum(dtype=np.int64).max()) > limit


# ---------------------------------------------------------------------------- command-line options
def _expected(kind: type, lo: float | None, hi: float | None, lo_open: bool, hi_open: bool, unit: str) -> str:
    u = f" {unit.strip()}" if unit.strip() else ""
    noun = "an integer" if kind is int else "a number"
    if lo is not None and hi is not None:
        return f"{noun} in {_bounds_text(lo, hi, lo_open, hi_open, unit)}"
    if lo is not None:
        return f"{noun} {'>' if lo_open else '>='} {lo:g}{u}"
    if hi is not None:
        return f"{noun} {'<' if hi_open else '<='} {hi:g}{u}"
    return f"{noun}{u}"


def option(kind: type = float, lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
           hi_open: bool = False, unit: str = ""):
    """An ``argparse`` type for a numeric command-line option: an integer (``kind=int``) or a
    finite number in the bounds given (``lo_open`` / ``hi_open`` exclude that end). Its errors
    say what was typed, what is wrong and what is expected; :class:`OptionParser` puts the
    option's name in front, one line: ``--seed: -1 is negative; expected an integer >= 0``,
    ``--speed: 'fast' is not a number; expected a number in (0, 1000]``,
    ``--duration: 0 is out of bounds (0, 86400] s``.
    """
    import argparse
    expected = _expected(kind, lo, hi, lo_open, hi_open, unit)

    def conv(text: str):
        s = str(text).strip()
        if kind is int:
            try:
                v = int(s)
            except ValueError:
                raise argparse.ArgumentTypeError(f"{_shown(text)} is not an integer; expected {expected}") from None
            if lo is not None and (v <= lo if lo_open else v < lo):
                why = "is negative" if lo == 0 and v < 0 else f"is less than {lo:g}" if v < lo else f"is not > {lo:g}"
                raise argparse.ArgumentTypeError(f"{v} {why}; expected {expected}")
            if hi is not None and (v >= hi if hi_open else v > hi):
                raise argparse.ArgumentTypeError(f"{v} is more than {hi:g}; expected {expected}")
            return v
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{_shown(text)} is not a number; expected {expected}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{s} is not a finite number; expected {expected}")
        if (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and (v >= hi if hi_open else v > hi)):
            if lo is not None and hi is not None:
                raise argparse.ArgumentTypeError(f"{v:g} is out of bounds {_bounds_text(lo, hi, lo_open, hi_open, unit)}")
            why = "is negative" if lo == 0 and v < 0 else "is too small" if lo is not None else "is too large"
            raise argparse.ArgumentTypeError(f"{v:g} {why}; expected {expected}")
        return v
    conv.__name__ = "integer" if kind is int else "number"
    return conv


def _option_parser_class():
    import argparse
    import re
    import sys

    import textwrap

    class Formatter(argparse.HelpFormatter):
        """argparse's help, its lines never broken at a hyphen (``tank-circuit``, ``--record-frames``)."""

        def _split_lines(self, text, width):  # noqa: D102 - argparse's hook
            return textwrap.wrap(self._whitespace_matcher.sub(" ", text).strip(), width,
                                 break_on_hyphens=False)

    class OptionParser(argparse.ArgumentParser):
        """``argparse`` with one-line errors, exit status 2: ``PROG: --seed: -1 is negative;
        expected an integer >= 0`` (argparse's own prints the usage and ``argument --seed:``)."""

        def __init__(self, *args, **kw):
            kw.setdefault("formatter_class", Formatter)
            super().__init__(*args, **kw)

        def error(self, message: str):  # noqa: D102 - argparse's hook
            text = re.sub(r"^argument ([^:]+): ", r"\1: ", str(message).strip().splitlines()[0])
            print(f"{self.prog}: {text}", file=sys.stderr)
            raise SystemExit(2)
    return OptionParser


#: ``argparse.ArgumentParser`` with one-line errors naming the option (:func:`option`)
OptionParser = _option_parser_class()
