"""Time-varying LQR gains for tracking a reference trajectory of the discrete arm.

Linearizing the discrete dynamics along a reference (x_ref, u_ref) gives the
deviation dynamics dx[t+1] = A_t dx[t] + B_t du[t] (report, Task 3). `tvlqr_gains`
solves the Riccati difference equation of

    min sum_{t=0}^{TT-2} dx_t' Q dx_t + du_t' R du_t + dx_{TT-1}' QT dx_{TT-1}

backwards along it and returns the gains K_t of the law u = u_ref + K (x - x_ref) with
the cost-to-go matrices P_t. Without a terminal weight, QT is the solution of the
discrete algebraic Riccati equation (python-control's ``dare``) at the final reference
point, so that the last gain is the infinite-horizon LQR gain of the final equilibrium
and holding it after the end of the reference keeps the arm there.

`check_state_weight` and `check_input_weight` are the argument checks of the weights at
the model's sizes, shared with the other controllers (the MPC uses the same weights);
`check_reference` checks a reference pair (x_ref, u_ref).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from flexarm_drake.checks import check_dt, check_weight
from flexarm_drake.model.dynamics import (
    DEFAULT_DT,
    NUM_INPUTS,
    NUM_STATES,
    check_method,
    discrete_jacobians,
)
from flexarm_drake.model.params import ArmParameters

# The study's weights (report, Task 3): Q = diag(16, 16, 6, 6), R = 0.001.
DEFAULT_Q_DIAGONAL = (16.0, 16.0, 6.0, 6.0)
DEFAULT_R = 1e-3


def default_state_weight() -> np.ndarray:
    """The report's state weight Q = diag(16, 16, 6, 6), a fresh (4, 4) array."""
    return np.diag(DEFAULT_Q_DIAGONAL)


def default_input_weight() -> np.ndarray:
    """The report's input weight R = 0.001, a fresh (1, 1) array."""
    return np.array([[DEFAULT_R]])


def check_state_weight(value, name: str = "Q") -> np.ndarray:
    """Return ``value`` as a symmetric positive semidefinite (4, 4) array.

    `flexarm_drake.checks.check_weight` at the model's state size.

    Raises
    ------
    ValueError
        Naming ``name``, if the shape is wrong, an entry is not finite, or the matrix is
        not symmetric positive semidefinite.
    """
    return check_weight(value, name, NUM_STATES)


def check_input_weight(value, name: str = "R") -> np.ndarray:
    """Return ``value`` (a scalar or a (1, 1) matrix) as a positive definite (1, 1) array.

    `flexarm_drake.checks.check_weight` at the model's input size.

    Raises
    ------
    ValueError
        Naming ``name``, if the shape is wrong, an entry is not finite, or the matrix is
        not symmetric positive definite.
    """
    return check_weight(value, name, NUM_INPUTS, definite=True)


def check_reference(x_ref, u_ref) -> tuple[np.ndarray, np.ndarray]:
    """Return (x_ref (4, TT), u_ref (1, TT)) as float arrays, checked.

    ``u_ref`` may also be given as a 1-D array of length TT.

    Raises
    ------
    ValueError
        If the shapes are wrong or disagree in TT, TT < 2, or a value is not finite.
    """
    x_ref = np.asarray(x_ref, dtype=float)
    u_ref = np.asarray(u_ref, dtype=float)
    if u_ref.ndim == 1:
        u_ref = u_ref[None, :]
    if x_ref.ndim != 2 or x_ref.shape[0] != NUM_STATES:
        raise ValueError(f"x_ref must have shape (4, TT); got shape {x_ref.shape}")
    if u_ref.ndim != 2 or u_ref.shape[0] != NUM_INPUTS:
        raise ValueError(f"u_ref must have shape (1, TT) or (TT,); got shape {u_ref.shape}")
    if x_ref.shape[1] != u_ref.shape[1]:
        raise ValueError(
            "x_ref and u_ref must have the same number of time steps; got "
            f"x_ref {x_ref.shape} and u_ref {u_ref.shape}"
        )
    if x_ref.shape[1] < 2:
        raise ValueError(f"the reference needs at least 2 time steps; got {x_ref.shape[1]}")
    if not (np.all(np.isfinite(x_ref)) and np.all(np.isfinite(u_ref))):
        raise ValueError("x_ref and u_ref must be finite; they contain NaN or inf")
    return x_ref, u_ref


def riccati_recursion(A, B, Q, R, QT) -> tuple[np.ndarray, np.ndarray]:
    """Solve the Riccati difference equation of a time-varying LQ problem backwards.

    Parameters
    ----------
    A : numpy.ndarray, shape (TT, n, n)
    B : numpy.ndarray, shape (TT, n, m)
        The linear time-varying dynamics dx[t+1] = A_t dx[t] + B_t du[t].
    Q : numpy.ndarray, shape (n, n)
    R : numpy.ndarray, shape (m, m)
    QT : numpy.ndarray, shape (n, n)
        Stage and terminal weights (checked by the caller).

    Returns
    -------
    K : numpy.ndarray, shape (TT, m, n)
        du = K_t dx; K_t = -(R + B_t' P_{t+1} B_t)^-1 B_t' P_{t+1} A_t for t < TT - 1,
        and the last gain uses P_{TT-1} = QT in place of P_{t+1}.
    P : numpy.ndarray, shape (TT, n, n)
        Cost-to-go, P_{TT-1} = QT and P_t = Q + A_t' P_{t+1} A_t + A_t' P_{t+1} B_t K_t.

    Notes
    -----
    A single input (this arm) runs a numba-compiled loop, cached on disk: the first
    call in a fresh checkout compiles it (a few seconds), later ones take ~3 ms for
    26,000 steps. Several inputs run the same recursion as numpy calls.
    """
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    Q = np.ascontiguousarray(Q, dtype=float)
    R = np.ascontiguousarray(R, dtype=float)
    QT = np.ascontiguousarray(QT, dtype=float)
    if B.shape[2] == 1:
        return _single_input_riccati(A, np.ascontiguousarray(B[:, :, 0]), Q, R[0, 0], QT)
    return _multi_input_riccati(A, B, Q, R, QT)


@njit(cache=True)
def _single_input_riccati(A, b, Q, r, QT):
    # Explicit loops, compiled: 26,000 steps cost a few ms here against ~0.3 s as numpy
    # calls on 4x4 arrays (and they compile in about a second).
    steps, n, _ = A.shape
    K = np.empty((steps, 1, n))
    P = np.empty((steps, n, n))
    P[steps - 1] = QT
    P_next = QT.copy()
    PA = np.empty((n, n))
    Pb = np.empty(n)
    bPA = np.empty(n)
    for t in range(steps - 1, -1, -1):
        A_t = A[t]
        b_t = b[t]
        for i in range(n):
            total = 0.0
            for l in range(n):
                total += P_next[i, l] * b_t[l]
            Pb[i] = total
            for j in range(n):
                total = 0.0
                for l in range(n):
                    total += P_next[i, l] * A_t[l, j]
                PA[i, j] = total
        denominator = r
        for i in range(n):
            denominator += b_t[i] * Pb[i]
        for j in range(n):
            total = 0.0
            for i in range(n):
                total += Pb[i] * A_t[i, j]  # b' P A, P symmetric
            bPA[j] = total
            K[t, 0, j] = -total / denominator
        if t == steps - 1:
            continue  # the last gain comes from QT; P_{TT-1} = QT stays
        P_t = P[t]
        for i in range(n):
            for j in range(n):
                total = Q[i, j] + bPA[i] * K[t, 0, j]
                for l in range(n):
                    total += A_t[l, i] * PA[l, j]
                P_t[i, j] = total
        for i in range(n):
            for j in range(i + 1, n):
                mean = 0.5 * (P_t[i, j] + P_t[j, i])
                P_t[i, j] = mean
                P_t[j, i] = mean
        P_next = P_t
    return K, P


def _multi_input_riccati(A, B, Q, R, QT):
    steps, n, _ = A.shape
    m = B.shape[2]
    K = np.empty((steps, m, n))
    P = np.empty((steps, n, n))
    P[-1] = QT
    P_next = QT
    for t in range(steps - 1, -1, -1):
        BtP = B[t].T @ P_next
        BtPA = BtP @ A[t]
        K[t] = -np.linalg.solve(R + BtP @ B[t], BtPA)
        if t == steps - 1:
            continue
        P_t = Q + A[t].T @ P_next @ A[t] + BtPA.T @ K[t]
        P[t] = 0.5 * (P_t + P_t.T)
        P_next = P[t]
    return K, P


def tvlqr_gains(
    x_ref,
    u_ref,
    Q=None,
    R=None,
    QT=None,
    *,
    params: ArmParameters | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
) -> tuple[np.ndarray, np.ndarray]:
    """Time-varying LQR gains along a reference trajectory of the discrete arm.

    Parameters
    ----------
    x_ref : array_like, shape (4, TT)
        Reference states [rad, rad/s].
    u_ref : array_like, shape (1, TT) or (TT,)
        Reference torques [N m].
    Q : array_like, shape (4, 4), optional
        Stage state weight, symmetric positive semidefinite; None means the report's
        diag(16, 16, 6, 6).
    R : float or array_like, shape (1, 1), optional
        Stage input weight, positive; None means the report's 0.001.
    QT : array_like, shape (4, 4), optional
        Terminal weight, symmetric positive semidefinite; None means the stabilizing
        solution of the discrete algebraic Riccati equation (``control.dare``) of the
        linearization at the final reference point (x_ref[:, -1], u_ref[:, -1]).
    params : ArmParameters, optional
        Model parameters; None means set 3.
    dt : float
        Time step of the discrete model [s].
    method : {"euler", "rk4"}
        Discretization of the model.

    Returns
    -------
    K : numpy.ndarray, shape (TT, 1, 4)
        Feedback gains of the law u = u_ref + K (x - x_ref) (note the sign: Drake's
        FiniteHorizonLinearQuadraticRegulator returns -K).
    P : numpy.ndarray, shape (TT, 4, 4)
        Cost-to-go matrices, P[TT - 1] = QT.

    Raises
    ------
    ValueError
        If the reference shapes disagree, a weight has the wrong shape or is not
        symmetric PSD (Q, QT) or PD (R), or dt or method is invalid.
    """
    x_ref, u_ref = check_reference(x_ref, u_ref)
    Q = default_state_weight() if Q is None else check_state_weight(Q, "Q")
    R = default_input_weight() if R is None else check_input_weight(R, "R")
    dt = check_dt(dt)
    method = check_method(method)
    A, B = discrete_jacobians(x_ref, u_ref, params, dt, method)
    if QT is None:
        QT = terminal_weight_from_dare(A[-1], B[-1], Q, R)
    else:
        QT = check_state_weight(QT, "QT")
    return riccati_recursion(A, B, Q, R, QT)


def terminal_weight_from_dare(A, B, Q, R) -> np.ndarray:
    """Stabilizing solution P of the DARE A'PA - P - A'PB (R + B'PB)^-1 B'PA + Q = 0.

    Raises
    ------
    ValueError
        If python-control finds no stabilizing solution (the pair (A, B) is not
        stabilizable or (A, Q) has unobservable modes on the unit circle).
    """
    # Imported here: python-control takes about 1 s to import, and the settings checks
    # (every `flexarm run`) import this module for check_state_weight and
    # check_input_weight only.
    import control

    try:
        P, _, _ = control.dare(A, B, Q, R)
    except Exception as error:  # python-control raises several types here
        raise ValueError(
            f"no stabilizing DARE solution at the final reference point: {error}"
        ) from error
    P = np.asarray(P, dtype=float)
    return 0.5 * (P + P.T)
