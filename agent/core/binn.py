"""The shunting-equation neural field of the BINN (Li & Yang 2024, eqs. 8-11 and 14).

One neuron per 1 m grid cell. Arrays are indexed ``[x, y]``: ``activity[i, j]`` is the neuron of
cell ``(x0 + i, y0 + j)`` where ``(x0, y0)`` is the patch origin kept by the caller; cell ``(i, j)``
is the 1 m square centred on ``(i, j)`` (``agent/core/percept.py``).

Eq. 8, with S^e and S^i the excitatory and inhibitory inputs of neuron k::

    dζ_k/dt = -A ζ_k + (B - ζ_k) S^e_k - (D + ζ_k) S^i_k
    S^e_k = [I_k]^+ + Σ_l w_kl [ζ_l]^+
    S^i_k = [I_k]^- + Σ_l v_kl [ζ_l - σ]^-

Eqs. 9-10: ``w_kl = μ/|kl|`` for ``0 < |kl| <= r0``, ``v_kl = β w_kl``. With ``r0 = √2`` the
receptive field is the 8-neighbourhood: weight μ for the 4 orthogonal neighbours, μ/√2 for the 4
diagonal ones. Neurons outside the array do not exist (zero padding, no wrap-around).

Integration (algorithms.md §2.2): Jacobi (every neuron reads the same old state). The default is
the exponential update, exact when the inputs S^e, S^i are frozen over a sub-step of neural time h::

    λ = A + S^e + S^i,   ζ* = (B S^e - D S^i) / λ,   ζ <- ζ* + (ζ - ζ*) exp(-λ h)

It is unconditionally stable and keeps ζ in [-D, B] for any h > 0 (ζ* is in (-D, B) and the update
is a convex combination of ζ and ζ*). ``euler_step`` is the explicit Euler update, only legal for
h <~ 1/(A + E + Σw) (h <= 0.02 with the paper's A=15, E=40; h=0.03 leaves [-D, B] at step 1).

Layout (cost only, never a bit of the result): ``ShuntingField`` keeps ζ in a zero-padded frame
(``_Frame``) so that each shifted copy of the 3x3 sums is one contiguous slice, skips the
inhibitory sum while it is exactly +0.0, and shares its sub-steps' work buffers with every field
of its shape in its thread (``_Scratch``); every neuron still sees the same float operations in
the same order as the plain 2-D update (``tests/test_binn.py`` compares them bit for bit).

All arrays are float64: the steady activity decays ≈ x0.18 per cell and underflows float32.
Pure: no clock, no randomness, no I/O.
"""

from __future__ import annotations

import math
import threading
from typing import Iterable, Optional, Sequence, Tuple

import numpy as np

from agent.core.params import FieldParams

__all__ = [
    "ShuntingField",
    "external_input",
    "lateral_sums",
    "euler_step",
    "neighbour_weights",
]


def neighbour_weights(params: FieldParams) -> Tuple[float, float]:
    """(orthogonal, diagonal) lateral weights of eq. 9 for the 8-neighbourhood.

    Raises ValueError unless ``1 <= r0 < 2`` (the implementation is the 8-neighbourhood only:
    r0 = √2 includes the diagonals, 1 <= r0 < √2 the 4 orthogonal neighbours only)."""
    r0 = params.r0
    if not (1.0 <= r0 < 2.0):
        raise ValueError(f"r0={r0}: only the 8-neighbourhood (1 <= r0 < 2) is implemented")
    w_orth = params.mu / 1.0
    w_diag = params.mu / math.sqrt(2.0) if r0 >= math.sqrt(2.0) - 1e-12 else 0.0
    return w_orth, w_diag


class _Frame:
    """The zero-padded layout every lateral sum is computed in, for an ``(nx, ny)`` array.

    A frame is ``(nx + 2) x (ny + 2)``, C order, the array in its interior. Flattened, neuron
    ``(i, j)`` sits at ``lo + i * m + j`` (``m = ny + 2``, a frame row), and its 8 neighbours at
    fixed offsets (``±m``, ``±1``, ``±m ± 1``). So over the *span* ``[lo, hi)``, from neuron
    ``(0, 0)`` to neuron ``(nx - 1, ny - 1)``, each of the kernel's shifted copies is one
    contiguous slice: a sum over the whole array is one contiguous ufunc call, not one per row.
    The span also holds the 2 (nx - 1) pad cells between rows (its *gaps*), where every sum
    is junk and no caller looks; a frame a sum reads must hold zeros there (``zero_gaps``).
    """

    def __init__(self, nx: int, ny: int):
        self.nx, self.ny = nx, ny
        self.m = m = ny + 2
        self.size = (nx + 2) * m
        self.lo = m + 1
        self.hi = nx * m + ny + 1
        self.span = self.hi - self.lo

    def rows(self, frame: np.ndarray) -> np.ndarray:
        """A flat frame (C-contiguous, ``size``) as its ``(nx + 2, m)`` rows: a view."""
        if frame.shape != (self.size,) or not frame.flags.c_contiguous:
            raise ValueError(f"not a flat frame of {self.size}: {frame.shape}")
        return frame.reshape(self.nx + 2, self.m)

    def interior(self, frame: np.ndarray) -> np.ndarray:
        """The ``(nx, ny)`` interior view of a flat frame."""
        return self.rows(frame)[1:-1, 1:-1]

    def zero_gaps(self, rows: np.ndarray) -> None:
        """Zero the pad cells inside the span of a frame given as its ``rows``: each row's last
        pad column and the next row's first."""
        rows[1:self.nx, -1] = 0.0
        rows[2:self.nx + 1, 0] = 0.0

    def of_span(self, span: np.ndarray) -> np.ndarray:
        """A new ``(nx, ny)`` array of the neurons' values in a span."""
        rows = np.empty(self.nx * self.m)
        rows[:self.span] = span
        return rows.reshape(self.nx, self.m)[:, :self.ny].copy()


def _row_groups(rows: np.ndarray) -> tuple:
    """Slices covering the True entries of ``rows``: all rows at once when every one is True."""
    if rows.all():
        return (slice(None),)
    return tuple(slice(r, r + 1) for r in np.flatnonzero(rows))


class _Kernel:
    """The eq. 9 kernel ``[[wd, wo, wd], [wo, 0, wo], [wd, wo, wd]]`` of each of k rows (``wo =
    w_orth[r]``, ``wd = w_diag[r]``), for correlating k frames at once."""

    def __init__(self, w_orth: Sequence[float], w_diag: Sequence[float]):
        self.w_orth = np.asarray(w_orth, dtype=np.float64)[:, None]
        self.w_diag = np.asarray(w_diag, dtype=np.float64)[:, None]
        self.k = len(self.w_orth)
        self._scaled = _row_groups(self.w_orth[:, 0] != 1.0)  # a weight of 1 multiplies nothing
        self._diag = _row_groups(self.w_diag[:, 0] != 0.0)  # nor does a diagonal of 0 add

    def correlate(self, frames: np.ndarray, fr: _Frame, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
        """3x3 correlation of k flat zero-padded frames (``(k, size)``, zero gaps) over the span:
        ``out`` and ``tmp`` are ``(k, span)``; returns ``out``.

        The sum of every neuron runs in one fixed order: ``((N + S) + W) + E``, times ``wo``
        unless it is 1, plus ``(((NW + SE) + NE) + SW) wd`` unless ``wd`` is 0 (N, S: x - 1,
        x + 1; W, E: y - 1, y + 1), as the first implementation's 2-D slices summed it: the same
        bits."""
        m, lo, hi = fr.m, fr.lo, fr.hi
        np.add(frames[:, lo - m:hi - m], frames[:, lo + m:hi + m], out=out)
        out += frames[:, lo - 1:hi - 1]
        out += frames[:, lo + 1:hi + 1]
        for rows in self._scaled:
            out[rows] *= self.w_orth[rows]
        for rows in self._diag:
            f, t = frames[rows], tmp[rows]
            np.add(f[:, lo - m - 1:hi - m - 1], f[:, lo + m + 1:hi + m + 1], out=t)
            t += f[:, lo - m + 1:hi - m + 1]
            t += f[:, lo + m - 1:hi + m - 1]
            t *= self.w_diag[rows]
            out[rows] += t
        return out


def lateral_sums(activity: np.ndarray, params: FieldParams) -> Tuple[np.ndarray, np.ndarray]:
    """The two lateral sums of eq. 8 for every neuron (zero padding):
    ``exc = Σ_l w_kl [ζ_l]^+`` and ``inh = Σ_l β w_kl [ζ_l - σ]^-``. Not used in the hot path
    (``ShuntingField.step`` computes the same in preallocated buffers); for tests and plots."""
    a = np.asarray(activity, dtype=np.float64)
    w_orth, w_diag = neighbour_weights(params)
    nx, ny = a.shape
    fr = _Frame(nx, ny)
    frames = np.zeros((2, fr.size))
    np.maximum(a, 0.0, out=fr.interior(frames[0]))
    np.maximum(params.sigma - a, 0.0, out=fr.interior(frames[1]))  # [ζ - σ]^- = max(σ - ζ, 0)
    out = np.empty((2, fr.span))
    kernel = _Kernel([w_orth, params.beta * w_orth], [w_diag, params.beta * w_diag])
    kernel.correlate(frames, fr, out, np.empty((2, fr.span)))
    return fr.of_span(out[0]), fr.of_span(out[1])


def external_input(shape: Tuple[int, int], source_cells: Optional[Iterable] = None,
                   obstacle_mask: Optional[np.ndarray] = None, E: float = 40.0) -> np.ndarray:
    """External input I of eqs. 11 / 14 on an array of ``shape`` (indexed [x, y]).

    ``+E`` at every source cell (``source_cells``: iterable of (i, j) array indices, or an int
    array (k, 2); indices outside the array are ignored), ``-E`` where ``obstacle_mask`` is True,
    0 elsewhere. A source on an obstacle cell gets ``+E`` (sources are written last)."""
    inp = np.zeros(shape, dtype=np.float64)
    if obstacle_mask is not None:
        inp[np.asarray(obstacle_mask, dtype=bool)] = -E
    if source_cells is not None:  # a few cells: one by one (numpy's per-call cost is the work)
        if isinstance(source_cells, np.ndarray):
            source_cells = source_cells.astype(np.int64, copy=False).reshape(-1, 2).tolist()
        nx, ny = shape
        for cell in source_cells:
            i, j = int(cell[0]), int(cell[1])  # as an int64 array would hold them
            if 0 <= i < nx and 0 <= j < ny:
                inp[i, j] = E
    return inp


def euler_step(activity: np.ndarray, external: np.ndarray, params: FieldParams,
               h: float) -> np.ndarray:
    """One explicit-Euler Jacobi step of eq. 8 with neural time step ``h``: returns
    ``ζ + h·dζ/dt`` (a new array). Legal only for small h (see module doc)."""
    a = np.asarray(activity, dtype=np.float64)
    exc, inh = lateral_sums(a, params)
    se = np.maximum(external, 0.0) + exc
    si = np.maximum(-external, 0.0) + inh
    dz = -params.A * a + (params.B - a) * se - (params.D + a) * si
    return a + h * dz


class _Scratch:
    """The work buffers of a frame's sub-steps (the hot path allocates nothing per sub-step but
    D S^i when D != 1). Nothing in them outlives a ``ShuntingField.step`` call: each is written
    before it is read, and the pad cells of ``lateral`` and ``inputs`` stay 0 (only spans and
    interiors are written, and ``zero_gaps`` restores the gaps). So every field of one shape in
    one thread shares one set (``_scratch``), and a field keeps only its state: a robot's fields
    stream ~0.17 MB of buffers through the caches per tick instead of that per field (300 fields in
    one in-process run of 100 robots: 50 MB)."""

    def __init__(self, fr: "_Frame"):
        self.lateral = np.zeros((2, fr.size))  # [ζ_l]^+ and [ζ_l - σ]^- in their frames
        self.inputs = np.zeros((2, fr.size))  # [I]^+ and [I]^-, framed once per step call
        self.sums = np.empty((2, fr.span))  # S^e, S^i over the span
        self.tmp = np.empty((2, fr.span))
        self.si0 = np.empty(fr.span)
        self.lam = np.empty(fr.span)
        self.star = np.empty(fr.span)
        self.decay = np.empty(fr.span)
        self.inh_rows = fr.rows(self.lateral[1])
        self.ie, self.ii = fr.interior(self.inputs[0]), fr.interior(self.inputs[1])


_SCRATCH = threading.local()  # .by_shape: (nx, ny) -> _Scratch of this thread


def _scratch(fr: "_Frame") -> _Scratch:
    """This thread's work buffers for frames of ``fr``'s shape."""
    by_shape = _SCRATCH.__dict__.setdefault("by_shape", {})
    w = by_shape.get((fr.nx, fr.ny))
    if w is None:
        w = by_shape[(fr.nx, fr.ny)] = _Scratch(fr)
    return w


class ShuntingField:
    """A rectangular patch of eq. 8 neurons with warm-startable activity.

    ``activity``: float64 array of ``shape`` indexed [x, y], initially 0: the interior view of a
    zero-padded frame (``_Frame``) the sub-steps run in; write into it, never rebind it. ``step``
    advances it by exponential Jacobi sub-steps of neural time ``params.step_h``; ``shift``
    moves the window.
    """

    def __init__(self, params: FieldParams, shape: Tuple[int, int]):
        nx, ny = int(shape[0]), int(shape[1])
        if nx < 1 or ny < 1:
            raise ValueError("shape must be positive")
        self.params = params
        self.shape = (nx, ny)
        self._fr = fr = _Frame(nx, ny)
        self._state = np.zeros(fr.size)  # ζ in its frame: pad cells and gaps stay 0
        self._activity = fr.interior(self._state)
        w_orth, w_diag = neighbour_weights(params)
        # rows: 0 excitatory (w), 1 inhibitory (β w), eqs. 9-10; the excitatory row alone
        both = _Kernel([w_orth, params.beta * w_orth], [w_diag, params.beta * w_diag])
        self._kernels = {1: _Kernel([w_orth], [w_diag]), 2: both}
        # [σ - ζ]^+ is +0.0 everywhere when min ζ >= σ, unless σ is -0.0 (then -0.0 - 0.0 is -0.0)
        self._inh_can_vanish = not (params.sigma == 0.0 and math.copysign(1.0, params.sigma) < 0)
        self._state_rows = fr.rows(self._state)

    @property
    def activity(self) -> np.ndarray:
        return self._activity

    def reset(self) -> None:
        """All activity back to 0."""
        self._activity.fill(0.0)

    def step(self, external: np.ndarray, n_substeps: int = 1, h: Optional[float] = None) -> np.ndarray:
        """Advance eq. 8 by ``n_substeps`` exponential Jacobi sub-steps of neural time ``h``
        (default ``params.step_h``) with external input ``external`` (shape ``self.shape``, e.g.
        from ``external_input``) held fixed. Returns ``self.activity`` (updated in place).

        Every neuron's value is computed by the same float operations in the same order as
        ``lateral_sums`` and the update of the module doc, elementwise: only the layout differs
        (the span of ``_Frame``). While every [ζ_l - σ]^- is +0.0 (min ζ >= σ: always with the
        paper's parameters, algorithms.md §2.2) the inhibitory sum is +0.0 everywhere and is not
        computed: S^i = [I]^- + 0.0, the value the sum would give, bit for bit."""
        p = self.params
        h = p.step_h if h is None else float(h)
        ext = np.asarray(external, dtype=np.float64)
        if ext.shape != self.shape:
            raise ValueError(f"external input shape {ext.shape} != field shape {self.shape}")
        fr = self._fr
        lo, hi = fr.lo, fr.hi
        w = _scratch(fr)
        np.maximum(ext, 0.0, out=w.ie)
        np.maximum(-ext, 0.0, out=w.ii)
        ie_ii = w.inputs[:, lo:hi]
        si0 = np.add(ie_ii[1], 0.0, out=w.si0)  # S^i when the lateral sum is +0.0
        a = self._state[lo:hi]  # ζ over the span (gaps 0)
        lateral, sums, tmp = w.lateral, w.sums, w.tmp
        lam, star, decay = w.lam, w.star, w.decay
        sigma = p.sigma
        for _ in range(int(n_substeps)):
            quiet = self._inh_can_vanish and a.min() >= sigma  # NaN: not quiet
            k = 1 if quiet else 2
            # S^e = [I]^+ + Σ w [ζ_l]^+
            np.maximum(a, 0.0, out=lateral[0, lo:hi])
            if not quiet:
                # S^i = [I]^- + Σ β w [ζ_l - σ]^-   ([a]^- = max(-a, 0), so [ζ - σ]^- = max(σ - ζ, 0))
                inh = lateral[1, lo:hi]
                np.subtract(sigma, a, out=inh)
                np.maximum(inh, 0.0, out=inh)
                fr.zero_gaps(w.inh_rows)
            self._kernels[k].correlate(lateral[:k], fr, sums[:k], tmp[:k])
            sums[:k] += ie_ii[:k]
            se = sums[0]
            si = si0 if quiet else sums[1]
            # λ = A + S^e + S^i ; ζ* = (B S^e - D S^i)/λ ; ζ <- ζ* + (ζ - ζ*) exp(-λ h)
            np.add(se, si, out=lam)
            lam += p.A
            dsi = p.D * si if p.D != 1.0 else si
            if p.B != 1.0:
                np.multiply(se, p.B, out=star)
                star -= dsi
            else:  # S^e * 1.0 is S^e
                np.subtract(se, dsi, out=star)
            star /= lam
            np.multiply(lam, -h, out=decay)
            np.exp(decay, out=decay)
            t2 = tmp[0]
            np.subtract(a, star, out=t2)
            t2 *= decay
            np.add(star, t2, out=a)
            fr.zero_gaps(self._state_rows)
        return self._activity

    def shift(self, dx: int, dy: int) -> None:
        """Move the window by whole cells: the new origin is the old one + (dx, dy). Overlapping
        activity is kept (``new[i, j] = old[i + dx, j + dy]``); the newly exposed cells are 0."""
        dx, dy = int(dx), int(dy)
        if dx == 0 and dy == 0:
            return
        nx, ny = self.shape
        a = self._activity
        if abs(dx) >= nx or abs(dy) >= ny:
            a.fill(0.0)
            return
        src = a[max(dx, 0):nx + min(dx, 0), max(dy, 0):ny + min(dy, 0)].copy()
        a.fill(0.0)
        a[max(-dx, 0):nx + min(-dx, 0), max(-dy, 0):ny + min(-dy, 0)] = src
