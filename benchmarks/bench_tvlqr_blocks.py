"""What each block of the 26 s TVLQR closed loop costs (the 0.2 s target of a run).

The default TVLQR tracking diagram runs no Python per step, so its time is the sum of
Drake's per-step work for each block. This script builds the loop one block at a time
from the package's own systems and times each stage (26,000 steps at 1 kHz, the
equilibrium transition of the Task 2 horizon, 0.4 initial perturbation):

1. the plant alone (`SymbolicFlexibleArm`, constant torque): Drake's expression
   evaluator on the arm's equations, plus the Simulator's step;
2. + the TVLQR law fed the true state (`TimeVaryingLqrController`: a
   `TrajectoryAffineSystem`);
3. + the torque limiter and its bounds source (`add_tracking_loop` with a perfect
   sensor);
4. + the loggers: the package's tracking diagram with a perfect sensor
   (``sensor_noise=False``, what `lqr_tracking.run` builds for a run without noise);
5. + the sensor, noise off (sigma 0: the noise blocks still run): `RandomSource`, its
   hold, the scaling;
6. the same with the report's sensor noise 0.002.

Printed: the median of ``--repeats`` runs of each stage and its increment over the
previous one.

Run: .venv/bin/python benchmarks/bench_tvlqr_blocks.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from flexarm_drake.control.tracking_problem import equilibrium_transition_reference
from flexarm_drake.diagrams import lqr_tracking
from flexarm_drake.diagrams.tracking import (
    add_tracking_loop,
    perturbed_initial_state,
    simulate_tracking,
)
from flexarm_drake.systems.controllers import TimeVaryingLqrController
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


def _stage(reference, x0, gains, *, law: bool, loop: bool):
    """A run of the plant under a constant torque, the bare TVLQR law or the whole loop
    of `add_tracking_loop` (law, limiter and bounds, a perfect sensor)."""
    builder = DiagramBuilder()
    plant = SymbolicFlexibleArm(reference.params, reference.dt)
    controller = TimeVaryingLqrController(gains.K, reference.x_ref, reference.u_ref, reference.dt)
    if loop:
        add_tracking_loop(builder, reference, controller, plant=plant, sensor_noise=False)
    else:
        builder.AddSystem(plant)
        if law:
            builder.AddSystem(controller)
            builder.Connect(
                plant.get_state_output_port(), controller.GetInputPort("measured_state")
            )
            torque = controller.GetOutputPort("torque")
        else:
            source = ConstantVectorSource([reference.u_ref[0, 0]])
            torque = builder.AddSystem(source).get_output_port()
        builder.Connect(torque, plant.get_torque_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)

    def run():
        context = simulator.get_mutable_context()
        context.SetTime(0.0)
        diagram.SetDefaultContext(context)
        plant.set_state(plant.GetMyMutableContextFromRoot(context), x0)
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
        "plant alone": _stage(reference, x0, gains, law=False, loop=False),
        "+ TVLQR law": _stage(reference, x0, gains, law=True, loop=False),
        "+ torque limiter and bounds": _stage(reference, x0, gains, law=True, loop=True),
        "+ loggers (tracking diagram, perfect sensor)": lambda: simulate_tracking(perfect, x0),
        "+ sensor, noise off": lambda: simulate_tracking(tracking, x0),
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
