"""Feedback controllers of the tracking study as Drake LeafSystems.

The tracking controllers (this TVLQR block and `flexarm_drake.systems.mpc.MpcController`)
share one interface, so the tracking diagrams can swap them: an input port
"measured_state" (size 4), an output port "torque" (size 1), and input bounds that are
a numeric parameter of the Context (`set_input_bounds`), so one built diagram runs
bounded and unbounded scenarios.

`TimeVaryingLqrController` applies the time-varying LQR law
u = u_ref[k] + K[k] (x_meas - x_ref[k]) with the gains of `flexarm_drake.control.lqr.tvlqr_gains`.
Its data are sampled every dt and held: at time t it uses the sample
k = round(t / dt), clamped to the last sample after the end of the reference. Rounding
(rather than flooring) makes the index robust to the floating-point times at which
Drake evaluates the system, which are k dt up to rounding. The torque is a
direct-feedthrough output without state of its own; in the diagrams it is evaluated at
the plant's periodic update at t_k, so the plant steps with the torque computed from
the state at t_k, as the discrete model x[k+1] = f(x[k], u[k]) prescribes. The torque
is clipped to the Context's bounds: the TVLQR law behind an actuator limit.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake import symbolic
from pydrake.math import BsplineBasis
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import SymbolicVectorSystem, TrajectoryAffineSystem
from pydrake.trajectories import BsplineTrajectory, PiecewisePolynomial

from flexarm_drake.checks import check_dt, check_input_bounds
from flexarm_drake.control.lqr import check_reference
from flexarm_drake.model.dynamics import NUM_INPUTS, NUM_STATES


class TorqueBoundsParameter:
    """Torque limits (u_min, u_max) as a numeric parameter of a LeafSystem's Context.

    A mixin of the tracking controllers: call ``_declare_torque_bounds`` in
    ``__init__``; a controller with conditions of its own on the bounds overrides
    ``_check_torque_bounds``. Unbounded is (-inf, inf).
    """

    def _declare_torque_bounds(self, u_bounds) -> None:
        self._u_bounds = check_input_bounds(u_bounds)
        default = (-np.inf, np.inf) if self._u_bounds is None else self._u_bounds
        self._check_torque_bounds(default)
        self._bounds_index = self.DeclareNumericParameter(BasicVector(np.array(default)))

    def _check_torque_bounds(self, bounds: tuple[float, float]) -> None:
        """Raise ValueError if this controller cannot work with ``bounds``."""

    @property
    def u_bounds(self) -> tuple[float, float] | None:
        """The default input bounds (those of a new Context), or None."""
        return self._u_bounds

    def input_bounds(self, context) -> tuple[float, float]:
        """(u_min, u_max) of ``context`` (infinite where unbounded)."""
        values = context.get_numeric_parameter(self._bounds_index).value()
        return float(values[0]), float(values[1])

    def set_input_bounds(self, context, u_bounds) -> None:
        """Set the input bounds of ``context``; None removes them.

        Raises
        ------
        ValueError
            Unless u_bounds is None or a pair with u_min < u_max that this controller
            can work with.
        """
        bounds = check_input_bounds(u_bounds)
        values = (-np.inf, np.inf) if bounds is None else bounds
        self._check_torque_bounds(values)
        context.get_mutable_numeric_parameter(self._bounds_index).SetFromVector(
            np.array(values, dtype=float)
        )

    def validate_context(self, context) -> None:
        """Raise ValueError if the bounds ``context`` holds are unusable."""
        bounds = self.input_bounds(context)
        check_input_bounds(bounds)
        self._check_torque_bounds(bounds)


def _check_tvlqr_data(K, x_ref, u_ref):
    """(K, x_ref, u_ref) as float arrays, or ValueError unless they fit one another."""
    x_ref, u_ref = check_reference(x_ref, u_ref)
    K = np.asarray(K, dtype=float)
    steps = x_ref.shape[1]
    if K.shape != (steps, NUM_INPUTS, NUM_STATES):
        raise ValueError(
            f"K must have shape ({steps}, 1, 4) to match x_ref {x_ref.shape}; got {K.shape}"
        )
    if not np.all(np.isfinite(K)):
        raise ValueError("K must be finite; it contains NaN or inf")
    return K, x_ref, u_ref


class _TvlqrPorts:
    """What both TVLQR blocks answer the same way: their data and their two ports."""

    @property
    def dt(self) -> float:
        """Sample period [s]."""
        return self._dt

    @property
    def gains(self) -> np.ndarray:
        """K as a (TT, 4) array (the single input's row of each gain), read-only."""
        return self._gains

    def get_measured_state_input_port(self):
        return self.get_input_port(0)

    def get_torque_output_port(self):
        return self.get_output_port(0)


class TimeVaryingLqrController(_TvlqrPorts, TorqueBoundsParameter, LeafSystem):
    """Time-varying LQR tracking law u = u_ref + K (x_meas - x_ref), sampled every dt.

    Parameters
    ----------
    K : array_like, shape (TT, 1, 4)
        Gains, as returned by `tvlqr_gains` (sign convention u = u_ref + K dx).
    x_ref : array_like, shape (4, TT)
        Reference states.
    u_ref : array_like, shape (1, TT) or (TT,)
        Reference torques [N m].
    dt : float
        Sample period [s].
    u_bounds : (float, float), optional
        Default torque limits (u_min, u_max) [N m] the output is clipped to; None
        means none. A numeric parameter of the Context (`set_input_bounds`).

    Raises
    ------
    ValueError
        If the shapes disagree, a value is not finite, dt is not positive, or the
        bounds are malformed.

    Notes
    -----
    Ports: input "measured_state" (4), output "torque" (1, direct feedthrough).
    """

    def __init__(self, K, x_ref, u_ref, dt: float, *, u_bounds=None):
        LeafSystem.__init__(self)
        K, x_ref, u_ref = _check_tvlqr_data(K, x_ref, u_ref)
        steps = x_ref.shape[1]
        self._dt = check_dt(dt)
        self._num_samples = steps
        # Contiguous per-sample rows, read-only: the output callback only indexes them.
        self._gains = np.ascontiguousarray(K[:, 0, :])
        self._x_ref = np.ascontiguousarray(x_ref.T)
        self._u_ref = np.ascontiguousarray(u_ref[0])
        # K[k] x_ref[k] once per sample, with the same dot product the callback uses:
        # u = u_ref + (K x - K x_ref) saves an array per step, and when x equals x_ref
        # bitwise the bracket is exactly 0, so an exact trajectory is tracked exactly.
        self._gain_times_x_ref = np.array(
            [gain.dot(x) for gain, x in zip(self._gains, self._x_ref)], dtype=float
        )
        for array in (self._gains, self._x_ref, self._u_ref, self._gain_times_x_ref):
            array.setflags(write=False)
        self._rate = 1.0 / self._dt
        self.set_name("tvlqr_controller")
        self._declare_torque_bounds(u_bounds)
        self._measured_state = self.DeclareVectorInputPort(
            "measured_state", BasicVector(NUM_STATES)
        )
        self.DeclareVectorOutputPort("torque", BasicVector(NUM_INPUTS), self._calc_torque)

    def _calc_torque(self, context, output):
        # k = round(t / dt) clamped to the last sample (see flexarm_drake.systems.signals).
        k = int(context.get_time() * self._rate + 0.5)
        if k >= self._num_samples:
            k = self._num_samples - 1
        x = self._measured_state.Eval(context)
        u = self._u_ref[k] + (self._gains[k].dot(x) - self._gain_times_x_ref[k])
        u_min, u_max = context.get_numeric_parameter(self._bounds_index).value()
        output.SetAtIndex(0, min(max(u, u_min), u_max))


def _held_matrices(matrices: np.ndarray, dt: float) -> BsplineTrajectory:
    """A zero-order hold of ``matrices`` (TT, rows, cols), centred on t_k = k dt.

    The matrix-valued twin of `flexarm_drake.systems.signals.centered_hold_trajectory`: equal to
    matrices[k] on [(k - 1/2) dt, (k + 1/2) dt), so floating-point sample times pick the
    right sample; clamped beyond both ends.
    """
    breaks = (np.arange(matrices.shape[0] + 1) - 0.5) * dt
    return BsplineTrajectory(BsplineBasis(1, breaks), list(matrices))


def _constant_matrix(rows: int, cols: int) -> PiecewisePolynomial:
    return PiecewisePolynomial(np.zeros((rows, cols)))


class AffineTvlqrController(_TvlqrPorts, Diagram):
    """The TVLQR law of `TimeVaryingLqrController` in Drake's C++ blocks.

    u = clip(K[k] x_meas + (u_ref[k] - K[k] x_ref[k]), u_min, u_max), the same law with
    the same sampling (sample k on [(k - 1/2) dt, (k + 1/2) dt)), evaluated without a
    Python call per step: a stateless `TrajectoryAffineSystem` y = D(t) x + y0(t)
    (D = K, y0 = u_ref - K x_ref, both held per sample) followed by a
    `SymbolicVectorSystem` min(max(u, u_min), u_max) whose two parameters are the
    bounds. It agrees with `TimeVaryingLqrController` to rounding (the bracket is
    summed in another order).

    Same interface as `TimeVaryingLqrController`: input "measured_state" (4), output
    "torque" (1), bounds in the Context (`set_input_bounds`, `input_bounds`,
    `validate_context`), the default bounds ``u_bounds``. A new Context of the bounds
    block holds NaN (Drake's default for a `SymbolicVectorSystem` parameter);
    `set_input_bounds` must be called before a run
    (`flexarm_drake.diagrams.tracking.set_run_conditions`
    does), and `validate_context` refuses NaN.

    Parameters
    ----------
    K, x_ref, u_ref, dt, u_bounds
        As for `TimeVaryingLqrController`.

    Raises
    ------
    ValueError
        As `TimeVaryingLqrController`.
    """

    def __init__(self, K, x_ref, u_ref, dt: float, *, u_bounds=None):
        Diagram.__init__(self)
        K, x_ref, u_ref = _check_tvlqr_data(K, x_ref, u_ref)
        self._dt = check_dt(dt)
        self._u_bounds = check_input_bounds(u_bounds)
        self._gains = np.ascontiguousarray(K[:, 0, :])
        self._gains.setflags(write=False)
        offsets = u_ref[0] - np.einsum("ki,ik->k", self._gains, x_ref)

        builder = DiagramBuilder()
        law = builder.AddNamedSystem(
            "tvlqr_law",
            TrajectoryAffineSystem(
                _constant_matrix(0, 0),
                _constant_matrix(0, NUM_STATES),
                _constant_matrix(0, 1),
                _constant_matrix(NUM_INPUTS, 0),
                _held_matrices(K, self._dt),
                _held_matrices(offsets[:, None, None], self._dt),
                0.0,
            ),
        )
        unclipped, u_min, u_max = (symbolic.Variable(name) for name in ("u", "u_min", "u_max"))
        self._limits = builder.AddNamedSystem(
            "torque_limits",
            SymbolicVectorSystem(
                input=[unclipped],
                parameter=[u_min, u_max],
                output=[symbolic.min(symbolic.max(unclipped, u_min), u_max)],
            ),
        )
        builder.Connect(law.get_output_port(), self._limits.get_input_port())
        builder.ExportInput(law.get_input_port(), "measured_state")
        builder.ExportOutput(self._limits.get_output_port(), "torque")
        builder.BuildInto(self)
        self.set_name("tvlqr_controller")

    @property
    def u_bounds(self) -> tuple[float, float] | None:
        """The default input bounds (those a run gets unless it sets others), or None."""
        return self._u_bounds

    def _limits_context(self, context):
        return self.GetSubsystemContext(self._limits, context)

    def input_bounds(self, context) -> tuple[float, float]:
        """(u_min, u_max) of ``context``, this system's context (infinite where unbounded)."""
        values = self._limits_context(context).get_numeric_parameter(0).value()
        return float(values[0]), float(values[1])

    def set_input_bounds(self, context, u_bounds) -> None:
        """Set the input bounds of ``context``, this system's context; None removes them.

        Raises
        ------
        ValueError
            Unless u_bounds is None or a pair with u_min < u_max.
        """
        bounds = check_input_bounds(u_bounds)
        values = (-np.inf, np.inf) if bounds is None else bounds
        limits = self.GetMutableSubsystemContext(self._limits, context)
        limits.get_mutable_numeric_parameter(0).SetFromVector(np.array(values, dtype=float))

    def validate_context(self, context) -> None:
        """Raise ValueError unless ``context`` holds usable bounds (not NaN: see the class)."""
        bounds = self.input_bounds(context)
        if any(math.isnan(bound) for bound in bounds):
            raise ValueError(
                "the controller's input bounds are not set (a new Context holds NaN): "
                "call set_input_bounds(context, bounds)"
            )
        check_input_bounds(bounds)
