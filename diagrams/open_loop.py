"""The arm driven by a given input signal, with its state logged: Task 0's diagram.

input source (constant or piecewise-constant samples) -> FlexibleArm -> VectorLogSink
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from flexarm_drake.checks import check_positive
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.plant import FlexibleArm


@dataclasses.dataclass(frozen=True)
class OpenLoopLog:
    """Logged open-loop run: times t (TT,) [s] and states x (4, TT)."""

    t: np.ndarray
    x: np.ndarray


def build_open_loop_diagram(
    torque: ArrayLike,
    *,
    params: ArmParameters | None = None,
    time_step: float = 1e-3,
    method: str = "euler",
    sample_period: float | None = None,
) -> tuple[Diagram, System, VectorLogSink]:
    """Wire a constant torque source, the FlexibleArm and a state logger.

    Parameters
    ----------
    torque : array_like, shape (1,)
        Constant torque on the first joint [N m].
    params, time_step, method
        Passed to `FlexibleArm`.
    sample_period : float, optional
        Logging period [s]; None logs the discrete plant's state once per step, and a
        continuous plant at every integrator step.

    Returns
    -------
    diagram, arm, logger
    """
    torque = np.asarray(torque, dtype=float).reshape(-1)
    if torque.shape != (1,) or not np.all(np.isfinite(torque)):
        raise ValueError(f"torque must be a finite array of shape (1,); got {torque!r}")
    builder = DiagramBuilder()
    arm = builder.AddNamedSystem("arm", FlexibleArm(params, time_step, method))
    source = builder.AddNamedSystem("torque", ConstantVectorSource(torque))
    builder.Connect(source.get_output_port(), arm.get_input_port(0))
    if sample_period is None and time_step > 0.0:
        sample_period = time_step
    if sample_period is None:
        logger = builder.AddNamedSystem("state_log", VectorLogSink(4))
    else:
        logger = builder.AddNamedSystem("state_log", VectorLogSink(4, sample_period))
    builder.Connect(arm.get_output_port(0), logger.get_input_port())
    return builder.Build(), arm, logger


def simulate_open_loop(
    x0: ArrayLike,
    torque: ArrayLike,
    duration: float,
    *,
    params: ArmParameters | None = None,
    time_step: float = 1e-3,
    method: str = "euler",
    sample_period: float | None = None,
) -> OpenLoopLog:
    """Simulate the arm from ``x0`` under a constant torque for ``duration`` seconds.

    Returns
    -------
    OpenLoopLog
        The logged times and states (the first sample is x0 at t = 0).
    """
    check_positive(duration, "duration", "a positive number of seconds")
    diagram, arm, logger = build_open_loop_diagram(
        torque, params=params, time_step=time_step, method=method, sample_period=sample_period
    )
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    arm.set_state(arm.GetMyContextFromRoot(context), x0)
    simulator.AdvanceTo(duration)
    log = logger.FindLog(context)
    return OpenLoopLog(t=log.sample_times().copy(), x=log.data().copy())
