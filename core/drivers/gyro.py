"""KVH DSP-3000 fibre-optic gyro over serial (docs/PROTOCOLS.md §2).

At every (re)open the driver sends the rate-mode command three times (``RRR``: the gyro can
miss a byte), then decodes the 21-byte ASCII records with :class:`core.protocols.dsp3000.
Dsp3000Stream`, stamping each on arrival. ``sign`` maps the gyro's sense to the body z axis
(+1: clockwise seen from above positive, as r in NED).
"""
from __future__ import annotations

from core.drivers.serial_port import SerialPort, StreamingSerialDevice
from core.messages import GyroSample
from core.protocols.dsp3000 import Dsp3000Stream, GyroRecord, encode_command, to_gyro_sample
from core.validate import choice


class GyroDriver(StreamingSerialDevice):
    """DSP-3000 100 Hz ASCII gyro.

    Parameters
    ----------
    path : str
        Serial device path.
    baud : int
        38400 for the 100 Hz variant.
    sign : float
        +1 or -1 (mounting; calibrate by turning the vehicle).
    stale_s : float
        Stale after this long without a valid record, s (10 records at 100 Hz by default).
    """

    name = "gyro"

    def __init__(self, path: str, baud: int = 38400, sign: float = 1.0, stale_s: float = 0.1,
                 **kw) -> None:
        self.sign = float(choice("gyro.sign", sign, (1, -1)))
        super().__init__(path, baud, stale_s, **kw)

    def _new_stream(self) -> Dsp3000Stream:
        return Dsp3000Stream()

    def _on_open(self, port: SerialPort) -> None:
        port.write(encode_command("R"))  # rate mode, sent three times

    def _convert(self, rec: GyroRecord, t: float) -> GyroSample:
        return to_gyro_sample(rec, t, self.sign)
