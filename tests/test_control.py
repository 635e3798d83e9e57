"""Control laws: paper eqs. 7 and 8 worked by hand, saturation, validation, convergence."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.control import (Gains, NominalModel, Setpoint, WallFollower, dynamic_control,
                          kinematic_control, kinematic_control_rates, saturate, sonar_to_co)
from core.fossen import J1, SONAR_LEVER_ARM, wrap

PAPER = Gains(kx=0.7, kz=0.5, kpsi=0.35, ku=0.5, kv=0.2, kw=0.5, kr=0.5)  # as printed
PAPER_SI = Gains()  # the defaults: printed kinematic gains, dynamic gains x tau_max, kv 10


def simple_model() -> NominalModel:
    """Reference vehicle with CG at CO so that M is diagonal and G = 0 (hand-computable)."""
    return NominalModel.from_params({"r_bg": (0.0, 0.0, 0.0)})


def test_eq7_hand_computed_level_facing_wall():
    """x = 3.0 m with x_d = 2.5 m: {I} error e_x = -(3.0 - 2.5) = -0.5 m; z = 0.95, z_d = 0.75:
    e_z = 0.2 m; e_psi = 0.1 rad; phi = theta = psi = 0 so J1 = I.
    u_d = -k_x e_x = -0.7 * -0.5 = 0.35 m/s (towards the wall), v_d = ydot_d = 0.025 m/s,
    w_d = -k_z e_z = -0.5 * 0.2 = -0.1 m/s (up), r_d = -2 * 0.35 * 1 * 0.1 = -0.07 rad/s.
    """
    v1_d, r_d = kinematic_control(-0.5, 0.2, 0.1, 0.0, 0.0, 0.0, 0.025, PAPER.kinematic)
    np.testing.assert_allclose(v1_d, [0.35, 0.025, -0.1], atol=1e-12)
    assert r_d == pytest.approx(-0.07, abs=1e-12)


def test_eq7_hand_computed_yawed_30deg():
    """psi = 30 deg, e_x = -0.5, e_z = 0, ydot_d = 0: {I} demand [0.35, 0, 0];
    J1^T [a, 0, 0] = [c30 a, -s30 a, 0] = [0.303109, -0.175, 0]; r_d = -2*0.35*(pi/6) = -0.366519.
    """
    psi = math.radians(30.0)
    v1_d, r_d = kinematic_control(-0.5, 0.0, psi, 0.0, 0.0, psi, 0.0, PAPER.kinematic)
    np.testing.assert_allclose(v1_d, [0.303109, -0.175, 0.0], atol=1e-6)
    assert r_d == pytest.approx(-0.366519, abs=1e-6)


def test_eq8_hand_computed_at_rest():
    """Model with CG at CO: M = diag(52, 80, 85, ., ., 2.9), Dl = (12, 15, 25, ., ., 2), G = 0.
    nu = 0 (so C = 0 and D = diag(Dl)), nu_d = (0.35, 0.025, -0.1, -0.07),
    nu_d_dot = (0.1, 0, 0, 0.05), e_x = -0.5, e_z = 0.2, e_psi = 0.1, level, psi = 0:
    X = 52*0.1 + 12*0.35 - 0.5*(0-0.35) - (-0.5) = 5.2 + 4.2 + 0.175 + 0.5 = 10.075 N
    Y = 15*0.025 - 0.2*(0-0.025) - 0 = 0.375 + 0.005 = 0.380 N
    Z = 25*(-0.1) - 0.5*(0+0.1) - 0.2 = -2.5 - 0.05 - 0.2 = -2.750 N
    N = 2.9*0.05 + 2*(-0.07) - 0.5*(0+0.07) - 0.1 = 0.145 - 0.14 - 0.035 - 0.1 = -0.130 N m
    """
    tau = dynamic_control(np.array([0.35, 0.025, -0.1, -0.07]), np.array([0.1, 0.0, 0.0, 0.05]),
                          np.zeros(6), 0.0, 0.0, 0.0, -0.5, 0.2, 0.1, simple_model().terms,
                          PAPER.dynamic)
    np.testing.assert_allclose(tau, [10.075, 0.380, -2.750, -0.130], atol=1e-9)


def test_eq8_position_force_at_sonar_adds_yaw_moment():
    """psi = 90 deg puts the {I} x error on body -y: J1^T [e_x,0,0] = [0, -e_x, 0]. With
    e_x = -0.5 the force term is -F = (0, -0.5, 0) and its moment at the 0.35 m lever arm is
    -0.35 * 0.5 = -0.175 N m (nu = nu_d = 0, e_psi = 0: nothing else acts).
    """
    tau = dynamic_control(np.zeros(4), np.zeros(4), np.zeros(6), 0.0, 0.0, math.pi / 2,
                          -0.5, 0.0, 0.0, simple_model().terms, PAPER.dynamic)
    np.testing.assert_allclose(tau, [0.0, -0.5, 0.0, -0.175], atol=1e-12)


def test_desired_motion_moves_from_the_sonar_to_co_by_the_lever_arm():
    """Turning at r_d = -0.07 rad/s the sonar, 0.35 m ahead of CO, sweeps sideways at
    0.35 * -0.07 = -0.0245 m/s: for the sonar to sway at 0.025 m/s, CO sways at 0.0495 m/s;
    surge, heave and yaw rate are the same at both points."""
    np.testing.assert_allclose(sonar_to_co(np.array([0.1, 0.025, -0.05]), -0.07, 0.35),
                               [0.1, 0.0495, -0.05, -0.07], atol=1e-15)


def test_desired_rate_matches_derivative_of_eq7_along_motion():
    """The analytic u_d_dot..r_d_dot equal a central difference of eq. 7 along exact motion."""
    g = PAPER
    x_d, z_d, ydot_d = 2.5, 0.75, 0.025
    u, v, w, r = 0.2, -0.05, 0.03, 0.1
    x0, z0, psi0 = 3.2, 0.9, 0.3

    def state(t):
        psi = psi0 + r * t
        # integrate X_I exactly for constant body velocity and yaw rate (level)
        def X(t):
            return -x0 + (u * (math.sin(psi0 + r * t) - math.sin(psi0)) + v * (math.cos(psi0 + r * t) - math.cos(psi0))) / r
        return X(t), z0 + w * t, psi

    def law(t):
        X, z, psi = state(t)
        v1, rd = kinematic_control(X - (-x_d), z - z_d, psi, 0.0, 0.0, psi, ydot_d, g.kinematic)
        return np.array([*v1, rd])

    h = 1e-5
    num = (law(h) - law(-h)) / (2 * h)
    X, z, psi = state(0.0)
    v1_d, _ = kinematic_control(X + x_d, z - z_d, psi, 0.0, 0.0, psi, ydot_d, g.kinematic)
    v1dd, rdd = kinematic_control_rates(v1_d, 0.0, 0.0, psi, np.array([u, v, w]), r, g.kinematic)
    np.testing.assert_allclose([*v1dd, rdd], num, atol=1e-7)


def test_saturation_clips_each_dof_and_flags_it():
    tau, sat = saturate(np.array([55.0, -3.0, -41.0, 8.5]), np.array([40.0, 20.0, 40.0, 8.0]))
    np.testing.assert_allclose(tau, [40.0, -3.0, -40.0, 8.0])
    assert sat.tolist() == [True, False, True, True]


def test_wall_follower_saturates_far_from_the_wall():
    """8 m from a 2.5 m setpoint, 40 deg off: u_d = 0.7*5.5 = 3.85 m/s, far above what 40 N
    gives; X and N are clipped to the reference limits 40 N and 8 N m... at least X."""
    wf = WallFollower(NominalModel.from_params(), PAPER, Setpoint())
    out = wf.step(8.0, math.radians(40), 0.75, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert out.tau[0] == pytest.approx(40.0)
    assert out.saturated[0]
    assert np.all(np.abs(out.tau) <= np.array([40.0, 20.0, 40.0, 8.0]) + 1e-12)
    assert out.e_x == pytest.approx(5.5)


@pytest.mark.parametrize("key,value,msg", [
    ("kx", "abc", "kx: 'abc' is not a number"),
    ("kx", 0.0, "kx: 0 is out of bounds [0.01, 5]"),
    ("kx", 1e-300, "kx: 1e-300 is out of bounds [0.01, 5]"),  # the loop off in effect
    ("kr", 150, "kr: 150 is out of bounds [0.01, 100]"),
    ("ku", float("nan"), "ku: nan is not a finite number"),
])
def test_gains_reject_bad_values_naming_key_value_bounds(key, value, msg):
    with pytest.raises(ValueError) as ei:
        Gains().replace(**{key: value})
    assert msg in str(ei.value)


def test_gains_replace_is_all_or_nothing():
    g = Gains()
    with pytest.raises(ValueError, match="kz"):
        g.replace(kx=1.0, kz=-1.0)
    assert g.kx == 0.7 and g.kz == 0.5  # frozen original untouched


def test_setpoint_bounds_and_degree_edge():
    sp = Setpoint().with_key("psi_d_deg", 10)
    assert sp.psi_d == pytest.approx(math.radians(10.0))
    with pytest.raises(ValueError, match=r"psi_d_deg: 60 is out of bounds \[-45, 45\] deg"):
        Setpoint().with_key("psi_d_deg", 60)
    with pytest.raises(ValueError, match=r"x_d: 'abc' is not a number"):
        Setpoint().with_key("x_d", "abc")
    with pytest.raises(ValueError, match=r"x_d: 0.1 is out of bounds"):
        Setpoint(x_d=0.1)


def test_nominal_model_matches_vehicle_md_derived_M():
    """docs/VEHICLE.md §2.1: diag 52, 80, 85, 2.664, 2.614, 2.900; M[0,4] = +1.6, M[1,3] = -1.6."""
    M = NominalModel.from_params().M
    np.testing.assert_allclose(np.diag(M), [52, 80, 85, 2.664, 2.614, 2.900], atol=1e-9)
    assert M[0, 4] == pytest.approx(1.6) and M[4, 0] == pytest.approx(1.6)
    assert M[1, 3] == pytest.approx(-1.6) and M[3, 1] == pytest.approx(-1.6)
    C = NominalModel.from_params().C(np.array([0.3, -0.1, 0.05, 0.02, -0.01, 0.2]))
    np.testing.assert_allclose(C, -C.T, atol=1e-12)


def test_perturbed_model_is_off_by_error_with_mixed_signs_and_seeded():
    base = NominalModel.from_params()
    a = base.perturbed(0.2, np.random.default_rng(3))
    b = base.perturbed(0.2, np.random.default_rng(3))
    ratios = np.concatenate([a.Dl / base.Dl, a.Dq / base.Dq])
    np.testing.assert_allclose(np.abs(ratios - 1.0), 0.2, atol=1e-12)
    assert (ratios > 1).any() and (ratios < 1).any()
    np.testing.assert_array_equal(a.M, b.M)
    with pytest.raises(ValueError, match="model error"):
        base.perturbed(1.5, np.random.default_rng(0))


def test_eq8_feed_forward_carries_coriolis_munk_moment_and_buoyancy_hand_computed():
    """CG at CO (M = diag(52, 80, 85, ., ., 2.9)), B - W = 3 N, level, no errors, moving as
    desired: nu = nu_d = (u, v, w, r) = (0.2, 0.05, 0, 0.1), nu_d_dot = 0. Coriolis with
    a1 = M11 v1 = (10.4, 4, 0): -S(a1) (0, 0, r) = (-a1_y r, a1_x r, 0) = (-0.4, 1.04, 0) and
    the Munk moment a1_y u - a1_x v = (80 - 52) u v = 0.28 N m; damping (12 + 60*0.2)*0.2 =
    4.8 N, (15 + 150*0.05)*0.05 = 1.125 N, (2 + 9*0.1)*0.1 = 0.29 N m; restoring
    Z = -(W - B) = +3 N (push down against the excess buoyancy).
    X = 4.8 - 0.4 = 4.4, Y = 1.125 + 1.04 = 2.165, Z = 3, N = 0.29 + 0.28 = 0.57.
    """
    model = NominalModel.from_params({"r_bg": (0.0, 0.0, 0.0), "buoy_excess_N": 3.0})
    nu_d = np.array([0.2, 0.05, 0.0, 0.1])
    nu = np.array([0.2, 0.05, 0.0, 0.0, 0.0, 0.1])
    tau = dynamic_control(nu_d, np.zeros(4), nu, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, model.terms, PAPER.dynamic)
    np.testing.assert_allclose(tau, [4.4, 2.165, 3.0, 0.57], atol=1e-12)


def _closed_loop_on_truth(model_error: float, seed: int, x0: float, psi0_deg: float, z0: float,
                          duration: float = 60.0, model: NominalModel | None = None,
                          gains: Gains | None = None, vehicle: dict | None = None,
                          dt: float = 0.0):
    """Eqs. 7-8 at 50 Hz on the true state of the simulator (sim.simulator.Simulator: RK4 at
    10 ms, thruster saturation and lag; no sensors, no sonar), wall facing north 5 m ahead.
    ``vehicle`` overrides the TRUE vehicle's parameters (the model stays nominal); ``dt`` is
    passed to WallFollower.step (0: integral action holds at zero, the paper's eq. 8).
    Returns rows (t, x - x_d, psi_deg, z - z_d, ydot - ydot_d)."""
    from sim.truth import true_wall_state
    from sim.params import make_params
    from sim.simulator import Simulator
    from sim.world import Wall, World

    wall = Wall((5.0, 0.0), 0.0)
    params = make_params()
    if model is None:
        model = NominalModel.from_params(params)
        if model_error:
            model = model.perturbed(model_error, np.random.default_rng(seed))
    params = make_params(vehicle)
    psi0 = math.radians(psi0_deg)
    lx = SONAR_LEVER_ARM[0]
    eta0 = [5.0 - x0 - lx * math.cos(psi0), -lx * math.sin(psi0), z0, 0, 0, psi0]
    sim = Simulator(params, World((wall,), 4.0), eta0, np.zeros(6), seed,
                    sensors_config=False, sonar_config=False)
    sim.arm()
    wf = WallFollower(model, gains or PAPER_SI, Setpoint(x_d=2.5, psi_d=0.0, z_d=0.75, ydot_d=0.025))
    rows = []
    for _ in range(int(duration * 50)):
        eta, nu = sim.eta, sim.nu
        x, pw, z, _ = true_wall_state(eta, nu, wall)
        out = wf.step(x, pw, z, eta[3], eta[4], nu[0], nu[1], nu[2], nu[5], dt=dt)
        sim.set_tau(out.tau)
        sim.step(2)
        rows.append((sim.t, out.e_x, math.degrees(pw), out.e_z, out.e_ydot))
    return np.array(rows)


@pytest.mark.parametrize("model_error,seed,x0,psi0_deg,z0", [
    (0.0, 0, 4.0, 25.0, 0.2),     # the paper's start, exact model
    (0.2, 1, 4.0, 25.0, 0.2),     # 20 % model error
    (0.2, 2, 1.6, -20.0, 1.5),    # start too close, yawed the other way, too deep
])
def test_closed_loop_on_true_state_converges_from_away(model_error, seed, x0, psi0_deg, z0):
    rows = _closed_loop_on_truth(model_error, seed, x0, psi0_deg, z0)
    t = rows[:, 0]
    assert abs(rows[0, 1]) > 0.8  # it really started away from the setpoint
    late = t >= 30.0
    assert np.abs(rows[late, 1]).max() < 0.01      # x within 1 cm
    assert np.abs(rows[late, 2]).max() < 0.5       # psi within 0.5 deg
    assert np.abs(rows[late, 3]).max() < 0.01      # depth within 1 cm
    # along-wall speed: 1 s averages within the paper's calm-water 5 mm/s
    ydot_avg = np.convolve(rows[:, 4], np.ones(50) / 50, "valid")[late[49:]]
    assert np.abs(ydot_avg).max() < 0.005
    # and no collision with the wall on the way in
    assert (rows[:, 1] + 2.5).min() > 1.0


@pytest.mark.parametrize("kv", [0.2, 10.0])
def test_sway_error_from_model_error_matches_the_steady_state_of_eq8(kv):
    """Why the paper's kv = 0.2 N s/m fails the 5 mm/s bound in SI: with the nominal sway
    damping 20 % high (Yv, Yvv x 1.2, the rest exact) the steady sway velocity v solves
    D(v) v = 1.2 D(v) v_d - kv (v - v_d), D(v) = 15 + 150 |v| (eq. 8's feed-forward evaluated
    at the measured v). kv = 0.2: v - v_d = 4.94 mm/s, the whole calm-water budget; kv = 10:
    3.26 mm/s. The closed loop on the true state reproduces both."""
    v_d = 0.025
    lo, hi = v_d, 2 * v_d   # bisection on f(v) = D v - 1.2 D v_d + kv (v - v_d), f(v_d) < 0
    f = lambda v: (15 + 150 * v) * v - 1.2 * (15 + 150 * v) * v_d + kv * (v - v_d)  # noqa: E731
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < 0 else (lo, mid)
    expected = lo - v_d
    assert expected == pytest.approx(0.00494 if kv == 0.2 else 0.00326, abs=5e-5)
    model = NominalModel.from_params({"Yv": 18.0, "Yvv": 180.0})
    gains = Gains(kv=kv)
    rows = _closed_loop_on_truth(0.0, 0, 2.5, 0.0, 0.75, duration=50.0, model=model, gains=gains)
    late = rows[:, 0] >= 35.0
    assert rows[late, 4].mean() == pytest.approx(expected, abs=3e-4)


# ------------------------------------------------------------------------------ integral action
def test_integral_action_cancels_the_depth_offset_of_a_2N_buoyancy_error():
    """B - W = +2 N on the true vehicle, the model neutral: eq. 8 alone settles about 9 cm
    shallow (its depth stiffness is ~23 N/m); with ki_z the offset goes to zero."""
    kw = dict(vehicle={"buoy_excess_N": 2.0}, duration=60.0)
    paper = _closed_loop_on_truth(0.0, 0, 2.5, 0.0, 0.75, **kw)
    integ = _closed_loop_on_truth(0.0, 0, 2.5, 0.0, 0.75, dt=0.02, **kw)
    late = paper[:, 0] >= 45.0
    assert paper[late, 3].mean() == pytest.approx(-0.085, abs=0.015)   # floats up ~8.5 cm
    assert np.abs(integ[late, 3]).max() < 0.005                         # within 5 mm


def test_integral_action_cancels_the_along_wall_speed_error_of_a_damping_mismatch():
    """True linear damping x0.3: eq. 8's feed-forward over-drives sway (18 mm/s too fast at
    25 mm/s, the sweep's first failure); ki_y brings the 1 s average under 1.5 mm/s."""
    vehicle = {"Xu": 3.6, "Yv": 4.5, "Zw": 7.5, "Kp": 0.6, "Mq": 0.6, "Nr": 0.6}
    paper = _closed_loop_on_truth(0.0, 0, 2.5, 0.0, 0.75, duration=60.0, vehicle=vehicle)
    integ = _closed_loop_on_truth(0.0, 0, 2.5, 0.0, 0.75, duration=60.0, vehicle=vehicle, dt=0.02)
    late = paper[:, 0] >= 40.0
    avg = lambda r: np.convolve(r[:, 4], np.ones(50) / 50, "valid")[late[49:]]  # noqa: E731
    assert avg(paper).mean() > 0.010
    assert np.abs(avg(integ)).max() < 0.0015


def test_integrators_do_not_wind_up_outside_the_band_or_against_saturation():
    from core.control import INTEGRAL_BAND, INTEGRAL_LIMIT_FRACTION
    wf = WallFollower(simple_model(), Gains(), Setpoint())
    wf.integrate((0.0, 0.0, INTEGRAL_BAND[2] * 1.5), 1.0)          # depth error outside the band
    assert wf.integral[2] == 0.0
    wf.integrate((0.0, 0.0, 0.1), 1.0)                              # inside: integrates
    assert wf.integral[2] == pytest.approx(0.1)
    wf.note_saturation([False, False, True])                        # Z clipped: holds
    wf.integrate((0.0, 0.0, 0.1), 1.0)
    assert wf.integral[2] == pytest.approx(0.1)
    wf.note_saturation([False, False, False])
    for _ in range(1000):                                           # clamp at 25 % of 40 N
        wf.integrate((0.0, 0.0, 0.1), 1.0)
    assert wf.integral_force[2] == pytest.approx(-INTEGRAL_LIMIT_FRACTION * 40.0)  # push up
    wf.gains = wf.gains.replace(ki_z=0.0)                           # a zero gain clears it
    wf.integrate((0.0, 0.0, 0.1), 1.0)
    assert wf.integral[2] == 0.0 and wf.integral_force[2] == 0.0
    wf.integrate((0.1, 0.01, 0.0), 1.0)
    wf.reset_integral()
    assert not wf.integral.any() and not wf.integral_force.any()


def test_integral_force_enters_eq8_at_co_in_the_wall_frame():
    """Yawed 30 deg, a depth and an along-wall integral force: tau changes by -J1^T f_I in
    X, Y, Z, and not in N (a bias at CO has no moment)."""
    m = simple_model()
    args = (2.5, math.radians(30.0), 0.75, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    plain = WallFollower(m, Gains(), Setpoint()).step(*args)
    wf = WallFollower(m, Gains(), Setpoint())
    wf.integrate((0.0, 0.02, 0.1), 1.0)       # I_y 0.02 m, I_z 0.1 m s
    f = wf.integral_force                     # too deep, too fast: push up, hold back
    assert f[1] == pytest.approx(-2.0 * 0.02) and f[2] == pytest.approx(-3.0 * 0.1)
    out = wf.step(*args)
    c, s_ = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    J1T_f = np.array([s_ * f[1], c * f[1], f[2]])                   # J1^T [0, f_y, f_z]
    np.testing.assert_allclose(out.tau_raw[:3], plain.tau_raw[:3] + J1T_f, atol=1e-12)
    assert out.tau_raw[3] == pytest.approx(plain.tau_raw[3], abs=1e-12)
    np.testing.assert_allclose(out.tau_i, f)


@pytest.mark.parametrize("key,value,msg", [
    ("ki_z", -1.0, "ki_z: -1 is out of bounds [0, 50]"),
    ("ki_y", "abc", "ki_y: 'abc' is not a number"),
])
def test_integral_gains_may_be_zero_but_not_negative(key, value, msg):
    assert Gains(ki_x=0.0, ki_y=0.0, ki_z=0.0).ki_z == 0.0   # off: the paper's eq. 8
    with pytest.raises(ValueError) as ei:
        Gains().replace(**{key: value})
    assert msg in str(ei.value)


def test_float_arithmetic_of_the_tick_equals_numpys_products_to_the_bit():
    """The per-tick laws sum their 3-element products in plain floats (issue 25): each must
    give the same last bit as the numpy product it replaced (``J1.T @ w``, ``J1[k] @ v``,
    ``-S(omega) v``, np.clip), on 2000 random attitudes and vectors, so that a recording
    made before the change replays exactly."""
    from core.control import _J1T_times, integral_force_at_co
    from core.fossen import J1, J1_rows, coriolis_matrix, skew
    from core.fusion import along_wall_rate, distance_rate
    rng = np.random.default_rng(25)
    model = NominalModel.from_params()
    for _ in range(2000):
        phi, theta, psi = rng.uniform(-0.6, 0.6, 3)
        w, v = rng.normal(size=3), rng.normal(size=3)
        R = J1(phi, theta, psi)
        assert np.array(J1_rows(phi, theta, psi)).tobytes() == R.tobytes()
        assert np.array(_J1T_times(J1_rows(phi, theta, psi), tuple(w))).tobytes() == (R.T @ w).tobytes()
        assert distance_rate(psi, phi, theta, tuple(v)) == -float(R[0] @ v)
        assert along_wall_rate(psi, phi, theta, tuple(v)) == float(R[1] @ v)
        f4 = integral_force_at_co(w, phi, theta, psi)
        assert f4.tobytes() == np.append(R.T @ w, 0.0).tobytes()
        r = float(rng.normal())
        v1dd, _ = kinematic_control_rates(tuple(w), phi, theta, psi, v, r, PAPER_SI.kinematic)
        ref = -skew(np.array([0.0, 0.0, r])) @ w + R.T @ np.array(
            [-PAPER_SI.kx * (R @ v)[0], 0.0, -PAPER_SI.kz * (R @ v)[2]])
        assert np.array(v1dd).tobytes() == ref.tobytes()
        nu = rng.normal(size=6)
        Ms = 0.5 * (model.M + model.M.T)
        a1 = Ms[:3, :3] @ nu[:3] + Ms[:3, 3:] @ nu[3:]
        a2 = Ms[3:, :3] @ nu[:3] + Ms[3:, 3:] @ nu[3:]
        C = np.zeros((6, 6))
        C[:3, 3:] = -skew(a1)
        C[3:, :3] = -skew(a1)
        C[3:, 3:] = -skew(a2)
        assert coriolis_matrix(model.M, nu).tobytes() == C.tobytes()
        assert model.D(nu).tobytes() == np.diag(model.Dl + model.Dq * np.abs(nu)).tobytes()
        tau, tmax = rng.normal(scale=40.0, size=4), np.array([40.0, 20.0, 40.0, 8.0])
        got, sat = saturate(tau, tmax)
        assert got.tobytes() == np.clip(tau, -tmax, tmax).tobytes()
        assert sat.tolist() == (np.abs(tau) > tmax).tolist()


def _eq8_numpy(nu_d, nu_d_dot, nu, phi, theta, psi, e_x, e_z, e_psi, model, g, l):
    """Eq. 8 in numpy, as the law was written before it was compiled (issue 25): the 6 x 6
    products numpy's ``@``, C from -skew of its blocks, D from np.diag, G from the readable
    Python of g(eta); the reference the compiled law must equal to the bit."""
    from core.fossen import restoring_forces, skew
    M = model.M
    Ms = 0.5 * (M + M.T)
    a = Ms[:, :3] @ nu[:3] + Ms[:, 3:] @ nu[3:]
    C = np.zeros((6, 6))
    C[:3, 3:] = -skew(a[:3])
    C[3:, :3] = -skew(a[:3])
    C[3:, 3:] = -skew(a[3:])
    D = np.diag(model.Dl + model.Dq * np.abs(nu))
    G = restoring_forces.py_func(model.W, model.B, model.r_g, model.r_b, phi, theta)
    u_d, v_d, w_d, r_d = nu_d
    ff = (M @ np.array([nu_d_dot[0], nu_d_dot[1], nu_d_dot[2], 0.0, 0.0, nu_d_dot[3]])
          + (C + D) @ np.array([u_d, v_d, w_d, 0.0, 0.0, r_d]) + G)[[0, 1, 2, 5]]
    e_nu = nu[[0, 1, 2, 5]] - np.array([u_d, v_d, w_d, r_d])
    F = J1(phi, theta, psi).T @ np.array([e_x, 0.0, e_z])
    pos = np.append(F, (math.cos(phi) / math.cos(theta)) * e_psi + l * F[1])
    return ff - np.array(g.dynamic) * e_nu - pos


def test_compiled_laws_equal_their_numpy_form_to_the_bit():
    """Eqs. 7 and 8, their rates, C(nu), D(nu), g(eta), the surge monitor's row and a whole
    WallFollower.step run compiled (numba, numpy's own dgemv for the products: issue 25); on
    1000 random states of four models (a perturbed one, CG off CO with excess buoyancy)
    , so that recordings made
    before replay exactly. (A plain float sum of the 6 x 6 products would differ in the
    last bit in about two cases of three: bench/bench_gemv_exact.py.)"""
    from core.actuator_monitor import surge_model_force
    from core.control import (NO_SEGMENT, SATURATION_FLAGS, _J1T_times, control_tick,
                              integral_force_at_co, law_constants)
    from core.fossen import J1_of, J1_rows_nb, restoring_forces
    rng = np.random.default_rng(2512)
    base = NominalModel.from_params()
    models = [base, base.perturbed(0.2, np.random.default_rng(4)),
              NominalModel.from_params({"r_bg": (0.01, -0.02, 0.05), "buoy_excess_N": 2.5}),
              NominalModel.from_params({"r_bg": (0.0, 0.0, 0.0)})]
    bits = np.ndarray.tobytes
    for i in range(1000):
        model, g = models[i % 4], (PAPER_SI, PAPER)[i % 2]
        phi, theta, psi = rng.uniform(-0.6, 0.6, 3).tolist()
        e_x, e_z, e_psi = rng.normal(scale=[1.0, 0.3, 0.3]).tolist()
        nu = rng.normal(scale=[0.4, 0.3, 0.2, 0.1, 0.1, 0.3])
        nu[3:5] *= i % 3 > 0                    # p, q unmeasured (0) in most ticks
        nu_d = tuple(rng.normal(scale=0.3, size=4).tolist())
        nu_d_dot = tuple(rng.normal(scale=0.1, size=4).tolist())
        l = 0.35
        assert J1_rows_nb(phi, theta, psi) == J1_of(phi, theta, psi)   # numba's libm = Python's
        ref = _eq8_numpy(nu_d, nu_d_dot, nu, phi, theta, psi, e_x, e_z, e_psi, model, g, l)
        got = dynamic_control(nu_d, nu_d_dot, nu, phi, theta, psi, e_x, e_z, e_psi,
                              model.terms, g.dynamic, l)
        assert bits(got) == bits(ref), i
        assert bits(restoring_forces(model.W, model.B, model.r_g, model.r_b, phi, theta)) == bits(
            restoring_forces.py_func(model.W, model.B, model.r_g, model.r_b, phi, theta))
        # eq. 7 and its rate against J1^T w and J1 v in numpy
        R = J1(phi, theta, psi)
        ydot_d = float(rng.normal(scale=0.1))
        v1_d, r_d = kinematic_control(e_x, e_z, e_psi, phi, theta, psi, ydot_d, g.kinematic)
        assert bits(np.array(v1_d)) == bits(R.T @ np.array([-g.kx * e_x, ydot_d, -g.kz * e_z]))
        assert r_d == -2.0 * g.kpsi * (math.cos(theta) / math.cos(phi)) * e_psi
        v1_s, r = rng.normal(scale=0.3, size=3), float(rng.normal(scale=0.2))
        v1dd, _ = kinematic_control_rates(v1_d, phi, theta, psi, v1_s, r, g.kinematic)
        eta1_dot = R @ v1_s
        ref_dd = (np.array([r * v1_d[1], -r * v1_d[0], 0.0])
                  + R.T @ np.array([-g.kx * eta1_dot[0], 0.0, -g.kz * eta1_dot[2]]))
        assert bits(np.array(v1dd)) == bits(ref_dd)
        # the surge monitor's row: (M_s nu)[:3] numpy's, then plain floats
        X = float(rng.normal(scale=30.0))
        a = (0.5 * (model.M + model.M.T))[:3] @ nu
        u = float(nu[0])
        ref_f = X - (nu[4] * a[2] - nu[5] * a[1]) - (model.Dl[0] + model.Dq[0] * abs(u)) * u
        assert surge_model_force(X, nu, model.terms) == float(ref_f)
        # one whole tick: the numpy forms composed as WallFollower.step composed them
        f_I = rng.normal(scale=2.0, size=3)
        u, v, w, r = rng.normal(scale=0.3, size=4).tolist()
        # the follower's array: integrators and the along-wall error's low-pass (dt 0: they
        # hold), then tau_raw and f_I written
        work = np.concatenate((np.zeros(3), -f_I, np.zeros(4), np.full(7, np.nan)))
        # the state whose errors the tick computes: e_x = -(x - x_d), e_z, e_psi wrapped
        x_d, z_d, psi_d = 2.5, 0.75, float(rng.uniform(-0.5, 0.5))
        x, z = x_d - e_x, z_d + e_z
        e_x, e_z, e_psi = -(x - x_d), z - z_d, wrap(psi - psi_d)
        tau = np.empty(4)
        flags, e_x_op, e_psi_t, e_z_t, e_ydot, nd, ndd = control_tick(
            x, psi, z, phi, theta, u, v, w, r, x_d, z_d, psi_d, ydot_d, work,
            law_constants(model, g, l, 0.0), 0.0, tau, NO_SEGMENT, math.nan, False)
        tau_raw, f_used = work[10:14], work[14:17]
        assert (e_x_op, e_psi_t, e_z_t) == (x - x_d, e_psi, e_z)
        assert e_ydot == float(R[1] @ np.array([u, v, w])) - ydot_d   # eq. 2's row, CO's
        sat = SATURATION_FLAGS[flags]
        assert bits(f_used) == bits(f_I)
        assert (work[6:9] != 0.0).tolist() == sat.tolist()[:3]
        v1_d, r_d = kinematic_control.py_func(e_x, e_z, e_psi, phi, theta, psi, ydot_d,
                                              g.kinematic)
        eta1_dot = R @ np.array([u, v + l * r, w])
        jt = R.T @ np.array([-g.kx * eta1_dot[0], 0.0, -g.kz * eta1_dot[2]])
        v1_dd = (r * v1_d[1] + jt[0], -r * v1_d[0] + jt[1], jt[2])
        nu_d = (v1_d[0], v1_d[1] - l * r_d, v1_d[2], r_d)
        nu_d_dot = (v1_dd[0], v1_dd[1] - l * (-2.0 * g.kpsi * r), v1_dd[2], -2.0 * g.kpsi * r)
        ref_raw = (_eq8_numpy(nu_d, nu_d_dot, np.array([u, v, w, 0.0, 0.0, r]), phi, theta, psi,
                              e_x, e_z, e_psi, model, g, l)
                   + np.append(R.T @ f_I, 0.0))
        assert (nd, ndd) == (nu_d, nu_d_dot)
        assert bits(tau_raw) == bits(ref_raw), i
        assert bits(tau) == bits(np.clip(ref_raw, -model.tau_max, model.tau_max))
        assert sat.tolist() == (np.abs(ref_raw) > model.tau_max).tolist()
        assert bits(integral_force_at_co(f_I, phi, theta, psi)) == bits(np.append(R.T @ f_I, 0.0))
        assert _J1T_times(J1_of(phi, theta, psi), f_I) == tuple((R.T @ f_I).tolist())


def _integrate_python(I, fi, sat, steady, errors, dt, ki, tau_max, axes):
    """The integrators as they were written in Python before they were compiled (issue 25),
    with the along-wall speed's way out of its band in a current (session 18; its gate
    ``ALONG_WALL_GATE_MPS``, session 19): the reference
    :func:`core.control.integral_action` must equal to the bit."""
    from core.control import (ALONG_WALL_GATE_MPS, ALONG_WALL_LIMIT_FRACTION,
                              ALONG_WALL_STEADY_S, INTEGRAL_BAND, INTEGRAL_LIMIT_FRACTION)
    for k in range(3):
        if ki[k] <= 0.0:
            I[k] = 0.0
            fi[k] = 0.0
            continue
        e = float(errors[k])
        inside = abs(e) < INTEGRAL_BAND[k]
        if k == 1 and axes[k] and dt > 0.0 and math.isfinite(e):
            steady[0] += (e - steady[0]) * (dt / (ALONG_WALL_STEADY_S + dt))
            inside = inside or abs(steady[0]) >= ALONG_WALL_GATE_MPS
        if axes[k] and dt > 0.0 and inside and not sat[k]:
            I[k] += e * dt
        frac = ALONG_WALL_LIMIT_FRACTION if k == 1 else INTEGRAL_LIMIT_FRACTION
        lim = frac * tau_max[k] / ki[k]
        I[k] = min(lim, max(-lim, I[k]))
        fi[k] = ki[k] * I[k]


def test_compiled_integrators_equal_their_python_form_to_the_bit_over_a_run_of_ticks():
    """Conditional integration with a clamp, compiled inside the tick (issue 25): 400 ticks
    of random errors (a fifth outside the band, some NaN), saturation, one axis' gain 0 in a
    third of the runs, every axis' clamp reached: integrals and forces equal the Python
    integrators' after every tick, and the whole tick's command carries the force of the
    ticks before."""
    from core.control import NO_SEGMENT, control_tick, integral_action, law_constants
    rng = np.random.default_rng(2525)
    model = NominalModel.from_params()
    tm = model.tau_max
    clamped, out_of_band = [False, False, False], [False]
    for run in range(30):
        g = Gains(ki_y=0.0) if run % 3 == 0 else Gains(ki_x=40.0, ki_y=30.0, ki_z=45.0)
        I, fi, sat, steady = np.zeros(3), np.zeros(3), np.zeros(3, bool), np.zeros(1)
        I_py, fi_py, sat_py, steady_py = [0.0] * 3, [0.0] * 3, [False] * 3, [0.0]
        for _ in range(400):
            errors = tuple((rng.normal(scale=[0.2, 0.04, 0.15]) * rng.choice([1.0, 3.0], p=[0.8, 0.2], size=3)).tolist())
            if run % 3 == 1:   # a current along the wall: the error's low-pass beyond the band
                errors = (errors[0], errors[1] + 0.08 * (1.0 if run % 2 else -1.0), errors[2])
            if rng.uniform() < 0.02:
                errors = (math.nan, errors[1], errors[2])
            sat_now = (rng.uniform(size=3) < 0.1).tolist()
            axes = (True, True, True) if rng.uniform() < 0.8 else (False, False, True)
            sat[:], sat_py[:] = sat_now, sat_now
            integral_action(I, fi, sat, steady, errors, 0.5, g.integral, tm, axes)
            _integrate_python(I_py, fi_py, sat_py, steady_py, errors, 0.5, g.integral,
                              tm.tolist(), axes)
            assert I.tolist() == I_py and fi.tolist() == fi_py and steady.tolist() == steady_py
            for k in range(3):
                frac = 0.6 if k == 1 else 0.25   # (ALONG_WALL_LIMIT_FRACTION on the speed axis)
                clamped[k] |= g.integral[k] > 0.0 and abs(fi_py[k]) == frac * float(tm[k])
        # the whole tick: the command uses -fi of before, then the integrators advance
        # 5 cm too near, 3 cm too shallow, moving along the wall at 0.035 m/s for 0.025
        x, x_d, z, z_d, psi = 2.45, 2.5, 0.72, 0.75, 0.1
        fi_before, I_py, fi_py = fi.copy(), I.tolist(), fi.tolist()
        tau = np.empty(4)
        steady_py = steady.tolist()
        work = np.concatenate((I, fi, sat.astype(float), steady, np.zeros(7)))
        flags, _, _, e_z, e_ydot, _, _ = control_tick(
            x, psi, z, 0.0, 0.0, 0.035 * math.sin(psi), 0.035 * math.cos(psi), 0.0, 0.0, x_d,
            z_d, 0.09, 0.025, work, law_constants(model, g, 0.35, 0.0), 0.02, tau,
            NO_SEGMENT, math.nan, False)
        I, fi, steady, tau_raw, f_I = work[0:3], work[3:6], work[9:10], work[10:14], work[14:17]
        e_x = -(x - x_d)
        assert e_z == z - z_d and e_ydot == pytest.approx(0.01, abs=1e-15)
        assert f_I.tolist() == (-fi_before).tolist()
        saturated = np.abs(tau_raw) > tm
        assert flags == sum(1 << k for k in range(4) if saturated[k])
        _integrate_python(I_py, fi_py, saturated.tolist()[:3], steady_py, (e_x, e_ydot, e_z),
                          0.02, g.integral, tm.tolist(), (True, True, True))
        assert I.tolist() == I_py and fi.tolist() == fi_py and steady.tolist() == steady_py
        out_of_band[0] |= run % 3 == 1 and abs(steady_py[0]) >= 0.05
    assert all(clamped) and out_of_band[0]


def test_eq7_approach_bounded_at_v_max_and_its_rate_drops_the_kx_term():
    """Hand computation, level and square on (J1 = I): e_x = -2.7 m (2.7 m farther than x_d),
    k_x 0.4 asks 1.08 m/s towards the wall; bounded at 0.4 m/s it asks 0.4, and its rate has
    no -k_x X_I_dot term (the wall-normal speed is constant while bounded). 0 = the paper's."""
    from core.control import approach_saturated, kinematic_control, kinematic_control_rates
    g = Gains(kx=0.4, kz=0.25)
    (u, v, w), _ = kinematic_control(-2.7, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, g.kinematic)
    assert (u, v, w) == pytest.approx((1.08, 0.1, 0.0))
    (u, v, w), _ = kinematic_control(-2.7, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, g.kinematic, v_max=0.4)
    assert (u, v, w) == pytest.approx((0.4, 0.1, 0.0))
    (u, _, _), _ = kinematic_control(2.7, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g.kinematic, v_max=0.4)
    assert u == pytest.approx(-0.4)                      # away from the wall alike
    (u, _, _), _ = kinematic_control(-0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g.kinematic, v_max=0.4)
    assert u == pytest.approx(0.2)                       # inside the bound: eq. 7 as printed
    assert approach_saturated(-2.7, g.kx, 0.4) and not approach_saturated(-0.5, g.kx, 0.4)
    assert not approach_saturated(-2.7, g.kx, 0.0)
    v1_sonar = np.array([0.3, 0.0, 0.0])                 # moving at 0.3 m/s towards the wall
    free, _ = kinematic_control_rates((1.08, 0.0, 0.0), 0.0, 0.0, 0.0, v1_sonar, 0.0, g.kinematic)
    held, _ = kinematic_control_rates((0.4, 0.0, 0.0), 0.0, 0.0, 0.0, v1_sonar, 0.0, g.kinematic,
                                      x_saturated=True)
    assert free[0] == pytest.approx(-0.4 * 0.3) and held[0] == 0.0


def test_tick_with_the_setpoint_replaced_for_one_tick_equals_a_step_with_that_setpoint():
    """The engine's hold-off and WALL END fly eqs. 7-8 with x_d, z_d or ydot_d replaced for
    one tick (WallFollower.tick): the same command, errors and integrators, to the bit, as a
    follower whose setpoint is that one; the operator's setpoint is left as it was."""
    m = NominalModel.from_params()
    state = (3.4, math.radians(-4.0), 0.9, 0.02, -0.01, 0.04, -0.03, 0.01, 0.02)
    for changes in ({"x_d": 3.1, "ydot_d": 0.0}, {"x_d": 2.9, "z_d": 0.0, "ydot_d": 0.0},
                    {"ydot_d": -0.0125}):
        ref = WallFollower(m, Gains(), Setpoint(**changes))
        wf = WallFollower(m, Gains(), Setpoint())
        for _ in range(50):   # integrators running
            a = ref.step(*state, dt=0.02)
            b = wf.tick(*state, 0.02, changes.get("x_d"), changes.get("z_d"), changes.get("ydot_d"))
            assert a.tau.tobytes() == b[0].tobytes() and a.tau_raw.tobytes() == b[1].tobytes()
            assert (a.e_x, a.e_psi, a.e_z, a.e_ydot) == b[5:9]
            assert a.tau_i.tobytes() == b[9].tobytes()
        assert ref.integral.tobytes() == wf.integral.tobytes()
        assert wf.setpoint == Setpoint()


def test_saturation_flags_name_the_clipped_axes_and_cannot_be_changed():
    """10 m from the wall with x_d 2.5 m eq. 7 asks more surge than X allows: the tick's flags
    are |tau_raw| > tau_max per axis (X clipped to 40 N), and they are read-only (shared
    between ticks, so no caller can change another tick's)."""
    m = NominalModel.from_params()
    out = WallFollower(m, Gains(), Setpoint()).step(10.0, 0.0, 0.75, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert out.saturated.tolist() == (np.abs(out.tau_raw) > m.tau_max).tolist()
    assert out.saturated[0] and out.tau[0] == 40.0
    with pytest.raises(ValueError):
        out.saturated[0] = False


def test_warm_loads_the_compiled_law_and_leaves_the_integrators_alone():
    """In a fresh process (kernels are per process): ``control_tick``, whose one signature is
    given, is loaded when core.control is imported; a WallFollower built has not loaded
    ``integral_action`` (station keeping's first tick would, mid-trial); ``warm()``, which a
    real-time loop calls before its first tick, loads it, and the follower's integrators,
    saturation and setpoint are as before (its next tick the same)."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    code = """if True:
        import json
        import numpy as np
        import core.control as c
        f = c.WallFollower(c.NominalModel.from_params())
        f.restore({"_I": [0.15, 0.05, -0.1], "_fi": np.array([1.0, 2.0, 3.0]),
                   "_sat": [True, False, True]})
        before = (bool(c.control_tick.overloads), bool(c.integral_action.overloads), f.state())
        f.warm()
        after = f.state()
        def eq(a, b):   # (a NaN the same NaN: integral_from, not known until it learns)
            a, b = np.asarray(a), np.asarray(b)
            nan = a.dtype.kind == "f" and b.dtype.kind == "f"
            return bool(np.array_equal(a, b, equal_nan=nan))
        same = all(eq(before[2][k], after[k]) for k in after)
        print(json.dumps([before[0], before[1], bool(c.integral_action.overloads), same,
                          after["_I"]]))
    """
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True,
                         text=True, timeout=120)
    at_import, integral_before, integral, same, I = json.loads(out.stdout.strip().splitlines()[-1])
    assert at_import and not integral_before and integral
    assert same and I == [0.15, 0.05, -0.1]


def test_the_tick_taken_into_the_journal_is_the_thrust_sent_zero_when_off_or_not_finite():
    """``control_tick`` handed the journal's segment (issue 25: the engine's law and journal
    in one compiled call) takes the tick as ``core.tuning.segment_update`` takes what the
    engine sends: its errors (e_psi in degrees), the thrust when it is sent, zero thrust when
    it is not (disarmed) or when the law's thrust is not finite (a NaN distance), and the
    saturation; with ``seg_t`` NaN the segment is untouched."""
    from core.control import control_tick, law_constants
    from core.tuning import BAND_BOUNDS, _Segment, segment_update
    model, g = NominalModel.from_params(), Gains()
    law = law_constants(model, g, 0.35, 0.0)

    def segment():
        return _Segment(0, 0.0, {}, {"x": 0.5}, "start", 0.0, BAND_BOUNDS.by_axis(), 0).stats

    # 7.5 m too far (X saturated), yawed, deep, moving: thrust on, off, and a NaN distance
    for x, thrust_on in ((10.0, True), (10.0, False), (math.nan, True)):
        work = np.array([0.0, 0.0, 0.0, 0.5, -0.2, 1.0] + [0.0] * 10)
        seg, ref = segment(), segment()
        tau = np.empty(4)
        flags, e_x, e_psi, e_z, e_ydot, _, _ = control_tick(
            x, 0.2, 0.9, 0.01, -0.02, 0.1, 0.05, 0.0, 0.01, 2.5, 0.75, 0.05, 0.2, work,
            law, 0.02, tau, seg, 7.0, thrust_on)
        finite = all(math.isfinite(v) for v in tau.tolist())
        assert finite == (x == x) and (flags & 1) == (x == x)   # X clipped when finite
        sent = tau if thrust_on and finite else np.zeros(4)
        segment_update(ref, 7.0, e_x, math.degrees(e_psi), e_z, e_ydot, sent, flags != 0)
        assert seg.tobytes() == ref.tobytes()
        assert seg[4, 0] == 1.0 and (seg[4, 2] > 0.0) == (thrust_on and finite)
        untouched = segment()
        control_tick(x, 0.2, 0.9, 0.01, -0.02, 0.1, 0.05, 0.0, 0.01, 2.5, 0.75, 0.05, 0.2,
                     work, law, 0.02, tau, untouched, math.nan, thrust_on)
        assert untouched.tobytes() == segment().tobytes()


def test_a_steps_raw_thrust_and_integral_force_are_its_own_not_changed_by_the_next_step():
    """``WallFollower.step`` (and ``tick`` without ``keep``) hands out its tick's tau_raw and
    tau_i as arrays of their own: a caller keeping a tick's output (a log, a plot) still has
    that tick's after the next, although the follower writes them into one array a tick
    (the engine's, ``keep``: the same two arrays, rewritten)."""
    f = WallFollower(NominalModel.from_params(), Gains(), Setpoint())
    first = f.step(2.6, 0.05, 0.8, 0.0, 0.0, 0.1, 0.02, 0.0, 0.01, 0.02)
    raw, tau_i = first.tau_raw.copy(), first.tau_i.copy()
    second = f.step(2.3, -0.1, 0.7, 0.0, 0.0, -0.1, 0.0, 0.0, -0.02, 0.02)
    assert first.tau_raw.tolist() == raw.tolist() and first.tau_i.tolist() == tau_i.tolist()
    assert second.tau_raw.tolist() != raw.tolist()
    kept = f.tick(2.6, 0.05, 0.8, 0.0, 0.0, 0.1, 0.02, 0.0, 0.01, 0.02, keep=True)
    again = f.tick(2.3, -0.1, 0.7, 0.0, 0.0, -0.1, 0.0, 0.0, -0.02, 0.02, keep=True)
    assert kept[1] is again[1] and kept[9] is again[9]   # the follower's own, rewritten
