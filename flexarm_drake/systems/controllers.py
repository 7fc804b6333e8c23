"""The tracking controllers' interface, the torque limiter and the time-varying LQR block.

A *tracking controller* is a Drake System with input port ``"measured_state"`` (4),
output port ``"torque"`` (1, N m), no other input port but, if it plans with the limits,
``"u_bounds"`` (2, the run's (u_min, u_max)); it may have a method
``check_u_bounds(u_bounds)`` raising ValueError for limits it cannot work with. The
tracking diagram feeds "u_bounds" from Context data, logs the other outputs and puts the
`torque_limiter` behind every controller. `check_tracking_controller` lists everything a
system lacks; `as_tracking_controller` renames a stock Drake system's ports (the
"u0"/"y0" of `LinearQuadraticRegulator`'s `AffineSystem`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from pydrake import symbolic
from pydrake.math import BsplineBasis
from pydrake.systems.framework import Diagram, DiagramBuilder, InputPort, OutputPort, System
from pydrake.systems.primitives import SymbolicVectorSystem, TrajectoryAffineSystem
from pydrake.trajectories import BsplineTrajectory, PiecewisePolynomial

from flexarm_drake.checks import check_dt
from flexarm_drake.control.lqr import check_reference
from flexarm_drake.model.dynamics import NUM_INPUTS, NUM_STATES

# The ports of a tracking controller: name -> size ("u_bounds" is optional).
REQUIRED_INPUT = ("measured_state", NUM_STATES)
REQUIRED_OUTPUT = ("torque", NUM_INPUTS)
BOUNDS_INPUT = ("u_bounds", 2)


def _ports(system, kind: str) -> dict:
    count = getattr(system, f"num_{kind}_ports")()
    ports = (getattr(system, f"get_{kind}_port")(index) for index in range(count))
    return {port.get_name(): port for port in ports}


def check_tracking_controller(controller: System) -> None:
    """Raise ValueError listing everything ``controller`` lacks as a tracking controller
    (the interface of the module docstring)."""
    if not isinstance(controller, System):
        raise ValueError(
            f"controller must be a Drake System; got {type(controller).__name__} (wrap a "
            "function of the state in a LeafSystem)"
        )
    inputs, outputs = _ports(controller, "input"), _ports(controller, "output")
    problems = []
    for ports, (name, size), kind in (
        (inputs, REQUIRED_INPUT, "input"),
        (outputs, REQUIRED_OUTPUT, "output"),
        (inputs, BOUNDS_INPUT, "input"),
    ):
        if name in ports and ports[name].size() != size:
            problems.append(f"{kind} port {name!r} has size {ports[name].size()}, not {size}")
        elif name not in ports and name != BOUNDS_INPUT[0]:
            problems.append(f"no {kind} port named {name!r} (size {size})")
    others = sorted(set(inputs) - {REQUIRED_INPUT[0], BOUNDS_INPUT[0]})
    if others:
        problems.append(
            f"input ports {others} that the tracking diagram cannot connect (it feeds only "
            f"{REQUIRED_INPUT[0]!r} and {BOUNDS_INPUT[0]!r})"
        )
    if problems:
        raise ValueError(
            f"{controller.get_name() or type(controller).__name__} is not a tracking "
            f"controller: {'; '.join(problems)}. Its ports are: inputs "
            f"{sorted(inputs) or 'none'}, outputs {sorted(outputs) or 'none'} "
            "(`as_tracking_controller` renames the ports of a stock Drake system)"
        )


def _port_index(system, kind: str, port, argument: str) -> int:
    """The index of ``port`` (an index, a name or a port of ``system``)."""
    ports = _ports(system, kind)
    if isinstance(port, str):
        if port not in ports:
            raise ValueError(f"{argument}: {system.get_name()} has no {kind} port {port!r}")
        return ports[port].get_index()
    if isinstance(port, (int, np.integer)) and not isinstance(port, bool):
        if not 0 <= port < len(ports):
            raise ValueError(f"{argument}: {kind} port index {port} out of range")
        return int(port)
    return port.get_index()


def as_tracking_controller(
    system: System,
    *,
    measured_state: int | str | InputPort = 0,
    torque: int | str | OutputPort = 0,
    u_bounds: int | str | InputPort | None = None,
) -> Diagram:
    """``system`` as a tracking controller: its ports exported under the interface's names.

    Parameters
    ----------
    system : pydrake.systems.framework.System
        A fresh system (not in a diagram yet), e.g. the `AffineSystem` of Drake's
        `LinearQuadraticRegulator(plant, context, Q, R)` (input "u0": the state,
        output "y0": the torque).
    measured_state, torque : int, str or port
        The input port that reads the measured state and the output port of the torque
        (index, name or the port itself); by default the first of each.
    u_bounds : int, str or port, optional
        An input port that reads (u_min, u_max), if the system plans with the limits.

    Returns a Diagram with ports "measured_state", "torque" (and "u_bounds");
    ValueError on a port the system does not have.
    """
    if not isinstance(system, System):
        raise ValueError(f"system must be a Drake System; got {type(system).__name__}")
    measured_state = _port_index(system, "input", measured_state, "measured_state")
    torque = _port_index(system, "output", torque, "torque")
    u_bounds = None if u_bounds is None else _port_index(system, "input", u_bounds, "u_bounds")
    builder = DiagramBuilder()
    builder.AddSystem(system)
    builder.ExportInput(system.get_input_port(measured_state), REQUIRED_INPUT[0])
    if u_bounds is not None:
        builder.ExportInput(system.get_input_port(u_bounds), BOUNDS_INPUT[0])
    builder.ExportOutput(system.get_output_port(torque), REQUIRED_OUTPUT[0])
    diagram = builder.Build()
    diagram.set_name(f"{system.get_name()}_controller")
    return diagram


def torque_limiter(*, continuous: bool = False) -> SymbolicVectorSystem:
    """The actuator's saturation: input [u, u_min, u_max], output min(max(u, u_min), u_max).

    A stateless `SymbolicVectorSystem`; with ``continuous=True`` (a diagram with continuous
    state) it gets a constant state, as Drake's refuses time derivatives without one.
    """
    u, u_min, u_max = (symbolic.Variable(name) for name in ("u", "u_min", "u_max"))
    clipped = [symbolic.min(symbolic.max(u, u_min), u_max)]
    if continuous:
        unused = symbolic.Variable("unused")
        return SymbolicVectorSystem(
            state=[unused], dynamics=[0.0 * unused], input=[u, u_min, u_max], output=clipped
        )
    return SymbolicVectorSystem(input=[u, u_min, u_max], output=clipped)


def time_varying_gain(D: np.ndarray, y0: np.ndarray, dt: float) -> TrajectoryAffineSystem:
    """Drake's stateless `TrajectoryAffineSystem` y = D(t) u + y0(t), D (TT, p, q) and y0
    (TT, p, 1) held on [(k - 1/2) dt, (k + 1/2) dt) (as `flexarm_drake.systems.signals`
    holds signals), so floating-point times pick sample k; both ends are held."""
    breaks = (np.arange(D.shape[0] + 1) - 0.5) * dt
    rows, columns = D.shape[1:]
    return TrajectoryAffineSystem(
        PiecewisePolynomial(np.zeros((0, 0))),
        PiecewisePolynomial(np.zeros((0, columns))),
        PiecewisePolynomial(np.zeros((0, 1))),
        PiecewisePolynomial(np.zeros((rows, 0))),
        BsplineTrajectory(BsplineBasis(1, breaks), list(D)),
        BsplineTrajectory(BsplineBasis(1, breaks), list(y0)),
        0.0,
    )


class TimeVaryingLqrController(Diagram):
    """The tracking controller u = u_ref[k] + K[k] (x_meas - x_ref[k]) (time-varying LQR).

    Drake's stateless `TrajectoryAffineSystem` y = D(t) x + y0(t), D = K and y0 = u_ref
    - K x_ref (`time_varying_gain`); direct feedthrough at the plant's update at t_k
    gives x[k+1] = f(x[k], u[k]).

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

    Attributes ``dt`` and ``gains`` (K as a read-only (TT, 4) array) keep the arguments.
    ValueError if the shapes disagree, a value is not finite, or dt is not positive.
    """

    def __init__(self, K: ArrayLike, x_ref: ArrayLike, u_ref: ArrayLike, dt: float):
        Diagram.__init__(self)
        x_ref, u_ref = check_reference(x_ref, u_ref)
        K = np.asarray(K, dtype=float)
        steps = x_ref.shape[1]
        if K.shape != (steps, NUM_INPUTS, NUM_STATES) or not np.all(np.isfinite(K)):
            raise ValueError(
                f"K must be finite with shape ({steps}, 1, 4) to match x_ref {x_ref.shape}; "
                f"got {K.shape}"
            )
        self.dt = check_dt(dt)
        self.gains = np.ascontiguousarray(K[:, 0, :])
        self.gains.setflags(write=False)
        offsets = u_ref[0] - np.einsum("ki,ik->k", self.gains, x_ref)
        builder = DiagramBuilder()
        law = builder.AddNamedSystem(
            "tvlqr_law", time_varying_gain(K, offsets[:, None, None], self.dt)
        )
        builder.ExportInput(law.get_input_port(), REQUIRED_INPUT[0])
        builder.ExportOutput(law.get_output_port(), REQUIRED_OUTPUT[0])
        builder.BuildInto(self)
        self.set_name("tvlqr_controller")
