"""sonarservo replay: a recorded simulator run re-run open loop through detection, fusion and control."""
from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from core.recording import cdr
from tools.replay import format_report, load_inputs, replay
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "run.mcap"
    run_scenario(load_scenario("paper-calm"), 1, 12.0, record=str(path), keep_series=False)
    return path, load_inputs(path)


def test_replay_with_unchanged_parameters_reproduces_fixes_estimates_and_tau_bit_for_bit(inputs):
    _, inp = inputs
    rep = replay(inp)
    assert rep["frames_dropped"] == 0       # a lockstep run waits for the writer, never drops
    assert rep["exact"] and rep["ticks"] == 600 and rep["ticks_mode_differs"] == 0
    rec, rp = rep["series"]["recorded"], rep["series"]["replayed"]
    assert [r["tau"] for r in rec] == [r["tau"] for r in rp]
    assert [r["estimate"]["x"] for r in rec] == [r["estimate"]["x"] for r in rp]
    fr, fp = rep["series"]["fixes_recorded"], rep["series"]["fixes_replayed"]
    assert len(fr) == len(fp) == 24 and [(f["x"], f["psi"]) for f in fr] == [(f["x"], f["psi"]) for f in fp]
    assert all(s["max"] == 0.0 and s["identical"] == s["compared"] for s in rep["differences"].values())


def test_a_higher_threshold_changes_the_fixes_counts_and_positions(inputs):
    _, inp = inputs
    base = replay(inp)
    rep = replay(inp, {"threshold": 200.0})
    assert not rep["exact"]
    assert rep["fixes"]["replayed"]["accepted"] < base["fixes"]["replayed"]["accepted"]
    assert rep["fixes"]["changed"] > 0 and rep["differences"]["fix_x"]["max"] > 0.05
    assert rep["differences"]["tau_X"]["max"] > 0.0


def test_cli_replays_with_json_csv_and_plot(inputs, tmp_path):
    path, _ = inputs
    out = tmp_path / "r.json"
    p = subprocess.run([sys.executable, "-m", "sonarservo", "replay", str(path), "--set", "threshold=200",
                        "--json", str(out), "--csv", str(tmp_path / "r.csv"), "--plot", str(tmp_path / "r.png")],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    rep = json.loads(out.read_text())
    assert rep["set"] == {"threshold": 200.0} and rep["fixes"]["changed"] > 0
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len((tmp_path / "r.csv").read_text().splitlines()) == 601
    wrote = p.stdout.strip().splitlines()[-1]  # every file it wrote, named at the end
    assert wrote.startswith("wrote ") and all(str(tmp_path / f) in wrote for f in ("r.csv", "r.png", "r.json"))


def test_the_plot_title_says_the_set_in_words_not_a_python_dict():
    from tools.replay import set_text
    assert set_text({}) == "as recorded"
    assert set_text({"threshold": 200.0, "x_d": 3.0}) == "--set threshold=200, x_d=3"


def test_cli_refuses_an_unknown_key_naming_it(inputs):
    path, _ = inputs
    p = subprocess.run([sys.executable, "-m", "sonarservo", "replay", str(path), "--set", "thresh=1"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "thresh: unknown key" in p.stderr and "Traceback" not in p.stderr


def test_real_oculus_pings_import_as_a_recording_and_replay_through_the_detector(data_dir, tmp_path):
    from tools.oculus_import import import_oculus
    out = tmp_path / "oculus.mcap"
    st = import_oculus([str(data_dir / "sonar" / "one_ping_8bit.raw"),
                        str(data_dir / "sonar" / "three_pings_8bit.raw")], str(out))
    assert st["pings"] == 4 and st["frames"] == 4 and st["frames_dropped"] == 0
    inp = load_inputs(out)
    first = inp.ticks[0].samples[0]
    assert first.source == "oculus" and first.image.shape == (703, 256)
    same = replay(inp)
    assert same["exact"] and same["fixes"]["recorded"]["total"] == 4
    fix0 = same["series"]["fixes_replayed"][0]
    assert fix0["accepted"] and 0.6 <= fix0["x"] <= 1.0      # the real band at ~0.74 m
    blind = replay(inp, {"threshold": 250.0})
    assert blind["fixes"]["replayed"]["accepted"] == 0 and blind["fixes"]["changed"] >= 1


@pytest.fixture(scope="module")
def closed_loop_unchanged(inputs):
    """The recording re-run closed loop with its own parameters (two tests read it)."""
    from tools.closed_loop import closed_loop
    return closed_loop(inputs[0])


def test_closed_loop_rerun_with_unchanged_parameters_reproduces_the_recorded_run_exactly(closed_loop_unchanged):
    rep = closed_loop_unchanged
    assert rep["closed_loop"] and rep["scenario"] == "paper-calm" and rep["seed"] == 1
    assert rep["exact"] and rep["ticks"] == 600 and rep["ticks_mode_differs"] == 0
    rec, rp = rep["series"]["recorded"], rep["series"]["replayed"]
    assert [r["tau"] for r in rec] == [r["tau"] for r in rp]
    assert [r["estimate"] for r in rec] == [r["estimate"] for r in rp]
    fr, fp = rep["series"]["fixes_recorded"], rep["series"]["fixes_replayed"]
    assert len(fr) == len(fp) == 24 and [(f["x"], f["psi"]) for f in fr] == [(f["x"], f["psi"]) for f in fp]


def test_closed_loop_rerun_with_a_changed_gain_moves_the_vehicle_differently(inputs, closed_loop_unchanged):
    from tools.closed_loop import closed_loop
    path, _ = inputs
    base = closed_loop_unchanged
    rep = closed_loop(path, {"kx": 1.4})
    assert rep["set"] == {"kx": 1.4} and not rep["exact"]
    # closed loop: the stiffer x loop changes the thrust, so the vehicle, so what the sonar saw
    assert rep["differences"]["tau_X"]["max"] > 1.0
    assert rep["differences"]["x"]["max"] > 0.01 and rep["differences"]["fix_x"]["max"] > 0.01
    assert rep["fixes"]["changed"] > 10
    assert rep["summary"]["ex_rms_m"] != base["summary"]["ex_rms_m"]


def test_cli_closed_loop_reports_as_the_open_loop_replay(inputs):
    path, _ = inputs
    out = subprocess.run([sys.executable, "-m", "sonarservo", "replay", str(path), "--closed-loop",
                          "--set", "kpsi=0.3", "--json", "-"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert rep["closed_loop"] is True and rep["set"] == {"kpsi": 0.3} and rep["exact"] is False
    assert set(rep["differences"]) == {"x", "psi", "z", "ydot", "tau_X", "tau_Y", "tau_Z", "tau_N", "fix_x", "fix_psi"}
    bad = subprocess.run([sys.executable, "-m", "sonarservo", "replay", str(path), "--closed-loop",
                          "--set", "kq=1"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert bad.returncode == 2 and "--set kq: not a setpoint, gain or detector setting" in bad.stderr
    wild = subprocess.run([sys.executable, "-m", "sonarservo", "replay", str(path), "--closed-loop",
                           "--set", "kx=7"], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert wild.returncode == 2 and "--set: [gains] kx: 7 is out of bounds" in wild.stderr, wild.stderr


# ---------------------------------------------------------------------------- damaged recordings
@pytest.fixture(scope="module")
def damaged(inputs, tmp_path_factory):
    """The recorded run with one bit flipped in the file inside the 10th sonar image's pixels."""
    from mcap_damage import flip_image_bit
    path, _ = inputs
    out = tmp_path_factory.mktemp("damaged") / "flipped.mcap"
    flip = flip_image_bit(path, out, nth=10)
    return out, flip


def test_cli_replay_goes_on_past_a_flipped_bit_in_one_sonar_image_naming_file_time_and_what(damaged):
    path, flip = damaged
    out = path.with_suffix(".json")
    p = subprocess.run([sys.executable, "-m", "sonarservo", "replay", str(path), "--json", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("replayed 600 ticks (12.0 s)") and "libpng" not in p.stderr
    assert (f"damaged: {path}: sonar frame at t={flip['frame_t']:.3f} s: sonar image: its pixels fail "
            "their CRC (damaged data): skipped") in p.stdout
    assert f"damaged: {path}: chunk {flip['chunk']} at byte " in p.stdout and "CRC mismatch" in p.stdout
    assert "damaged in the recording: 1 sonar frame and 0 other samples skipped" in p.stdout
    rep = json.loads(out.read_text())
    assert rep["frames_damaged"] == 1 and rep["ticks"] == 600 and not rep["exact"]
    assert rep["fixes"]["recorded"]["total"] == 24 and rep["fixes"]["replayed"]["total"] == 23


def test_replay_json_to_stdout_says_the_damage_on_stderr_in_one_line(damaged, capsys):
    from tools.replay import main
    path, _ = damaged
    assert main([str(path), "--json", "-"]) == 0
    out = capsys.readouterr()
    assert out.err == f"sonarservo replay: {path}: 2 damaged parts read past, 1 frame skipped (the report's 'damage' lists them)\n"
    assert json.loads(out.out)["frames_damaged"] == 1


def test_a_damaged_frame_is_replayed_as_a_frame_the_sonar_did_not_deliver(inputs, damaged):
    path, flip = damaged
    _, whole = inputs
    inp = load_inputs(path)
    assert sum(t.frames_damaged for t in inp.ticks) == 1
    # the reference: the undamaged recording with that one frame taken out of its tick
    ref = load_inputs(inputs[0])
    k = next(i for i, t in enumerate(ref.ticks) for s in t.samples
             if type(s).__name__ == "SonarFrame" and s.t == flip["frame_t"])
    ref.ticks[k].samples = [s for s in ref.ticks[k].samples
                            if not (type(s).__name__ == "SonarFrame" and s.t == flip["frame_t"])]
    got, want, live = replay(inp), replay(ref), replay(whole)
    assert got["series"]["replayed"] == want["series"]["replayed"]
    assert got["series"]["fixes_replayed"] == want["series"]["fixes_replayed"]
    # bit for bit with the live run up to the damaged frame's tick; the frame's fix missing after
    assert got["series"]["replayed"][:k] == live["series"]["replayed"][:k]
    assert live["exact"] and got["differences"]["tau_X"]["max"] > 0.0
    assert [f["t"] for f in live["series"]["fixes_replayed"] if f["t"] != flip["frame_t"]] == \
        [f["t"] for f in got["series"]["fixes_replayed"]]


def test_a_chunk_that_does_not_decompress_costs_its_ticks_and_the_rest_is_compared_by_time(inputs, tmp_path):
    from mcap_damage import _channels, _messages, chunks, flip_bit, rechunked
    path, whole = inputs
    path = rechunked(path, tmp_path / "rechunked.mcap")   # chunks by size, not the wall clock
    assert replay(load_inputs(path))["exact"]
    top = _channels(path)
    with_ticks = [c for c in chunks(path) if any(top.get(m.channel_id) == "/sonarservo/tick" for m in _messages(c.chunk))]
    assert len(with_ticks) >= 2    # at least two in 12 s
    def core_ns(m):  # core time, ns (log times are on the wall clock; each message carries t:
        # a CDR message's first field, the tick's, the poll's and the samples', a JSON one's "t")
        data = bytes(m.data)
        return round((struct.unpack_from("<d", data, 4)[0] if data[:4] == cdr.HEADER
                      else json.loads(data)["t"]) * 1e9)

    polls = [{core_ns(m) for m in _messages(c.chunk) if top.get(m.channel_id) == "/sonarservo/in/poll"}
             for c in with_ticks]
    # the first chunk that begins 2 s or more in, else the last
    k = next((i for i, p in enumerate(polls) if p and min(p) >= 2e9), len(with_ticks) - 1)
    lost, lost_t = with_ticks[k], polls[k]
    bad = tmp_path / "lost_chunk.mcap"
    flip_bit(path, bad, lost.data_offset)          # the chunk's LZ4 frame magic
    inp = load_inputs(bad)
    assert inp.damage[0].startswith(f"{bad}: chunk {lost.index} at byte {lost.offset}: cannot be decompressed or parsed")
    assert 600 - len(lost_t) - 1 <= len(inp.ticks) <= 600 - len(lost_t)   # a poll whose tick record was lost
    rep, live = replay(inp), replay(whole)
    rec, rp = rep["series"]["recorded"], rep["series"]["replayed"]
    assert [r["t"] for r in rec] == [r["t"] for r in rp] and len(rp) >= len(inp.ticks) - 2
    assert rep["ticks_unpaired"] <= 2     # a poll and its tick record either side of the chunk's ends
    # every tick before the lost chunk's first message (less a tick: a poll may precede its samples) as live
    first_ns = min(core_ns(m) for m in _messages(lost.chunk) if top.get(m.channel_id, "").startswith("/sonarservo/in/"))
    before = [r for r in live["series"]["replayed"] if r["t"] * 1e9 < first_ns - 20e6]
    assert len(before) > 5 and rp[:len(before)] == before
    assert f"damaged: {bad}: chunk {lost.index} at byte {lost.offset}" in format_report(rep)


def test_png_damage_names_every_single_bit_flip_of_a_real_frame_png(inputs):
    import random
    from core.recording.codec import image_png, png_damage
    _, inp = inputs
    frame = next(s for t in inp.ticks for s in t.samples if type(s).__name__ == "SonarFrame")
    png = image_png(frame)
    assert png_damage(png) is None
    rnd = random.Random(3)
    for _ in range(400):
        at = rnd.randrange(len(png))
        b = bytearray(png)
        b[at] ^= 1 << rnd.randrange(8)
        why = png_damage(bytes(b))
        assert why is not None, at
        assert why.startswith(("not a PNG", "PNG chunk", "PNG cut short")), why
    assert png_damage(png[:len(png) // 2]).endswith("runs past the image's end")


def test_a_replay_with_no_estimate_says_no_estimate_rather_than_max_0(inputs):
    """A threshold no return reaches: no fix, so no estimate of x, psi or ydot in the replay;
    the report says so (it read 'x max 0 rms 0 (0/600 identical)', as if they agreed)."""
    _, inp = inputs
    rep = replay(inp, {"threshold": 255.0})
    assert rep["fixes"]["replayed"]["accepted"] == 0
    x = rep["differences"]["x"]
    assert x["both"] == 0 and x["max"] is None and x["recorded_only"] > 500
    text = format_report(rep)
    line = next(ln for ln in text.splitlines() if ln.split()[:1] == ["x"])
    assert line.split(None, 1)[1].startswith(
        f"no estimate in the replay (the recording had one on {x['recorded_only']} of 600)")
    assert "max 0 " not in line
    assert next(ln for ln in text.splitlines() if ln.split()[:1] == ["z"]).split()[1] == "max"


def test_the_comparison_gives_each_quantitys_max_rms_and_counts_of_a_replay_that_differs():
    """The comparison in bulk (a column a quantity) against the figures worked by hand: a
    difference where both have a value, an estimate or a tau on one side only, inf against inf
    (identical, its difference NaN), -0.0 against 0.0 (identical), ticks past the shorter side
    unpaired."""
    from tools.replay import compare
    est = lambda x, psi: {"x": x, "psi": psi, "z": 1.0, "ydot": 0.0}   # noqa: E731
    rec = [{"t": 0.0, "mode": "SERVOING", "estimate": est(2.5, 0.1), "tau": [1.0, 0.0, 0.0, -0.0]},
           {"t": 0.02, "mode": "SERVOING", "estimate": est(2.5, 0.2), "tau": [1.0, 0.0, 0.0, 0.0]},
           {"t": 0.04, "mode": "SERVOING", "estimate": None, "tau": [1.0, 0.0, float("inf"), 0.0]},
           {"t": 0.06, "mode": "SERVOING", "estimate": est(2.0, 0.0), "tau": None}]
    rep = [{"t": 0.0, "mode": "SERVOING", "estimate": est(2.75, 0.1), "tau": [1.0, 0.0, 0.0, 0.0]},
           {"t": 0.02, "mode": "HOLD", "estimate": None, "tau": [0.5, 0.0, 0.0, 0.0]},
           {"t": 0.04, "mode": "SERVOING", "estimate": est(3.0, 0.0), "tau": [1.0, 0.0, float("inf"), 0.0]}]
    r = compare(rec, rep, [], [])
    d = r["differences"]
    assert not r["exact"] and r["ticks_mode_differs"] == 1
    assert d["x"] == {"max": 0.25, "rms": 0.25, "compared": 3, "identical": 0, "both": 1,
                      "recorded_only": 1, "replayed_only": 1, "one_missing": 2}
    assert d["psi"]["max"] == 0.0 and d["psi"]["identical"] == 1 and d["psi"]["both"] == 1
    assert d["tau_X"]["max"] == 0.5 and d["tau_X"]["rms"] == pytest.approx(0.5 / 3 ** 0.5, rel=1e-15)
    assert d["tau_X"]["identical"] == 2 and d["tau_X"]["compared"] == 3
    assert d["tau_Z"]["identical"] == 3 and d["tau_Z"]["max"] != d["tau_Z"]["max"]   # inf == inf, inf - inf NaN
    assert d["tau_N"]["identical"] == 3 and d["tau_N"]["max"] == 0.0                  # -0.0 == 0.0
