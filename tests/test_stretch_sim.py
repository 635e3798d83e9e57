"""The simulator's side of the lockstep stretch (docs/PERFORMANCE.md, session 13): a control
period run as compiled calls on the simulator's own arrays (sim.simulator.sim_tick_nb,
send_tau_nb, the link's note_stretch) is the period that ``SimLink.advance`` + ``poll`` +
``send_tau`` run, bit for bit: the vehicle's state, the samples (values and order) and the
link's health, through a current, waves, fault windows, sonar captures and a contact with
the wall; and a period the kit cannot run exactly returns a code having changed nothing."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.link import SimLink
from sim.params import make_params
from sim.scenario import PAPER_WAVES, build, parse_scenario
from sim.simulator import (_K_DET_I, _K_OWED, SIM_NEAR, SIM_SONAR, SIM_STOP, SIM_TAU, SK_BUF, SK_CMD, SK_CTL, SK_SCHED,
                           SK_ST, Simulator, kit_time_nb, send_tau_nb, sim_tick_nb)
from sim.waves import ReflectedSea, RegularWave, medium_jonswap, numpy_sum_nb, wave_pressure_head_nb
from sim.world import Current, Wall, World

PERIOD = 0.02
#: (the key _run_both counts the stretches that ended owing a capture under)
OWED = "owed"
#: paper-waves 1.2 m from the wall in a 0.08 m/s current, a weak surge thruster over
#: [1.13, 1.73) s, the DVL's lock lost over [2.27, 2.67) s re-armed 0.5 s after, a current
#: surge over [3.07, 3.47) s (starts off the sonar's captures and the periods' grid), a
#: clutter storm over [3.6, 4.9) s (its frames' deliveries at 3.7, 4.2 and 4.7 s)
TEXT = PAPER_WAVES.replace("x = 4.0", "x = 1.2").replace("psi_deg = 25.0", "psi_deg = 10.0") + """
[current]
speed_mps = 0.08
direction_deg = 120.0

[[faults]]
kind = "thruster"
axis = "X"
mode = "weak"
gain = 0.5
start_s = 1.13
duration_s = 0.6

[[faults]]
kind = "dvl_lock_loss"
start_s = 2.27
duration_s = 0.4
rearm_after_s = 0.5

[[faults]]
kind = "current_surge"
speed_mps = 0.2
direction_deg = 30.0
start_s = 3.07
duration_s = 0.4

[[faults]]
kind = "clutter_storm"
start_s = 3.6
duration_s = 1.3
"""

TEXT_NO_REARM = TEXT.replace("rearm_after_s = 0.5\n", "")


def _build(text: str = TEXT, fidelity: str = "fix"):
    sim, link, _ = build(parse_scenario(text, "t", "t.toml"), 3, fidelity=fidelity)
    sim.arm()
    return sim, link


def _command(k: int) -> np.ndarray:
    """Tick k's command: a surge into the wall past tau_max (clipped, saturated), a sway,
    heave and yaw that turn over."""
    return np.array([55.0 + 10.0 * math.sin(0.05 * k), 3.0 * math.sin(0.11 * k),
                     5.0 * math.cos(0.07 * k), 0.3 * math.sin(0.03 * k)])


def _health(link: SimLink) -> dict:
    return {k: (h.rate_hz, h.age_s, h.stale, h.connected, h.decode_errors, h.detail)
            for k, h in link.health().items()}


def _times(link: SimLink) -> list:
    """The link's counted times by device (the logical rows), its newest and flags."""
    rows = link._rows
    return ([link._times_buf[d, rows[d, 0]:rows[d, 1]].tolist() for d in range(rows.shape[0])],
            link._newest.tolist(), rows[:, 2:].tolist())


def _python_tick(link: SimLink, k: int) -> list:
    link.advance(PERIOD)
    samples = link.poll()
    link.send_tau(_command(k))
    return samples


def _hand_rows(link, rows, m, kit=None) -> None:
    """The sensors' rows ``rows[:m]`` as the sample objects ``poll`` returns (the suite's
    ``rows_samples``, through the link's fault filter as ``advance`` passes them), and the
    detection the kit's period delivered (``Simulator.stretch_detection``) after its tick's
    rows, queued on the link; their times are the kit's log's, not counted again."""
    samples = link.sim.sensors.rows_samples(rows, m, False)
    det = link.sim.stretch_detection(kit) if kit is not None else None
    if det is not None:
        tick = kit[SK_CTL][_K_DET_I]
        samples.insert(int(np.count_nonzero(rows[:m, 7] <= tick)), det)
    if link.faults is not None and samples:
        samples = link.faults.filter(samples)
    link._queue.extend(samples)


def _run_both(ticks: int, text: str = TEXT, fidelity: str = "fix", bounded: bool = True,
              make=None, deliver: bool = True):
    """The same run stepped both ways, compared every tick; returns what the stretches did.
    ``bounded``: each stretch as long as the link's bound, else until the kit refuses;
    ``make``: the (simulator, link) builder (else the scenario ``text``'s); ``deliver``:
    the kit delivers the fix-level sonar's pings (else refuses their periods). Each period's
    samples the kit's way are its rows made into samples and queued on the link
    (:func:`_hand_rows`) and polled."""
    make = make or (lambda: _build(text, fidelity))
    ref_sim, ref = make()
    sim, link = make()
    rows = np.empty((64, 8))
    codes: dict[int, int] = {}
    stretched = 0
    k = 0

    def check(samples, got_state) -> None:
        want = _python_tick(ref, k)
        assert got_state == ref_sim.state.tolist(), f"tick {k}"
        # (repr: every float's bits, a NaN equal to a NaN; the detections' arrays compared whole)
        assert [repr(s) for s in samples] == [repr(s) for s in want], f"tick {k}"

    while k < ticks:
        bound = min(link.stretch_bound(PERIOD, deliver), ticks - k) if bounded else ticks - k
        kit = link.stretch_kit(PERIOD, deliver=deliver) if bound else None
        if kit is None:
            samples = _python_tick(link, k)
            check(samples, sim.state.tolist())
            k += 1
            continue
        j = 0
        while j < bound:
            m = sim_tick_nb(kit, rows)
            if m < 0:
                codes[m] = codes.get(m, 0) + 1
                break
            _hand_rows(link, rows, m, kit)   # (as an engine's broken tick takes them)
            samples = link.poll()
            t = kit_time_nb(kit)
            assert send_tau_nb(kit, _command(k)) == 0
            check(samples, sim.state_view.tolist())
            assert t == ref_sim.t
            k += 1
            j += 1
        stretched += j
        if kit[SK_CTL][_K_OWED]:             # a capture owed, rendered by note_stretch
            codes[OWED] = codes.get(OWED, 0) + 1
        link.note_stretch(kit)
        assert sim.k == ref_sim.k and sim.t == ref_sim.t
        assert _health(link) == _health(ref), f"tick {k}"
        assert _times(link) == _times(ref)
        if j < bound and k < ticks:      # the kit's refused period: the Python way
            samples = _python_tick(link, k)
            check(samples, sim.state.tolist())
            k += 1
    assert sim.contacts == ref_sim.contacts and sim.contact_ticks == ref_sim.contact_ticks
    assert sim.tau_command.tolist() == ref_sim.tau_command.tolist()
    assert sim.saturated.tolist() == ref_sim.saturated.tolist()
    assert _health(link) == _health(ref)
    if link.faults is not None:
        assert link.faults.stats == ref.faults.stats
    return stretched, codes, sim


@pytest.mark.parametrize("bounded", [True, False], ids=["bounded", "until-refused"])
def test_a_stretch_is_the_per_period_path_through_a_current_waves_faults_sonar_and_a_wall_contact(bounded):
    """250 periods (5 s) of paper-waves at fix fidelity 1.2 m from the wall, driven into it
    past tau_max in a current, through a thruster fault, a DVL lock loss and a current
    surge: every period's state and samples and the link's health at each stretch's end are
    the per-period path's. With the link's bound the kit runs every period it is given
    but those that come near the wall and the clutter storm's deliveries (the faults'
    filter alters them: Python's); without, it refuses the faults' starts and the wall's
    contacts itself too, and those go the Python way. At fix fidelity a ping's capture and
    delivery are the kit's (the compiled render; the detection handed on from the kit's
    slot), none owed."""
    stretched, codes, sim = _run_both(250, TEXT_NO_REARM, bounded=bounded)
    assert sim.contacts, "the vehicle reached the wall"
    assert OWED not in codes
    assert codes.get(SIM_NEAR, 0) >= 1 and codes.get(SIM_SONAR, 0) >= 1   # (the storm's)
    if bounded:                          # (a contact is no event known ahead)
        assert set(codes) == {SIM_NEAR, SIM_SONAR}
    else:
        assert codes.get(SIM_STOP, 0) >= 2
    assert stretched > 120


def test_a_kit_whose_driver_takes_no_delivery_captures_compiled_and_refuses_the_deliveries():
    """At fix fidelity without ``deliver`` the kit still captures its pings compiled (none
    owed) but refuses each period that delivers one (SIM_SONAR: the ping a sample of the
    Python period's poll): 150 periods (3 s, 6 pings) both ways equal."""
    stretched, codes, _ = _run_both(150, TEXT_NO_REARM, bounded=False, deliver=False)
    assert OWED not in codes and codes.get(SIM_SONAR, 0) >= 3 and stretched > 80


def test_a_stretch_at_image_fidelity_is_the_per_period_path_its_frames_rendered_at_its_end():
    """At image fidelity a frame captured in a kit's period is rendered at the stretch's
    end from that tick's state: 100 periods (2 s, 4 frames) both ways equal, the kit
    refusing each delivery (a Python period: the frame a sample)."""
    stretched, codes, _ = _run_both(100, TEXT_NO_REARM, "image", bounded=False)
    assert codes.get(SIM_SONAR, 0) >= 2 and codes.get(OWED, 0) >= 3 and stretched > 60


@pytest.mark.parametrize("sea", ["regular", "jonswap"])
def test_a_stretch_with_the_depth_ports_wave_head_is_the_per_period_path(sea):
    """The depth port reading the waves' dynamic pressure (depth_wave_pressure): the kit adds
    the head to its depth rows by the compiled rule the per-period path calls
    (sim.waves.wave_pressure_head_nb), every reading equal over 150 periods in a regular
    wave and a 150-component JONSWAP sea."""
    waves = RegularWave(0.3, 2.0, 20.0) if sea == "regular" else medium_jonswap(20.0, seed=4)

    def make():
        world = World(walls=(Wall(),), waves=waves, current=Current(0.05, 60.0))
        sim = Simulator(make_params({}), world, [-3.0, 0.0, 0.6, 0.0, 0.0, 0.0], np.zeros(6), 7,
                        sensors_config={"depth_wave_pressure": True}, fidelity="fix")
        sim.arm()
        return sim, SimLink(sim)

    stretched, codes, sim = _run_both(150, make=make)
    assert sim.sensors._head and stretched > 120


def test_the_compiled_wave_head_is_the_numpy_rule_bit_for_bit():
    """The depth port's wave head compiled (sim.waves.wave_pressure_head_nb) is the numpy
    expression it replaced (written here as the reference: the element-wise terms, np.sum)
    at 3000 random points and times of a regular wave, a reflected sea and a JONSWAP sea;
    numpy_sum_nb is np.sum for 1-1000 items. The terms' exp and cos are the C library's, one
    element at a time, as numpy's ufuncs give them on its baseline code path: on a processor
    with AVX-512 (numpy's X86_V4 dispatch) numpy's own vectorised ``np.exp`` differs from it
    in the last bit for some 5 % of arguments, which the kernel's ``math.exp`` does not follow."""
    rng = np.random.default_rng(11)
    for fld in (RegularWave(0.15, 1.5, 30.0), ReflectedSea(RegularWave(0.2, 1.8, 10.0), Wall(), 0.9),
                medium_jonswap(seed=3)):
        c = fld.realise(None)
        for _ in range(1000):
            t, x, y = rng.uniform(0, 600), rng.uniform(-20, 20), rng.uniform(-20, 20)
            z = rng.uniform(-0.5, 4.0)
            zz, h = max(z, 0.0), float(c.depth_m)
            chi = c.k * (x * np.cos(c.beta) + y * np.sin(c.beta)) + c.phase - c.omega * t
            f = np.array([(math.exp(-k * zz) + math.exp(-k * (2.0 * h - zz)))
                          / (1.0 + math.exp(-2.0 * k * h)) for k in c.k.tolist()])
            want = float(np.sum(c.amp * f * np.array([math.cos(v) for v in chi.tolist()])))
            assert wave_pressure_head_nb(t, x, y, z, c.table(), h) == want
    for n in (1, 7, 8, 9, 127, 128, 129, 300, 1000):
        for _ in range(20):
            a = rng.standard_normal(n) * 10.0 ** rng.integers(-3, 4, n)
            assert numpy_sum_nb(a) == np.sum(a)


def test_a_stretch_with_the_dvls_re_arm_window_open_is_the_per_period_path():
    """The DVL's fault re-armed 0.5 s after it clears: the operator's window (from 3.1 s)
    is not quiet, its periods go the Python way, equal all the same."""
    stretched, codes, sim = _run_both(200)
    assert 50 < stretched < 150


def test_a_period_near_the_wall_returns_a_code_and_changes_nothing():
    """A kit's period that brings the hull within reach of the wall returns SIM_NEAR with the
    state, command, sensors and the kit's log as they were; the Python period then resolves
    the contact."""
    sim, link = _build(TEXT.replace("x = 1.2", "x = 0.62").replace("[[faults]]", "[[x]]", 0))
    rows = np.empty((64, 8))
    for k in range(400):
        kit = link.stretch_kit(PERIOD)
        if kit is None:
            _python_tick(link, k)
            continue
        before = (sim.state.tolist(), kit[SK_CMD].tolist(), kit[SK_ST].tolist(), kit[SK_SCHED].tolist(),
                  kit[SK_CTL][:9].tolist(), kit[SK_BUF].tolist()[:25])
        m = sim_tick_nb(kit, rows)
        if m == SIM_NEAR:
            after = (sim.state.tolist(), kit[SK_CMD].tolist(), kit[SK_ST].tolist(), kit[SK_SCHED].tolist(),
                     kit[SK_CTL][:9].tolist(), kit[SK_BUF].tolist()[:25])
            assert after == before
            link.note_stretch(kit)
            n_contacts = sim.contact_ticks
            _python_tick(link, k)
            assert sim.contact_ticks >= n_contacts
            return
        if m < 0:
            link.note_stretch(kit)
            _python_tick(link, k)
            continue
        send_tau_nb(kit, _command(k))
        link.note_stretch(kit)
    pytest.fail("the vehicle never came near the wall")


def test_a_non_finite_command_is_refused_by_send_tau_nb_and_the_command_kept():
    """send_tau_nb refuses a NaN or an infinity (SIM_TAU) leaving the held command and the
    log as they were, as set_tau refuses it (ValueError, the previous command in force); a
    sum that overflows of 4 finite numbers passes, as in set_tau."""
    sim, link = _build()
    link.advance(PERIOD)
    assert link.stretch_kit(PERIOD) is None   # (the period's samples not yet polled)
    link.poll()
    kit = link.stretch_kit(PERIOD)
    assert kit is not None
    before = (kit[SK_CMD].tolist(), kit[SK_CTL][:9].tolist())
    for bad in ([math.nan, 0, 0, 0], [0, 0, math.inf, 0], [0, 0, 0, -math.inf]):
        assert send_tau_nb(kit, np.array(bad, float)) == SIM_TAU
        with pytest.raises(ValueError):
            sim.set_tau(np.array(bad, float))
    assert (kit[SK_CMD].tolist(), kit[SK_CTL][:9].tolist()) == before
    assert send_tau_nb(kit, np.array([1e308, 1e308, 0.0, 0.0])) == 0


def test_an_active_fault_gives_no_kit_and_a_quiet_injector_bounds_the_stretch_by_its_next_start():
    """Before the first step (the injector's vehicle faults not yet set) and while a fault
    is active the link gives no kit; a quiet injector bounds the stretch at the last period
    ending before the next start (1.13 s: the period ending at 1.12 s), and the periods
    after the thruster fault's end wait for its end set on the simulator; the DVL's re-arm
    window ([3.17, 13.17) s) is not quiet."""
    sim, link = _build()
    inj = link.faults
    assert inj.quiet_until(0.0) == 0.0 and link.stretch_kit(PERIOD) is None
    _python_tick(link, 0)                 # (the injector's first before_step)
    assert inj.quiet_until(sim.t) == 1.13
    # the frame captured at 0 s delivered at 0.2 s: the periods ending at 0.04 ... 0.18 s,
    # unless the kit delivers it (the driver takes it from the kit: then the injector's
    # next start bounds the stretch)
    assert sim._pending[0][0] == 200 and sim.stretch_bound(PERIOD) == 8
    assert link.stretch_bound(PERIOD) == 8
    assert sim.stretch_bound(PERIOD, True) == 2 ** 31
    assert link.stretch_bound(PERIOD, True) == 55   # 0.02 + 55 x 0.02 = 1.12 s
    sim._pending.clear()                            # (as if no frame were due)
    sim._next_capture_ms = math.inf
    assert link.stretch_bound(PERIOD) == 55
    assert [inj.quiet_until(t) for t in (1.2, 1.8, 2.3, 3.0, 3.2, 14.0)] == [
        1.2, 2.27, 2.3, 3.07, 3.2, math.inf]
    k = 1
    while sim.t < 1.14:
        _python_tick(link, k)
        k += 1
    assert link.stretch_kit(PERIOD) is None and link.stretch_bound(PERIOD) == 0
    while sim.t < 1.74:                  # the period from 1.72 s: its before_step at 1.72 s
        _python_tick(link, k)
        k += 1
    assert sim._thr_fault is not None and link.stretch_kit(PERIOD) is None  # ended at 1.73 s
    _python_tick(link, k)                # before_step(1.74): the fault cleared
    assert sim._thr_fault is None and link.stretch_kit(PERIOD) is not None


def test_a_kit_runs_every_period_it_is_made_for_and_is_made_again_only_when_it_needs_room():
    """A kit made for 300 periods runs 300 (its noise drawn ahead, its log's room) without a
    code; the next kits, for fewer periods, are the same arrays refreshed; the run equals
    the per-period path's (its state after the 300 periods and 40 more in 4 stretches)."""
    def make():
        sim = Simulator(make_params({}), World(current=Current(0.05, 60.0)),
                        [-3.0, 0.0, 0.6, 0.0, 0.0, 0.3], np.zeros(6), 5, sonar_config=False)
        sim.arm()
        link = SimLink(sim)
        link.advance(PERIOD)
        link.poll()
        return sim, link

    ref_sim, ref = make()
    sim, link = make()
    rows = np.empty((64, 8))
    kit = link.stretch_kit(PERIOD, 300)
    arena = kit[SK_CTL]
    for k in range(300):
        assert sim_tick_nb(kit, rows) >= 0
        assert send_tau_nb(kit, _command(k)) == 0
        _python_tick(ref, k)
    link.note_stretch(kit)
    for k in range(300, 340, 10):
        kit = link.stretch_kit(PERIOD, 10)
        assert kit[SK_CTL] is arena
        for i in range(10):
            assert sim_tick_nb(kit, rows) >= 0
            send_tau_nb(kit, _command(k + i))
            _python_tick(ref, k + i)
        link.note_stretch(kit)
    assert sim.state.tolist() == ref_sim.state.tolist() and _health(link) == _health(ref)
    assert sim_tick_nb(kit, rows) == SIM_STOP          # an ended kit runs nothing


def test_a_kit_not_ended_is_refused_a_second_kit_so_no_period_is_lost():
    """A kit that ran a period must be ended (note_stretch) before the next is made: else
    stretch_kit raises, naming the call, rather than start again from the tick counter the
    Python side still holds (the period, its samples' times for health lost)."""
    sim, link = _build()
    _python_tick(link, 0)
    kit = link.stretch_kit(PERIOD)
    assert sim_tick_nb(kit, np.empty((64, 8))) >= 0
    with pytest.raises(RuntimeError, match="note_stretch"):
        link.stretch_kit(PERIOD)
    link.note_stretch(kit)
    assert link.stretch_kit(PERIOD) is not None


def test_a_current_surge_and_a_clutter_storm_on_let_the_stretch_run_to_their_end():
    """While a current surge is on (set on the simulator at its first period, the Python
    way) and while a clutter storm is on (it alters frames at their delivery, a Python
    period) the injector is quiet for a stretch, until the surge's end (the current set
    back) and the storm's; the periods both ways equal (the test above)."""
    sim, link = _build(TEXT_NO_REARM)
    inj = link.faults
    k = 0
    while sim.t < 3.08:
        _python_tick(link, k)
        k += 1
    assert inj.quiet_until(sim.t) == sim.t              # on, its current not yet set
    _python_tick(link, k)                               # (before_step at 3.08 s sets it)
    assert inj.quiet_until(sim.t) == 3.07 + 0.4          # (its end_s)
    kit = link.stretch_kit(PERIOD)
    assert kit is not None and link.stretch_bound(PERIOD) >= 1
    link.note_stretch(kit)
    assert inj.quiet_until(3.5) == 3.5                  # the surge's end not yet set back
    while sim.t < 3.7:
        _python_tick(link, k)
        k += 1
    assert inj.quiet_until(sim.t) == 3.6 + 1.3          # in the storm: until its end
