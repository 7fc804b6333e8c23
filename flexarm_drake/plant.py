"""The flexible arm as a Drake LeafSystem.

`FlexibleArm` has one input port, "torque" (size 1, N m on the first joint), and one
output port, "state" (size 4, [theta1, theta2, theta1_dot, theta2_dot]). With
``time_step > 0`` its state is discrete and a periodic update applies exactly the
arithmetic of `flexarm_drake.dynamics.discrete_dynamics` (forward Euler or RK4), so a
Drake simulation reproduces the discrete model; with ``time_step == 0`` the state is
continuous and Drake's integrators integrate `continuous_dynamics`.

The eleven physical parameters (`ArmParameters`, in its field order) are a Drake
numeric parameter of the Context: the construction-time ``params`` are only the
default, and ``set_parameters(context, params)`` changes the plant of one Context (a
model-mismatch run) without building a new diagram. `validate_parameters` checks the
values a Context holds; `diagrams.tracking.simulate_tracking` calls it before it runs.

The system is a `TemplateSystem` defined for float, AutoDiffXd and symbolic
Expression, so Drake's scalar conversion works and tools such as `Linearize`,
`FirstOrderTaylorApproximation` and `FiniteHorizonLinearQuadraticRegulator` apply to it
unchanged. ``FlexibleArm`` is the float instantiation, ``FlexibleArm_[T]`` the others.
"""

from __future__ import annotations

import math

import numpy as np
import pydrake.math as drake_math
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from flexarm_drake.dynamics import (
    DEFAULT_DT,
    check_method,
    discrete_dynamics_unchecked,
    discrete_step_generic,
    state_derivative_generic,
)
from flexarm_drake.params import ArmParameters, ParameterValues


def _check_time_step(time_step) -> float:
    if isinstance(time_step, bool) or not isinstance(
        time_step, (int, float, np.floating, np.integer)
    ):
        raise ValueError(f"time_step must be a number of seconds >= 0; got {time_step!r}")
    if not (math.isfinite(time_step) and time_step >= 0.0):
        raise ValueError(
            f"time_step must be finite and >= 0 (0 means continuous time); got {time_step!r}"
        )
    return float(time_step)


@TemplateSystem.define("FlexibleArm_")
def FlexibleArm_(T):
    class Impl(LeafSystem_[T]):
        """The flexible arm plant; see the module docstring.

        Parameters
        ----------
        params : ArmParameters, optional
            Physical parameters; None means set 3.
        time_step : float
            Period of the discrete update [s]; 0 gives a continuous-time plant.
            Default 1e-3 (the seed's dt).
        method : {"euler", "rk4"}
            Discretization of the discrete plant (ignored when time_step == 0).

        Raises
        ------
        ValueError
            On a time_step that is negative or not finite, an unknown method, or
            params that are not ArmParameters.
        """

        def _construct(self, params=None, time_step=DEFAULT_DT, method="euler", converter=None):
            LeafSystem_[T].__init__(self, converter)
            if params is None:
                params = ArmParameters()
            if not isinstance(params, ArmParameters):
                raise ValueError(
                    f"params must be an ArmParameters or None; got {type(params).__name__}"
                )
            self.params = params
            self.time_step = _check_time_step(time_step)
            self.method = check_method(method)
            # Floats take the math-module fast path (the arithmetic of
            # discrete_dynamics); Drake scalars go through pydrake.math.
            self._is_float = T is float
            defaults = params.as_vector()
            if T is not float:
                defaults = [T(value) for value in defaults]
            self._parameter_index = self.DeclareNumericParameter(
                BasicVector_[T](np.array(defaults))
            )
            self.DeclareVectorInputPort("torque", BasicVector_[T](1))
            if self.time_step > 0.0:
                state_index = self.DeclareDiscreteState(4)
                self.DeclarePeriodicDiscreteUpdateEvent(
                    period_sec=self.time_step, offset_sec=0.0, update=self._discrete_update
                )
            else:
                state_index = self.DeclareContinuousState(4)
            self.DeclareStateOutputPort("state", state_index)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other.time_step, other.method, converter=converter)

        @property
        def is_discrete(self) -> bool:
            """True when the plant's state is discrete (time_step > 0)."""
            return self.time_step > 0.0

        def get_torque_input_port(self):
            return self.get_input_port(0)

        def get_state_output_port(self):
            return self.get_output_port(0)

        def _parameter_values(self, context) -> ParameterValues:
            parameter = context.get_numeric_parameter(self._parameter_index)
            if self._is_float:
                return ParameterValues(*parameter.value().tolist())
            return ParameterValues(*parameter.CopyToVector())

        def _discrete_update(self, context, discrete_state):
            x = context.get_discrete_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            params = self._parameter_values(context)
            if self._is_float:
                x_next = discrete_dynamics_unchecked(
                    x.tolist(), float(u), params, self.time_step, self.method
                )
            else:
                x_next = discrete_step_generic(
                    list(x),
                    u,
                    params,
                    self.time_step,
                    self.method,
                    drake_math.sin,
                    drake_math.cos,
                )
            discrete_state.get_mutable_vector().SetFromVector(np.array(x_next))

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self.get_input_port(0).Eval(context)[0]
            params = self._parameter_values(context)
            if self._is_float:
                xdot = state_derivative_generic(x.tolist(), float(u), params, math.sin, math.cos)
            else:
                xdot = state_derivative_generic(list(x), u, params, drake_math.sin, drake_math.cos)
            derivatives.get_mutable_vector().SetFromVector(np.array(xdot))

        def get_parameters(self, context) -> ArmParameters:
            """The physical parameters ``context`` holds (float plants only).

            Raises
            ------
            ValueError
                If a value in the Context is out of its valid range (naming it).
            """
            values = context.get_numeric_parameter(self._parameter_index).value()
            return ArmParameters.from_vector(values)

        def set_parameters(self, context, params: ArmParameters) -> None:
            """Make the plant of ``context`` the arm with ``params`` (an ArmParameters)."""
            if not isinstance(params, ArmParameters):
                raise ValueError(f"params must be an ArmParameters; got {type(params).__name__}")
            context.get_mutable_numeric_parameter(self._parameter_index).SetFromVector(
                np.array(params.as_vector())
            )

        def validate_parameters(self, context) -> None:
            """Raise ValueError naming the first parameter of ``context`` out of range."""
            self.get_parameters(context)

        def set_state(self, context, x) -> None:
            """Set the plant's state in ``context`` to ``x`` (shape (4,))."""
            x = np.asarray(x, dtype=float).reshape(-1)
            if x.shape != (4,) or not np.all(np.isfinite(x)):
                raise ValueError(f"x must be a finite vector of shape (4,); got {x!r}")
            if self.is_discrete:
                context.SetDiscreteState(x)
            else:
                context.SetContinuousState(x)

    return Impl


FlexibleArm = FlexibleArm_[None]
