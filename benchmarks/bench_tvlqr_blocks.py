"""What each block of the 26 s TVLQR closed loop costs (issue 13's 0.2 s target).

The default TVLQR tracking diagram runs no Python per step, so its time is the sum of
Drake's per-step work for each block. This script builds the loop one block at a time
from the package's own systems and times each stage (26,000 steps at 1 kHz, the
equilibrium transition of the Task 2 horizon, 0.4 initial perturbation):

1. the plant alone (`SymbolicFlexibleArm`, constant torque): Drake's expression
   evaluator on the arm's equations, plus the Simulator's step;
2. + the TVLQR controller fed the true state (`AffineTvlqrController`: a
   `TrajectoryAffineSystem` law and a `SymbolicVectorSystem` clip, a nested diagram);
3. + the loop's logger (`Multiplexer` [x; x_meas; u] into a `VectorLogSink`);
4. the package's tracking diagram with a perfect sensor (``sensor_noise=False``: what
   `lqr_tracking.run` builds for a run without sensor noise);
5. the package's tracking diagram with its sensor, noise off (sigma 0: the noise blocks
   still run);
6. the same with the report's sensor noise 0.002.

Printed: the median of ``--repeats`` runs of each stage and its increment over the
previous one. Stage 5's increment is the measurement noise chain (`RandomSource`, its
hold, the scaling, a nested diagram).

Run: .venv/bin/python benchmarks/bench_tvlqr_blocks.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from flexarm_drake.diagrams import lqr_tracking
from flexarm_drake.diagrams.tracking import perturbed_initial_state, simulate_tracking
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LogVectorOutput,
    Multiplexer,
)

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.systems.controllers import AffineTvlqrController
from flexarm_drake.systems.plant import SymbolicFlexibleArm

TARGET_S = 0.2


def _median_of(run, repeats: int) -> float:
    run()  # warm-up
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        walls.append(time.perf_counter() - start)
    return float(np.median(walls))


def _stage(reference, x0, gains, *, controlled: bool, logger: bool):
    """A run of the plant under the TVLQR controller (or a constant torque), with or
    without the loop's logger."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(SymbolicFlexibleArm(reference.params, reference.dt))
    controller = AffineTvlqrController(gains.K, reference.x_ref, reference.u_ref, reference.dt)
    if not controlled:
        torque = builder.AddSystem(ConstantVectorSource([reference.u_ref[0, 0]])).get_output_port()
    else:
        builder.AddSystem(controller)
        builder.Connect(plant.get_state_output_port(), controller.get_input_port(0))
        torque = controller.get_output_port(0)
    builder.Connect(torque, plant.get_torque_input_port())
    if logger:
        signals = builder.AddSystem(Multiplexer([4, 4, 1]))
        builder.Connect(plant.get_state_output_port(), signals.get_input_port(0))
        builder.Connect(plant.get_state_output_port(), signals.get_input_port(1))
        builder.Connect(torque, signals.get_input_port(2))
        log = LogVectorOutput(signals.get_output_port(), builder, reference.dt)
    diagram = builder.Build()
    simulator = Simulator(diagram)

    def run():
        context = simulator.get_mutable_context()
        context.SetTime(0.0)
        diagram.SetDefaultContext(context)
        if logger:
            log.FindMutableLog(context).Clear()
        plant_context = plant.GetMyMutableContextFromRoot(context)
        plant.set_parameters(plant_context)
        plant.set_state(plant_context, x0)
        if controlled:
            controller.set_input_bounds(controller.GetMyMutableContextFromRoot(context), None)
        simulator.Initialize()
        simulator.AdvanceTo(reference.t[-1])

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")

    reference = equilibrium_transition_reference()
    x0 = perturbed_initial_state(reference, 0.4)
    gains = lqr_tracking.compute_gains(reference)
    tracking = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains)
    perfect = lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains, sensor_noise=False)
    stages = {
        "plant alone": _stage(reference, x0, gains, controlled=False, logger=False),
        "+ TVLQR controller (law and limits)": _stage(
            reference, x0, gains, controlled=True, logger=False
        ),
        "+ loop logger": _stage(reference, x0, gains, controlled=True, logger=True),
        "tracking diagram, perfect sensor": lambda: simulate_tracking(perfect, x0),
        "tracking diagram with sensor, noise off": lambda: simulate_tracking(tracking, x0),
        "tracking diagram, noise 0.002": lambda: simulate_tracking(
            tracking, x0, measurement_noise=0.002
        ),
    }
    print(f"26 s TVLQR loop ({reference.num_steps} steps), medians of {args.repeats} runs")
    print(f"{'stage':44s}{'time [s]':>10s}{'increment':>11s}")
    previous = 0.0
    for name, run in stages.items():
        wall = _median_of(run, args.repeats)
        print(f"{name:44s}{wall:10.3f}{wall - previous:+11.3f}")
        previous = wall
    print(f"target: one 26 s TVLQR closed loop <= {TARGET_S} s")


if __name__ == "__main__":
    main()
