"""The engine's steady tick (core.engine: a quiet SERVOING or CORNER tick leaves its surge look
to the law's compiled call, core.control.looked_control_tick): the same thrust, raw thrust,
integral force, errors, saturation, surge monitor state and tuning journal figures, to the bit,
every tick, as an engine that runs the look in the ladder (``steady_ticks = False``), through
a surge fault the monitor reports in such a tick, a current and an operator's gain change."""
from __future__ import annotations

import tomllib

import core.control
from core.clock import run_lockstep
from core.engine import Engine
from sim.experiments.campaign import to_toml
from sim.scenario import BUILTINS, build, parse_scenario


class LookInLadder(Engine):
    """The reference: a quiet tick runs its surge look in the ladder, then the law."""

    steady_ticks = False


def _scenario(faults: list[dict]):
    data = tomllib.loads(BUILTINS["paper-calm"])
    data["current"] = {"speed_mps": 0.1, "direction_deg": 90.0}
    data["faults"] = faults
    return parse_scenario(to_toml(data), "steady", "test")


def _fly(engine_cls, faults: list[dict], duration: float, commands: dict) -> list[tuple]:
    """paper-calm at fix fidelity in a 0.1 m/s current across the wall, armed, with
    ``faults`` and ``commands`` (tick index -> command); each tick's state as bytes."""
    _, link, cfg = build(_scenario(faults), 1, fidelity="fix")
    eng = engine_cls(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    rows: list[tuple] = []

    def on_tick(e) -> None:
        if link.faults is not None:
            link.faults.on_tick(e, e.t)
        seg = e.tuning._seg
        rows.append((e.t, str(e.mode), e.mode_reason, e.tau.tobytes(), e.tau_raw.tobytes(),
                     e.tau_i.tobytes(), repr(e.errors), e.saturated.tobytes(),
                     e.surge_monitor._st.tobytes(), e.surge_monitor._buf.tobytes(),
                     None if seg is None else seg.stats.tobytes(), e.follower._work.tobytes(),
                     repr(e.tuning.segments)))
        cmd = commands.get(len(rows))
        if cmd is not None:
            assert e.command(cmd)["ok"]

    run_lockstep(eng, link, duration, on_tick)
    return rows


def _counted(monkeypatch) -> list[int]:
    """The codes of every steady tick's compiled call (the look's: 0 nothing to say)."""
    codes: list[int] = []
    kernel = core.control.looked_control_tick

    def counted(*args):
        out = kernel(*args)
        codes.append(out[0])
        return out
    monkeypatch.setattr(core.control, "looked_control_tick", counted)
    return codes


def test_a_surge_fault_reported_in_a_steady_tick_gives_the_bits_of_the_look_in_the_ladder(
        monkeypatch):
    """The surge thruster stuck full ahead from 0.5 s (the monitor's fault comes in a quiet
    tick: the steady call runs no law, the ladder walks on the news into TOO NEAR's evasion,
    held clear: 0.5 s after the arm nothing says the sea is calm, so no cut, session 17's
    ``sea_calm``): every tick's thrust, errors, integrators, monitor and journal equal to
    the bit those of the engine running the look in its ladder."""
    faults = [{"kind": "thruster", "axis": "X", "mode": "stuck", "start_s": 0.5,
               "duration_s": 20.0}]
    codes = _counted(monkeypatch)
    steady = _fly(Engine, faults, 25.0, {})
    n_steady = len(codes)
    ladder = _fly(LookInLadder, faults, 25.0, {})
    assert len(codes) == n_steady   # (the reference never makes the steady call)
    assert n_steady > 100 and any(c != 0 for c in codes), (n_steady, set(codes))
    modes = [r[1] for r in steady]
    assert "TOO NEAR" in modes and "FAILSAFE" not in modes
    assert len(steady) == len(ladder)
    for a, b in zip(steady, ladder):
        assert a == b


def test_a_quiet_run_with_a_gain_change_flies_its_steady_ticks_to_the_bits_of_the_ladders(
        monkeypatch):
    """30 s of paper-calm in a current, ``kx`` set at 15 s (the journal's segment changes):
    most ticks are steady, and every tick's state and the journal's closed and open
    segments equal to the bit the reference's."""
    codes = _counted(monkeypatch)
    steady = _fly(Engine, [], 30.0, {750: {"op": "set", "key": "kx", "value": 0.9}})
    ladder = _fly(LookInLadder, [], 30.0, {750: {"op": "set", "key": "kx", "value": 0.9}})
    assert len(codes) > 0.8 * len(steady) and set(codes) == {0}
    assert len(steady) == len(ladder)
    for a, b in zip(steady, ladder):
        assert a == b


class LadderResultDropped(Engine):
    """A wrapper of the ladder that drops whatever it returns (as a profiler or a bench's
    timer may): the steady tick must not depend on the ladder's return value."""

    def _update_mode(self, t, est):
        super()._update_mode(t, est)


class LawLeavesLook(Engine):
    """A SERVOING law that does not run the look the ladder left it (a subclass's own law):
    the tick must run it after the law."""

    def _follow(self, est, *args, **kwargs):
        look, self._look = self._look, None
        try:
            return super()._follow(est, *args, **kwargs)
        finally:
            self._look = look


_STUCK = [{"kind": "thruster", "axis": "X", "mode": "stuck", "start_s": 0.5, "duration_s": 20.0}]


def test_a_ladder_whose_result_a_wrapper_drops_still_sees_the_surge_fault_to_the_bit():
    """The surge thruster stuck from 0.5 s: an engine whose ladder is wrapped by a caller that
    drops its result flies every tick to the bits of the reference (the fault seen in the
    same quiet tick, TOO NEAR's evasion and FAILSAFE at the same ticks)."""
    wrapped = _fly(LadderResultDropped, _STUCK, 25.0, {})
    ladder = _fly(LookInLadder, _STUCK, 25.0, {})
    assert "TOO NEAR" in [r[1] for r in wrapped]
    assert wrapped == ladder


def test_a_look_the_law_leaves_is_run_by_the_tick_and_the_fault_seen_at_the_same_tick():
    """The same fault under a law that leaves the look: the tick runs the monitor after the
    law, so every mode change comes at the same tick with the same reason as the
    reference's, and the monitor's state is the reference's every tick."""
    left = _fly(LawLeavesLook, _STUCK, 25.0, {})
    ladder = _fly(LookInLadder, _STUCK, 25.0, {})

    def changes(rows):
        return [(i, r[1], r[2]) for i, r in enumerate(rows) if i == 0 or rows[i - 1][1:3] != r[1:3]]
    assert len(left) == len(ladder)
    assert changes(left) == changes(ladder)
    assert any(m == "TOO NEAR" for _, m, _ in changes(left))
    assert [r[8] for r in left] == [r[8] for r in ladder]   # the monitor's state vector


def test_a_steady_tick_whose_monitor_ring_is_full_gives_the_bits_of_the_look_in_the_ladder(
        monkeypatch):
    """The surge monitor's ring made 8 rows (its window needs ~100): a steady tick's compiled
    call finds it full, does nothing, and leaves the tick to the monitor's own update (it grows
    the ring) and the law run again through ``_control``; every tick's thrust, errors,
    monitor and journal equal to the bit the reference's, whose ladder runs the look."""
    import core.actuator_monitor
    from core.actuator_monitor import RING_FULL
    monkeypatch.setattr(core.actuator_monitor, "WINDOW_ROWS", 8)
    codes = _counted(monkeypatch)
    steady = _fly(Engine, [], 6.0, {})
    ladder = _fly(LookInLadder, [], 6.0, {})
    assert RING_FULL in codes, sorted(set(codes))
    assert len(steady) == len(ladder) > 250
    for a, b in zip(steady, ladder):
        assert a == b
