"""Argument checks shared by the layers: one function per kind of argument.

Each check takes the value and the name its error gives it, returns the value in the
form the code uses (a float, an int, a float array) and otherwise raises ValueError
naming the argument and what was expected. Like `flexarm_drake.io`, this module is
below every layer: it knows numbers and arrays, not the arm.

What lives here, the checks that more than one place needs:

- numbers: `check_real` (a finite real with a unit), `check_dt` (a sample period,
  > 0), `check_time_step` (a plant's period, >= 0 where 0 means continuous time),
  `check_positive` (a duration, a rate, a tolerance), `check_non_negative` (a level,
  fraction or gain), `check_positive_int`,
  `check_non_negative_int`, `check_seed`;
- arrays: `check_finite`, `as_finite_array`, `check_signal` (a signal over time,
  (rows, TT)), `check_weight` (one symmetric PSD or PD matrix) and
  `check_weight_stack` (one per time step, (TT, n, n));
- bounds and periods: `check_input_bounds` (the torque limits (u_min, u_max)),
  `check_bounds_pair` (elementwise (lower, upper) arrays), `check_control_period` (a
  whole number of samples).

What does not: a check that needs a layer's knowledge stays in that layer, beside what
it checks. `flexarm_drake.model.params.check_params` (an `ArmParameters`),
`flexarm_drake.model.dynamics.check_method` (the discretizations), the model-sized
weights `check_state_weight` and `check_input_weight` and the reference pair
`check_reference` (`flexarm_drake.control.lqr`), the MPC's `check_horizon`,
`check_move_blocks` and `check_terminal` (`flexarm_drake.control.mpc_qp`), and the
study's settings (`flexarm_drake.study.config`).

The messages are those the call sites gave before these checks had one home; where two
call sites worded the same check differently (a weight matrix and a stack of them),
they are two checks.
"""

from __future__ import annotations

import math

import numpy as np

# ----------------------------------------------------------------------------------
# Numbers
# ----------------------------------------------------------------------------------


def is_real_number(value) -> bool:
    """True for an int or a float (numpy's included); False for a bool or anything else."""
    return not isinstance(value, bool) and isinstance(value, (int, float, np.floating, np.integer))


def check_real(value, name: str, unit: str) -> float:
    """Return ``value`` as a float.

    Parameters
    ----------
    value : int or float
    name : str
        The argument's name, for the message.
    unit : str
        Its unit ("rad", "N m"), for the message.

    Raises
    ------
    ValueError
        Unless ``value`` is a finite real number.
    """
    if not is_real_number(value):
        raise ValueError(f"{name} must be a real number ({unit}); got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite; got {value!r}")
    return float(value)


def check_dt(dt) -> float:
    """Return the sample period ``dt`` [s] as a float.

    Raises
    ------
    ValueError
        Unless ``dt`` is a finite positive number.
    """
    if not is_real_number(dt):
        raise ValueError(f"dt must be a positive number of seconds; got {dt!r}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite positive number of seconds; got {dt!r}")
    return float(dt)


def check_time_step(time_step) -> float:
    """Return a system's update period ``time_step`` [s] as a float; 0 means continuous.

    Raises
    ------
    ValueError
        Unless ``time_step`` is a finite number >= 0.
    """
    if not is_real_number(time_step):
        raise ValueError(f"time_step must be a number of seconds >= 0; got {time_step!r}")
    if not (math.isfinite(time_step) and time_step >= 0.0):
        raise ValueError(
            f"time_step must be finite and >= 0 (0 means continuous time); got {time_step!r}"
        )
    return float(time_step)


def check_positive(value, name: str, description: str = "a positive number") -> float:
    """Return ``value`` as a float.

    Parameters
    ----------
    value : int or float
    name : str
        The argument's name, for the message.
    description : str
        What it must be, for the message ("a positive frame rate", "positive").

    Raises
    ------
    ValueError
        "{name} must be {description}; got {value!r}" unless ``value`` is a finite
        number > 0.
    """
    if not (is_real_number(value) and math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be {description}; got {value!r}")
    return float(value)


def check_non_negative(value, name: str) -> float:
    """Return ``value`` (a level, fraction or gain) as a float.

    Raises
    ------
    ValueError
        Naming ``name``, unless ``value`` is a finite number >= 0.
    """
    if not is_real_number(value):
        raise ValueError(f"{name} must be a non-negative number; got {value!r}")
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0; got {value!r}")
    return float(value)


def check_positive_int(value, name: str) -> int:
    """Return ``value`` as an int.

    Raises
    ------
    ValueError
        Naming ``name``, unless ``value`` is an integer >= 1 (not a bool).
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")
    return int(value)


def check_non_negative_int(value, name: str) -> int:
    """Return ``value`` as an int.

    Raises
    ------
    ValueError
        Naming ``name``, unless ``value`` is an integer >= 0 (not a bool).
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer; got {value!r}")
    return int(value)


def check_seed(seed) -> int:
    """Return the random seed ``seed`` as an int; ValueError unless it is an integer >= 0."""
    return check_non_negative_int(seed, "seed")


# ----------------------------------------------------------------------------------
# Arrays
# ----------------------------------------------------------------------------------


def check_finite(array: np.ndarray, name: str) -> np.ndarray:
    """Return ``array``; ValueError naming ``name`` if it holds a NaN or an infinity."""
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite; it contains NaN or inf")
    return array


def as_finite_array(value, name: str) -> np.ndarray:
    """Return ``value`` as a new float array of any shape.

    Raises
    ------
    ValueError
        Naming ``name``, if ``value`` is not an array of real numbers or holds a NaN or
        an infinity.
    """
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real array; got {value!r}") from None
    return check_finite(array, name)


def _signal_shape(rows: int | None, length: int | None, single: bool) -> str:
    """The expected shape in words: "(4, TT)", "(1, 200)", "(n, TT)", "(4,) or (4, TT)"."""
    rows_text = "n" if rows is None else str(rows)
    signal = f"({rows_text}, {'TT' if length is None else length})"
    return f"({rows_text},) or {signal}" if single else signal


def check_signal(
    value,
    name: str,
    rows: int | None = None,
    *,
    length: int | None = None,
    single: bool = False,
    min_length: int = 1,
    finite: bool = True,
) -> np.ndarray:
    """Return ``value`` as a float array of shape (rows, TT): a signal over time.

    Parameters
    ----------
    value : array_like
    name : str
        The argument's name, for the message.
    rows : int, optional
        The signal's size (4 for a state, 1 for the torque); None accepts any.
    length : int, optional
        TT, when it must match another signal; None accepts any.
    single : bool
        Also accept one sample, shape (rows,) (a scalar when rows is 1).
    min_length : int
        The fewest time steps a signal of shape (rows, TT) may have.
    finite : bool
        Refuse NaN and infinite entries.

    Returns
    -------
    numpy.ndarray
        The array itself where ``value`` already was a float array (not a copy).

    Raises
    ------
    ValueError
        Naming ``name``, on entries that are not real numbers, another shape, fewer than
        ``min_length`` time steps or (with ``finite``) a NaN or an infinity.
    """
    expected = _signal_shape(rows, length, single)
    try:
        array = np.asarray(value, dtype=float)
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
    if finite:
        check_finite(array, name)
    return array


def _symmetry_tolerance(matrices: np.ndarray) -> float:
    """The absolute tolerance of the symmetry tests: 1e-12 of the largest entry (or 1)."""
    return 1e-12 * max(1.0, float(np.max(np.abs(matrices))))


def check_weight(value, name: str, size: int, *, definite: bool = False) -> np.ndarray:
    """Return a cost weight as a symmetric (size, size) float array.

    Parameters
    ----------
    value : array_like, shape (size, size)
        The weight; a number when size is 1.
    name : str
        The argument's name, for the message.
    size : int
        The matrix's size.
    definite : bool
        Positive definite (an input weight R) rather than semidefinite (Q).

    Returns
    -------
    numpy.ndarray, shape (size, size)
        (value + value') / 2, a new array.

    Raises
    ------
    ValueError
        Naming ``name``, if the shape is wrong, an entry is not finite, or the matrix is
        not symmetric positive semidefinite (definite).
    """
    try:
        matrix = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real {size}x{size} matrix; got {value!r}") from None
    if size == 1 and matrix.ndim < 2 and matrix.size == 1:
        matrix = matrix.reshape(1, 1)
    if matrix.shape != (size, size):
        raise ValueError(f"{name} must be a {size}x{size} matrix; got shape {matrix.shape}")
    check_finite(matrix, name)
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=_symmetry_tolerance(matrix)):
        raise ValueError(f"{name} must be symmetric; got {matrix.tolist()}")
    matrix = 0.5 * (matrix + matrix.T)
    smallest = float(np.min(np.linalg.eigvalsh(matrix)))
    if definite and smallest <= 0.0:
        raise ValueError(
            f"{name} must be symmetric positive definite; its smallest eigenvalue is "
            f"{smallest:.3g}"
        )
    if not definite and smallest < -_symmetry_tolerance(matrix):
        raise ValueError(
            f"{name} must be a symmetric positive semidefinite {size}x{size} matrix; its "
            f"smallest eigenvalue is {smallest:.3g}"
        )
    return matrix


def check_weight_stack(
    value, name: str, size: int, length: int, *, definite: bool = False
) -> np.ndarray:
    """Return a cost weight per time step as a (length, size, size) stack.

    Parameters
    ----------
    value : array_like, shape (size, size) or (length, size, size)
        One weight for every step, or one per step.
    name : str
        The argument's name, for the message.
    size, length : int
        The matrices' size and the number of time steps.
    definite : bool
        Positive definite rather than semidefinite.

    Returns
    -------
    numpy.ndarray, shape (length, size, size)
        C-contiguous; the matrices as given (not symmetrized).

    Raises
    ------
    ValueError
        Naming ``name``, if an entry is not finite, the shape is neither of the above,
        or a matrix is not symmetric positive semidefinite (definite).
    """
    array = as_finite_array(value, name)
    kind = "positive definite" if definite else "positive semidefinite"
    if array.shape == (size, size):
        stack = np.broadcast_to(array, (length, size, size))
        samples = array[None]
    elif array.shape == (length, size, size):
        stack = array
        samples = array
    else:
        raise ValueError(
            f"{name} must be a symmetric {kind} {size}x{size} matrix or a ({length}, "
            f"{size}, {size}) stack; got shape {array.shape}"
        )
    tolerance = _symmetry_tolerance(samples)
    if not np.allclose(samples, np.swapaxes(samples, 1, 2), rtol=0.0, atol=tolerance):
        raise ValueError(f"{name} must be symmetric")
    lowest = float(np.min(np.linalg.eigvalsh(samples)))
    if definite and lowest <= 0.0:
        raise ValueError(f"{name} must be positive definite; smallest eigenvalue {lowest:.3g}")
    if not definite and lowest < -tolerance:
        raise ValueError(f"{name} must be positive semidefinite; smallest eigenvalue {lowest:.3g}")
    return np.ascontiguousarray(stack)


# ----------------------------------------------------------------------------------
# Bounds and periods
# ----------------------------------------------------------------------------------


def check_input_bounds(u_bounds) -> tuple[float, float] | None:
    """Return ``u_bounds`` as (u_min, u_max) floats [N m], or None for no bounds.

    Raises
    ------
    ValueError
        Unless ``u_bounds`` is None or a pair of numbers with u_min < u_max (either may
        be infinite).
    """
    if u_bounds is None:
        return None
    try:
        u_min, u_max = (float(value) for value in u_bounds)
    except (TypeError, ValueError):
        raise ValueError(
            f"u_bounds must be None or a pair (u_min, u_max) in N m; got {u_bounds!r}"
        ) from None
    if math.isnan(u_min) or math.isnan(u_max) or not u_min < u_max:
        raise ValueError(f"u_bounds must satisfy u_min < u_max; got {u_bounds!r}")
    return u_min, u_max


def check_bounds_pair(bounds, name: str, size: int):
    """Return (lower, upper) float arrays of shape (size,), or None for no bounds.

    Raises
    ------
    ValueError
        Unless ``bounds`` is None or a pair of arrays (or numbers) of the right size
        with lower < upper elementwise (either may be infinite, neither NaN).
    """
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


def check_control_period(control_period, dt: float) -> int:
    """The number of samples of period ``dt`` [s] in ``control_period`` [s] (None: 1).

    Raises
    ------
    ValueError
        Unless ``control_period`` is None or a positive whole multiple of ``dt`` (to a
        relative 1e-9).
    """
    if control_period is None:
        return 1
    try:
        ratio = float(control_period) / dt
    except (TypeError, ValueError):
        ratio = math.nan
    if not (math.isfinite(ratio) and ratio >= 1.0 - 1e-9) or abs(
        ratio - round(ratio)
    ) > 1e-9 * max(1.0, ratio):
        raise ValueError(
            f"control_period must be a positive whole multiple of dt = "
            f"{dt:g} s; got {control_period!r}"
        )
    return int(round(ratio))
