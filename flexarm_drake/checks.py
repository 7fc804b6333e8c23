"""Argument checks at the public boundary of every layer: a number, an integer, a signal
over time, a cost weight, a pair of bounds, a control period. Each takes the value and
its name, returns the value in the form the code uses, or raises ValueError naming the
argument and what was expected. Checks that need to know the arm stay in its layers.
"""

from __future__ import annotations

import math
import operator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike


def check_number(
    value: Any,
    name: str,
    *,
    above: float | None = None,
    at_least: float | None = None,
    below: float | None = None,
    expected: str | None = None,
) -> float:
    """Return ``value`` as a float; ValueError "{name} must be {expected}; got {value!r}"
    unless it is a finite real number (not a bool) > ``above``, >= ``at_least`` and
    < ``below`` (``expected`` defaults to "a finite number" with those bounds)."""
    real = isinstance(value, (int, float, np.floating, np.integer))
    valid = real and not isinstance(value, bool) and math.isfinite(value)
    bounds = ((above, ">", operator.gt), (at_least, ">=", operator.ge), (below, "<", operator.lt))
    valid = valid and all(bound is None or test(value, bound) for bound, _, test in bounds)
    if not valid:
        if expected is None:
            limits = " and ".join(
                f"{sign} {bound:g}" for bound, sign, _ in bounds if bound is not None
            )
            expected = f"a finite number {limits}".rstrip()
        raise ValueError(f"{name} must be {expected}; got {value!r}")
    return float(value)


def check_real(value: Any, name: str, unit: str) -> float:
    """Return ``value`` as a float; ValueError unless it is a finite real number [unit]."""
    return check_number(value, name, expected=f"a finite real number ({unit})")


def check_positive(value: Any, name: str, description: str = "a positive number") -> float:
    """Return ``value`` as a float; ValueError "{name} must be {description}" unless > 0."""
    return check_number(value, name, above=0.0, expected=description)


def check_non_negative(value: Any, name: str) -> float:
    """Return ``value`` as a float; ValueError unless it is a finite number >= 0."""
    return check_number(value, name, at_least=0.0)


def check_dt(dt: Any) -> float:
    """Return the sample period ``dt`` [s] as a float; ValueError unless finite and > 0."""
    return check_positive(dt, "dt", "a finite positive number of seconds")


def check_time_step(time_step: Any) -> float:
    """Return a system's update period ``time_step`` [s] as a float; 0 means continuous."""
    return check_number(
        time_step, "time_step", at_least=0.0, expected="finite and >= 0 (0 means continuous time)"
    )


def check_int(value: Any, name: str, minimum: int = 0) -> int:
    """Return ``value`` as an int; ValueError unless an integer (not a bool) >= minimum."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        kind = {0: "a non-negative integer", 1: "a positive integer"}.get(
            minimum, f"an integer >= {minimum}"
        )
        raise ValueError(f"{name} must be {kind}; got {value!r}")
    return int(value)


def check_seed(seed: Any) -> int:
    """Return the random seed ``seed`` as an int; ValueError unless it is an integer >= 0."""
    return check_int(seed, "seed", 0)


def check_finite(array: np.ndarray, name: str) -> np.ndarray:
    """Return ``array``; ValueError naming ``name`` if it holds a NaN or an infinity."""
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite; it contains NaN or inf")
    return array


def check_signal(
    value: ArrayLike,
    name: str,
    rows: int | None = None,
    *,
    length: int | None = None,
    single: bool = False,
    min_length: int = 1,
    finite: bool = True,
    copy: bool = False,
) -> np.ndarray:
    """Return ``value`` as a float array of shape (rows, TT): a signal over time.

    ``rows`` is the signal's size and ``length`` its TT (None: any), ``min_length`` the
    fewest time steps; ``single`` also accepts one sample (rows,) (a scalar when rows is
    1); ``finite`` refuses NaN and infinities; ``copy`` returns a new array (else a float
    array may come back itself). ValueError, naming ``name``, on anything else.
    """
    rows_text = "n" if rows is None else str(rows)
    expected = f"({rows_text}, {'TT' if length is None else length})"
    expected = f"({rows_text},) or {expected}" if single else expected
    try:
        array = np.array(value, dtype=float) if copy else np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a real array of shape {expected}; got {value!r}"
        ) from None
    if single and rows == 1 and array.ndim == 0:
        array = array.reshape(1)
    if (
        not (array.ndim == 2 or (single and array.ndim == 1))
        or (rows is not None and array.shape[0] != rows)
        or (length is not None and array.ndim == 2 and array.shape[1] != length)
    ):
        raise ValueError(f"{name} must have shape {expected}; got shape {array.shape}")
    if array.ndim == 2 and array.shape[1] < min_length:
        steps = "one time step" if min_length == 1 else f"{min_length} time steps"
        raise ValueError(f"{name} must have at least {steps}; got shape {array.shape}")
    return check_finite(array, name) if finite else array


def check_weight(
    value: ArrayLike, name: str, size: int, *, definite: bool = False, length: int | None = None
) -> np.ndarray:
    """Return a cost weight as a new symmetric (size, size) float array, (W + W') / 2.

    ``value`` is the matrix (a number when size is 1) or, with ``length``, also a
    (length, size, size) stack; with ``length`` a C-contiguous stack comes back.
    ``definite`` asks for positive definite (R) rather than semidefinite (Q). ValueError,
    naming ``name``, on a wrong shape, a non-finite entry or a matrix that is not so.
    """
    kind = "positive definite" if definite else "positive semidefinite"
    try:
        matrix = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real {size}x{size} matrix; got {value!r}") from None
    if size == 1 and matrix.ndim < 2 and matrix.size == 1:
        matrix = matrix.reshape(1, 1)
    if matrix.shape != (size, size) and (length is None or matrix.shape != (length, size, size)):
        stack = "" if length is None else f" or a ({length}, {size}, {size}) stack"
        raise ValueError(f"{name} must be a {size}x{size} matrix{stack}; got shape {matrix.shape}")
    check_finite(matrix, name)
    tolerance = 1e-12 * max(1.0, float(np.max(np.abs(matrix))))
    transpose = np.swapaxes(matrix, -1, -2)
    if not np.allclose(matrix, transpose, rtol=0.0, atol=tolerance):
        raise ValueError(f"{name} must be symmetric; got {matrix.tolist()}")
    matrix = 0.5 * (matrix + transpose)
    smallest = float(np.min(np.linalg.eigvalsh(matrix)))
    if (definite and smallest <= 0.0) or (not definite and smallest < -tolerance):
        raise ValueError(
            f"{name} must be symmetric {kind}; its smallest eigenvalue is {smallest:.3g}"
        )
    if length is not None:
        matrix = np.ascontiguousarray(np.broadcast_to(matrix, (length, size, size)))
    return matrix


def check_bounds_pair(bounds: Any, name: str, size: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Return (lower, upper) float arrays of shape (size,), or None for no bounds;
    ValueError unless a pair of arrays (or numbers) with lower < upper elementwise
    (either may be infinite, neither NaN)."""
    if bounds is None:
        return None
    try:
        lower, upper = bounds
        lower = np.broadcast_to(np.asarray(lower, dtype=float), (size,)).copy()
        upper = np.broadcast_to(np.asarray(upper, dtype=float), (size,)).copy()
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be None or a pair (lower, upper) of {size} numbers each; got {bounds!r}"
        ) from None
    if np.any(np.isnan(lower)) or np.any(np.isnan(upper)) or not np.all(lower < upper):
        raise ValueError(f"{name} must satisfy lower < upper elementwise; got {bounds!r}")
    return lower, upper


def check_input_bounds(u_bounds: Any) -> tuple[float, float] | None:
    """Return the torque limits ``u_bounds`` as (u_min, u_max) floats [N m], or None."""
    bounds = check_bounds_pair(u_bounds, "u_bounds", 1)
    return None if bounds is None else (float(bounds[0][0]), float(bounds[1][0]))


def check_control_period(control_period: Any, dt: float) -> int:
    """The number of samples of period ``dt`` [s] in ``control_period`` [s] (None: 1);
    ValueError unless a positive whole multiple of ``dt`` (to a relative 1e-9)."""
    if control_period is None:
        return 1
    try:
        ratio = float(control_period) / dt
    except (TypeError, ValueError):
        ratio = math.nan
    whole = math.isfinite(ratio) and ratio >= 1.0 - 1e-9
    if not whole or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        raise ValueError(
            f"control_period must be a positive whole multiple of dt = "
            f"{dt:g} s; got {control_period!r}"
        )
    return int(round(ratio))
