"""The Keller driver takes only the reply to its request (safety review 20, finding 4).

The driver matched a reply by its function code alone: an F73 reply does not say its
channel, so a TOB1 reply that came after its ``reply_timeout_s`` answered the next P1
request (15 deg C read as 15 bar: a depth of 142.91 m, stamped at its arrival), and replies
from another bus address were taken as the transmitter's (30 depths from address 2 while
polling address 1). Now each reply is checked against the request (its function and address,
``core.protocols.keller.reply_mismatch``: another's refused, counted, named), and after a
timeout the driver listens one more reply time before its next request, discarding (counted,
named) whatever comes. Over a real pty (the virtual vehicle's ``PtyDevice``) with the
virtual transmitter, slowed or answering from another address.
"""
from __future__ import annotations

import dataclasses
import time

from core.drivers.depth import KellerDepthDriver
from core.protocols import keller as K
from sim.virtual import KellerSlave, PtyDevice
from test_drivers import wait_for

P1_BAR = 1.51325   # 0.5 bar over the air: ~5.1 m


class SlowTob1(KellerSlave):
    """Answers a TOB1 request ``delay`` s late, holding the line meanwhile (a slow converter:
    the next request is answered after it)."""

    delay = 0.0

    def _reply(self, req):
        if req.function == K.F73_READ_FLOAT and req.channel == K.CH_TOB1 and self.initialised:
            time.sleep(self.delay)
        return super()._reply(req)


class OtherAddress(KellerSlave):
    """Answers the driver's address 1 as address 2 would (another transmitter on the bus)."""

    def _reply(self, req):
        return super()._reply(dataclasses.replace(req, address=2) if req.address == 1 else req)


def _fly(tmp_path, slave_cls, **slave_kw):
    dev = PtyDevice(tmp_path / "depth")
    slave = slave_cls(dev, p1_bar=lambda: P1_BAR, temperature_c=lambda: 15.0, **slave_kw)
    return dev, slave


def _named(drv) -> list[str]:
    """Every detail the driver's health is told from now on (its ``detail`` keeps the last)."""
    said, add = [], drv.health.add_errors
    drv.health.add_errors = lambda n, detail="": (said.append(detail), add(n, detail))
    return said


def test_a_tob1_reply_after_its_timeout_is_discarded_not_taken_as_a_depth(tmp_path):
    """The TOB1 reply 0.13 s after its request, the timeout 0.1 s: before the mend it answered
    the next P1 request (142.9 m); now it is discarded in the quiet after the timeout, named,
    and every depth taken is P1's."""
    SlowTob1.delay = 0.13
    dev, slave = _fly(tmp_path, SlowTob1, address=2)
    drv = KellerDepthDriver(str(tmp_path / "depth"), address=2, poll_hz=10.0, tob1_every=2,
                            reply_timeout_s=0.1)
    said = _named(drv)
    try:
        got = []
        assert wait_for(lambda: got.extend(drv.drain()) or drv.late_replies >= 3, 5.0), (
            drv.late_replies, drv.timeouts)
        got.extend(drv.drain())
        depths = [s.z for s in got if type(s).__name__ == "DepthSample"]
        assert len(depths) >= 5, depths
        assert max(depths) - min(depths) < 1e-6 and abs(depths[0] - 5.11) < 0.01, sorted(set(depths))
        assert drv.timeouts >= 3 and drv.foreign_replies == 0
        assert "late reply to 0x49 from address 2 discarded (after its 0.10 s)" in said, said
        assert "no reply to 0x49 within 0.10 s" in said, said
    finally:
        drv.close()
        slave.close()
        dev.close()


def test_replies_from_another_address_are_refused_and_named(tmp_path):
    """Polling address 1, the replies come from address 2: before the mend 30 depths taken in
    3 s; now none (refused, counted, named), the transmitter never initialised."""
    dev, slave = _fly(tmp_path, OtherAddress, address=2)
    drv = KellerDepthDriver(str(tmp_path / "depth"), address=1, poll_hz=20.0, reply_timeout_s=0.05)
    said = _named(drv)
    try:
        assert wait_for(lambda: drv.foreign_replies >= 3, 3.0), drv.foreign_replies
        assert "Keller reply refused: from address 2, request was to 1" in said, said
        assert not drv.initialised and drv.health.count == 0
        assert [s for s in drv.drain() if type(s).__name__ == "DepthSample"] == []
    finally:
        drv.close()
        slave.close()
        dev.close()


def test_reply_mismatch_names_function_and_address():
    req = K.encode_f73_request(1, K.CH_P1)
    assert K.reply_mismatch(1, K.F73_READ_FLOAT, req) is None
    assert K.reply_mismatch(2, K.F73_READ_FLOAT, req) == (0, "from address 2, request was to 1")
    assert K.reply_mismatch(1, K.F48_INIT, req) == (1, "answers function 0x30, request was 0x49")
    assert K.reply_mismatch(7, K.F73_READ_FLOAT, K.encode_f73_request(250, K.CH_P1)) is None
