"""The MPC's tracking QP along a reference: move blocking and condensing.

Over N steps of the linearization (A_t, B_t) of the reference, at every sample k::

    min   sum_{j=0}^{N-1} (dx_j' Q dx_j + du_j' R du_j) + dx_N' P_T dx_N
    s.t.  dx_0 = x - x_ref[k],   dx_{j+1} = A_{k+j} dx_j + B_{k+j} du_j,
          du_j = v_b for every step j of move block b            (move blocking)

with input bounds (and optionally state bounds at the block ends). This module holds
what depends only on the reference: the move blocks, the condensed Hessians and linear
maps of every start sample (`condense_tracking_qp`), the block-end state maps, and
what the exact MPC (`exact_qp`) shares: the weights and the horizon's linearization.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from flexarm_drake.checks import check_int
from flexarm_drake.control.lqr import tvlqr_gains_unchecked
from flexarm_drake.control.tracking_problem import (
    ReferenceLike,
    TrackingReference,
    as_tracking_reference,
    check_input_weight,
    check_state_weight,
    default_weights,
)
from flexarm_drake.model.dynamics import NUM_STATES

DEFAULT_HORIZON = 400  # the report's: 400 steps at 1 kHz
DEFAULT_NUM_BLOCKS = 16  # move blocks (a horizon of at most this many steps: none)
TERMINAL_CHOICES = ("lqr", "Q")
# The status of a solve whose unconstrained minimizer met every bound, so that no QP
# solver was called (OSQP's codes are -10 .. 4, Clarabel's are mapped into that range).
STATUS_UNCONSTRAINED = 10


def geometric_move_blocks(horizon: int, num_blocks: int) -> tuple[int, ...]:
    """Block lengths 1, ~r, ~r^2, ... summing to ``horizon``: dense near the start.

    The ratio r >= 1 is the one for which ``num_blocks`` geometric lengths starting at 1
    fill the horizon; the lengths are rounded to whole steps (at least one each) and
    stay non-decreasing. ``num_blocks >= horizon`` gives one block per step.
    ValueError unless both are integers >= 1.
    """
    horizon = check_int(horizon, "horizon", 1)
    num_blocks = check_int(num_blocks, "num_blocks", 1)
    if num_blocks >= horizon:
        return (1,) * horizon
    if num_blocks == 1:
        return (horizon,)

    def filled(ratio: float) -> float:  # steps covered by num_blocks blocks
        if abs(ratio - 1.0) < 1e-12:
            return float(num_blocks)
        return (ratio**num_blocks - 1.0) / (ratio - 1.0)

    low, high = 1.0, 2.0
    while filled(high) < horizon:
        high *= 2.0
    for _ in range(200):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if filled(middle) < horizon else (low, middle)
    ratio = 0.5 * (low + high)
    # Whole steps: the floors of the ideal lengths (at least 1), the steps left over
    # handed out one by one from the last (longest) block backwards, which keeps the
    # lengths non-decreasing.
    lengths = [max(1, math.floor(ratio**index + 1e-9)) for index in range(num_blocks)]
    index = num_blocks - 1
    while sum(lengths) != horizon:
        step = 1 if sum(lengths) < horizon else -1
        if step > 0 or lengths[index] > 1:
            lengths[index] += step
        index = index - 1 if index > 0 else num_blocks - 1
    return tuple(lengths)


def check_move_blocks(move_blocks: Any, horizon: int) -> tuple[int, ...]:
    """Block lengths of ``move_blocks`` for a horizon of ``horizon`` steps.

    None means `DEFAULT_NUM_BLOCKS` geometric blocks, an int that many (``horizon`` or
    more: no blocking), a sequence the lengths themselves (positive, summing to
    ``horizon``); ValueError for anything else.
    """
    if move_blocks is None:
        return geometric_move_blocks(horizon, DEFAULT_NUM_BLOCKS)
    if isinstance(move_blocks, (int, np.integer)) and not isinstance(move_blocks, bool):
        if move_blocks < 1:
            raise ValueError(f"move_blocks must be >= 1 blocks; got {move_blocks!r}")
        return geometric_move_blocks(horizon, int(move_blocks))
    try:
        lengths = tuple(int(length) for length in move_blocks)
        exact = all(float(a) == b for a, b in zip(move_blocks, lengths))
    except (TypeError, ValueError):
        raise ValueError(
            f"move_blocks must be None, a number of blocks or a sequence of block lengths; "
            f"got {move_blocks!r}"
        ) from None
    if not exact or not lengths or min(lengths) < 1 or sum(lengths) != horizon:
        raise ValueError(
            f"move_blocks as block lengths must be positive integers summing to the horizon "
            f"{horizon}; got {move_blocks!r}"
        )
    return lengths


@njit(cache=True, inline="always")
def _row_times(W, r, M, c):
    """(W @ M)[r, c] for a (4, 4) W and a (4, n) M."""
    return W[r, 0] * M[0, c] + W[r, 1] * M[1, c] + W[r, 2] * M[2, c] + W[r, 3] * M[3, c]


@njit(cache=True)
def _condense_kernel(A, B, Q, terminal, R, block_of_step, block_lengths, num_blocks, N, T):
    """Condensed Hessians H (T, nb, nb) and linear maps F (T, nb, 4) for every start k.

    For start k, z = [dx_0; v] and dx_j = M_j z with M_0 = [I 0],
    M_{j+1} = A_{k+j} M_j + B_{k+j} e_{b(j)}'. The cost is z' S z + v' Rb v with
    S = sum_j M_j' Q_j M_j (Q_N = terminal[k]); its rows for v are accumulated by the
    adjoint sweep Lambda_N = Q_N M_N, Lambda_j = Q M_j + A_{k+j}' Lambda_{j+1}, using
    sum_j M_j' Q_j M_j = M_0' Lambda_0 + sum_j e_{b(j)} B_{k+j}' Lambda_{j+1}.
    Returns H = 2 (S_vv + Rb) and F = 2 S_vx: the cost is 0.5 v' H v + (F dx_0)' v + c.
    """
    nz = 4 + num_blocks
    H = np.empty((T, num_blocks, num_blocks))
    F = np.empty((T, num_blocks, 4))
    M = np.zeros((N + 1, 4, nz))
    S = np.zeros((num_blocks, nz))
    lam = np.zeros((4, nz))
    lam_next = np.zeros((4, nz))
    for k in range(T):
        M[0, :, :] = np.eye(4, nz)
        active = 4  # columns of M that may be nonzero
        for j in range(N):
            a = A[k + j]
            bj = B[k + j]
            col = 4 + block_of_step[j]
            if col + 1 > active:
                active = col + 1
            current = M[j]
            for r in range(4):
                for c in range(active):
                    M[j + 1, r, c] = _row_times(a, r, current, c)
                for c in range(active, nz):
                    M[j + 1, r, c] = 0.0
                M[j + 1, r, col] += bj[r]
        Pt = terminal[k]
        last = M[N]
        for r in range(4):
            for c in range(nz):
                lam[r, c] = _row_times(Pt, r, last, c)
        S[:, :] = 0.0
        for j in range(N - 1, -1, -1):
            row = block_of_step[j]
            for c in range(nz):
                S[row, c] += _row_times(B, k + j, lam, c)
            if j == 0:
                break  # Lambda_0 only feeds rows of dx_0, which are not needed
            a = A[k + j]
            current = M[j]
            for r in range(4):
                for c in range(nz):
                    lam_next[r, c] = (
                        _row_times(Q, r, current, c)
                        + a[0, r] * lam[0, c]
                        + a[1, r] * lam[1, c]
                        + a[2, r] * lam[2, c]
                        + a[3, r] * lam[3, c]
                    )
            lam, lam_next = lam_next, lam
        for p in range(num_blocks):
            for q in range(num_blocks):
                H[k, p, q] = S[p, 4 + q] + S[q, 4 + p]  # 2 S_vv, symmetrized
            H[k, p, p] += 2.0 * R * block_lengths[p]
            for q in range(4):
                F[k, p, q] = 2.0 * S[p, q]
    return H, F


@njit(cache=True)
def block_end_maps(
    A: np.ndarray,
    B: np.ndarray,
    k: int,
    block_of_step: np.ndarray,
    block_lengths: np.ndarray,
    num_blocks: int,
    N: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Predicted deviations at the block ends for start k: dx = Phi dx_0 + G v.

    Returns Phi (nb, 4, 4) and G (nb, 4, nb), the rows of M_j at j = end of each block.
    """
    nz = 4 + num_blocks
    current = np.eye(4, nz)
    following = np.zeros((4, nz))
    Phi = np.empty((num_blocks, 4, 4))
    G = np.empty((num_blocks, 4, num_blocks))
    end = 0
    block = 0
    for j in range(N):
        a = A[k + j]
        bj = B[k + j]
        for r in range(4):
            for c in range(nz):
                following[r, c] = _row_times(a, r, current, c)
            following[r, 4 + block_of_step[j]] += bj[r]
        current, following = following, current
        if j + 1 == end + np.int64(block_lengths[block]):
            end = j + 1
            for r in range(4):
                for c in range(4):
                    Phi[block, r, c] = current[r, c]
                for c in range(num_blocks):
                    G[block, r, c] = current[r, 4 + c]
            block += 1
    return Phi, G


def extend_last(values: np.ndarray, extra: int) -> np.ndarray:
    """values (TT, ...) followed by ``extra`` copies of its last entry (C-contiguous)."""
    tail = np.repeat(values[-1:], extra, axis=0)
    return np.ascontiguousarray(np.concatenate([values, tail], axis=0))


@dataclasses.dataclass(frozen=True)
class CondensedTrackingQp:
    """The MPC's QP data along a reference, for every start sample k (read-only arrays).

    Attributes
    ----------
    horizon, block_lengths, block_of_step : int, tuple of int, numpy.ndarray (N,)
        N prediction steps, the move blocks (sum N, nb of them) and the block of each step.
    hessians, linear_maps : numpy.ndarray, shapes (TT, nb, nb) and (TT, nb, 4)
        D_k H_k D_k and D_k F_k: the cost is 0.5 w' (D H D) w + (D F dx_0)' w in the
        scaled variables w = v / d_k (unit Hessian diagonal).
    unconstrained_gains : numpy.ndarray, shape (TT, nb, 4)
        -(D_k H_k D_k)^-1 D_k F_k: the scaled minimizer without bounds is its product
        with dx_0.
    variable_scales : numpy.ndarray, shape (TT, nb)
        d_k = 1 / sqrt(diag H_k).
    Q, R, terminal, terminal_weights
        Stage weights (4, 4) and (1, 1), the terminal choice ("lqr", "Q" or "matrix")
        and P_T (TT, 4, 4) of the horizon starting at each k.
    A, B, u_ref_extended : numpy.ndarray, shapes (TT + N, 4, 4), (TT + N, 4), (TT + N,)
        The linearization and u_ref along the reference, the last sample repeated N times.
    tvlqr_gains : numpy.ndarray or None, shape (TT, 1, 4)
        The TVLQR gains of the same weights when terminal is "lqr".
    """

    reference: TrackingReference
    horizon: int
    block_lengths: tuple[int, ...]
    block_of_step: np.ndarray
    hessians: np.ndarray
    linear_maps: np.ndarray
    unconstrained_gains: np.ndarray
    variable_scales: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    terminal: str
    terminal_weights: np.ndarray
    A: np.ndarray
    B: np.ndarray
    u_ref_extended: np.ndarray
    tvlqr_gains: np.ndarray | None = None

    @property
    def num_blocks(self) -> int:
        """nb, the number of QP variables."""
        return len(self.block_lengths)

    @property
    def block_starts(self) -> np.ndarray:
        """First prediction step of each block, shape (nb,)."""
        return np.concatenate([[0], np.cumsum(self.block_lengths)[:-1]]).astype(np.int64)


def check_tracking_weights(
    Q: ArrayLike | None, R: ArrayLike | None, terminal: str | ArrayLike
) -> tuple[np.ndarray, np.ndarray, str, np.ndarray | None]:
    """(Q (4, 4), R (1, 1), terminal name, terminal matrix or None), checked.

    None for Q or R means the study's MPC weights; ``terminal`` is "lqr" (matrix None),
    "Q" or a 4x4 matrix (name "matrix").
    """
    default_Q, default_R = default_weights("mpc")
    Q = default_Q if Q is None else check_state_weight(Q, "Q")
    R = default_R if R is None else check_input_weight(R, "R")
    if not isinstance(terminal, str):
        return Q, R, "matrix", check_state_weight(terminal, "terminal")
    if terminal not in TERMINAL_CHOICES:
        raise ValueError(
            f"terminal must be one of {TERMINAL_CHOICES} or a 4x4 matrix; got {terminal!r}"
        )
    return Q, R, terminal, (Q.copy() if terminal == "Q" else None)


def horizon_linearization(
    reference: TrackingReference,
    horizon: int,
    Q: np.ndarray,
    R: np.ndarray,
    terminal: str,
    terminal_matrix: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """A (TT + N, 4, 4), B (TT + N, 4), P_T (TT, 4, 4) and the TVLQR gains or None.

    The reference's Jacobians with the last sample repeated N times; the terminal
    weight of the horizon starting at each k: the TVLQR cost-to-go P_{k+N} of Q and R
    (``terminal_matrix`` None, i.e. "lqr": the final DARE solution held beyond the end)
    or ``terminal_matrix``; the TVLQR gains (TT, 1, 4) for "lqr".
    """
    A, B = reference.jacobians
    gains = None
    if terminal_matrix is None:  # terminal "lqr"
        gains, P = tvlqr_gains_unchecked(reference, Q, R)
        terminal_weights = extend_last(P, horizon)[horizon:]
    else:
        terminal_weights = np.broadcast_to(
            terminal_matrix, (reference.num_steps, NUM_STATES, NUM_STATES)
        )
    terminal_weights = np.ascontiguousarray(terminal_weights)
    return extend_last(A, horizon), extend_last(B[:, :, 0], horizon), terminal_weights, gains


def condense_tracking_qp(
    reference: ReferenceLike,
    *,
    horizon: int = DEFAULT_HORIZON,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    terminal: str | ArrayLike = "lqr",
    move_blocks: int | Sequence[int] | None = None,
) -> CondensedTrackingQp:
    """Precompute the condensed MPC problem for every start sample of ``reference``.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    horizon : int
        N >= 1 prediction steps.
    Q, R : array_like, shapes (4, 4) and (1, 1), optional
        Stage weights, symmetric PSD and positive; None means the study's MPC weights.
    terminal : {"lqr", "Q"} or array_like (4, 4)
        P_T: the TVLQR cost-to-go of the same Q, R, Q, or a symmetric PSD matrix.
    move_blocks : None, int or sequence of int
        See `check_move_blocks`.

    Raises
    ------
    ValueError
        On a bad reference, horizon, weights, terminal or move blocks.
    """
    reference = as_tracking_reference(reference)
    horizon = check_int(horizon, "horizon", 1)
    Q, R, terminal_name, terminal_matrix = check_tracking_weights(Q, R, terminal)
    lengths = check_move_blocks(move_blocks, horizon)
    block_of_step = np.repeat(np.arange(len(lengths)), lengths).astype(np.int64)
    A_ext, B_ext, terminal_weights, gains = horizon_linearization(
        reference, horizon, Q, R, terminal_name, terminal_matrix
    )
    hessians, linear_maps = _condense_kernel(
        A_ext,
        B_ext,
        np.ascontiguousarray(Q),
        terminal_weights,
        float(R[0, 0]),
        block_of_step,
        np.asarray(lengths, dtype=float),
        len(lengths),
        horizon,
        reference.num_steps,
    )
    scales = 1.0 / np.sqrt(np.einsum("kii->ki", hessians))
    hessians *= scales[:, :, None]
    hessians *= scales[:, None, :]
    linear_maps *= scales[:, :, None]
    # The minimizer of the unconstrained QP, w* = -H^-1 F dx_0, as a gain per start k.
    unconstrained_gains = -np.linalg.solve(hessians, linear_maps)
    u_ref_extended = extend_last(np.asarray(reference.u_ref[0]), horizon)
    arrays = [hessians, linear_maps, unconstrained_gains, scales, terminal_weights, A_ext, B_ext]
    for array in arrays + [block_of_step, u_ref_extended] + ([] if gains is None else [gains]):
        array.setflags(write=False)
    return CondensedTrackingQp(
        reference=reference,
        horizon=horizon,
        block_lengths=lengths,
        block_of_step=block_of_step,
        hessians=hessians,
        linear_maps=linear_maps,
        unconstrained_gains=unconstrained_gains,
        variable_scales=scales,
        Q=Q,
        R=R,
        terminal=terminal_name,
        terminal_weights=terminal_weights,
        A=A_ext,
        B=B_ext,
        u_ref_extended=u_ref_extended,
        tvlqr_gains=gains,
    )


def block_reference_extrema(
    u_ref_extended: np.ndarray, block_starts: np.ndarray, block_lengths: np.ndarray, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """max and min of u_ref[k + j] over the steps j of each block, for every start k.

    Returns two arrays of shape (TT, nb): the input bounds of block b at start k are
    u_min - min <= v_b <= u_max - max, empty where max - min > u_max - u_min.
    """
    highest = np.empty((steps, len(block_lengths)))
    lowest = np.empty((steps, len(block_lengths)))
    for b, (start, length) in enumerate(zip(block_starts, block_lengths)):
        windows = np.lib.stride_tricks.sliding_window_view(u_ref_extended, int(length))
        highest[:, b] = windows[start : start + steps].max(axis=1)
        lowest[:, b] = windows[start : start + steps].min(axis=1)
    return highest, lowest
