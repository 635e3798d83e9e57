"""Fuzzing (hypothesis) at the device boundary: decodable records with absurd values.

For each codec, records whose framing and checksum are valid (written by our encoders, then
their numeric fields overwritten with extremes: 0, negative, 1e300, inf, NaN where the wire
type allows, and the type's own ends) go through the real driver over its real transport
(the DVL and the gyro on a pseudo-terminal, the Oculus head on TCP loopback, the Keller
33X polled on a pseudo-terminal), then every sample the driver hands on goes through an
engine tick (fusion and the wall detector). Shown: nothing raises, every record is either
handed on within its device's bounds or refused with a reason naming the field and the
bound (and alerted), the drivers' threads live on, and the detector's work stays bounded,
counted deterministically (samples searched, Hough cells, RANSAC hypothesis x point
tests; never a wall-clock time).

The bounds the test expects are written here from the data sheets (docs/PROTOCOLS.md §6),
not read from ``core.limits``: an independent statement of what each device can send.
"""
from __future__ import annotations

import contextlib
import math
import socket
import struct
from datetime import datetime

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.detect import fits, search
from core.drivers.depth import KellerDepthDriver
from core.drivers.dvl import DvlDriver
from core.drivers.gyro import GyroDriver
from core.drivers.sonar import OculusClient
from core.engine import Engine
from core.messages import DepthSample, DeviceRefusal, DvlSample, GyroSample, SonarFrame
from core.protocols import oculus as O
from core.protocols import pd0, pd6
from sim.virtual import OculusServer
from sim.virtual.keller import KellerSlave
from sim.virtual.pty import PtyDevice

from helpers import wait_for

pytestmark = pytest.mark.timeout(300)

FUZZ = settings(max_examples=80, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

INF, NAN = math.inf, math.nan
#: Float extremes every f64/f32 field is drawn from (with any float at all).
EXTREMES = [0.0, -0.0, -1.0, 1.0, 1e-300, -1e-300, 5e-324, 1e300, -1e300, INF, -INF, NAN,
            1e3, 1e4, 1e6, 1e10, 1e200]
floats = st.one_of(st.sampled_from(EXTREMES), st.floats(allow_nan=True, allow_infinity=True))


def ints(bits: int, signed: bool):
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    return st.one_of(st.sampled_from(sorted({lo, hi, 0, 1, lo + 1, hi - 1} | ({-1} if signed else set()))),
                     st.integers(lo, hi))


# ------------------------------------------------------------------------------------------
# the loop: an engine tick over what a driver handed on, with the detector's work counted
class QueueLink:
    """A disarmed :class:`core.link.Link` handing the engine the samples a driver drained."""

    armed = False

    def __init__(self) -> None:
        self.t, self.queue = 0.0, []

    def now(self) -> float:
        return self.t

    def poll(self) -> list:
        out, self.queue = self.queue, []
        return out

    def health(self) -> dict:
        return {}

    def arm(self) -> None:
        pass

    def disarm(self) -> None:
        pass

    def send_tau(self, tau) -> None:
        pass


class Work:
    """The detector's work, counted in its compiled kernels' inputs: samples the first-return
    search may visit, Hough accumulator cells, RANSAC point tests (hypotheses x points)."""

    def __init__(self) -> None:
        self.samples = self.cells = self.tests = 0

    @contextlib.contextmanager
    def counting(self):
        s0, h0, r0 = search._returns, fits._hough_votes, fits._ransac

        def s(img, c0, c1, *a):
            self.samples += img.shape[0] * (c1 - c0)
            return s0(img, c0, c1, *a)

        def h(p, cs, rho_lo, inv_drho, n_rho):
            self.cells += cs.shape[1] * n_rho
            return h0(p, cs, rho_lo, inv_drho, n_rho)

        def r(p, ij, tol):
            self.tests += ij.shape[1] * p.shape[0]
            return r0(p, ij, tol)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(search, "_returns", s)
            mp.setattr(fits, "_hough_votes", h)
            mp.setattr(fits, "_ransac", r)
            yield self


#: What one tick's detection may cost at most, whatever a frame says: the frame bound (4 Mi
#: samples), three Hough passes' worth of cells (coarse 86 x 2001 over 0-200 m, fine
#: 41 x 60), and 200 hypotheses x 2048 beams for each of the three RANSAC fits.
MAX_SAMPLES = 4 * 1024 * 1024
MAX_CELLS = 86 * 2001 + 41 * 60
MAX_TESTS = 3 * 200 * 2048


@pytest.fixture(scope="module")
def loop():
    link = QueueLink()
    eng = Engine(link)
    yield eng, link


def tick(loop, samples) -> tuple[Engine, Work]:
    """One engine tick over ``samples``; returns the engine and the detector's work."""
    eng, link = loop
    link.t += 0.05
    link.queue = [s for s in samples if not isinstance(s, SonarFrame)] + \
        [s for s in samples if isinstance(s, SonarFrame)]
    n_alerts = len(eng.alerts)
    with Work().counting() as w:
        eng.tick()
    assert w.samples <= MAX_SAMPLES and w.cells <= MAX_CELLS and w.tests <= MAX_TESTS
    refusals = [s for s in samples if isinstance(s, DeviceRefusal)]
    texts = [a["text"] for a in list(eng.alerts)[n_alerts:]]
    for r in refusals:  # every refusal handed on is an operator alert
        assert f"{r.device}: {r.text}" in texts
    return eng, w


def outcome(drv, before: int, timeout: float = 3.0) -> list:
    """Wait until the driver has handed on a sample or refused a record since ``before``
    refusals; return what it drained."""
    got: list = []
    assert wait_for(lambda: got.extend(drv.drain()) or bool(got) or drv.refused > before, timeout)
    got.extend(drv.drain())
    return got


# ------------------------------------------------------------------------------------------
# Oculus M-series over TCP
V1 = struct.Struct("<IIddddIBdHHIII")   # at 53
V2 = struct.Struct("<IIddddddddBdHH4IIII")  # at 89
FIRE = struct.Struct("<BBBBBdddd")  # at 16


@pytest.fixture(scope="module")
def oculus():
    head = OculusServer("127.0.0.1", 0)
    client = OculusClient("127.0.0.1", head.port, range_m=8.0, rate=10)
    assert wait_for(lambda: head.fire is not None and head.clients, 5.0)
    yield head, client
    client.close()
    head.close()


def send_raw(head: OculusServer, data: bytes) -> None:
    head.send_raw(data)


OCULUS_SANE = dict(freq=1.2e6, temp=15.0, pres=1.0, sos=1500.0, res=0.01, hdg=0.0, pitch=0.0, roll=0.0,
                   t0=0.0)


@st.composite
def oculus_pings(draw):
    """A SimplePingResult v1 or v2, 8- or 16-bit, with or without row gains, whose framing
    fields (sizes, offsets) are right; one field (or every one, or none) drawn from the
    extremes, the others as a head sends them."""
    version = draw(st.sampled_from([1, 2]))
    wild = draw(st.sampled_from([None, "all", "fire", "bearings", "shape", *OCULUS_SANE]))
    n_ranges, n_beams = 64, 64
    if wild in ("shape", "all"):
        n_ranges = draw(st.sampled_from([1, 2, 7, 64, 200, 1000]))
        n_beams = draw(st.sampled_from([1, 2, 16, 64, 512, 513, 600]))
    dtype = draw(st.sampled_from([np.uint8, np.uint16]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    img = rng.integers(0, 256 if dtype is np.uint8 else 65536, (n_ranges, n_beams)).astype(dtype)
    gain = np.ones(n_ranges, np.uint32) if draw(st.booleans()) else None
    ping = O.make_ping(img, np.zeros(n_beams), 0.01, version=version, row_gain=gain)
    b = bytearray(O.encode_simple_ping(ping))
    if wild in ("fire", "all"):
        flags = FIRE.unpack_from(b, 16)[4]
        keep = O.FLAG_SEND_GAIN | O.FLAG_16_BIT  # framing: the row stride
        flags = (draw(ints(8, False)) & ~keep) | (flags & keep)
        FIRE.pack_into(b, 16, draw(ints(8, False)), draw(ints(8, False)), draw(ints(8, False)),
                       draw(ints(8, False)), flags, draw(floats), draw(floats), draw(floats), draw(floats))
    f = {k: (draw(floats) if wild in (k, "all") else v) for k, v in OCULUS_SANE.items()}
    pid = draw(ints(32, False))
    status = draw(ints(32, False)) if wild == "all" else 0
    if version == 1:
        v = list(V1.unpack_from(b, 53))
        v[:9] = [pid, status, f["freq"], f["temp"], f["pres"], f["sos"],
                 draw(ints(32, False)) if wild in ("t0", "all") else 0, v[7], f["res"]]
        V1.pack_into(b, 53, *v)
        start = O.PING_V1_BEARINGS
    else:
        v = list(V2.unpack_from(b, 89))
        v[:12] = [pid, status, f["freq"], f["temp"], f["pres"], f["hdg"], f["pitch"],
                  f["roll"], f["sos"], f["t0"], v[10], f["res"]]
        V2.pack_into(b, 89, *v)
        start = O.PING_V2_BEARINGS
    kind = draw(st.sampled_from(["fan", "extreme", "random"])) if wild in ("bearings", "all") else "sane"
    if kind in ("fan", "sane"):  # a plausible fan, sometimes reaching past 90 deg
        half = draw(st.sampled_from([30.0, 65.0, 89.99, 90.01, 180.0, 327.0])) if kind == "fan" else 65.0
        cdeg = np.round(np.linspace(-half, half, n_beams) * 100).astype(np.int16)
    elif kind == "extreme":
        cdeg = np.array([draw(st.sampled_from([-32768, -9001, -9000, -1, 0, 1, 9000, 9001, 32767]))
                         for _ in range(n_beams)], np.int16)
    else:
        cdeg = rng.integers(-32768, 32768, n_beams).astype(np.int16)
    b[start:start + 2 * n_beams] = cdeg.astype("<i2").tobytes()
    return bytes(b), dict(f, pid=pid, n_ranges=n_ranges, n_beams=n_beams, cdeg=cdeg)


def oculus_should_refuse(f: dict) -> bool:
    """The M-series' bounds, from the data sheets: at most 512 beams; range resolution
    0.1 mm to 1 m and nRanges x resolution at most 200 m (M370s); frequency 100 kHz-4 MHz
    (375 kHz to 3 MHz made); sound speed 1350-1650 m/s; bearings within +-90 deg,
    increasing."""
    res = f["res"]
    if f["n_beams"] > 512 or not (1e-4 <= res <= 1.0) or not f["n_ranges"] * res <= 200.0:
        return True
    if not (1e5 <= f["freq"] <= 4e6) or not (1350.0 <= f["sos"] <= 1650.0):
        return True
    c = f["cdeg"].astype(int)
    return bool(np.any(np.abs(c) > 9000) or np.any(np.diff(c) <= 0))


@FUZZ
@given(oculus_pings())
def test_oculus_ping_with_any_values_is_framed_refused_or_bounded_and_the_tick_bounded(oculus, loop, case):
    head, client = oculus
    data, f = case
    frames0, refused0, errors0 = client.frames, client.refused, client.health.decode_errors
    send_raw(head, data)
    got = outcome(client, refused0)
    assert client._thread.is_alive()
    if oculus_should_refuse(f):
        assert client.refused == refused0 + 1 and client.frames == frames0
        assert client.health.decode_errors == errors0 + 1
        assert all(not isinstance(s, SonarFrame) for s in got)
        r = [s for s in got if isinstance(s, DeviceRefusal)]
        if r:  # the first refusal in a while is alerted at once, the rest counted
            assert r[0].device == "sonar" and f"Oculus ping {f['pid']}: " in r[0].text
            assert "out of bounds" in r[0].text or "more than" in r[0].text or \
                "not a finite number" in r[0].text or "must increase" in r[0].text
    else:
        fr = [s for s in got if isinstance(s, SonarFrame)]
        assert client.frames == frames0 + 1 and len(fr) == 1 and client.refused == refused0
        assert fr[0].range_max <= 200.0 and fr[0].bin_m == f["res"]
    tick(loop, got)


def test_the_issues_1e300_ping_is_refused_naming_the_ping_and_the_bound(oculus, loop):
    """Issue 19 point 2: rangeResolution 1e300 made the core exit on an OverflowError."""
    head, client = oculus
    ping = O.make_ping(np.full((100, 64), 90, np.uint8), np.radians(np.linspace(-30, 30, 64)), 1e300,
                       ping_id=4242)
    r0 = client.refused
    send_raw(head, O.encode_simple_ping(ping))
    assert wait_for(lambda: client.refused == r0 + 1, 3.0)
    assert "Oculus ping 4242: rangeResolution: 1e+300 is out of bounds [0.0001, 1] m" in \
        client.health.detail


# ------------------------------------------------------------------------------------------
# Teledyne RDI DVL on a pty: PD0 and PD6
@pytest.fixture(scope="module")
def dvl_pd0(tmp_path_factory):
    d = tmp_path_factory.mktemp("pd0")
    dev = PtyDevice(d / "dvl")
    drv = DvlDriver(str(d / "dvl"), fmt="pd0")
    assert wait_for(lambda: drv.port.connected)
    yield dev, drv
    drv.close()
    dev.close()


_T = datetime(2026, 12, 23, 22, 0, 0)
_PD0 = pd0.encode_pd0(pd0.build_ensemble(ensemble_number=7, time=_T, u=0.3, v=-0.1, w=0.02, ranges_m=3.0))
_PD0_ENS = pd0.decode_pd0(_PD0)


def _pd0_offsets(data: bytes) -> dict[int, int]:
    k = data[5]
    offs = struct.unpack_from(f"<{k}H", data, 6)
    return {struct.unpack_from("<H", data, o)[0]: o for o in offs}


PD0_FIELDS = ("beams", "ex", "sos", "depth", "hdg", "pitch", "roll", "temp", "ranges", "vel")


@st.composite
def pd0_ensembles(draw):
    """A ship-frame PD0 ensemble with a valid checksum; one field (or every one, or none) of
    the leaders and the bottom track drawn from its wire type's extremes, the others as
    the virtual DVL sends them."""
    b = bytearray(_PD0)
    off = _pd0_offsets(_PD0)
    fx, vl, bt = off[pd0.ID_FIXED], off[pd0.ID_VARIABLE], off[pd0.ID_BOTTOM]
    wild = draw(st.sampled_from([None, "all", *PD0_FIELDS]))

    def pick(name, strategy):
        return draw(strategy) if wild in (name, "all") else None
    sos0, depth0, hdg0, pitch0, roll0 = struct.unpack_from("<HHHhh", b, vl + 14)
    temp0 = struct.unpack_from("<h", b, vl + 26)[0]
    rng0 = list(struct.unpack_from("<4H", b, bt + 16))
    vel0 = list(struct.unpack_from("<4h", b, bt + 24))
    beams = pick("beams", ints(8, False))
    b[fx + 8] = b[fx + 8] if beams is None else beams
    ex = pick("ex", st.sampled_from([0b00000, 0b01000, 0b10111, 0b11111, 0xFF]))  # EX: frame
    b[fx + 25] = b[fx + 25] if ex is None else ex
    vals = {}
    for k, typ, v0 in (("sos", ints(16, False), sos0), ("depth", ints(16, False), depth0),
                       ("hdg", ints(16, False), hdg0), ("pitch", ints(16, True), pitch0),
                       ("roll", ints(16, True), roll0), ("temp", ints(16, True), temp0)):
        v = pick(k, typ)
        vals[k] = v0 if v is None else v
    struct.pack_into("<HHHhh", b, vl + 14, vals["sos"], vals["depth"], vals["hdg"], vals["pitch"], vals["roll"])
    struct.pack_into("<h", b, vl + 26, vals["temp"])
    rng = pick("ranges", st.lists(ints(16, False), min_size=4, max_size=4)) or rng0
    msb = pick("ranges", st.lists(st.sampled_from([0, 0, 0, 1, 255]), min_size=4, max_size=4)) or [0] * 4
    vel = pick("vel", st.lists(ints(16, True), min_size=4, max_size=4)) or vel0
    struct.pack_into("<4H4h", b, bt + 16, *rng, *vel)
    b[bt + 77:bt + 81] = bytes(msb)
    n = struct.unpack_from("<H", b, 2)[0]
    struct.pack_into("<H", b, n, pd0.checksum(b[:n]))
    vals.update(beams=b[fx + 8], ranges=[r + 65536 * m for r, m in zip(rng, msb)], vel=vel)
    return bytes(b), vals


def pd0_should_refuse(v: dict) -> bool:
    """An RDI DVL: 3-5 beams; velocity components (not -32768, "bad") within +-20 m/s;
    bottom ranges within 1000 m; heading 0-360 deg, pitch +-90, roll +-180; temperature
    -5-45 deg C; sound speed 1350-1650 m/s; depth at most 6000 m."""
    return (not 3 <= v["beams"] <= 5 or any(abs(x) > 20000 for x in v["vel"] if x != -32768)
            or any(r > 100000 for r in v["ranges"]) or v["hdg"] > 36000 or abs(v["pitch"]) > 9000
            or abs(v["roll"]) > 18000 or not -500 <= v["temp"] <= 4500 or not 1350 <= v["sos"] <= 1650
            or v["depth"] > 60000)


@FUZZ
@given(pd0_ensembles())
def test_pd0_ensemble_with_any_values_is_refused_or_bounded_and_the_tick_bounded(dvl_pd0, loop, case):
    dev, drv = dvl_pd0
    data, v = case
    r0 = drv.refused
    dev.write(data)
    got = outcome(drv, r0)
    assert drv.port._thread.is_alive()
    dvl = [s for s in got if isinstance(s, DvlSample)]
    if pd0_should_refuse(v):
        assert drv.refused == r0 + 1 and not dvl
    else:
        assert drv.refused == r0 and len(dvl) == 1
        s = dvl[0]
        if s.valid:  # rotated +-20 m/s components: |v| <= 20 sqrt(3)
            assert math.sqrt(s.u ** 2 + s.v ** 2 + s.w ** 2) <= 20.0 * math.sqrt(3) + 1e-9
        assert math.isnan(s.altitude) or 0.0 < s.altitude <= 1000.0
    tick(loop, got)


@pytest.fixture(scope="module")
def dvl_pd6(tmp_path_factory):
    d = tmp_path_factory.mktemp("pd6")
    dev = PtyDevice(d / "dvl")
    drv = DvlDriver(str(d / "dvl"), fmt="pd6")
    assert wait_for(lambda: drv.port.connected)
    yield dev, drv
    drv.close()
    dev.close()


PD6_NUMBERS = ["0", "-0", "-1", "1", "0.5", "1e300", "-1e300", "inf", "-inf", "nan", "1e-300",
               "99999", "-32768", "32767", "999999999999", "20000", "-20001", "360", "360.01",
               "1500", "1349", "46", "-6"]


@st.composite
def pd6_ensembles(draw):
    """A PD6 ensemble (:SA, :TS, :BI, :BS, :BE, :BD); one line's numbers (or every line's,
    or none) drawn from text extremes ("nan", "inf", "1e300", beyond the mm/s field), the
    others as a DVL sends them."""
    num = st.one_of(st.sampled_from(PD6_NUMBERS), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                    st.integers(-10**12, 10**12).map(str))
    inum = st.one_of(st.sampled_from(["0", "-1", "-32768", "32767", "20000", "-20001", "999999999999"]),
                     st.integers(-10**12, 10**12).map(str))
    wild = draw(st.sampled_from([None, "all", "sa", "ts", "bi", "bs", "be", "bd"]))

    def line(tag, strategy, sane):
        return [draw(strategy) for _ in sane] if wild in (tag, "all") else sane
    sa = line("sa", num, ["-1.5", "2.0", "90.5"])
    ts = line("ts", num, ["35.0", "15.0", "3.0", "1500.0"])
    bi = line("bi", inum, ["120", "-40", "5", "0"])
    bs = line("bs", inum, ["-40", "120", "-5"])
    be = line("be", inum, ["100", "60", "5"])
    bd = line("bd", num, ["0.0", "0.0", "0.0", "3.2", "0.0"])
    text = (f":SA,{sa[0]},{sa[1]},{sa[2]}\r\n:TS,26122322000000,{ts[0]},{ts[1]},{ts[2]},{ts[3]},0\r\n"
            f":BI,{','.join(bi)},A\r\n:BS,{','.join(bs)},A\r\n:BE,{','.join(be)},A\r\n:BD,{','.join(bd)}\r\n")
    return text.encode("ascii")


def _in(x: float, lo: float, hi: float) -> bool:
    return math.isfinite(x) and lo <= x <= hi


def pd6_sample_is_bounded(ens: pd6.Pd6Ensemble) -> bool:
    """The same bounds as PD0's, on what PD6 decodes (velocity lines that did not decode are
    absent): velocities +-20 m/s, ranges within 1000 m, :SA and :TS within theirs."""
    for tag in ("bi", "bs", "be"):
        vel = getattr(ens, tag)
        if vel is not None and any(abs(c) > 20000 for c in vel.components_mm_s if c != -32768):
            return False
    if ens.bd is not None and ens.bd.range not in (0, -32768) and not _in(ens.bd.range, 0.0, 1000.0):
        return False
    if ens.sa is not None and not (_in(ens.sa.heading_deg, 0, 360) and _in(ens.sa.pitch_deg, -90, 90)
                                   and _in(ens.sa.roll_deg, -180, 180)):
        return False
    return ens.ts is None or (_in(ens.ts.temperature, -5, 45) and _in(ens.ts.speed_of_sound, 1350, 1650)
                              and _in(ens.ts.depth, -10, 6000))


@FUZZ
@given(pd6_ensembles())
def test_pd6_ensemble_with_any_values_is_refused_or_bounded_and_the_tick_bounded(dvl_pd6, loop, data):
    dev, drv = dvl_pd6
    ens = pd6.Pd6Stream().feed(data)
    assert len(ens) == 1  # the reference: what the codec decodes of it, bounds aside
    r0 = drv.refused
    dev.write(data)
    got = outcome(drv, r0)
    assert drv.port._thread.is_alive()
    dvl = [s for s in got if isinstance(s, DvlSample)]
    if pd6_sample_is_bounded(ens[0]):
        assert drv.refused == r0 and len(dvl) == 1
    else:
        assert drv.refused == r0 + 1 and not dvl
    tick(loop, got)


# ------------------------------------------------------------------------------------------
# KVH DSP-3000 on a pty
@pytest.fixture(scope="module")
def gyro(tmp_path_factory):
    d = tmp_path_factory.mktemp("gyro")
    dev = PtyDevice(d / "gyro")
    drv = GyroDriver(str(d / "gyro"))
    assert wait_for(lambda: drv.port.connected)
    yield dev, drv
    drv.close()
    dev.close()


GYRO_TEXT = ["0", "-0.000001", "375.000000", "375.000001", "-375.000001", "1e300", "-1e300", "1e-300",
             "99999999999999", "-9999999.999999", "inf", "nan", "1e308", "123.456789"]


@FUZZ
@given(st.one_of(st.sampled_from(GYRO_TEXT), st.floats(-1e14, 1e14).map(lambda x: f"{x:.6f}"[:15])),
       st.booleans())
def test_dsp3000_record_with_any_value_is_refused_or_bounded_and_the_tick_bounded(gyro, loop, text, valid):
    dev, drv = gyro
    rec = f"{text:>15}   {'1' if valid else '0'}\r\n".encode("ascii")
    try:
        value = float(text)
    except ValueError:
        value = NAN
    if len(rec) != 21 or not math.isfinite(value):
        return  # not a decodable record (the decoders' own fuzzing covers it)
    r0 = drv.refused
    dev.write(rec)
    got = outcome(drv, r0)
    assert drv.port._thread.is_alive()
    g = [s for s in got if isinstance(s, GyroSample)]
    if valid and abs(value) > 375.0:  # the DSP-3000's input rate: +-375 deg/s
        assert drv.refused == r0 + 1 and not g
        assert "DSP-3000 record: rate" in drv.health.detail
    else:
        assert drv.refused == r0 and len(g) == 1
        assert not valid or abs(g[0].r) <= math.radians(375.0)
    tick(loop, got)


# ------------------------------------------------------------------------------------------
# Keller 33X polled on a pty (f32 on the wire: 1e300 cannot be sent, its inf can)
F32_MAX = struct.unpack(">f", b"\x7f\x7f\xff\xff")[0]


class RawKeller(KellerSlave):
    """The virtual 33X, its F73 replies written raw (our encoder refuses inf and NaN; the
    wire's f32 carries them, so a broken transmitter can send them)."""

    def _reply(self, req):
        K = self.K
        if req.function == K.F73_READ_FLOAT and self.initialised and req.address == self.address:
            v = self.p1_bar() if req.channel == K.CH_P1 else self.temperature_c()
            return K._frame(bytes([req.address, K.F73_READ_FLOAT]) + struct.pack(">f", v) + b"\x00")
        return super()._reply(req)


@pytest.mark.parametrize("p1_bar, temp_c, refused", [
    (1.2, 20.0, False), (0.0, 20.0, True), (-1.0, 20.0, True), (INF, 20.0, True), (-INF, 20.0, True),
    (NAN, 20.0, True), (F32_MAX, 20.0, True), (1000.5, 20.0, True), (0.5, 20.0, True),  # 0.5 bar: -5.2 m
    (1100.0, 20.0, True),
    (999.0, 20.0, False), (1.2, INF, True), (1.2, NAN, True), (1.2, -41.0, True), (1.2, 121.0, True)])
def test_keller_reply_with_any_value_is_refused_or_bounded_and_the_tick_bounded(tmp_path, loop, p1_bar,
                                                                                temp_c, refused):
    dev = PtyDevice(tmp_path / "depth")
    slave = RawKeller(dev, lambda: p1_bar, lambda: temp_c)
    drv = KellerDepthDriver(str(tmp_path / "depth"), poll_hz=50.0, tob1_every=1)
    try:
        assert wait_for(lambda: drv.health.count + drv.refused >= 3, 5.0)  # P1 and TOB1 polled
        got = drv.drain()
        assert drv._poller.is_alive() and drv.port._thread.is_alive()
        depth = [s for s in got if isinstance(s, DepthSample)]
        if refused:
            assert drv.refused >= 1 and any(isinstance(s, DeviceRefusal) for s in got)
            assert "Keller reply from address 1: " in drv.health.detail
            assert all(-5.0 <= s.z <= 11000.0 for s in depth)
        else:
            assert drv.refused == 0 and depth
            want = (p1_bar - 1.01325) * 1e5 / (998.0 * 9.80665)
            assert depth[-1].z == pytest.approx(want, rel=1e-6)
            assert drv.temperature_c == pytest.approx(temp_c)
        tick(loop, got)
    finally:
        drv.close()
        slave.close()
        dev.close()


# ------------------------------------------------------------------------------------------
def test_a_refusing_device_alerts_at_once_then_at_most_every_10_s_with_the_count(gyro, loop):
    from core.drivers import REFUSAL_ALERT_S
    dev, drv = gyro
    drv._refused_alert_t = -math.inf
    r0 = drv.refused
    bad = f"{'1e300':>15}   1\r\n".encode("ascii")
    for k in range(5):
        dev.write(bad)
        assert wait_for(lambda: drv.refused == r0 + k + 1, 3.0)
    got = drv.drain()
    refusals = [s for s in got if isinstance(s, DeviceRefusal)]
    assert len(refusals) == 1 and refusals[0].device == "gyro"
    assert refusals[0].text.startswith("refused DSP-3000 record: rate: 1e+300 is out of bounds [-375, 375] deg/s")
    drv._refused_alert_t -= REFUSAL_ALERT_S  # as if 10 s went by
    dev.write(bad)
    assert wait_for(lambda: drv.refused == r0 + 6, 3.0)
    later = [s for s in drv.drain() if isinstance(s, DeviceRefusal)]
    assert len(later) == 1 and later[0].text.endswith("(5 refused since the last alert)")
    eng, _ = tick(loop, refusals + later)
    assert any(a["text"].startswith("gyro: refused DSP-3000 record: rate") for a in eng.alerts)


def test_a_refusal_is_recorded_as_an_input_and_replays_as_the_same_alert(tmp_path):
    """A recording keeps the driver's refusal (/sonarservo/in/refused) among the tick's
    inputs; the replayed engine alerts on it as the live one did."""
    from tools.replay import load_inputs, replay
    from core.recording.writer import McapRecorder
    link = QueueLink()
    rec = McapRecorder(str(tmp_path / "r.mcap"), lossless=True)
    refusal = DeviceRefusal(0.05, "sonar", "refused Oculus ping 7: rangeResolution: 1e+300 is out of bounds "
                                           "[0.0001, 1] m (no imaging sonar bins finer than 0.1 mm or coarser than 1 m)")
    try:
        eng = Engine(rec.tap(link), recorder=rec)
        rec.attach(eng, {"test": "refusal"})
        for k in range(4):
            link.t = 0.05 * (k + 1)
            link.queue = [refusal] if k == 1 else []
            eng.tick()
    finally:
        rec.close()
    live = [a["text"] for a in eng.alerts if a["text"].startswith("sonar: refused")]
    assert live == [f"sonar: {refusal.text}"]
    inp = load_inputs(tmp_path / "r.mcap")
    got = [s for tk in inp.ticks for s in tk.samples]
    assert got == [refusal]
    assert replay(inp)["exact"]
    again = QueueLink()  # the recorded inputs, tick by tick, into a fresh engine
    eng2 = Engine(again)
    for tk in inp.ticks:
        again.t, again.queue = tk.t, list(tk.samples)
        eng2.tick()
    assert [a["text"] for a in eng2.alerts if a["text"].startswith("sonar: refused")] == live


def test_a_glf_replay_refuses_the_image_outside_the_gemini_and_plays_the_rest(tmp_path):
    import dataclasses

    from core.drivers.sonar import GlfSource
    from core.protocols import glf
    img = np.zeros((100, 32), np.uint8)
    img[60:63] = 200
    good = glf.make_glf_image(img, np.linspace(-0.5, 0.5, 32), 0.03, time=100.0)
    bad = dataclasses.replace(good, time=100.01, sound_speed=5000.0)  # f32 on the wire
    path = glf.write_glf(tmp_path / "s.glf", [good, bad, dataclasses.replace(good, time=100.02)])
    src = GlfSource(str(path))
    try:
        assert wait_for(lambda: src.frames == 2 and src.refused == 1, 3.0)
        got = src.drain()
    finally:
        src.close()
    assert [type(s).__name__ for s in got] == ["SonarFrame", "DeviceRefusal", "SonarFrame"]
    assert got[1].text.startswith(f"refused {path} image 1: GLF image at 100.010 s: sound speed: 5000 "
                                  "is out of bounds [1350, 1650] m/s")
    assert src.health.decode_errors == 1
