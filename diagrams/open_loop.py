"""The arm under a constant torque, its state logged: Task 0's diagram.

ConstantVectorSource -> FlexibleArm -> VectorLogSink
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from flexarm_drake.checks import check_positive
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.plant import FlexibleArm


@dataclasses.dataclass(frozen=True)
class OpenLoopLog:
    """Logged open-loop run: times t (TT,) [s] and states x (4, TT)."""

    t: np.ndarray
    x: np.ndarray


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

    Parameters
    ----------
    x0 : array_like, shape (4,)
    torque : array_like, shape (1,)
        Constant torque on the first joint [N m].
    duration : float
        Simulated time [s], > 0.
    params, time_step, method
        Passed to `FlexibleArm` (time_step 0: the continuous plant).
    sample_period : float, optional
        Logging period [s]; None logs the discrete plant's state once per step, and a
        continuous plant at every integrator step.

    Returns the `OpenLoopLog` (its first sample is x0 at t = 0); raises ValueError on a
    torque that is not one finite value, a bad duration or a bad plant argument.
    """
    torque = np.asarray(torque, dtype=float).reshape(-1)
    if torque.shape != (1,) or not np.all(np.isfinite(torque)):
        raise ValueError(f"torque must be a finite array of shape (1,); got {torque!r}")
    check_positive(duration, "duration", "a positive number of seconds")
    builder = DiagramBuilder()
    arm = builder.AddNamedSystem("arm", FlexibleArm(params, time_step, method))
    source = builder.AddNamedSystem("torque", ConstantVectorSource(torque))
    builder.Connect(source.get_output_port(), arm.get_torque_input_port())
    if sample_period is None and time_step > 0.0:
        sample_period = time_step
    logger = builder.AddNamedSystem(
        "state_log", VectorLogSink(4) if sample_period is None else VectorLogSink(4, sample_period)
    )
    builder.Connect(arm.get_state_output_port(), logger.get_input_port())
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    arm.set_state(arm.GetMyMutableContextFromRoot(context), x0)
    simulator.AdvanceTo(duration)
    log = logger.FindLog(context)
    return OpenLoopLog(t=log.sample_times().copy(), x=log.data().copy())
