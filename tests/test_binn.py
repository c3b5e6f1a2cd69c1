"""Physics of the shunting field (agent/core/binn.py), pinned against algorithms.md §2.2."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from agent.core.binn import ShuntingField, euler_step, external_input, lateral_sums
from agent.core.forces import attract_command
from agent.core.params import FieldParams

P = FieldParams()


def steady(shape, sources, obstacles=None, n=400, params=P):
    f = ShuntingField(params, shape)
    f.step(external_input(shape, sources, obstacles, params.E), n)
    return f


def test_obstacle_steady_state():
    obst = np.zeros((15, 15), bool)
    obst[3, 4] = True
    obst[10:12, 2:9] = True
    f = steady((15, 15), [], obst)
    expected = -P.D * P.E / (P.A + P.E)
    assert expected == pytest.approx(-0.7273, abs=1e-4)
    np.testing.assert_allclose(f.activity[obst], expected, rtol=0, atol=1e-12)
    assert np.all(f.activity[~obst] == 0.0)  # no positive source: free neurons stay exactly 0


def test_single_source_profile():
    f = steady((41, 41), [(20, 20)])
    a = f.activity
    assert a[20, 20] == pytest.approx(0.729, rel=2e-3)
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        assert a[20 + di, 20 + dj] == pytest.approx(0.057, rel=1e-2)
    for di, dj in ((1, 1), (-1, 1), (1, -1), (-1, -1)):
        assert a[20 + di, 20 + dj] == pytest.approx(0.042, rel=1e-2)
    assert a[22, 20] == pytest.approx(8.8e-3, rel=2e-2)
    assert a[25, 20] == pytest.approx(4.2e-5, rel=2e-2)
    assert a[30, 20] == pytest.approx(7.9e-9, rel=2e-2)
    # symmetric and strictly decreasing away from the source
    np.testing.assert_allclose(a, a.T, rtol=1e-12, atol=0)
    row = a[20:, 20]
    assert np.all(np.diff(row) < 0)


def test_float64_far_field_does_not_underflow():
    f = steady((70, 70), [(35, 35)], n=300)
    assert f.activity.dtype == np.float64
    assert 0.0 < f.activity[0, 0] < 1e-30  # would be 0 (or denormal) in float32


def test_sigma_term_is_exactly_zero_with_paper_parameters():
    obst = np.zeros((30, 30), bool)
    obst[12, 3:25] = True
    obst[0:5, 0:5] = True
    f = steady((30, 30), [(22, 12), (3, 20)], obst)
    assert f.activity.min() > P.sigma  # -0.7273 > -0.8
    _, inh = lateral_sums(f.activity, P)
    assert inh.max() == 0.0
    assert np.all(inh == 0.0)
    # ablation: with E > 60 the obstacle neurons go below sigma and the term switches on
    strong = FieldParams(E=80.0)
    g = steady((30, 30), [(22, 12)], obst, params=strong)
    _, inh2 = lateral_sums(g.activity, strong)
    assert inh2.max() > 0.0


def test_explicit_euler_stiffness_bound():
    shape = (20, 20)
    obst = np.zeros(shape, bool)
    obst[5, 2:15] = True
    ext = external_input(shape, [(14, 10)], obst, P.E)
    z0 = np.zeros(shape)
    bad = euler_step(z0, ext, P, 0.03)
    assert bad.max() > P.B and bad.min() < -P.D  # leaves [-D, B] on the very first step
    for h in (0.01, 0.02):
        z = z0.copy()
        for _ in range(300):
            z = euler_step(z, ext, P, h)
            assert z.max() <= P.B and z.min() >= -P.D
    # Euler (h=0.01, converged) and the exponential update share the fixed point
    f = steady(shape, [(14, 10)], obst, n=300)
    np.testing.assert_allclose(z, f.activity, rtol=1e-9, atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(
    nx=st.integers(1, 12),
    ny=st.integers(1, 12),
    data=st.data(),
    h=st.floats(1e-3, 2.0),
    n=st.integers(1, 25),
)
def test_exponential_update_stays_in_bounds(nx, ny, data, h, n):
    obst = data.draw(hnp.arrays(bool, (nx, ny)))
    src = data.draw(st.lists(st.tuples(st.integers(0, nx - 1), st.integers(0, ny - 1)), max_size=4))
    start = data.draw(hnp.arrays(np.float64, (nx, ny), elements=st.floats(-P.D, P.B)))
    E = data.draw(st.sampled_from([1.0, 40.0, 200.0]))
    f = ShuntingField(P, (nx, ny))
    f.activity[...] = start
    f.step(external_input((nx, ny), src, obst, E), n, h=h)
    assert np.all(np.isfinite(f.activity))
    assert f.activity.max() <= P.B and f.activity.min() >= -P.D


def _ascend(a, start, source, limit):
    cur = start
    for _ in range(limit):
        nxt = attract_command(a, cur)
        if nxt is None:
            return cur
        assert a[nxt] > a[cur]
        cur = nxt
    return cur


@pytest.mark.parametrize("with_wall", [False, True])
def test_steepest_ascent_reaches_source_from_every_free_cell(with_wall):
    shape = (25, 25)
    source = (20, 12)
    obst = np.zeros(shape, bool)
    if with_wall:
        obst[12, 3:22] = True  # a bar between most of the grid and the source
        obst[16:19, 16] = True
    f = steady(shape, [source], obst, n=300)
    a = f.activity
    free = np.argwhere(~obst)
    for i, j in free:
        end = _ascend(a, (int(i), int(j)), source, limit=shape[0] * shape[1])
        assert end == source, (i, j, end)


def test_shift_keeps_overlap_and_zero_fills():
    f = ShuntingField(P, (6, 5))
    f.activity[...] = np.arange(30, dtype=float).reshape(6, 5) + 1.0
    old = f.activity.copy()
    f.shift(2, -1)
    np.testing.assert_array_equal(f.activity[:4, 1:], old[2:, :4])
    assert np.all(f.activity[4:, :] == 0.0) and np.all(f.activity[:, 0] == 0.0)
    f.shift(-2, 1)
    np.testing.assert_array_equal(f.activity[2:4, 1:4], old[2:4, 1:4])
    f.shift(10, 0)
    assert np.all(f.activity == 0.0)


def test_external_input():
    obst = np.zeros((5, 4), bool)
    obst[1, 1] = obst[2, 2] = True
    I = external_input((5, 4), [(2, 2), (4, 3), (9, 9), (-1, 0)], obst, 40.0)  # noqa: E741 (the paper names it I)
    assert I.dtype == np.float64
    assert I[2, 2] == 40.0 and I[4, 3] == 40.0 and I[1, 1] == -40.0
    assert np.count_nonzero(I) == 3
    assert np.all(external_input((3, 3), None, None, 40.0) == 0.0)


def test_lateral_weights_eq9():
    a = np.zeros((3, 3))
    a[0, 0] = 1.0  # diagonal of the centre
    a[1, 0] = 2.0  # orthogonal of the centre
    exc, _ = lateral_sums(a, FieldParams(mu=0.5))
    assert exc[1, 1] == pytest.approx(0.5 / math.sqrt(2) + 0.5 * 2.0)
    # zero padding: the corner neuron has only 3 neighbours
    b = np.ones((3, 3))
    exc_b, _ = lateral_sums(b, P)
    assert exc_b[0, 0] == pytest.approx(2 + 1 / math.sqrt(2))
    assert exc_b[1, 1] == pytest.approx(4 + 4 / math.sqrt(2))


def _reference_correlate8(padded, w_orth, w_diag):
    """eq. 9's 3x3 correlation of a zero-padded 2-D array by 2-D slices, in the summation order
    ``ShuntingField`` promises (its first implementation)."""
    out = padded[:-2, 1:-1] + padded[2:, 1:-1]
    out += padded[1:-1, :-2]
    out += padded[1:-1, 2:]
    if w_orth != 1.0:
        out *= w_orth
    if w_diag != 0.0:
        tmp = padded[:-2, :-2] + padded[2:, 2:]
        tmp += padded[:-2, 2:]
        tmp += padded[2:, :-2]
        tmp *= w_diag
        out += tmp
    return out


def _reference_step(a, ext, p, n, h):
    """The module doc's exponential Jacobi update, one 2-D array operation at a time."""
    from agent.core.binn import neighbour_weights

    w_o, w_d = neighbour_weights(p)
    a = a.copy()
    ie, ii = np.maximum(ext, 0.0), np.maximum(-ext, 0.0)
    pad = np.zeros((a.shape[0] + 2, a.shape[1] + 2))
    for _ in range(n):
        pad[1:-1, 1:-1] = np.maximum(a, 0.0)
        se = _reference_correlate8(pad, w_o, w_d) + ie
        pad[1:-1, 1:-1] = np.maximum(p.sigma - a, 0.0)
        si = _reference_correlate8(pad, p.beta * w_o, p.beta * w_d) + ii
        lam = se + si
        lam += p.A
        star = se * p.B
        star -= p.D * si if p.D != 1.0 else si
        star /= lam
        a = star + (a - star) * np.exp(lam * -h)
    return a


def _bits(x):
    return np.ascontiguousarray(x).view(np.int64)


@settings(max_examples=150, deadline=None)
@given(
    nx=st.integers(1, 11),
    ny=st.integers(1, 11),
    data=st.data(),
    params=st.fixed_dictionaries({}, optional={
        "B": st.sampled_from([1.0, 0.7, 3.0]), "D": st.sampled_from([1.0, 0.5, 2.0]),
        "mu": st.sampled_from([1.0, 0.5]), "beta": st.sampled_from([0.0, 0.5, 2.0]),
        "r0": st.sampled_from([1.0, math.sqrt(2.0)]), "sigma": st.sampled_from([-0.8, -0.2, 0.0, -0.0, 0.3])}),
    E=st.sampled_from([1.0, 40.0, 80.0, 200.0]),
    h=st.sampled_from([0.05, 0.01, 0.5]),
    n=st.integers(1, 30),
)
def test_step_is_the_reference_update_bit_for_bit(nx, ny, data, params, E, h, n):
    """The framed sub-steps (and the skipped inhibitory sum while it is +0.0) give exactly the
    bits of the plain 2-D update: trajectories hang on every last bit of the fields."""
    p = FieldParams(**params)
    obst = data.draw(hnp.arrays(bool, (nx, ny)))
    src = data.draw(st.lists(st.tuples(st.integers(0, nx - 1), st.integers(0, ny - 1)), max_size=3))
    start = data.draw(hnp.arrays(np.float64, (nx, ny), elements=st.sampled_from([0.0, -0.0, 0.3, -0.75, -0.9, 0.9])
                                 | st.floats(-p.D, p.B)))
    ext = external_input((nx, ny), src, obst, E)
    f = ShuntingField(p, (nx, ny))
    f.activity[...] = start
    want = _reference_step(start, ext, p, n, h)
    np.testing.assert_array_equal(_bits(f.step(ext, n, h=h)), _bits(want))
    exc, inh = lateral_sums(want, p)
    pad = np.zeros((nx + 2, ny + 2))
    w_o, w_d = (p.mu, p.mu / math.sqrt(2.0) if p.r0 >= math.sqrt(2.0) - 1e-12 else 0.0)
    pad[1:-1, 1:-1] = np.maximum(want, 0.0)
    np.testing.assert_array_equal(_bits(exc), _bits(_reference_correlate8(pad, w_o, w_d)))
    pad[1:-1, 1:-1] = np.maximum(p.sigma - want, 0.0)
    np.testing.assert_array_equal(_bits(inh), _bits(_reference_correlate8(pad, p.beta * w_o, p.beta * w_d)))


def test_warm_field_keeps_the_reference_bits_across_shifts():
    """A 41 x 41 field warm-started through shifts, as the brain runs it, stays bit-identical."""
    rng = np.random.default_rng(3)
    obst = rng.random((41, 41)) < 0.08
    f, ref = ShuntingField(P, (41, 41)), np.zeros((41, 41))
    for t in range(12):
        ext = external_input((41, 41), [(int(rng.integers(0, 41)), 40)], obst, P.E)
        n = 120 if t == 0 else 2
        f.step(ext, n)
        ref = _reference_step(ref, ext, P, n, P.step_h)
        np.testing.assert_array_equal(_bits(f.activity), _bits(ref))
        dx, dy = int(rng.integers(-1, 2)), int(rng.integers(-1, 2))
        f.shift(dx, dy)
        moved = np.zeros_like(ref)
        moved[max(-dx, 0):41 + min(-dx, 0), max(-dy, 0):41 + min(-dy, 0)] = \
            ref[max(dx, 0):41 + min(dx, 0), max(dy, 0):41 + min(dy, 0)]
        ref = moved


def test_fields_sharing_work_buffers_are_each_the_reference_update():
    """Fields of one shape share their sub-steps' work buffers: interleaved, each holds the bits
    of the plain 2-D update of its own input, obstacle fields (inhibitory sum on: [ζ - σ]^- > 0
    near them) beside a quiet one, and the same in two threads at once (each its own buffers)."""
    import threading

    shape, steps = (21, 17), (7, 2, 2, 5)
    obst = np.zeros(shape, bool)
    obst[5:8, 3:12] = True
    params = FieldParams(sigma=-0.2)
    inputs = [external_input(shape, [(15, 4)], None, P.E), external_input(shape, [(2, 14)], obst, P.E),
              external_input(shape, [(10, 8), (3, 3)], obst, P.E)]
    want, refs = [], [np.zeros(shape) for _ in inputs]
    for n in steps:
        refs = [_reference_step(r, ext, params, n, params.step_h) for r, ext in zip(refs, inputs)]
        want.append([_bits(r).tobytes() for r in refs])

    def together():
        fields = [ShuntingField(params, shape) for _ in inputs]
        out = []
        for n in steps:
            for f, ext in zip(fields, inputs):
                f.step(ext, n)
            out.append([_bits(f.activity).tobytes() for f in fields])
        return out

    assert together() == want
    got = {}
    threads = [threading.Thread(target=lambda i=i: got.__setitem__(i, [together() for _ in range(20)]))
               for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(got) == 2 and all(run == want for runs in got.values() for run in runs)
