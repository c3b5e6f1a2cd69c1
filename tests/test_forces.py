"""Command neurons, forces, adaptive weights and speed map (agent/core/forces.py), eqs. 12-19."""

from __future__ import annotations

import math

import numpy as np

from wire.physics import Physics
import pytest
from hypothesis import given, settings, strategies as st

from agent.core import forces as fz
from agent.core.params import ForceParams

FP = ForceParams()


def test_attract_command_argmax_with_current_cell():
    a = np.zeros((3, 3))
    a[2, 2] = 0.3
    a[0, 1] = 0.2
    assert fz.attract_command(a, (1, 1)) == (2, 2)
    a[1, 1] = 0.3  # current cell ties the best neighbour: it wins -> f_A = 0
    assert fz.attract_command(a, (1, 1)) is None
    a[1, 1] = 0.5
    assert fz.attract_command(a, (1, 1)) is None


def test_attract_command_tie_break_is_fixed_order():
    a = np.full((3, 3), 0.1)
    a[1, 1] = 0.0
    # all 8 neighbours tie: the first of NEIGHBOUR_OFFSETS (east, +x) wins
    assert fz.attract_command(a, (1, 1)) == (2, 1)
    a[2, 1] = 0.0
    assert fz.attract_command(a, (1, 1)) == (1, 2)  # then north (+y)


def test_attract_command_at_array_edge():
    a = np.zeros((3, 3))
    a[1, 0] = 1.0
    assert fz.attract_command(a, (0, 0)) == (1, 0)


def test_repel_command_argmin_over_non_negative():
    a = np.array([[-0.7, 0.05, 0.2], [0.3, 0.4, 0.5], [0.6, -0.7, 0.01]])
    # neighbours of (1,1): the two negatives (obstacles) are excluded; min non-negative is 0.01
    assert fz.repel_command(a, (1, 1)) == (2, 2)
    b = np.full((3, 3), -0.7)
    b[1, 1] = 0.2
    assert fz.repel_command(b, (1, 1)) is None
    c = np.zeros((3, 3))  # all zero (>= 0): first in order
    assert fz.repel_command(c, (1, 1)) == (2, 1)


def test_attractive_force_eq13():
    f = fz.attractive_force((11.0, 21.0), (10.2, 20.2), FP.C_A)
    assert np.linalg.norm(f) == pytest.approx(FP.C_A)
    assert f[0] == pytest.approx(f[1])
    assert np.all(fz.attractive_force(None, (0.0, 0.0), FP.C_A) == 0.0)


def test_repulsive_force_eq16_gating():
    prep = (4.0, 5.0)
    pc = (5.0, 5.0)
    assert np.all(fz.repulsive_force(prep, pc, FP.C_R, [], FP.R_d_m) == 0.0)
    assert np.all(fz.repulsive_force(prep, pc, FP.C_R, [5.01, 9.0], FP.R_d_m) == 0.0)
    assert np.all(fz.repulsive_force(prep, pc, FP.C_R, [0.0], FP.R_d_m) == 0.0)
    f = fz.repulsive_force(prep, pc, FP.C_R, [9.0, 5.0], FP.R_d_m)
    np.testing.assert_allclose(f, [-FP.C_R, 0.0])
    assert np.all(fz.repulsive_force(None, pc, FP.C_R, [1.0], FP.R_d_m) == 0.0)


def test_resultant_force_eq17():
    F = fz.resultant_force(0.7, np.array([5.0, 0.0]), np.array([0.0, -5.0]))
    np.testing.assert_allclose(F, [3.5, -1.5])


def test_negative_neighbour_sum():
    a = np.zeros((3, 3))
    a[0, :] = -0.7272
    a[1, 1] = -5.0  # the centre is not a neighbour of itself
    assert fz.negative_neighbour_sum(a, (1, 1)) == pytest.approx(3 * 0.7272)


def test_adapt_alpha_eq18():
    U = FP.U_per_s * 0.1
    assert fz.adapt_alpha(0.5, math.inf, 0.0, 5.0, 1.0, U) == pytest.approx(0.5 + U)
    assert fz.adapt_alpha(0.5, 5.0, 0.0, 5.0, 1.0, U) == pytest.approx(0.5 - U)  # "<= R_d" -> -U
    # touching a wall: 3 obstacle neighbours (Σ ≈ 2.18) make attraction grow once Avr > 2.82
    assert fz.adapt_alpha(0.5, 3.0, 3 * 0.7273, 5.0, 1.0, U) == pytest.approx(0.5 + U)
    assert fz.adapt_alpha(0.5, 2.7, 3 * 0.7273, 5.0, 1.0, U) == pytest.approx(0.5 - U)
    assert fz.adapt_alpha(1.0, 10.0, 0.0, 5.0, 1.0, 0.3) == 1.0
    assert fz.adapt_alpha(0.1, 1.0, 0.0, 5.0, 1.0, 0.3) == 0.0


def test_mean_distance():
    assert fz.mean_distance_m((0.0, 0.0), np.zeros((0, 2))) == math.inf
    assert fz.mean_distance_m((0.0, 0.0), np.array([[3.0, 4.0], [1.0, 0.0]])) == pytest.approx(3.0)


def test_speed_heading_eq19():
    th, v = fz.speed_heading(np.array([0.0, 5.0]), 1.4, 0.3)
    assert th == pytest.approx(math.pi / 2)
    assert v == pytest.approx((2 / math.pi) * math.atan(5.0) * 1.4)
    assert v == pytest.approx(1.224, abs=1e-3)  # §5 item 22: 0.87 V_max
    assert fz.speed_heading(np.zeros(2), 1.4, 0.3) == (0.3, 0.0)


@settings(max_examples=100, deadline=None)
@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(0, 1), st.floats(0, 100),
       st.floats(0, 10))
def test_ranges(fx, fy, alpha, avr, neg):
    th, v = fz.speed_heading(np.array([fx, fy]), Physics().V_max_mps, 0.0)
    assert 0.0 <= v <= Physics().V_max_mps and -math.pi <= th <= math.pi
    a = fz.adapt_alpha(alpha, avr, neg, FP.R_d_m, FP.kappa_m, 0.05)
    assert 0.0 <= a <= 1.0


def _numpy_neighbours(a, index):
    idx = fz.NEIGHBOUR_OFFSETS + np.array(index, dtype=np.int64)
    ok = (idx[:, 0] >= 0) & (idx[:, 0] < a.shape[0]) & (idx[:, 1] >= 0) & (idx[:, 1] < a.shape[1])
    return idx[ok], a[idx[ok][:, 0], idx[ok][:, 1]]


def test_command_neurons_and_negative_sum_are_numpys_bits():
    """Plain floats over the 8 neighbours give what numpy's argmax / argmin / sum over the
    8-vector gave, bit for bit: wide magnitudes (a reordered sum shows), ties, signed zeros,
    patch edges and corners (fewer than 8)."""
    rng = np.random.default_rng(3)
    for t in range(400):
        kind = t % 3
        if kind == 0:
            a = rng.normal(size=(4, 4)) * 10.0 ** rng.integers(-12, 4, size=(4, 4))
        elif kind == 1:
            a = rng.integers(-2, 3, size=(4, 4)).astype(float)
        else:
            a = np.where(rng.random((4, 4)) < 0.5, -0.0, 0.0)
        for i in range(4):
            for j in range(4):
                idx, vals = _numpy_neighbours(a, (i, j))
                k = int(np.argmax(vals))
                want = tuple(int(v) for v in idx[k]) if vals[k] > a[i, j] else None
                assert fz.attract_command(a, (i, j)) == want
                ok = vals >= 0.0
                k = int(np.argmin(np.where(ok, vals, np.inf)))
                assert fz.repel_command(a, (i, j)) == (tuple(int(v) for v in idx[k]) if ok.any() else None)
                s = float(np.maximum(-vals, 0.0).sum())
                got = fz.negative_neighbour_sum(a, (i, j))
                assert got == s and math.copysign(1.0, got) == math.copysign(1.0, s)
