"""The flexible arm as a Drake system: input port "torque" (1, N m on the first joint),
output port "state" (4, [theta1, theta2, theta1_dot, theta2_dot]).

`FlexibleArm`, a Python `TemplateSystem` (float, AutoDiffXd, Expression), updates by
`discrete_dynamics` (``time_step > 0``; Euler or RK4) or Drake integrates its
`continuous_dynamics` (``time_step == 0``). `SymbolicFlexibleArm`, the tracking diagrams'
default, is the same Euler plant in Drake's C++ blocks (agreeing to rounding). Each keeps
its `ArmParameters` in the Context: `set_parameters` makes a Context's plant another arm.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pydrake.math as drake_math
from numpy.typing import ArrayLike
from pydrake import symbolic
from pydrake.systems.framework import (
    BasicVector_,
    Context,
    Diagram,
    DiagramBuilder,
    InputPort,
    LeafSystem_,
    OutputPort,
)
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer, SymbolicVectorSystem
from pydrake.systems.scalar_conversion import TemplateSystem

from flexarm_drake.checks import check_time_step
from flexarm_drake.model.dynamics import (
    DEFAULT_DT,
    ModelCoefficients,
    check_method,
    coefficient_discrete_step,
    discrete_step_generic,
    model_coefficients,
    state_derivative_generic,
)
from flexarm_drake.model.params import ArmParameters, ParameterValues, check_params

STATE_NAMES = ("theta1", "theta2", "theta1_dot", "theta2_dot")
_SYMBOLIC_TRIG = (symbolic.sin, symbolic.cos)


class _ArmPorts:
    """What both plants offer under the same names: their two ports and `set_state`."""

    # Drake's (the plants derive from a System too) and the constructors'.
    get_input_port: Any
    get_output_port: Any
    time_step: float

    @property
    def is_discrete(self) -> bool:
        """True when the plant's state is discrete (time_step > 0)."""
        return self.time_step > 0.0

    def get_torque_input_port(self) -> InputPort:
        return self.get_input_port(0)

    def get_state_output_port(self) -> OutputPort:
        return self.get_output_port(0)

    def set_state(self, context: Context, x: ArrayLike) -> None:
        """Set the plant's state in ``context`` to ``x`` (shape (4,))."""
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x must be a finite vector of shape (4,); got {x!r}")
        (context.SetDiscreteState if self.is_discrete else context.SetContinuousState)(x)


class _FlexibleArmMethods(_ArmPorts):
    """The callbacks and accessors of `FlexibleArm_` [T], the same code for every T."""

    method: str
    _is_float: bool
    _trig: tuple[Any, Any]  # sin and cos for the scalar type
    _parameter_index: int

    def _arguments(self, context, state) -> tuple[list, Any, ParameterValues]:
        """x, u and the parameters; floats take the math module's fast path."""
        x = state.CopyToVector()
        u = self.get_input_port(0).Eval(context)[0]
        parameter = context.get_numeric_parameter(self._parameter_index)
        if self._is_float:
            return x.tolist(), float(u), ParameterValues(*parameter.value().tolist())
        return list(x), u, ParameterValues(*parameter.CopyToVector())

    def _discrete_update(self, context, discrete_state):
        x, u, params = self._arguments(context, context.get_discrete_state_vector())
        x_next = discrete_step_generic(x, u, params, self.time_step, self.method, *self._trig)
        discrete_state.get_mutable_vector().SetFromVector(np.array(x_next))

    def DoCalcTimeDerivatives(self, context, derivatives):
        x, u, params = self._arguments(context, context.get_continuous_state_vector())
        xdot = state_derivative_generic(x, u, params, *self._trig)
        derivatives.get_mutable_vector().SetFromVector(np.array(xdot))

    def get_parameters(self, context: Context) -> ArmParameters:
        """The parameters ``context`` holds (float plants); ValueError naming one out of range."""
        values = context.get_numeric_parameter(self._parameter_index).value()
        return ArmParameters.from_vector(values)

    def set_parameters(self, context: Context, params: ArmParameters | None) -> None:
        """Make the plant of ``context`` the arm with ``params`` (None: set 3)."""
        context.get_mutable_numeric_parameter(self._parameter_index).SetFromVector(
            np.array(check_params(params).as_vector())
        )

    def validate_parameters(self, context: Context) -> None:
        """Raise ValueError naming the first parameter of ``context`` out of range."""
        self.get_parameters(context)


@TemplateSystem.define("FlexibleArm_")
def FlexibleArm_(T: type) -> type:
    class Impl(_FlexibleArmMethods, LeafSystem_[T]):
        """The flexible arm plant; see the module docstring.

        Parameters
        ----------
        params : ArmParameters, optional
            Physical parameters; None means set 3.
        time_step : float
            Period of the discrete update [s]; 0 gives a continuous-time plant.
        method : {"euler", "rk4"}
            Discretization of the discrete plant (ignored when time_step == 0).

        ValueError on a negative or non-finite time_step, an unknown method or bad params.
        """

        def _construct(self, params=None, time_step=DEFAULT_DT, method="euler", converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.params = params = check_params(params)
            self.time_step = check_time_step(time_step)
            self.method = check_method(method)
            self._is_float = T is float
            self._trig = (math.sin, math.cos) if T is float else (drake_math.sin, drake_math.cos)
            defaults = BasicVector_[T](np.array([T(value) for value in params.as_vector()]))
            self._parameter_index = self.DeclareNumericParameter(defaults)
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

    return Impl


FlexibleArm = FlexibleArm_[None]


class SymbolicFlexibleArm(_ArmPorts, Diagram):
    """The discrete `FlexibleArm` in Drake's C++ blocks: no Python per step.

    `coefficient_discrete_step` (what `FlexibleArm` evaluates) on symbolic variables in a
    `SymbolicVectorSystem` "equations" whose input is [torque; the seven
    `ModelCoefficients`], supplied by a `ConstantVectorSource` "coefficients": a Context
    value defaulting to ``model_coefficients(params)`` (a `SymbolicVectorSystem` parameter
    would default to NaN), which `set_parameters` changes. Ports as on `FlexibleArm`;
    Drake's scalar conversion applies.

    Parameters
    ----------
    params : ArmParameters, optional
        The default parameters (``self.params``); None means set 3.
    time_step : float
        Period of the discrete update [s], > 0 (a continuous plant is `FlexibleArm`'s).
    method : {"euler"}
        Forward Euler only: Drake's expression evaluator repeats RK4's four nested
        evaluations without sharing (about 40 times Euler's work); use `FlexibleArm`.

    ValueError on bad params, a time_step that is not positive and finite, or a method
    other than "euler".
    """

    def __init__(
        self,
        params: ArmParameters | None = None,
        time_step: float = DEFAULT_DT,
        method: str = "euler",
    ) -> None:
        Diagram.__init__(self)
        self.params = params = check_params(params)
        self.time_step = time_step = check_time_step(time_step)
        if time_step == 0.0:
            raise ValueError("time_step must be > 0 for SymbolicFlexibleArm (use FlexibleArm)")
        self.method = check_method(method)
        if self.method != "euler":
            raise ValueError(
                f"method must be 'euler' for SymbolicFlexibleArm; got {method!r} (use FlexibleArm)"
            )
        state = [symbolic.Variable(name) for name in STATE_NAMES]
        torque = symbolic.Variable("torque")
        coefficients = [symbolic.Variable(name) for name in ModelCoefficients._fields]
        next_state = coefficient_discrete_step(
            state, torque, ModelCoefficients(*coefficients), time_step, "euler", *_SYMBOLIC_TRIG
        )
        builder = DiagramBuilder()
        equations = builder.AddNamedSystem(
            "equations",
            SymbolicVectorSystem(
                state=state,
                input=[torque, *coefficients],
                dynamics=list(next_state),
                output=state,
                time_period=time_step,
            ),
        )
        self._coefficients = builder.AddNamedSystem(
            "coefficients", ConstantVectorSource(np.array(model_coefficients(params), dtype=float))
        )
        inputs = builder.AddNamedSystem("inputs", Multiplexer([1, len(coefficients)]))
        builder.Connect(self._coefficients.get_output_port(), inputs.get_input_port(1))
        builder.Connect(inputs.get_output_port(), equations.get_input_port())
        builder.ExportInput(inputs.get_input_port(0), "torque")
        builder.ExportOutput(equations.get_output_port(), "state")
        builder.BuildInto(self)
        self.set_name("arm")

    def set_parameters(self, context: Context, params: ArmParameters | None) -> None:
        """Make the plant of ``context`` (this system's) the arm with ``params`` (None: set 3)."""
        source = self.GetMutableSubsystemContext(self._coefficients, context)
        self._coefficients.get_mutable_source_value(source).SetFromVector(
            np.array(model_coefficients(check_params(params)), dtype=float)
        )

    def get_coefficients(self, context: Context) -> ModelCoefficients:
        """The `ModelCoefficients` ``context`` (this system's) holds."""
        source = self.GetSubsystemContext(self._coefficients, context)
        return ModelCoefficients(*self._coefficients.get_source_value(source).value().tolist())

    def validate_parameters(self, context: Context) -> None:
        """Raise ValueError unless ``context`` holds coefficients of a physical arm:
        finite, a mass matrix positive definite at every angle, frictions >= 0."""
        c = self.get_coefficients(context)
        if not all(math.isfinite(value) for value in c):
            raise ValueError(f"the plant's model coefficients must be finite; got {c._asdict()}")
        if not (c.d > 0.0 and c.a * c.d - c.d * c.d - c.b * c.b > 0.0):
            raise ValueError(
                "the plant's model coefficients must give a positive definite mass matrix "
                f"(d > 0, a d - d^2 - b^2 > 0); got a={c.a!r}, b={c.b!r}, d={c.d!r}"
            )
        if c.f1 < 0.0 or c.f2 < 0.0:
            raise ValueError(f"the joint frictions must be >= 0; got f1={c.f1!r}, f2={c.f2!r}")
