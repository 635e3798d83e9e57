"""The simulator's side of the lockstep loop, made cheaper without changing a result (issue 25):
the link's health counted when it is asked, the hull's contact test skipped only where it
cannot find a contact, the physics ticks of one step in one compiled call, the hull's wave
kinematics with each component's depth factors shared by its stations, the fix-level sonar's
beam geometry compiled. Each is checked against what it replaced, bit for bit."""
from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from core.detect.extent import END_BEAMS, END_MARGIN_M, END_MAX_INCIDENCE_DEG
from core.fossen import wrap
from core.messages import DepthSample, GyroSample, LinkHealth
from sim.link import DEVICE_OF, SimLink
from sim.params import make_params
from sim.scenario import PAPER_WAVES, build, parse_scenario
from sim import dynamics as dyn
from sim.simulator import Simulator
from sim.sonar.fixlevel import (CORNER, HIDDEN_END, OPEN_EDGE, WALL_END, beam_walls,
                                wall_arrays)
from sim.waves import medium_jonswap, wave_kinematics_moving_nb
from sim.world import Current, Post, Wall, World, hull_contact


def _health_rows(link: SimLink) -> dict:
    return {k: (h.rate_hz, h.age_s, h.stale, h.connected, h.decode_errors, h.detail)
            for k, h in link.health().items()}


def test_link_health_is_the_same_asked_every_tick_or_once_after_40_s_with_faults():
    """Samples are counted when health is asked, not on their way in: a link asked once after
    2000 ticks (more batches than it keeps waiting) reports what a link asked every tick
    reports, floats and all, through a DVL lock loss and an unplugged depth sensor."""
    text = PAPER_WAVES + """
[[faults]]
kind = "dvl_lock_loss"
start_s = 5.0
duration_s = 10.0

[[faults]]
kind = "unplugged"
device = "depth"
start_s = 20.0
duration_s = 10.0
"""
    links = []
    for _ in range(2):
        sim, link, _ = build(parse_scenario(text, "t", "t.toml"), 2)
        sim.arm()
        links.append(link)
    every, once = links
    tau = np.array([20.0, 0.0, 5.0, 1.0])
    seen = []
    for _ in range(2000):
        for link in links:
            link.advance(0.02)
            link.send_tau(tau)
            link.poll()
        seen.append(_health_rows(every))
    assert _health_rows(once) == seen[-1]
    h = seen[-1]
    rates = (h["gyro"][0], h["attitude"][0], h["dvl"][0], h["thrusters"][0])
    assert rates == pytest.approx((100.0, 20.0, 5.0, 50.0), rel=1e-9)
    # at 28 s the depth sensor has been unplugged 8 s: silent, stale, not connected
    age, stale, connected = seen[int(28.0 / 0.02) - 1]["depth"][1:4]
    assert age == pytest.approx(8.1) and stale and not connected    # its last sample at 19.9 s
    assert h["depth"][3] and not h["depth"][2]       # plugged in again at 30 s


class _DequeHealth:
    """The reference: each device's times in a deque counted one sample at a time (the newest
    taken where ``not t <= newest``), the window's old times popped one by one (health before
    its times were kept in sorted lists cut at a bisection)."""

    def __init__(self, window_s: float):
        self.window_s, self.times, self.last = window_s, {}, {}

    def add(self, name: str, t: float) -> None:
        self.times.setdefault(name, deque()).append(t)
        if not t <= self.last.get(name, -math.inf):
            self.last[name] = t

    def rows(self, now: float) -> dict:
        span = min(self.window_s, now) if now > 0 else 0.0
        out = {}
        for name, times in self.times.items():
            while times and times[0] <= now - self.window_s:
                times.popleft()
            if len(times) >= 2 and times[-1] > times[0]:
                rate = (len(times) - 1) / (times[-1] - times[0])
            else:
                rate = len(times) / span if span > 0 else 0.0
            last = self.last.get(name)
            out[name] = (rate, math.inf if last is None else max(0.0, now - last))
        return out


def test_link_health_rates_and_ages_are_the_one_sample_at_a_time_counts_with_late_and_nan_times():
    """The link's rates and ages, floats and all, equal the reference's counted from every
    sample polled and command sent, through gyro samples arriving late (older than the newest),
    one stamped NaN (which, as before, stays at the window's head), a late command time, asked
    at uneven intervals; its entries are LinkHealth objects equal to ones the class makes."""
    sim, link, _ = build(parse_scenario(PAPER_WAVES, "t", "t.toml"), 2)
    sim.arm()
    ref = _DequeHealth(link.window_s)
    tau = np.array([20.0, 0.0, 5.0, 1.0])
    for k in range(1200):
        if k == 300:                 # 40 gyro samples 1.5-1.1 s late
            sim._out.extend(GyroSample(sim.t - 1.5 + 0.01 * i, 0.01) for i in range(40))
        if k == 700:                 # one stamped NaN
            sim._out.append(GyroSample(math.nan, 0.01))
        link.advance(0.02)
        link.send_tau(tau)
        ref.add("thrusters", sim.t)
        if k == 900:                 # a command stamped before the newest one
            link._tau_times.append(sim.t - 0.3)
            ref.add("thrusters", sim.t - 0.3)
        for s in link.poll():
            ref.add(DEVICE_OF[type(s)], s.t)
        if k % 13 == 0 or 300 <= k < 420:
            got = link.health()
            want = ref.rows(sim.t)
            for name, (rate, age) in want.items():
                h = got[name]
                assert (h.rate_hz, h.age_s) == (rate, age), (k, name)
                assert type(h) is LinkHealth and h == LinkHealth(
                    name, rate, age, h.decode_errors, age > link.stale_s[name], True, "")
    assert link._unsorted == {"gyro", "thrusters"}      # both kinds of late time were met


def test_link_health_after_nan_infinite_and_late_samples_in_one_batch_is_the_reference():
    """Within one batch, gyro and depth samples stamped NaN, +-inf, later again after a NaN,
    older than the newest and equal to it: the link's rates and ages equal the one sample at a
    time reference's, and both devices are judged out of order (the waves and their current
    running)."""
    sim, link, _ = build(parse_scenario(PAPER_WAVES, "t", "t.toml"), 3)
    sim.arm()
    ref = _DequeHealth(link.window_s)
    odd = {100: [math.nan, 1.0], 101: [-math.inf], 150: [math.inf], 151: [0.5, 0.5],
           250: [math.nan, -math.inf], 260: [-1.0]}
    for k in range(400):
        t = sim.t
        for dt in odd.get(k, ()):
            sim._out.append(GyroSample(t - dt, 0.0))
            sim._out.append(DepthSample(t - dt, 1.0))
        link.advance(0.02)
        link.send_tau(np.array([10.0, 0.0, 0.0, 0.0]))
        ref.add("thrusters", sim.t)
        for s in link.poll():
            ref.add(DEVICE_OF[type(s)], s.t)
        if k % 7 == 0 or k in odd:
            got = link.health()
            for name, (rate, age) in ref.rows(sim.t).items():
                assert (got[name].rate_hz, got[name].age_s) == pytest.approx((rate, age), nan_ok=True, rel=0, abs=0), (k, name)
    assert {"gyro", "depth"} <= link._unsorted



class _NoDevice:
    """A message of no device the link counts, with a time and without one."""

    def __init__(self, t=None):
        if t is not None:
            self.t = t


def test_link_health_after_16_s_unasked_then_every_few_ticks_is_the_reference_with_messages_of_no_device():
    """Health first asked after 16 s (1600 gyro samples and 800 commands: more than a device's
    first room for times, so the rows grow), then every third tick for 34 s (the rows moved to
    their front as they fill), through messages of no device (one without a time) and a batch
    of late gyro times: every rate and age the one sample at a time reference's, the messages
    of no device counted nowhere and handed to the core as they came."""
    sim, link, _ = build(parse_scenario(PAPER_WAVES, "t", "t.toml"), 4)
    sim.arm()
    ref = _DequeHealth(link.window_s)
    tau = np.array([15.0, 0.0, 2.0, 0.0])
    odd = [_NoDevice(1.0), _NoDevice()]
    moved = set()               # the devices whose times were moved to their row's front
    for k in range(2500):
        if k in (700, 1600, 2200):
            sim._out.extend(odd)
        if k == 1800:
            sim._out.extend(GyroSample(sim.t - 0.9 + 0.02 * i, 0.0) for i in range(30))
        link.advance(0.02)
        link.send_tau(tau)
        ref.add("thrusters", sim.t)
        got = link.poll()
        if k in (700, 1600, 2200):
            assert [s for s in got if type(s) is _NoDevice] == odd
        for s in got:
            if type(s) is not _NoDevice:
                ref.add(DEVICE_OF[type(s)], s.t)
        if k >= 800 and k % 3 == 0:
            hi = link._rows[:, 1].tolist()
            h = link.health()
            moved |= {d for d, (a, b) in enumerate(zip(hi, link._rows[:, 1].tolist())) if b < a}
            want = ref.rows(sim.t)
            assert set(h) == set(want)
            for name, (rate, age) in want.items():
                assert (h[name].rate_hz, h[name].age_s) == (rate, age), (k, name)
    assert link._times_buf.shape[1] > 512 and 1 in moved and link._unsorted == {"gyro"}


class _NoDeviceOddTime:
    """A message of no device whose ``t`` is not a float (None, a string, an object, a list)."""

    def __init__(self, t):
        self.t = t


def test_link_health_skips_messages_of_no_device_whose_time_is_not_a_number():
    """Messages of no device whose time is an object (numpy's TypeError), a string or a list
    (its ValueError) or None, in batches of samples and commands: every health asked after them, and after the next batches, is the one sample at
    a time reference's (they are counted nowhere), and the core gets them as they came."""
    sim, link, _ = build(parse_scenario(PAPER_WAVES, "t", "t.toml"), 6)
    sim.arm()
    ref = _DequeHealth(link.window_s)
    tau = np.array([15.0, 0.0, 2.0, 0.0])
    odd = {50: [_NoDeviceOddTime(object())], 120: [_NoDeviceOddTime("noon"), _NoDevice()],
           121: [_NoDeviceOddTime(None), _NoDeviceOddTime([1.0])]}
    for k in range(300):
        sim._out.extend(odd.get(k, ()))
        link.advance(0.02)
        link.send_tau(tau)
        ref.add("thrusters", sim.t)
        got = link.poll()
        assert [s for s in got if type(s) in (_NoDevice, _NoDeviceOddTime)] == odd.get(k, [])
        for s in got:
            if type(s) not in (_NoDevice, _NoDeviceOddTime):
                ref.add(DEVICE_OF[type(s)], s.t)
        if k in odd or k in (51, 122) or k % 25 == 0:
            h = link.health()
            for name, (rate, age) in ref.rows(sim.t).items():
                assert (h[name].rate_hz, h[name].age_s) == (rate, age), (k, name)


def test_a_time_with_no_room_in_its_row_is_refused_by_the_count_and_the_link_says_so():
    """The compiled count writes a time only where its device's row has room: a full row
    whose times start at its front (the caller did not widen it) returns -1 and is left as it
    was, one with times cut from its front moves them there and takes the time; a link whose
    rows are not widened (its _grow a no-op stand-in) raises on health, naming the full row,
    instead of writing past it."""
    from sim.link import DEVICES, count_times_nb
    D = len(DEVICES)
    times = np.zeros((D, 4))
    times[1] = [0.0, 1.0, 2.0, 3.0]
    rows = np.zeros((D, 4), np.int64)
    rows[1] = (0, 4, 1, 0)
    newest = np.full(D, -math.inf)
    newest[1] = 3.0
    rate_age = np.empty((2, D))
    args = (times, rows, newest, False, 0.0, 0.0, 0.0, rate_age)
    assert count_times_nb(np.array([5.0]), np.array([1], np.intp), *args) == -1
    assert times[1].tolist() == [0.0, 1.0, 2.0, 3.0] and rows[1].tolist() == [0, 4, 1, 0]
    assert newest[1] == 3.0
    rows[1, 0] = 1                                      # the first time cut: room at the front
    assert count_times_nb(np.array([5.0]), np.array([1], np.intp), *args) == 4
    assert times[1].tolist() == [1.0, 2.0, 3.0, 5.0] and rows[1].tolist() == [0, 4, 1, 0]

    sim, link, _ = build(parse_scenario(PAPER_WAVES, "t", "t.toml"), 5)
    link._grow = lambda need: None                      # a stand-in that never widens
    for _ in range(300):                                # 6 s: more gyro times than a row's 512
        link.advance(0.02)
        link.poll()
    with pytest.raises(RuntimeError, match=r"link health: a device's row of times is full \(512 times"):
        link.health()


def test_hull_contact_is_only_found_within_the_hulls_reach_of_an_obstacle():
    """Where the simulator skips the contact test (CO further than the hull's reach from
    every wall's face plane and post) hull_contact finds nothing, on 8000 random poses
    round two finite walls, an infinite one and two posts."""
    world = World((Wall((3.0, 0.0), 0.0, 2.0), Wall((0.0, 2.5), 90.0, 1.5), Wall((-4.0, 0.0), 180.0)),
                  4.0, posts=(Post((1.0, -1.0), 0.2), Post((-1.5, 1.2), 0.1)))
    sim = Simulator(make_params(), world, np.zeros(6), np.zeros(6), 1, sensors_config=False,
                    sonar_config=False)
    rng = np.random.default_rng(3)
    skipped = found = 0
    for _ in range(8000):
        eta = np.array([*rng.uniform(-5.0, 5.0, 2), 1.0, rng.uniform(-0.3, 0.3),
                        rng.uniform(-0.5, 0.5), rng.uniform(-math.pi, math.pi)])
        c = hull_contact(world, eta, sim.hull_radius_m, sim.hull_half_axis_m)
        found += c is not None
        if not sim._near_obstacle(float(eta[0]), float(eta[1])):
            skipped += 1
            assert c is None, eta
    assert skipped > 2000 and found > 200         # both sides of the test exercised


def _contact_test_every_tick(sim: Simulator) -> None:
    """The hull's reach made infinite: hull_contact is run after every physics tick."""
    world, hull, faces, posts, floor = sim._obstacles
    faces = faces.copy()
    faces[:, 4] = np.inf
    sim._obstacles = (world, hull, faces, posts, floor)


def test_a_drift_into_a_wall_and_a_post_in_a_current_is_the_same_without_the_reach_test():
    """The vehicle carried onto a post and a wall by a current (contacts resolved, the state
    pushed out) steps through the same floats with the contact test run every physics tick."""
    world = World((Wall((1.5, 0.0), 0.0),), 4.0, Current(0.35, 10.0), posts=(Post((0.3, 0.25), 0.15),))

    def drift(always: bool):
        sim = Simulator(make_params(), world, [-1.5, 0.0, 1.0, 0.0, 0.0, 0.2], np.zeros(6), 1,
                        sonar_config=False)
        if always:
            _contact_test_every_tick(sim)
        states = []
        for _ in range(2500):
            sim.step(1)
            states.append(sim._model.x.copy())
        return sim, np.array(states), sim.drain()

    a, xa, sa = drift(False)
    b, xb, sb = drift(True)
    assert {c[1] for c in a.contacts} == {"post #1", "wall #1"}     # both touched
    assert a.contacts == b.contacts and a.contact_ticks == b.contact_ticks > 100
    assert np.array_equal(xa, xb)
    assert sa == sb                                # the sensors sampled the same states


def test_ticks_stepped_twelve_a_call_are_the_ticks_stepped_one_a_call_through_contacts():
    """A step of several physics ticks runs them in one compiled call up to a contact: stepped
    twelve ticks a call or one, a vehicle driven in a current onto a post and a wall passes the
    same states, touches the same obstacles at the same times, and its sensors and fix-level
    sonar give the same samples (each tick sampled on its own state, the sonar's truth at its
    own pose)."""
    world = World((Wall((1.5, 0.0), 0.0),), 4.0, Current(0.35, 10.0), posts=(Post((0.3, 0.25), 0.15),))

    def run(per_call: int):
        sim = Simulator(make_params(), world, [-1.5, 0.0, 1.0, 0.0, 0.0, 0.2], np.zeros(6), 4,
                        fidelity="fix")
        sim.arm()
        states, samples = [], []
        for i in range(250):                    # a command every 12 ticks, held
            sim.set_tau(np.array([2.0 * math.sin(0.6 * i), 0.5, 0.0, 0.2]))
            for _ in range(12 // per_call):
                sim.step(per_call)
            states.append(sim._model.x.copy())
            samples += sim.drain()
        return sim, np.array(states), samples

    one, x1, s1 = run(1)
    many, x12, s12 = run(12)        # a ping every 50 ticks: inside a call's ticks, not its last
    assert {c[1] for c in one.contacts} == {"post #1", "wall #1"}
    assert many.contacts == one.contacts and many.contact_ticks == one.contact_ticks > 50
    assert np.array_equal(x12, x1)
    kinds = {type(s).__name__ for s in s1}
    assert {"GyroSample", "DvlSample", "SonarDetection"} <= kinds
    assert len(s12) == len(s1) > 3000
    assert [repr(s) for s in s12] == [repr(s) for s in s1]   # (a detection compares by identity)


def test_a_lockstep_step_in_one_compiled_call_is_the_physics_and_sensors_called_apart(monkeypatch):
    """The lockstep's step (two physics ticks and the sensors' samples in one compiled call,
    sim.simulator.step_ticks_nb) gives the states, samples (across the sensors' noise blocks)
    and fix-level detections of the two kernels called one after the other, bit for bit, in
    paper-waves' sea and current, the vehicle driven onto its wall (the contact ticks take
    the two calls); also what catches a stale cache of the compiled step (it compiles in
    sim/dynamics.py's and sim/sensors.py's kernels, and numba's cache notices a change of
    its own file only)."""
    import sim.simulator as simulator_mod
    calls = [0, 0]          # the compiled step's calls, and those that sampled the sensors
    fused = simulator_mod.step_ticks_nb

    def counted(*a):
        r = (fused if one_call[0] else physics_only)(*a)
        calls[0] += 1
        calls[1] += r[3] >= 0
        return r

    def physics_only(cmd, buf, Wv, k0, n, faces, posts, rows, *sensors):
        # the command and the physics kernel alone, the sensors' samples left to the step's
        # own second call
        if cmd[simulator_mod._C_NEW]:
            simulator_mod.clip_command_nb(cmd, buf[dyn.B_TAU:dyn.B_TAU + 6])
        return (*simulator_mod.rk4_ticks_nb(buf, Wv, k0, n, faces, posts, rows), -1, 0, -1)
    monkeypatch.setattr(simulator_mod, "step_ticks_nb", counted)
    one_call = [True]

    def run(one: bool):
        one_call[0] = one
        sim, link, _ = build(parse_scenario(PAPER_WAVES, "t", "t.toml"), 5, "fix")
        sim.arm()
        states, samples = [], []
        for i in range(1500):
            sim.set_tau(np.array([30.0 + 10.0 * math.sin(0.05 * i), 0.0, 3.0, -2.0 * sim.eta[5]]))
            sim.step(2)
            states.append(sim._model.x.copy())
            samples += sim.drain()
        return sim, np.array(states), samples

    one, x1, s1 = run(True)
    assert calls[0] == 1500 and 300 < calls[1] < 1500     # some steps near the wall: two calls
    calls[:] = [0, 0]
    two, x2, s2 = run(False)
    assert calls == [1500, 0]                              # the sensors never in the first call
    assert one.contact_ticks == two.contact_ticks > 500
    assert np.array_equal(x1, x2)
    assert sum(type(s).__name__ == "GyroSample" for s in s1) > 600          # > two noise blocks
    assert any(type(s).__name__ == "SonarDetection" for s in s1)
    assert [repr(s) for s in s1] == [repr(s) for s in s2]


def test_a_step_after_the_world_is_replaced_reads_the_new_floor_in_the_compiled_step(monkeypatch):
    """A simulator whose world is replaced (the floor 40 m -> 25 m) samples its DVL's
    altitude on the new floor from the next step on, the sensors still in the compiled
    step's own call (SensorSuite.set_world, not the two kernels apart)."""
    import sim.simulator as simulator_mod
    sampled = []
    fused = simulator_mod.step_ticks_nb

    def counted(*a):
        r = fused(*a)
        sampled.append(r[3] >= 0)
        return r
    monkeypatch.setattr(simulator_mod, "step_ticks_nb", counted)
    sim = Simulator(make_params(), World((Wall((30.0, 0.0), 0.0),), 40.0), [0, 0, 10.0, 0, 0, 0],
                    np.zeros(6), 2, sonar_config=False)

    def altitudes(steps: int) -> list[float]:
        out = []
        for _ in range(steps):
            sim.step(2)
            out += [s.altitude for s in sim.drain() if type(s).__name__ == "DvlSample"]
        return out

    before = altitudes(50)
    sim.world = World(sim.world.walls, 25.0)
    after = altitudes(50)
    assert (len(before), len(after)) == (6, 5) and all(abs(a - 30.0) < 0.1 for a in before)
    assert all(abs(a - 15.0) < 0.1 for a in after)
    assert len(sampled) >= 100 and all(sampled)


def test_a_step_that_would_leave_the_valid_range_keeps_the_ticks_before_it_and_their_samples():
    """A pitch moment driving theta to the J2 singularity: a step of 50 ticks stops at the tick
    that would leave the valid range (FloatingPointError, nothing of that tick applied), with
    the clock, the state and the samples of the ticks before it those of stepping one tick a
    call."""
    def run(per_call: int):
        sim = Simulator(make_params(), World((Wall((30.0, 0.0), 0.0),), 40.0), [0, 0, 10.0, 0, 0, 0],
                        np.zeros(6), 2, sonar_config=False)
        sim._model.tau6[4] = 4000.0            # an unactuated pitch moment, held
        sim._armed = True
        samples = []
        with pytest.raises(FloatingPointError, match="left the valid range"):
            for _ in range(10_000):
                sim.step(per_call)
                samples += sim.drain()
        return sim, samples + sim.drain()

    one, s1 = run(1)
    many, s50 = run(50)
    assert many.k == one.k > 0 and abs(one.eta[4]) < dyn.THETA_LIMIT
    assert np.array_equal(many._model.x, one._model.x)
    assert s50 == s1


def test_each_hull_stations_wave_kinematics_are_the_one_point_kinematics_there_bit_for_bit():
    """With the stations level, each wave component's depth factors are evaluated once for all
    the hull's stations: every station's wave velocity, acceleration and convective term (a
    150-component JONSWAP sea, 1 to 8 stations, the kinematics at the mean position and at the
    body, above and below the surface) are wave_kinematics_moving_nb's at that station."""
    comps = medium_jonswap(60.0).realise(np.random.default_rng(3))
    Wv = comps.table()
    rng = np.random.default_rng(11)
    for n_st in (1, 5, 8):
        for mode in ("mean", "body"):
            P = dyn.pack_params(make_params(), current_ned=(0.1, -0.2, 0.0), depth_m=comps.depth_m,
                                wave_point=mode, n_stations=n_st)
            for _ in range(40):
                x = np.concatenate([rng.uniform(-5, 5, 2), rng.uniform(-0.4, 3.0, 1),
                                    rng.uniform(-0.3, 0.3, 2), rng.uniform(-3, 3, 1),
                                    rng.uniform(-1, 1, 6), np.zeros(4), rng.uniform(-5, 5, 2),
                                    rng.uniform(-0.4, 3.0, 1)])
                t = float(rng.uniform(0.0, 500.0))
                R = np.empty(9)
                dyn.J1_into(x[3], x[4], x[5], R)
                wk = np.full(dyn.N_HULL_WORK, np.nan)
                dyn.hull_wave_load_nb(t, x, R, P, Wv, np.empty(6), np.empty(3), wk)
                z = x[dyn.PMEAN + 2] if mode == "mean" else x[2]
                for j in range(n_st):
                    o = 24 + 14 * j
                    u, a, ac = np.empty(3), np.empty(3), np.empty(3)
                    wave_kinematics_moving_nb(t, wk[o], wk[o + 1], z, wk[o + 2], wk[o + 3], wk[o + 4],
                                              Wv, comps.depth_m, u, a, ac)
                    assert np.array_equal(wk[o + 5:o + 8], u)
                    assert np.array_equal(wk[o + 8:o + 11], a + ac)   # the load adds them there
                    assert np.array_equal(wk[o + 11:o + 14], ac)


# ------------------------------------------------------------------ the fix-level sonar's geometry
_END_COS = math.cos(math.radians(END_MAX_INCIDENCE_DEG))


def _beam_walls_numpy(p_xy, psi_head, world, bearings, r_min, r_max):
    """The reference: the beam geometry in numpy, as the fix-level sonar computed it before its
    loops were compiled (one (B, W) array per quantity)."""
    N, P, A, H, normal = wall_arrays(world)
    p = np.asarray(p_xy, float)[:2]
    head = psi_head + bearings
    D = np.stack([np.cos(head), np.sin(head)], axis=1)
    dist = np.einsum("ij,ij->i", P - p, N)
    nd = D @ N.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where((nd > 1e-9) & (dist > 0.0), dist / nd, np.inf)
    s0 = np.einsum("ij,ij->i", p - P, A)
    da = D @ A.T
    s_hit = s0 + np.where(np.isfinite(t), t, 0.0) * da
    t = np.where(np.abs(s_hit) <= H, t, np.inf)
    who = t.argmin(axis=1)
    best = t[np.arange(t.shape[0]), who]
    who = np.where((best >= r_min) & (best <= r_max), who, -1)
    out = []
    for i in np.unique(who[who >= 0]).tolist():
        idx = np.flatnonzero(who == i)
        s = best[idx] * da[idx, i]
        lo, hi = int(idx[0]), int(idx[-1])

        def ends(k, side, edge):
            if k < 0 or k >= bearings.size:
                return OPEN_EDGE
            if not (nd[k, i] > 1e-9 and dist[i] / nd[k, i] <= r_max) or who[k] == i:
                return OPEN_EDGE
            if who[k] >= 0:
                return CORNER
            col = nd[:, i]
            with np.errstate(divide="ignore", invalid="ignore"):
                rho = np.where(col > 1e-3, dist[i] / col, np.inf)
            usable = (rho >= r_min) & (rho <= r_max) & (col >= _END_COS)
            n_past = int((usable & (side * (rho * da[:, i] - edge) > END_MARGIN_M)).sum())
            return WALL_END if n_past >= END_BEAMS else HIDDEN_END
        s_lo, s_hi = float(s.min()), float(s.max())
        out.append((i, float(dist[i]), wrap(psi_head - normal[i]), int(idx.size), s_lo, s_hi,
                    ends(lo - 1, -1, s_lo), ends(hi + 1, 1, s_hi)))
    out.sort(key=lambda b: -b[3])
    return out


def test_fix_sonar_beam_geometry_is_the_numpy_references_bit_for_bit():
    """Which wall each of 256 beams meets first, the along-wall interval they cover and what
    ends it (fan edge, wall end, corner, hidden end): the compiled geometry gives the numpy
    reference's floats exactly, on 1200 random heads in a tank, a corner of finite walls and
    past a short wall's end (square-on headings among them)."""
    bearings = np.linspace(-math.radians(65.0), math.radians(65.0), 256)
    worlds = [World.tank(12.0, 8.0, 4.0),
              World((Wall((3.0, 0.0), 0.0, 2.0), Wall((2.0, 2.5), 90.0, 1.5), Wall((0.0, -3.0), 270.0))),
              World((Wall((2.0, 0.0), 0.0, 1.0),))]
    rng = np.random.default_rng(7)
    kinds = set()
    for world in worlds:
        for n in range(400):
            p = rng.uniform(-5.0, 1.8, 2)
            psi = rng.uniform(-math.pi, math.pi)
            if n % 5 == 0:
                psi = round(psi / (math.pi / 4)) * (math.pi / 4)
            ref = _beam_walls_numpy(p, psi, world, bearings, 0.8, 10.0)
            got = beam_walls(p, psi, world, bearings, 0.8, 10.0)
            assert [(b.index, b.x, b.psi, b.beams, b.s_lo, b.s_hi, b.end_lo, b.end_hi) for b in got] == ref
            kinds.update(k for b in got for k in (b.end_lo, b.end_hi))
    assert kinds == {OPEN_EDGE, WALL_END, CORNER, HIDDEN_END}
