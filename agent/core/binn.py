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

All arrays are float64: the steady activity decays ≈ x0.18 per cell and underflows float32.
Pure: no clock, no randomness, no I/O.
"""

from __future__ import annotations

import math
from typing import Iterable, Optional, Tuple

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


def _correlate8(padded: np.ndarray, w_orth: float, w_diag: float, out: np.ndarray,
                tmp: np.ndarray) -> np.ndarray:
    """3x3 correlation of the interior of a zero-padded array with the eq. 9 kernel
    ``[[wd, wo, wd], [wo, 0, wo], [wd, wo, wd]]``, by slicing. ``out``/``tmp`` have the interior
    shape; returns ``out``."""
    np.add(padded[:-2, 1:-1], padded[2:, 1:-1], out=out)
    out += padded[1:-1, :-2]
    out += padded[1:-1, 2:]
    if w_orth != 1.0:
        out *= w_orth
    if w_diag != 0.0:
        np.add(padded[:-2, :-2], padded[2:, 2:], out=tmp)
        tmp += padded[:-2, 2:]
        tmp += padded[2:, :-2]
        tmp *= w_diag
        out += tmp
    return out


def lateral_sums(activity: np.ndarray, params: FieldParams) -> Tuple[np.ndarray, np.ndarray]:
    """The two lateral sums of eq. 8 for every neuron (zero padding):
    ``exc = Σ_l w_kl [ζ_l]^+`` and ``inh = Σ_l β w_kl [ζ_l - σ]^-``. Not used in the hot path
    (``ShuntingField.step`` computes the same in preallocated buffers); for tests and plots."""
    a = np.asarray(activity, dtype=np.float64)
    w_orth, w_diag = neighbour_weights(params)
    nx, ny = a.shape
    pad = np.zeros((nx + 2, ny + 2))
    out_e = np.empty((nx, ny))
    out_i = np.empty((nx, ny))
    tmp = np.empty((nx, ny))
    np.maximum(a, 0.0, out=pad[1:-1, 1:-1])
    _correlate8(pad, w_orth, w_diag, out_e, tmp)
    np.maximum(params.sigma - a, 0.0, out=pad[1:-1, 1:-1])  # [ζ - σ]^- = max(σ - ζ, 0)
    _correlate8(pad, params.beta * w_orth, params.beta * w_diag, out_i, tmp)
    return out_e, out_i


def external_input(shape: Tuple[int, int], source_cells: Optional[Iterable] = None,
                   obstacle_mask: Optional[np.ndarray] = None, E: float = 40.0) -> np.ndarray:
    """External input I of eqs. 11 / 14 on an array of ``shape`` (indexed [x, y]).

    ``+E`` at every source cell (``source_cells``: iterable of (i, j) array indices, or an int
    array (k, 2); indices outside the array are ignored), ``-E`` where ``obstacle_mask`` is True,
    0 elsewhere. A source on an obstacle cell gets ``+E`` (sources are written last)."""
    inp = np.zeros(shape, dtype=np.float64)
    if obstacle_mask is not None:
        inp[np.asarray(obstacle_mask, dtype=bool)] = -E
    if source_cells is not None:
        cells = np.asarray(list(source_cells) if not isinstance(source_cells, np.ndarray)
                           else source_cells, dtype=np.int64).reshape(-1, 2)
        if cells.size:
            ok = ((cells[:, 0] >= 0) & (cells[:, 0] < shape[0])
                  & (cells[:, 1] >= 0) & (cells[:, 1] < shape[1]))
            cells = cells[ok]
            inp[cells[:, 0], cells[:, 1]] = E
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


class ShuntingField:
    """A rectangular patch of eq. 8 neurons with warm-startable activity.

    ``activity``: float64 array of ``shape`` indexed [x, y], initially 0. ``step`` advances it by
    exponential Jacobi sub-steps of neural time ``params.step_h``; ``shift`` moves the window.
    """

    def __init__(self, params: FieldParams, shape: Tuple[int, int]):
        nx, ny = int(shape[0]), int(shape[1])
        if nx < 1 or ny < 1:
            raise ValueError("shape must be positive")
        self.params = params
        self.shape = (nx, ny)
        self.activity = np.zeros((nx, ny), dtype=np.float64)
        self._w_orth, self._w_diag = neighbour_weights(params)
        # Preallocated work buffers (the hot path allocates nothing per sub-step but exp's out).
        self._pad = np.zeros((nx + 2, ny + 2))
        self._se = np.empty((nx, ny))
        self._si = np.empty((nx, ny))
        self._tmp = np.empty((nx, ny))
        self._tmp2 = np.empty((nx, ny))
        self._lam = np.empty((nx, ny))
        self._star = np.empty((nx, ny))

    def reset(self) -> None:
        """All activity back to 0."""
        self.activity.fill(0.0)

    def step(self, external: np.ndarray, n_substeps: int = 1, h: Optional[float] = None) -> np.ndarray:
        """Advance eq. 8 by ``n_substeps`` exponential Jacobi sub-steps of neural time ``h``
        (default ``params.step_h``) with external input ``external`` (shape ``self.shape``, e.g.
        from ``external_input``) held fixed. Returns ``self.activity`` (updated in place)."""
        p = self.params
        h = p.step_h if h is None else float(h)
        ext = np.asarray(external, dtype=np.float64)
        if ext.shape != self.shape:
            raise ValueError(f"external input shape {ext.shape} != field shape {self.shape}")
        ie = np.maximum(ext, 0.0)
        ii = np.maximum(-ext, 0.0)
        a = self.activity
        pad, inner = self._pad, self._pad[1:-1, 1:-1]
        se, si, tmp, lam, star = self._se, self._si, self._tmp, self._lam, self._star
        bw_o, bw_d = p.beta * self._w_orth, p.beta * self._w_diag
        for _ in range(int(n_substeps)):
            # S^e = [I]^+ + Σ w [ζ_l]^+
            np.maximum(a, 0.0, out=inner)
            _correlate8(pad, self._w_orth, self._w_diag, se, tmp)
            se += ie
            # S^i = [I]^- + Σ β w [ζ_l - σ]^-   ([a]^- = max(-a, 0), so [ζ - σ]^- = max(σ - ζ, 0))
            np.subtract(p.sigma, a, out=inner)
            np.maximum(inner, 0.0, out=inner)
            _correlate8(pad, bw_o, bw_d, si, tmp)
            si += ii
            # λ = A + S^e + S^i ; ζ* = (B S^e - D S^i)/λ ; ζ <- ζ* + (ζ - ζ*) exp(-λ h)
            np.add(se, si, out=lam)
            lam += p.A
            np.multiply(se, p.B, out=star)
            star -= p.D * si if p.D != 1.0 else si
            star /= lam
            np.multiply(lam, -h, out=tmp)
            np.exp(tmp, out=tmp)
            np.subtract(a, star, out=self._tmp2)
            self._tmp2 *= tmp
            np.add(star, self._tmp2, out=a)
        return a

    def shift(self, dx: int, dy: int) -> None:
        """Move the window by whole cells: the new origin is the old one + (dx, dy). Overlapping
        activity is kept (``new[i, j] = old[i + dx, j + dy]``); the newly exposed cells are 0."""
        dx, dy = int(dx), int(dy)
        if dx == 0 and dy == 0:
            return
        nx, ny = self.shape
        a = self.activity
        if abs(dx) >= nx or abs(dy) >= ny:
            a.fill(0.0)
            return
        src = a[max(dx, 0):nx + min(dx, 0), max(dy, 0):ny + min(dy, 0)].copy()
        a.fill(0.0)
        a[max(-dx, 0):nx + min(-dx, 0), max(-dy, 0):ny + min(-dy, 0)] = src
