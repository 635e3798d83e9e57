"""Teledyne RDI DVL over serial, PD0 binary or PD6 ASCII (docs/PROTOCOLS.md §1).

The driver only listens: the DVL is expected to be set up to ping on its own (``CF11110``,
``CS``). Each ensemble is converted to a body-frame :class:`DvlSample` by the codec's
``to_dvl_sample`` with the mounting rotation ``mounting_deg`` (yaw of the DVL's forward axis
from body x, clockwise positive), stamped on arrival.
"""
from __future__ import annotations

import importlib

from core.drivers.serial_port import StreamingSerialDevice
from core.messages import DvlSample
from core.validate import choice, number

FORMATS = ("pd0", "pd6")


class DvlDriver(StreamingSerialDevice):
    """Streaming DVL.

    Parameters
    ----------
    path : str
        Serial device path.
    baud : int
        As set by the DVL's ``CB`` command (Pathfinder factory 115200).
    fmt : {"pd0", "pd6"}
        Output format the DVL is set to.
    mounting_deg : float
        DVL yaw mounting, deg.
    stale_s : float
        Stale after this long without a valid bottom-track sample, s.
    """

    name = "dvl"

    def __init__(self, path: str, baud: int = 115200, fmt: str = "pd0", mounting_deg: float = 0.0,
                 stale_s: float = 1.0, **kw) -> None:
        choice("dvl.format", fmt, FORMATS)
        try:
            self.codec = importlib.import_module(f"core.protocols.{fmt}")
        except ImportError as e:
            raise ValueError(f"dvl: format {fmt!r} has no codec (core.protocols.{fmt}: {e})") from e
        self.fmt = fmt
        self.mounting_deg = number("dvl.mounting_deg", mounting_deg)
        super().__init__(path, baud, stale_s, **kw)

    def _new_stream(self):
        return self.codec.Pd0Stream() if self.fmt == "pd0" else self.codec.Pd6Stream()

    def _convert(self, ens, t: float) -> DvlSample:
        return self.codec.to_dvl_sample(ens, t, mounting_deg=self.mounting_deg)
