"""The arm and its tracking controller as python-control I/O systems.

`arm_iosystem` is the discrete arm (the package's Euler or Runge-Kutta step) as a
`control.NonlinearIOSystem` with states and outputs theta1, theta2, theta1_dot,
theta2_dot and input "torque"; its physical parameters are python-control ``params``,
so ``input_output_response(sys, ..., params={"m1": 1.65})`` simulates another arm, and
``control.linearize`` returns the analytic `discrete_jacobians`. `tvlqr_iosystem` is
the time-varying LQR law u = u_ref[k] + K[k] (x - x_ref[k]) (optionally clipped) along a
`TrackingReference`, `reference_iosystem` the reference as a source of x_ref and u_ref,
and `tvlqr_closed_loop` wires the three with ``control.interconnect``. The timing is
the Drake tracking diagrams': at t_k = k dt the torque comes from x[k] and
x[k+1] = f(x[k], u[k]), so the loop's response equals their logged run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike

from flexarm_drake.checks import check_dt, check_input_bounds, check_signal
from flexarm_drake.control.lqr import tvlqr_gains
from flexarm_drake.control.tracking_problem import (
    STATE_NAMES,
    ReferenceLike,
    TrackingReference,
    as_tracking_reference,
)
from flexarm_drake.model.dynamics import (
    DEFAULT_DT,
    NUM_INPUTS,
    NUM_STATES,
    check_method,
    discrete_jacobians,
    discrete_step_generic,
)
from flexarm_drake.model.params import PARAMETER_NAMES, ArmParameters, ParameterValues

INPUT_NAME = "torque"
REFERENCE_NAMES = tuple(f"{name}_ref" for name in STATE_NAMES) + ("u_ref",)
# Relative tolerance of a dt given beside a reference's own.
_DT_TOLERANCE = 1e-12


def _arm_parameters(values: Mapping[str, Any], name: str = "params") -> ArmParameters:
    """Set 3 updated by ``values`` (field names of ArmParameters), checked."""
    unknown = sorted(set(values) - set(PARAMETER_NAMES))
    if unknown:
        raise ValueError(
            f"{name} has unknown parameter names {unknown}; the arm's are {list(PARAMETER_NAMES)}"
        )
    return ArmParameters(**values)


class ArmIOSystem(control.NonlinearIOSystem):
    """The discrete arm as a python-control system; build it with `arm_iosystem`.

    Its ``params`` are the eleven fields of `ArmParameters`, checked whenever
    python-control sets them (a simulation, a linearization): an unknown name or a value
    out of range raises ValueError. `linearize` is analytic, not python-control's
    forward difference.
    """

    def __init__(self, params: ArmParameters, dt: float, method: str, name: str | None):
        self.method = method
        super().__init__(
            self._update,
            None,
            params=params.as_dict(),
            inputs=[INPUT_NAME],
            outputs=list(STATE_NAMES),
            states=list(STATE_NAMES),
            dt=dt,
            name=name,
        )

    def _update(
        self, t: float, x: np.ndarray, u: np.ndarray, params: Mapping[str, float]
    ) -> np.ndarray:
        values = ParameterValues(**params)
        return np.array(
            discrete_step_generic(
                x.tolist(), float(u[0]), values, self.dt, self.method, math.sin, math.cos
            )
        )

    def _update_params(self, params: Mapping[str, Any] | None) -> None:
        # python-control's merge of the defaults with the values given, checked.
        merged = {**self.params, **(params or {})}
        self._current_params = _arm_parameters(merged).as_dict()

    def linearize(
        self,
        x0: Any,
        u0: Any = None,
        t: float = 0,
        params: Mapping[str, Any] | None = None,
        eps: float = 1e-6,
        copy_names: bool = False,
        **kwargs: Any,
    ) -> control.StateSpace:
        """The linearization at (x0, u0) as a `control.StateSpace`, from the analytic
        `discrete_jacobians` (``eps`` is unused); C = I, D = 0.

        Raises ValueError naming x0 or u0 unless they have shapes (4,) and (1,) (u0 None
        means 0), or naming params on an unknown parameter name.
        """
        if isinstance(x0, control.OperatingPoint):
            x0, u0 = x0.states, x0.inputs if u0 is None else u0
        x0 = check_signal(np.ravel(x0), "x0", NUM_STATES, single=True)
        u0 = check_signal(np.ravel(0.0 if u0 is None else u0), "u0", NUM_INPUTS, single=True)
        self._update_params(params)
        A, B = discrete_jacobians(
            x0, u0, ArmParameters(**self._current_params), self.dt, self.method
        )
        if copy_names:
            defaults = control.config.defaults
            kwargs = {
                "name": defaults["iosys.linearized_system_name_prefix"]
                + str(self.name)
                + defaults["iosys.linearized_system_name_suffix"],
                "inputs": self.input_labels,
                "outputs": self.output_labels,
                "states": self.state_labels,
                **kwargs,
            }
        C, D = np.eye(NUM_STATES), np.zeros((NUM_STATES, NUM_INPUTS))
        return control.StateSpace(A, B, C, D, self.dt, remove_useless_states=False, **kwargs)


def arm_iosystem(
    params: ArmParameters | Mapping[str, float] | None = None,
    dt: float = DEFAULT_DT,
    method: str = "euler",
    name: str | None = "arm",
) -> ArmIOSystem:
    """The discrete arm x[k+1] = f(x[k], u[k]) as a python-control system.

    Parameters
    ----------
    params : ArmParameters or mapping, optional
        The default parameters: an ArmParameters, or fields of it (a dict) changed
        from set 3; None means set 3. Simulations may change them through ``params``.
    dt : float
        Time step [s], > 0.
    method : {"euler", "rk4"}
        The discretization (`flexarm_drake.model.dynamics.discrete_dynamics`).
    name : str, optional
        The system's name.

    Returns
    -------
    ArmIOSystem
        States and outputs theta1, theta2, theta1_dot, theta2_dot [rad, rad/s]; input
        "torque" [N m]; ``params`` the eleven fields of ArmParameters.

    Raises
    ------
    ValueError
        On dt <= 0, an unknown method, or an unknown or out-of-range parameter.
    """
    if params is None or isinstance(params, ArmParameters):
        arm_params = ArmParameters() if params is None else params
    elif isinstance(params, Mapping):
        arm_params = _arm_parameters(params)
    else:
        raise ValueError(
            f"params must be an ArmParameters, a mapping of its fields or None; "
            f"got {type(params).__name__}"
        )
    return ArmIOSystem(arm_params, check_dt(dt), check_method(method), name)


def _reference_and_dt(reference: ReferenceLike, dt: float | None) -> TrackingReference:
    reference = as_tracking_reference(reference)
    if dt is not None:
        dt = check_dt(dt)
        if abs(dt - reference.dt) > _DT_TOLERANCE * reference.dt:
            raise ValueError(
                f"dt must be the reference's sample period {reference.dt:g} s (or None); "
                f"got {dt!r}"
            )
    return reference


def _sample(t: float, reference: TrackingReference) -> int:
    """The sample k of time t: the nearest k dt, the last one after the end."""
    return min(max(round(t / reference.dt), 0), reference.num_steps - 1)


def reference_iosystem(
    reference: ReferenceLike, *, dt: float | None = None, name: str | None = "reference"
) -> control.NonlinearIOSystem:
    """The reference as a python-control source: outputs x_ref[k], u_ref[k] at t_k.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    dt : float, optional
        Sample period [s]; must be the reference's (None: the reference's).
    name : str, optional

    Returns
    -------
    control.NonlinearIOSystem
        No states or inputs; outputs theta1_ref, theta2_ref, theta1_dot_ref,
        theta2_dot_ref, u_ref (the last sample after the reference's end).

    Raises
    ------
    ValueError
        On a bad reference or a dt other than the reference's.
    """
    reference = _reference_and_dt(reference, dt)
    samples = np.vstack([reference.x_ref, reference.u_ref])

    def output(t: float, x: np.ndarray, u: np.ndarray, params: Mapping) -> np.ndarray:
        return samples[:, _sample(t, reference)]

    return control.NonlinearIOSystem(
        None, output, inputs=0, outputs=list(REFERENCE_NAMES), dt=reference.dt, name=name
    )


def tvlqr_iosystem(
    reference: ReferenceLike,
    K: ArrayLike | None = None,
    *,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    QT: ArrayLike | None = None,
    u_bounds: tuple[float, float] | None = None,
    dt: float | None = None,
    name: str | None = "tvlqr",
) -> control.NonlinearIOSystem:
    """The time-varying LQR law along ``reference`` as a python-control system.

    u = clip(u_ref[k] + K[k] (x - x_ref[k]), u_bounds) at t_k = k dt, with the last
    sample after the reference's end; a static law (no states, direct feedthrough).

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    K : array_like, shape (TT, 1, 4), optional
        Gains of `tvlqr_gains` (sign convention u = u_ref + K dx); None computes them
        from Q, R and QT along the reference.
    Q, R, QT : array_like, optional
        Weights for `tvlqr_gains`, only without K (None: the study's, the DARE's).
    u_bounds : (float, float), optional
        Torque limits (u_min, u_max) [N m]; None for none.
    dt : float, optional
        Sample period [s]; must be the reference's (None: the reference's).
    name : str, optional

    Returns
    -------
    control.NonlinearIOSystem
        Inputs theta1, theta2, theta1_dot, theta2_dot (the measured state), output
        "torque".

    Raises
    ------
    ValueError
        On a bad reference, K of another shape or not finite, K given with weights,
        bad bounds, or a dt other than the reference's.
    """
    reference = _reference_and_dt(reference, dt)
    bounds = check_input_bounds(u_bounds)
    if K is None:
        K, _ = tvlqr_gains(reference, Q=Q, R=R, QT=QT)
    elif not (Q is None and R is None and QT is None):
        raise ValueError("give either the gains K or the weights Q, R, QT; got both")
    gains = np.asarray(K, dtype=float)
    expected = (reference.num_steps, NUM_INPUTS, NUM_STATES)
    if gains.shape != expected or not np.all(np.isfinite(gains)):
        raise ValueError(
            f"K must be finite with shape {expected} to match the reference; "
            f"got shape {gains.shape}"
        )
    gains = gains[:, 0, :].copy()
    u_min, u_max = (-math.inf, math.inf) if bounds is None else bounds

    def output(t: float, _: np.ndarray, x_meas: np.ndarray, params: Mapping) -> np.ndarray:
        k = _sample(t, reference)
        torque = reference.u_ref[0, k] + gains[k] @ (x_meas - reference.x_ref[:, k])
        return np.array([min(max(torque, u_min), u_max)])

    return control.NonlinearIOSystem(
        None,
        output,
        inputs=list(STATE_NAMES),
        outputs=[INPUT_NAME],
        dt=reference.dt,
        name=name,
    )


def tvlqr_closed_loop(
    reference: ReferenceLike,
    K: ArrayLike | None = None,
    *,
    name: str | None = "tvlqr_loop",
    **law: Any,
) -> control.InterconnectedSystem:
    """The arm under the TVLQR law along ``reference``, by ``control.interconnect``.

    The arm is the reference's model (`arm_iosystem` of its params and method) with a
    perfect sensor; ``K`` and ``law`` (``Q``, ``R``, ``QT``, ``u_bounds``, ``dt``) are
    as for `tvlqr_iosystem`, which raises. Simulate it with
    ``control.input_output_response(loop, reference.t, X0=x0, params={...})``, the
    params changing the arm's.

    Returns
    -------
    control.InterconnectedSystem
        No inputs; states the arm's; outputs theta1, theta2, theta1_dot, theta2_dot,
        torque (the clipped u applied over [t_k, t_{k+1})), then theta1_ref,
        theta2_ref, theta1_dot_ref, theta2_dot_ref, u_ref.
    """
    controller = tvlqr_iosystem(reference, K, **law)
    reference = as_tracking_reference(reference)
    arm = arm_iosystem(reference.params, reference.dt, reference.method)
    source = reference_iosystem(reference)
    # Signals of the same name connect: the arm's outputs to the law's inputs, "torque".
    return control.interconnect(
        [arm, controller, source],
        inplist=[],
        outlist=[*STATE_NAMES, INPUT_NAME, *REFERENCE_NAMES],
        outputs=[*STATE_NAMES, INPUT_NAME, *REFERENCE_NAMES],
        dt=reference.dt,
        name=name,
    )
