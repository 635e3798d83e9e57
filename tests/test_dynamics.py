"""Vehicle dynamics (sim/dynamics.py, sim/params.py) against the reference run and physics."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim import simulate_open_loop
from sim import dynamics as dyn
from sim.params import DEFAULT_PARAMS, SIM_ONLY_KEYS, SONAR_LEVER_ARM, make_params
from sim.waves import medium, RegularWave


def _ref_tau(t: float) -> np.ndarray:
    if t < 10.0:
        return np.array([20.0, 10.0, 5.0, 0.0, 0.0, 2.0])
    if t < 20.0:
        return np.array([-10.0, 5.0, -5.0, 0.0, 0.0, -1.0])
    return np.zeros(6)


@pytest.fixture(scope="module")
def reference(data_dir):
    meta = json.loads((data_dir / "reference" / "pvs_nessie_openloop_40s.json").read_text())
    csv = np.loadtxt(data_dir / "reference" / "pvs_nessie_openloop_40s.csv", delimiter=",", skiprows=1)
    return meta["params"], csv


# ---------------------------------------------------------------- parameters
def test_default_params_have_exactly_the_reference_json_keys_plus_the_sim_only_ones(reference):
    params, _ = reference
    assert set(DEFAULT_PARAMS) == set(params) | set(SIM_ONLY_KEYS)
    assert not set(SIM_ONLY_KEYS) & set(params)
    assert DEFAULT_PARAMS["thrust_gain"] == 1.0      # neutral: the reference set is complete
    p = make_params(params)
    for k, v in params.items():
        assert np.allclose(p[k], v), k
    assert SONAR_LEVER_ARM == (0.35, 0.0, 0.0)


def test_make_params_rejects_unknown_key_by_name():
    with pytest.raises(ValueError, match="Xuuu"):
        make_params({"Xuuu": 1.0})


@pytest.mark.parametrize("over, word", [
    ({"m": "heavy"}, "m: 'heavy' is not a number"),
    ({"m": -4.0}, "m:"),
    ({"tau_max": (1.0, 2.0)}, "tau_max: expected 4"),
    ({"r_bg": (0.0, 0.0, float("nan"))}, "r_bg"),
    ({"Xu": True}, "Xu"),
])
def test_make_params_rejects_bad_values_with_named_error(over, word):
    with pytest.raises(ValueError, match=word.replace("(", r"\(")):
        make_params(over)


def test_make_params_applies_nothing_when_one_override_is_bad():
    before = dict(DEFAULT_PARAMS)
    with pytest.raises(ValueError):
        make_params({"m": 50.0, "Iz": -1.0})
    assert DEFAULT_PARAMS == before


# ---------------------------------------------------------------- matrices
def test_mass_matrix_matches_vehicle_md_derived_figures():
    M = dyn.mass_matrix(make_params())
    assert np.allclose(np.diag(M), [52.0, 80.0, 85.0, 2.664, 2.614, 2.900], atol=1e-12)
    assert M[0, 4] == pytest.approx(1.6) and M[4, 0] == pytest.approx(1.6)
    assert M[1, 3] == pytest.approx(-1.6) and M[3, 1] == pytest.approx(-1.6)
    off = M.copy()
    off[np.diag_indices(6)] = 0
    off[0, 4] = off[4, 0] = off[1, 3] = off[3, 1] = 0
    assert np.all(off == 0)


def test_coriolis_matrices_are_skew_symmetric_and_do_no_work():
    p = make_params()
    rng = np.random.default_rng(3)
    for M in (dyn.rigid_body_mass(p), dyn.added_mass(p)):
        for _ in range(5):
            nu = rng.normal(size=6)
            C = dyn.coriolis_matrix(M, nu)
            assert np.allclose(C, -C.T, atol=1e-14)
            assert abs(nu @ C @ nu) < 1e-12


def test_munk_moment_is_28_uv():
    """C_A keeps the Munk moment (Yvd - Xud) u v = 28 u v N m (docs/VEHICLE.md §3)."""
    p = make_params()
    nu = np.array([0.3, 0.2, 0.0, 0.0, 0.0, 0.0])
    N_munk = -(dyn.coriolis_matrix(dyn.added_mass(p), nu) @ nu)[5]
    assert N_munk == pytest.approx(-28.0 * 0.3 * 0.2)  # -(C nu): destabilising term on the rhs


def test_restoring_forces_are_bg_moment_when_neutral():
    p = make_params()
    eta = np.array([0, 0, 1, math.radians(10), math.radians(-5), 0.3])
    g = dyn.restoring_forces(p, eta)
    zgW = 0.04 * 40 * 9.81
    assert np.allclose(g[:3], 0.0, atol=1e-12)
    assert g[3] == pytest.approx(zgW * math.cos(eta[4]) * math.sin(eta[3]))
    assert g[4] == pytest.approx(zgW * math.sin(eta[4]))
    assert g[5] == pytest.approx(0.0)


def test_J1_is_a_rotation_and_J2_inverts_body_rates():
    eta2 = np.array([0.1, -0.2, 2.5])
    R = dyn.J1(eta2)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # yaw-only rotation sends body x to (cos psi, sin psi, 0)
    assert np.allclose(dyn.J1(np.array([0, 0, 0.5])) @ [1, 0, 0], [math.cos(0.5), math.sin(0.5), 0])
    assert np.allclose(dyn.J2(np.zeros(3)), np.eye(3))


def test_J1_is_the_zyx_euler_rotation_of_eq2_and_its_compiled_copy_is_equal():
    """J1(phi, theta, psi) = Rz(psi) Ry(theta) Rx(phi) (Fossen's ZYX convention, paper eq. 2),
    built here from the three elementary rotations; the simulator's allocation-free compiled
    copy (dyn.J1_into) gives the same matrix to the last bit."""
    from core.fossen import J1

    def Rx(a):
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def Ry(a):
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def Rz(a):
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    rng = np.random.default_rng(4)
    for phi, theta, psi in rng.uniform(-math.pi, math.pi, (50, 3)):
        np.testing.assert_allclose(J1(phi, theta, psi), Rz(psi) @ Ry(theta) @ Rx(phi), atol=1e-15)
        R = np.empty(9)
        dyn.J1_into(phi, theta, psi, R)
        np.testing.assert_array_equal(R.reshape(3, 3), J1(phi, theta, psi))


def test_wrap_maps_angles_to_minus_pi_pi_and_its_compiled_copy_is_equal():
    from core.fossen import wrap
    assert wrap(math.pi) == -math.pi and wrap(-math.pi) == -math.pi
    assert wrap(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap(-0.1 - 4 * math.pi) == pytest.approx(-0.1)
    a = np.linspace(-20.0, 20.0, 4001)
    np.testing.assert_array_equal(wrap(a), [wrap(float(x)) for x in a])   # arrays too
    assert [dyn.wrap_nb(float(x)) for x in a] == [wrap(float(x)) for x in a]


def _station_kinematics(wave, t, x, xi):
    """Wave velocity and acceleration (+ convective term) at hull stations xi of state x whose
    mean position is its position: station j level at p + xi_j (cos psi, sin psi, 0), moving
    with xi_j psi_dot (-sin psi, cos psi, 0)."""
    from sim.waves import wave_kinematics_moving_nb
    psi = x[5]
    psi_dot = (dyn.J2(x[3:6]) @ x[9:12])[2]
    u_w, a_w = np.zeros((len(xi), 3)), np.zeros((len(xi), 3))
    for j, x_j in enumerate(xi):
        p = x[0:3] + x_j * np.array([math.cos(psi), math.sin(psi), 0.0])
        v = x_j * psi_dot * np.array([-math.sin(psi), math.cos(psi), 0.0])
        u, a, ac = np.zeros(3), np.zeros(3), np.zeros(3)
        wave_kinematics_moving_nb(t, *p, *v, wave.table(), wave.depth_m, u, a, ac)
        u_w[j], a_w[j] = u, a + ac
    return u_w, a_w


@pytest.mark.parametrize("n_stations", [1, 5])
def test_numba_rhs_matches_readable_blocks_with_current_and_waves(n_stations):
    p = make_params({"buoy_excess_N": 1.5, "r_bb": (0.01, -0.02, 0.0)})
    wave = RegularWave(0.15, 1.5, 30.0).realise()
    current = np.array([0.1, -0.05, 0.0])
    P = dyn.pack_params(p, current_ned=current, thruster_lag=False, depth_m=wave.depth_m,
                        n_stations=n_stations)
    stations = dyn.hull_stations(dyn.HULL_LENGTH_M, n_stations)
    rng = np.random.default_rng(7)
    for _ in range(10):
        x = np.zeros(dyn.N_STATE)
        x[:6] = rng.normal(scale=[1, 1, 0.5, 0.2, 0.2, 2.0]) + [0, 0, 1.0, 0, 0, 0]
        x[6:12] = rng.normal(scale=[0.3, 0.3, 0.2, 0.2, 0.2, 0.3])
        x[16:19] = x[0:3]  # mean position = position: the mean point does not move
        tau = rng.normal(scale=[20, 10, 10, 1, 1, 4])
        t = float(rng.uniform(0, 100))
        dx = np.empty(dyn.N_STATE)
        dyn.rhs_nb(t, x, tau, P, wave.table(), dx, np.empty(dyn.N_WORK))
        u_w, a_w = _station_kinematics(wave, t, x, stations[0])
        eta_dot, nu_dot = dyn.rhs_numpy(p, x[:6], x[6:12], tau, u_f=current + u_w, a_w=a_w,
                                        stations=stations)
        assert np.allclose(dx[:6], eta_dot, rtol=1e-12, atol=1e-12)
        assert np.allclose(dx[6:12], nu_dot, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("rel_deg", [45.0, 30.0, -60.0, 90.0, 0.0])
def test_wave_yaw_moment_and_sway_force_equal_the_strip_integral_by_hand(rel_deg):
    """A regular wave at rel_deg off the bow of a vehicle at rest: the strip integral of
    (rho V + Yvd) / L * a_y(xi) over the 0.7 m hull, done by hand, is the model's N and Y.

    a_y(xi) = a omega^2 ch(z) sin(alpha) sin(c + kappa xi), kappa = k cos(alpha), c the phase at
    CO, so that  Y = m' a omega^2 ch sin(alpha) sin(c) L sinc, and
    N = m'/L a omega^2 ch sin(alpha) cos(c) 2 (sin(kappa L/2)/kappa^2 - (L/2) cos(kappa L/2)/kappa).
    """
    wave = RegularWave(0.15, 1.5, 20.0 + rel_deg, phase_rad=0.4)
    comps = wave.realise()
    psi, z, t, L = math.radians(20.0), 0.75, 1.3, dyn.HULL_LENGTH_M
    model = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[-2.0, 1.0, z, 0.0, 0.0, psi], waves=comps)
    model.t  # noqa: B018 - at t = 0; move the clock to t by hand
    model.k = int(round(t / model.dt))
    tau_wave, _ = model.wave_load()
    a, om, k = comps.amp[0], comps.omega[0], comps.k[0]
    h = comps.depth_m
    ch = math.cosh(k * (h - z)) / math.sinh(k * h)
    alpha = math.radians(rel_deg)
    beta = math.radians(20.0 + rel_deg)
    c = k * (-2.0 * math.cos(beta) + 1.0 * math.sin(beta)) - om * t + 0.4
    p = DEFAULT_PARAMS
    m_strip = (p["m"] + p["Yvd"]) / L          # rho V = m (neutral), kg/m
    amp = a * om * om * ch * math.sin(alpha)
    kap = k * math.cos(alpha)
    if abs(kap) > 1e-12:
        I1 = 2.0 * (math.sin(kap * L / 2) / kap ** 2 - (L / 2) * math.cos(kap * L / 2) / kap)
        sinc = math.sin(kap * L / 2) / (kap * L / 2)
    else:
        I1, sinc = 0.0, 1.0
    N_hand = m_strip * amp * math.cos(c) * I1
    Y_hand = m_strip * L * amp * math.sin(c) * sinc
    print(f"rel {rel_deg:+.0f} deg: N model {tau_wave[5]:+.5f} hand {N_hand:+.5f} N m, "
          f"Y model {tau_wave[1]:+.4f} hand {Y_hand:+.4f} N")
    assert tau_wave[5] == pytest.approx(N_hand, rel=1e-6, abs=1e-9)
    assert tau_wave[1] == pytest.approx(Y_hand, rel=1e-6, abs=1e-9)
    if rel_deg == 45.0:   # the order of magnitude docs/VEHICLE.md §5 quotes
        assert 0.5 < abs(N_hand) / abs(math.cos(c)) < 1.5


def test_waves_from_an_angle_turn_a_free_vehicle_and_head_on_waves_do_not():
    """Peak-to-peak yaw at the wave period of a free vehicle under the medium preset, over the
    3 s after 17 s (the start transient gone): about 2.2 deg from 45 deg, none head-on or as
    a point body (only the start's slow Munk-moment drift, not at the wave period)."""
    def yaw_swing(direction_deg, n_stations=dyn.HULL_STATIONS):
        m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 0.75, 0, 0, 0], thruster_lag=False,
                             waves=RegularWave(0.15, 1.5, direction_deg).realise(),
                             n_stations=n_stations)
        m.step(1700)
        psi = []
        for _ in range(300):
            m.step(1)
            psi.append(m.x[5])
        return math.degrees(np.ptp(psi))
    assert 1.5 < yaw_swing(45.0) < 3.0
    assert yaw_swing(0.0) < 1e-6                   # head-on: no moment by symmetry
    assert yaw_swing(45.0, n_stations=1) < 0.05    # the point body at CO: no wave moment


# ---------------------------------------------------------------- reference run
def test_reference_run_matches_pvs_file_to_micrometres(reference):
    params, ref = reference
    out = simulate_open_loop(params, _ref_tau, 40.0)
    assert out.shape == ref.shape == (401, 13)
    assert np.allclose(out[:, 0], ref[:, 0], atol=1e-12)
    pos_err = np.abs(out[:, 1:4] - ref[:, 1:4]).max()
    ang_err = np.abs(out[:, 4:7] - ref[:, 4:7]).max()
    vel_err = np.abs(out[:, 7:13] - ref[:, 7:13]).max()
    print(f"reference run dt 10 ms: max position error {pos_err:.3e} m, angle {math.degrees(ang_err):.3e} deg,"
          f" velocity {vel_err:.3e}")
    # brief: 1 mm / 0.05 deg; docs/VEHICLE.md §7: 1e-5 m, 1e-5 rad for a correct RK4
    assert pos_err <= 1e-5 and ang_err <= 1e-5 and vel_err <= 1e-5
    assert pos_err <= 1e-3 and math.degrees(ang_err) <= 0.05


def test_reference_spot_values_and_yaw_reversal_from_munk_moment(reference):
    params, _ = reference
    out = simulate_open_loop(params, _ref_tau, 40.0, dt=0.02)
    row = {round(r[0], 1): r for r in out}
    assert row[10.0][1:3] == pytest.approx([3.012788, 3.397515], abs=2e-6)
    assert row[40.0][6] == pytest.approx(0.206287, abs=2e-6)
    # +2 N m applied, yet the Munk moment reverses the yaw rate at about 4.6 s
    r = out[:, 12]
    t_rev = out[np.argmax((out[:, 0] > 1.0) & (r < 0)), 0]
    assert 4.3 <= t_rev <= 4.9


def test_open_loop_rejects_step_that_does_not_divide_output_interval():
    with pytest.raises(ValueError, match="does not divide"):
        simulate_open_loop(DEFAULT_PARAMS, _ref_tau, 1.0, dt=0.03)
    with pytest.raises(ValueError, match="whole number of milliseconds"):
        simulate_open_loop(DEFAULT_PARAMS, _ref_tau, 1.0, dt=0.0125)
    with pytest.raises(ValueError, match="tau"):
        simulate_open_loop(DEFAULT_PARAMS, lambda t: np.zeros(4), 1.0)


# ---------------------------------------------------------------- physics checks
def test_neutral_vehicle_at_rest_stays_at_rest_for_60s():
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[1.0, 2.0, 0.75, 0, 0, 0.4])
    m.step(6000)
    assert np.abs(m.x[:6] - [1.0, 2.0, 0.75, 0, 0, 0.4]).max() < 1e-12
    assert np.abs(m.x[6:12]).max() < 1e-12


def _crossing_period(t, y):
    s = np.signbit(y)
    idx = np.nonzero(s[1:] != s[:-1])[0]
    tc = t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])
    return 2.0 * float(np.mean(np.diff(tc[:4])))


@pytest.mark.parametrize("axis, period", [(3, 2.607), (4, 2.574)])
def test_roll_and_pitch_return_level_after_10deg_with_period_near_2p6s(axis, period):
    eta0 = np.zeros(6)
    eta0[2] = 1.0
    eta0[axis] = math.radians(10.0)
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=eta0, thruster_lag=False)
    t, y = [], []
    for _ in range(3000):
        m.step()
        t.append(m.t)
        y.append(m.x[axis])
    t, y = np.array(t), np.array(y)
    T = _crossing_period(t, y)
    assert T == pytest.approx(period, rel=0.01)
    assert abs(math.degrees(y[-1])) < 0.05  # back to level after 30 s
    # decaying: each swing smaller than the last
    peaks = [np.abs(y[(t > k * T / 2) & (t < (k + 1) * T / 2)]).max() for k in range(1, 6)]
    assert all(b < a for a, b in zip(peaks, peaks[1:]))


def test_terminal_surge_speed_at_20N_is_0p486_m_s():
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 0.75, 0, 0, 0])
    m.set_command([20.0, 0, 0, 0, 0, 0])
    m.step(6000)  # 60 s = 14 surge time constants
    Xu, Xuu = 12.0, 60.0
    u_theory = (-Xu + math.sqrt(Xu ** 2 + 4 * Xuu * 20.0)) / (2 * Xuu)
    assert u_theory == pytest.approx(0.486, abs=5e-4)
    assert m.x[6] == pytest.approx(u_theory, abs=1e-5)
    assert abs(m.x[7]) < 1e-9 and abs(m.x[11]) < 1e-9


def test_positive_buoyancy_rises_at_damping_balanced_speed():
    m = dyn.VehicleModel({"buoy_excess_N": 2.0}, eta0=[0, 0, 3.0, 0, 0, 0])
    m.step(3000)
    Zw, Zww = 25.0, 150.0
    w_theory = -(-Zw + math.sqrt(Zw ** 2 + 4 * Zww * 2.0)) / (2 * Zww)
    assert m.x[8] == pytest.approx(w_theory, rel=1e-4)
    assert m.x[2] < 3.0 - 0.5


def test_thruster_lag_reaches_63pct_after_T_thr_and_can_be_switched_off():
    on = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 1, 0, 0, 0], thruster_lag=True)
    on.set_command([10.0, -5.0, 4.0, 0, 0, 2.0])
    on.step(15)  # 0.15 s = T_thr
    frac = on.x[dyn.THR:dyn.THR + 4] / np.array([10.0, -5.0, 4.0, 2.0])
    assert np.allclose(frac, 1 - math.exp(-1), atol=1e-8)
    off = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 1, 0, 0, 0], thruster_lag=False)
    off.set_command([10.0, -5.0, 4.0, 0, 0, 2.0])
    off.step(15)
    # without the lag the full thrust acts from the first step: faster surge
    assert off.x[6] > on.x[6] * 1.5
    assert np.allclose(off.x[dyn.THR:dyn.THR + 4], [10.0, -5.0, 4.0, 2.0])


def test_current_drifts_an_unpowered_vehicle_to_current_speed():
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 1, 0, 0, 0.0], current_ned=(0.0, 0.1, 0.0))
    m.step(6000)
    assert m.x[7] == pytest.approx(0.1, abs=1e-4)  # sway = east current at psi = 0
    assert m.x[1] > 4.0


@pytest.mark.parametrize("n_stations", [1, dyn.HULL_STATIONS])
def test_free_neutral_body_rides_medium_wave_orbit_at_0p75m_without_sinking(n_stations):
    """docs/VEHICLE.md §5: x and z amplitude 0.0196 m at 0.75 m, no spurious sinking (80 s).
    The point body (1 station) rides the particle orbit; the 0.7 m hull (5 stations) the
    hull-averaged one, heave scaled by sin(kL/2) / (kL/2) = 0.935, surge less (pitch coupling)."""
    wave = medium().realise()
    a, k, om, h = wave.amp[0], wave.k[0], wave.omega[0], wave.depth_m
    z0 = 0.75
    fc = math.cosh(k * (h - z0)) / math.sinh(k * h)
    fs = math.sinh(k * (h - z0)) / math.sinh(k * h)
    assert a * fc == pytest.approx(0.0196, abs=1e-4)  # the table's orbit radius
    # start on the orbit: at t = 0 the particle is at the top (z' = -a fs), moving forward
    u0, _ = wave.kinematics(0.0, 0.0, 0.0, z0)
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, z0 - a * fs, 0, 0, 0],
                         nu0=[u0[0], u0[1], u0[2], 0, 0, 0], waves=wave, thruster_lag=False,
                         n_stations=n_stations)
    m.x[dyn.PMEAN + 2] = z0
    hull = 1.0
    if n_stations > 1:
        hull = math.sin(k * dyn.HULL_LENGTH_M / 2) / (k * dyn.HULL_LENGTH_M / 2)
    n = 8000
    T, X = np.empty(n), np.empty((n, 3))
    for i in range(n):
        m.step()
        T[i] = m.t
        X[i] = m.x[0:3]
    sel = T > 20.0
    A = np.column_stack([np.cos(om * T[sel]), np.sin(om * T[sel]), np.ones(sel.sum()), T[sel]])
    cx, *_ = np.linalg.lstsq(A, X[sel, 0], rcond=None)
    cz, *_ = np.linalg.lstsq(A, X[sel, 2], rcond=None)
    amp_x, amp_z = math.hypot(cx[0], cx[1]), math.hypot(cz[0], cz[1])
    print(f"orbit amplitudes x {amp_x:.5f} m, z {amp_z:.5f} m (theory {a * fc:.5f}, {a * fs:.5f});"
          f" mean depth {cz[2] + cz[3] * 50:.4f} m, drift x {cx[3] * 1e3:.3f} z {cz[3] * 1e3:.3f} mm/s")
    assert amp_z == pytest.approx(a * fs * hull, rel=0.01)
    if n_stations == 1:
        assert amp_x == pytest.approx(a * fc, rel=0.04)  # CG below CB: pitch coupling adds ~2 %
    else:
        assert 0.8 * a * fc < amp_x < a * fc * hull
    assert abs(X[-800:, 2].mean() - z0) < 0.01  # no sinking (kinematics at the body: +0.68 m)
    assert abs(cz[3]) < 1e-4 and abs(cx[3]) < 1e-4  # m/s


def test_pitch_at_the_j2_singularity_is_rejected_not_integrated():
    with pytest.raises(ValueError, match="pitch 89.0 deg"):
        dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 1, 0, math.radians(89.0), 0])
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 1, 0, 0, 0])
    m.set_command([0, 0, 0, 0, 2000.0, 0])  # absurd pitch torque: flips the vehicle
    with pytest.raises(FloatingPointError, match="theta"):
        m.step(1000)
    assert abs(m.x[4]) < dyn.THETA_LIMIT and np.all(np.isfinite(m.x))
    assert 0 < m.k < 1000  # stopped at the last good tick


def test_yaw_stays_wrapped_while_spinning():
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 1, 0, 0, 3.0])
    m.set_command([0, 0, 0, 0, 0, 8.0])
    seen = []
    for _ in range(200):
        m.step(10)
        seen.append(m.x[5])
    seen = np.array(seen)
    assert np.all((seen >= -math.pi) & (seen < math.pi))
    assert np.any(np.abs(np.diff(seen)) > math.pi)  # it went round at least once


def test_kinematics_at_the_body_adds_stokes_drift_of_linear_theory():
    """docs/VEHICLE.md §5 option: at the body with the material derivative: Stokes drift
    a^2 omega k e^(-2kz) = 2.9 mm/s at 0.75 m; the default (mean position) has none. A
    particle's theory: the point body (one station); the hull's mean-position default too."""
    wave = medium().realise()
    a, k, om, h, z0 = wave.amp[0], wave.k[0], wave.omega[0], wave.depth_m, 0.75
    fs = math.sinh(k * (h - z0)) / math.sinh(k * h)
    u0, _ = wave.kinematics(0.0, 0.0, 0.0, z0)
    drift = {}
    for mode, n_st in (("mean", 1), ("body", 1), ("hull", dyn.HULL_STATIONS)):
        m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, z0 - a * fs, 0, 0, 0], nu0=[*u0, 0, 0, 0],
                             waves=wave, thruster_lag=False, wave_point="body" if mode == "body" else "mean",
                             n_stations=n_st)
        x = []
        for _ in range(8000):
            m.step()
            x.append(m.x[0])
        t = np.arange(1, 8001) * m.dt
        sel = t > 20.0
        drift[mode] = np.polyfit(t[sel], np.array(x)[sel], 1)[0]
    stokes = a * a * om * k * math.exp(-2 * k * z0)
    assert stokes == pytest.approx(2.9e-3, abs=0.05e-3)
    assert drift["body"] == pytest.approx(stokes, rel=0.1)
    assert abs(drift["mean"]) < 0.05 * stokes
    assert abs(drift["hull"]) < 0.05 * stokes
    with pytest.raises(ValueError, match="wave_point"):
        dyn.VehicleModel(DEFAULT_PARAMS, waves=wave, wave_point="surface")


def test_rk4_error_falls_16x_per_halved_step_on_a_smooth_model():
    """Classic RK4 is fourth order: with the (only C1) quadratic damping switched off, the
    10 s error against a 1 ms run drops by ~2^4 from 40 to 20 to 10 ms (lag on)."""
    p = make_params({k: 0.0 for k in ("Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr")})

    def run(dt_ms):
        m = dyn.VehicleModel(p, eta0=[0, 0, 1, math.radians(10), math.radians(-8), 0.5],
                             nu0=[0.4, 0.2, 0.1, 0.3, -0.2, 0.4], dt=dt_ms / 1000.0)
        m.set_command([10.0, 5.0, 0, 0, 0, 2.0])
        m.step(10_000 // dt_ms)
        return m.x[:16].copy()

    ref = run(1)
    e = [np.abs(run(d) - ref).max() for d in (40, 20, 10)]
    assert 13.0 < e[0] / e[1] < 19.0 and 13.0 < e[1] / e[2] < 19.0
    # and the one-step API agrees with the buffered stepper
    m = dyn.VehicleModel(p, eta0=[0, 0, 1, 0.1, 0, 0], nu0=[0.3, 0, 0, 0, 0, 0.2])
    m.set_command([5.0, 0, 0, 0, 0, 1.0])
    x1 = dyn.rk4_step_nb(0.0, m.dt, m.x.copy(), m.tau6.copy(), m.P.copy(), m.Wv)
    m.step()
    assert np.array_equal(x1, m.x)


@pytest.mark.parametrize("axis, inertia", [(3, 2.664), (4, 2.614)])
def test_small_roll_pitch_decay_has_linear_damping_ratio_0p155(axis, inertia):
    """zeta = D_lin / (2 sqrt(z_g W I)) = 0.155 (docs/VEHICLE.md §2.1) from a 0.1 deg release."""
    eta0 = np.zeros(6)
    eta0[2] = 1.0
    eta0[axis] = math.radians(0.1)
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=eta0, thruster_lag=False)
    y = []
    for _ in range(1000):
        m.step()
        y.append(m.x[axis])
    y = np.array(y)
    peaks = [i for i in range(1, len(y) - 1) if y[i] > y[i - 1] and y[i] >= y[i + 1]]
    d = math.log(y[peaks[0]] / y[peaks[1]])
    zeta = d / math.sqrt(4 * math.pi ** 2 + d * d)
    zeta_lin = 2.0 / (2.0 * math.sqrt(0.04 * 40 * 9.81 * inertia))
    assert zeta_lin == pytest.approx(0.155, abs=0.002)
    assert zeta == pytest.approx(zeta_lin, rel=0.04)
