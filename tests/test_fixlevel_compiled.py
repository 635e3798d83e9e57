"""The fix-level sonar's compiled draws (sim.sonar.fixlevel._good_fix_nb, _cell_nb) are the
numpy references' to the bit, and a ping drawn through them is the ping of the Python draws."""
from __future__ import annotations

import math

import numpy as np

from sim.sonar import SonarConfig
from sim.sonar.fixlevel import (FixLevelSonar, FixModel, _cell_nb, _good_fix_nb, _Q_FIELDS,
                                default_model)
from sim.world import Wall, World


def _reference_draws(m: FixModel, c, rho, z0, z1, u_inl, u_extra, u_lo, u_hi):
    """The good fix's draws written with numpy's own routines (np.interp, np.searchsorted)
    and Python's math.erf: the independent reference."""
    def phi(z):
        return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))

    def count(name, u):
        q = m.cells[name][c]
        return float(q[min(q.size - 1, int(np.searchsorted(m.quantiles, u)))])

    rho = max(-0.99, min(0.99, rho))
    z_psi = rho * z0 + math.sqrt(1.0 - rho * rho) * z1
    return (float(np.interp(phi(z0), m.quantiles, m.cells["x_q"][c])),
            float(np.interp(phi(z_psi), m.quantiles, m.cells["psi_q"][c])),
            count("inl_q", u_inl), count("extra_q", u_extra),
            float(np.interp(u_lo, m.quantiles, m.cells["lo_q"][c])),
            float(np.interp(u_hi, m.quantiles, m.cells["hi_q"][c])))


def test_good_fix_draws_of_every_cell_are_numpys_to_the_bit():
    m = default_model()
    xs, psis, pitches, levels, Q = m.tables()
    assert Q.shape[3] == len(_Q_FIELDS) and Q.flags.c_contiguous
    rng = np.random.default_rng(11)
    for c in np.ndindex(m.cells["x_q"].shape[:3]):
        rho = float(m.cells["rho"][c])
        for _ in range(6):
            z0, z1 = (float(v) for v in rng.standard_normal(2) * 2.0)
            us = rng.random(4).tolist()
            got = _good_fix_nb(Q, levels, *c, rho, z0, z1, *us)
            want = _reference_draws(m, c, rho, z0, z1, *us)
            assert got == want, (c, z0, z1, us)
    # a correlation beyond the clamp, levels' own values and the ends
    c = (2, 4, 0)
    for u in (0.0, 1.0, 0.5, 0.01):
        assert (_good_fix_nb(Q, levels, *c, 1.7, 8.0, -8.0, u, u, u, u)
                == _reference_draws(m, c, 1.7, 8.0, -8.0, u, u, u, u))


def test_compiled_cell_is_the_nearest_grid_point_and_pitch_band():
    m = default_model()
    xs, psis, pitches, _, _ = m.tables()
    rng = np.random.default_rng(12)
    poses = [(x, psi, pitch) for x, psi, pitch in zip(rng.uniform(0.0, 9.0, 3000),
                                                      rng.uniform(-1.0, 1.0, 3000),
                                                      rng.uniform(-0.3, 0.3, 3000))]
    poses += [(1.25, 0.0, 0.0), (7.5, math.radians(-45.0), math.radians(10.0)),
              (math.inf, math.nan, math.nan), (3.0, 0.1, math.radians(-5.0))]
    for x, psi, pitch in poses:
        i = int(np.argmin(np.abs(m.x_m - x)))
        j = int(np.argmin(np.abs(m.psi_deg - math.degrees(psi))))
        a = abs(math.degrees(pitch))
        k = min(int(np.searchsorted(m.pitch_deg, a)) if a == a else m.pitch_deg.size,
                m.pitch_deg.size - 1)
        assert _cell_nb(xs, psis, pitches, x, psi, pitch) == (i, j, k), (x, psi, pitch)
        assert m.cell(x, psi, pitch) == (i, j, k)


def _python_only(m: FixModel) -> FixModel:
    """The same model with the compiled tables withheld (the Python draws)."""
    p = FixModel(m.x_m, m.psi_deg, m.pitch_deg, m.cells, m.outliers, m.end, m.second, m.meta,
                 m.quantiles)
    object.__setattr__(p, "_tables", None)
    return p


def test_pings_through_the_compiled_draws_equal_the_python_draws_in_a_corner_with_waves():
    """A corner (second lines, wall ends) seen from poses swept in distance, yaw and pitch
    (the waves' bands): 400 pings of each path from the same stream are equal to the bit."""
    world = World(walls=(Wall((3.0, 0.0), 0.0, 4.0), Wall((0.0, 3.5), 90.0, 6.0)),
                  floor_depth=4.0)
    m = default_model()
    fast = FixLevelSonar(SonarConfig(), np.random.default_rng(7), m)
    slow = FixLevelSonar(SonarConfig(), np.random.default_rng(7), _python_only(m))
    assert slow.model.tables() is None and fast.model.tables() is not None
    rng = np.random.default_rng(8)
    kinds = set()
    for n in range(400):
        eta = np.array([rng.uniform(-3.0, 1.5), rng.uniform(-2.0, 2.5), 1.0, 0.0,
                        rng.uniform(-0.2, 0.2), rng.uniform(-0.9, 0.9)])
        a, b = fast.render(0.5 * n, eta, world), slow.render(0.5 * n, eta, world)
        assert repr(a) == repr(b), (n, eta)
        kinds.add("fail" if a.x != a.x else ("second" if a.others else "fix"))
    assert {"second", "fix"} <= kinds


def test_compiled_beam_directions_are_numpys_cos_and_sin_to_the_bit():
    """The fan's directions (cos, sin of head + bearing) compiled equal numpy's float64 cos
    and sin on 200 000 beams of headings over many turns (the beams' geometry rests on them)."""
    from sim.sonar.fixlevel import _beam_directions_nb
    bearings = np.linspace(-math.radians(65.0), math.radians(65.0), 256)
    rng = np.random.default_rng(13)
    for psi in np.concatenate([rng.uniform(-60.0, 60.0, 780), [0.0, math.pi, -math.pi, 1e-300]]):
        D = _beam_directions_nb(float(psi), bearings)
        head = float(psi) + bearings
        assert np.array_equal(D[:, 0], np.cos(head)) and np.array_equal(D[:, 1], np.sin(head)), psi
