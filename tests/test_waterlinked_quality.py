"""The Water Linked DVL's own quality figures (safety review of session 16, finding 4).

A report with ``velocity_valid`` used to pass at full weight whatever its figure of merit,
covariance, beams, time and status said (a fom of 1e300, a variance of -1, all four beams
invalid, a time of -5 ms). :func:`core.protocols.waterlinked.to_dvl_sample` now refuses a valid
report whose fom is beyond ``core.limits.WATERLINKED_FOM`` (0.05 m/s), whose covariance has an
entry not finite or a variance < 0 or beyond 0.05^2 (m/s)^2, with fewer than three valid beams
(where the report lists them), or whose ``time`` is not finite and >= 0; the refusal names the
field, the value, the bound and the status bits set. The drivers drop it (a dropout: no
velocity), count it in the link's health and hand the operator a DeviceRefusal.

The codec's refusals over the fields (hypothesis), both wire formats (JSON and ``wrz``); and a
flight in a 0.1 m/s current into the wall whose DVL loses its lock for 40 s while still
saying ``velocity_valid``: its reports carry a fom of 0.2 m/s and a surge of -0.25 m/s (the
vehicle is holding station), and the sonar is dark for 8 s of it. The reports go through the
codec as the driver takes them. Before the mend they passed: the surge monitor read the
vehicle pushed astern, the surge-fault FAILSAFE disarmed at 42.4 s and the current put it on
the wall (484 contacts, clearance 0.003 m). Now they are refused, dropouts: the navigation
FAILSAFE names the DVL stale and keeps clear on the sonar (closest 2.20 m). Per tick only: the
codec is not in the compiled stretch, which takes the simulator's samples.
"""
from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core import limits as L
from core.limits import OutOfBounds
from core.messages import DeviceRefusal, DvlSample
from core.protocols import waterlinked as W
from helpers import fly_armed

QUALITY = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

GOOD = W.WlVelocity(vx=0.1, vy=-0.02, vz=0.0, velocity_valid=True, altitude=2.0, fom=0.002,
                    covariance=(1e-6, -2e-7, 0.0, -2e-7, 1e-6, 0.0, 0.0, 0.0, 1e-6),
                    time_of_validity_us=1_000_000, time_of_transmission_us=1_050_000, time_ms=100.0, status=0,
                    transducers=tuple(W.WlTransducer(i, 0.05, 2.3, -40.0, -95.0, True) for i in range(4)))

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _through_the_wire(v: W.WlVelocity, how: str) -> W.WlVelocity:
    """``v`` as the DVL sends it and the codec decodes it (JSON keeps every float; a ``wrz``
    keeps its printed digits and no beams)."""
    if how == "json":
        import json
        obj = json.loads(W.encode_velocity_json(dataclasses.replace(v, fom=0.0, time_ms=0.0)))
        obj["fom"], obj["time"] = v.fom, v.time_ms   # (NaN and inf as Python's json writes them)
        return W.decode_json(json.dumps(obj))
    return W.decode_sentence(W.encode_wrz(dataclasses.replace(v, transducers=())))


def _refused(v: W.WlVelocity) -> str | None:
    try:
        W.to_dvl_sample(v, 10.0)
    except OutOfBounds as e:
        return str(e)
    return None


def test_a_good_lock_passes_with_its_velocity():
    s = W.to_dvl_sample(GOOD, 10.0)
    assert s.valid and (s.u, s.v) == (0.1, -0.02) and s.t == pytest.approx(9.95)


@QUALITY
@given(fom=floats, how=st.sampled_from(["json", "wrz"]))
def test_a_fom_beyond_the_bound_or_not_finite_is_refused_named(fom, how):
    v = _through_the_wire(dataclasses.replace(GOOD, fom=fom), how)
    why = _refused(v)
    if math.isfinite(v.fom) and 0.0 <= v.fom <= L.WATERLINKED_FOM.hi:
        assert why is None
    else:
        assert why is not None and "fom: " in why and ("out of bounds [0, 0.05] m/s" in why or "not a finite" in why)


@QUALITY
@given(i=st.integers(0, 8), c=floats)
def test_a_covariance_not_finite_or_a_variance_negative_or_huge_is_refused(i, c):
    cov = list(GOOD.covariance)
    cov[i] = c
    why = _refused(dataclasses.replace(GOOD, covariance=tuple(cov)))
    key = f"covariance[{i // 3}][{i % 3}]"
    diagonal = i % 4 == 0
    ok = math.isfinite(c) and (not diagonal or 0.0 <= c <= L.WATERLINKED_FOM.hi ** 2)
    assert (why is None) == ok
    if not ok:
        assert f"{key}: " in why


@QUALITY
@given(valid=st.lists(st.booleans(), min_size=1, max_size=4))
def test_fewer_than_three_valid_beams_is_refused_where_the_report_lists_them(valid):
    beams = tuple(W.WlTransducer(i, 0.05, 2.3 if ok else -1.0, -40.0, -95.0, ok) for i, ok in enumerate(valid))
    v = dataclasses.replace(GOOD, transducers=beams)
    why = _refused(W.decode_json(W.encode_velocity_json(v)))
    n = sum(valid)
    assert (why is None) == (n >= 3)
    if n < 3:
        assert f"{n} of {len(valid)} beams valid (beam_valid), a velocity needs 3" in why
    assert _refused(dataclasses.replace(v, transducers=())) is None    # a wrz lists none: not judged


@QUALITY
@given(t_ms=floats, valid=st.booleans())
def test_a_time_not_finite_or_negative_is_refused_valid_or_not(t_ms, valid):
    why = _refused(dataclasses.replace(GOOD, time_ms=t_ms, velocity_valid=valid))
    ok = math.isfinite(t_ms) and t_ms >= 0.0
    assert (why is None) == ok
    if not ok:
        assert "time: " in why


@QUALITY
@given(status=st.integers(0, 255), fom=st.sampled_from([0.002, 0.3]))
def test_the_status_bits_are_named_in_the_refusal_and_do_not_refuse_alone(status, fom):
    why = _refused(dataclasses.replace(GOOD, status=status, fom=fom))
    if fom <= 0.05:
        assert why is None
        return
    assert why.startswith(f"Water Linked velocity report (A50{', ' + W.status_text(status) if status else ''}): fom: 0.3")
    if status & 1:
        assert "bit 0 high temperature, thermal shutdown soon" in why
    for b in range(1, 8):
        assert (f"bit {b} reserved" in why) == bool(status >> b & 1)


def test_an_invalid_report_stays_an_invalid_sample_whatever_its_quality_figures():
    s = W.to_dvl_sample(dataclasses.replace(GOOD, velocity_valid=False, fom=1e300, covariance=(-1.0,) * 9,
                                            altitude=-1.0), 10.0)
    assert not s.valid and math.isnan(s.u)


def test_the_tcp_client_drops_a_poor_report_names_it_in_its_health_and_reads_on():
    """The driver's path (:meth:`WaterlinkedDvlClient._on_record`, as its session calls it): the
    poor report is a DeviceRefusal and a decode error named in the health, no sample."""
    from core.drivers.waterlinked import WaterlinkedDvlClient
    c = WaterlinkedDvlClient("127.0.0.1", 9, backoff_s=5.0, backoff_max_s=5.0, connect_timeout_s=0.01)
    try:
        assert c._on_record(dataclasses.replace(GOOD, fom=0.4, status=1), 5.0) is None
        assert c._on_record(GOOD, 5.1).valid
        (refusal,) = c.drain()
        assert isinstance(refusal, DeviceRefusal) and refusal.device == "dvl"
        assert "fom: 0.4 is out of bounds [0, 0.05] m/s" in refusal.text and c.refused == 1
        assert "refused: Water Linked velocity report (A50, status 0x01: bit 0 high temperature" in c.health.detail
        c._on_record(dataclasses.replace(GOOD, status=1), 5.2)
        assert c.health.detail == "DVL reports status 0x01: bit 0 high temperature, thermal shutdown soon"
    finally:
        c.close()


# ----------------------------------------------------------------------------- a flight
class ThroughTheCodec:
    """The simulated link with its DVL samples sent as a Water Linked A50 sends them and taken
    back as the driver takes them (JSON line, decode, :func:`to_dvl_sample`; a refusal a
    :class:`DeviceRefusal` and no sample). From ``t_on`` for ``for_s`` the DVL has lost its lock
    but still says velocity_valid: fom ``fom``, surge ``u`` (sway and heave 0)."""

    def __init__(self, link, t_on: float, for_s: float, fom: float, u: float) -> None:
        self.__dict__.update(_link=link, t_on=t_on, t_off=t_on + for_s, fom=fom, u=u, refused=0, poor=0)

    def __getattr__(self, name):
        return getattr(self._link, name)

    def _as_sent(self, s: DvlSample) -> list:
        poor = self.t_on <= s.t < self.t_off
        self.__dict__["poor"] += poor
        us = int(round(s.t * 1e6))
        v = W.WlVelocity(vx=self.u if poor else s.u, vy=0.0 if poor else s.v, vz=0.0 if poor else s.w,
                         velocity_valid=bool(s.valid), altitude=s.altitude if math.isfinite(s.altitude) else -1.0,
                         fom=self.fom if poor else 0.005, covariance=(2e-5, 0, 0, 0, 2e-5, 0, 0, 0, 2e-5),
                         time_of_validity_us=us, time_of_transmission_us=us, time_ms=200.0, status=0,
                         transducers=tuple(W.WlTransducer(i, 0.0, 2.0, -40.0, -95.0, True) for i in range(4)))
        if not s.valid:
            v = dataclasses.replace(v, vx=0.0, vy=0.0, vz=0.0)
        rec = W.decode_json(W.encode_velocity_json(v))
        try:
            return [W.to_dvl_sample(rec, s.t)]
        except OutOfBounds as e:
            self.__dict__["refused"] += 1
            return [DeviceRefusal(s.t, "dvl", f"refused {e}")]

    def poll(self):
        out = []
        for s in self._link.poll():
            out.extend(self._as_sent(s) if type(s) is DvlSample else [s])
        return out


#: the sonar dark for 8 s while the DVL's lock is poor: the estimate on dead reckoning
BLACKOUT = """
[[faults]]
kind = "sonar_blackout"
start_s = 50.0
duration_s = 8.0
"""


def _fly(current_mps: float, duration_s: float = 110.0, u_poor: float = -0.25) -> dict:
    from sim.scenario import PAPER_CALM, build, parse_scenario

    text = PAPER_CALM.replace("duration_s = 120.0", f"duration_s = {duration_s!r}")
    text += f"\n[current]\nspeed_mps = {current_mps!r}\ndirection_deg = 0.0\n" + BLACKOUT
    sim, link, cfg = build(parse_scenario(text, "wl-quality", "test"), 1, "fix")
    wl = ThroughTheCodec(link, 40.0, 40.0, 0.2, u_poor)
    r = fly_armed(sim, wl, cfg, duration_s)
    return {**r, "refused": wl.refused, "poor": wl.poor}


@pytest.mark.parametrize("current_mps", [0.1])
def test_a_dvl_that_loses_its_lock_but_says_valid_keeps_clear_in_a_current(current_mps):
    r = _fly(current_mps)
    assert r["poor"] > 50 and r["refused"] == r["poor"]       # every poor report refused, no other
    assert r["contacts"] == 0 and r["closest_m"] > 1.5, r
    texts = " ".join(text for _level, text in r["alerts"])
    assert "fom: 0.2 is out of bounds [0, 0.05] m/s" in texts
    failsafes = [why for _t, _frm, to, why in r["modes"] if to == "FAILSAFE"]
    assert failsafes and failsafes[0].startswith("navigation stale: dvl"), r["modes"]
    assert not any("surge not responding" in why for *_x, why in r["modes"]), r["modes"]
