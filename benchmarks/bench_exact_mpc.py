"""Time and size the exact (unblocked) MPC against the blocked one.

Setting: Task 4's (`mpc_setting`).
Printed:

- per-solve wall time of the exact sparse QP (`ExactTrackingQp`, Clarabel, the
  certificate off so every solve is a QP) at states along the first ``--window`` s of
  the blocked closed loop, beside the blocked condensed QP (`MpcController`, OSQP,
  16 blocks) at the same states: medians and p99 over the samples, Clarabel
  iterations;
- the closed-loop window of each (`mpc_tracking.simulate_mpc_tracking`, ``num_samples``):
  wall time, number of Clarabel solves (the rest certified unconstrained);
- memory: the exact program and its data along the reference against the condensed
  precompute (TT nb^2 Hessians), and what an unblocked condensed precompute would need.

Run: .venv/bin/python benchmarks/bench_exact_mpc.py [--window 0.3] [--out outputs]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from mpc_setting import HORIZON, LEVEL, U_BOUNDS, load_reference

from flexarm_drake.control.exact_qp import ExactTrackingQp
from flexarm_drake.control.mpc_qp import condense_tracking_qp
from flexarm_drake.diagrams import mpc_tracking
from flexarm_drake.diagrams.tracking import perturbed_initial_state
from flexarm_drake.systems.mpc import MpcController


def blocked_solve_time(controller, k: int, x: np.ndarray) -> float:
    """Wall time of one blocked solve (no warm start: a fresh context) [s]."""
    context = controller.CreateDefaultContext()
    context.SetTime(k * controller.dt)
    controller.GetInputPort("measured_state").FixValue(context, x)
    controller.GetInputPort("u_bounds").FixValue(context, U_BOUNDS)
    return float(controller.GetOutputPort("solve_record").Eval(context)[1])


def condensed_bytes(condensed) -> int:
    arrays = (
        condensed.hessians,
        condensed.linear_maps,
        condensed.variable_scales,
        condensed.terminal_weights,
        condensed.A,
        condensed.B,
        condensed.u_ref_extended,
    )
    return int(sum(array.nbytes for array in arrays))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window", type=float, default=0.3, help="closed-loop window [s]")
    parser.add_argument("--samples", type=int, default=40, help="states timed open loop")
    parser.add_argument("--out", type=Path, default=Path("outputs"))
    args = parser.parse_args()

    reference, name = load_reference(args.out)
    print(f"reference: {name}, {reference.num_steps} samples, dt {reference.dt:g} s")
    start = time.perf_counter()
    condensed = condense_tracking_qp(reference, horizon=HORIZON)
    condense_time = time.perf_counter() - start
    start = time.perf_counter()
    exact_qp = ExactTrackingQp(reference, horizon=HORIZON, unconstrained_first=False)
    certified_qp = ExactTrackingQp(reference, horizon=HORIZON)
    build_time = (time.perf_counter() - start) / 2
    certified_qp.solve(0, reference.x_ref[:, 0])  # compile (or load) the Riccati kernel

    samples = max(2, round(args.window / reference.dt))
    x0 = perturbed_initial_state(reference, LEVEL)
    blocked_diagram = mpc_tracking.build_mpc_tracking_diagram(
        reference, precomputed=condensed, u_bounds=U_BOUNDS
    )
    exact_diagram = mpc_tracking.build_mpc_tracking_diagram(
        reference, exact=True, precomputed=certified_qp, u_bounds=U_BOUNDS
    )
    blocked = mpc_tracking.simulate_mpc_tracking(blocked_diagram, x0, num_samples=samples)
    exact = mpc_tracking.simulate_mpc_tracking(exact_diagram, x0, num_samples=samples)

    controller = MpcController(condensed=condensed)
    exact_times, iterations, blocked_times = [], [], []
    for k in np.linspace(0, samples - 1, min(args.samples, samples)).astype(int):
        x = blocked.x[:, k]
        solution = exact_qp.solve(int(k), x, U_BOUNDS)
        exact_times.append(solution.solve_time_s)
        iterations.append(solution.iterations)
        blocked_times.append(blocked_solve_time(controller, int(k), x))
    exact_times, blocked_times = np.array(exact_times), np.array(blocked_times)

    def ms(values, q):
        return np.percentile(values, q) * 1e3

    print(f"\nper solve at {exact_times.size} states of the first {args.window:g} s:")
    print(
        f"  exact sparse QP (Clarabel): median {ms(exact_times, 50):.2f} ms, p99 "
        f"{ms(exact_times, 99):.2f} ms, iterations median {np.median(iterations):g}, "
        f"max {max(iterations)}"
    )
    print(
        f"  blocked condensed QP (OSQP, {condensed.num_blocks} blocks, no warm start): median "
        f"{ms(blocked_times, 50):.3f} ms, p99 {ms(blocked_times, 99):.3f} ms"
    )
    print(f"\nclosed loop, first {samples} samples:")
    qp_solves = int(np.count_nonzero(exact.extras["iterations"] > 0))
    du = np.abs(exact.u - blocked.u)
    print(
        f"  exact: {exact.wall_time_s:.2f} s wall, {qp_solves} Clarabel solves, "
        f"{samples - qp_solves} certified unconstrained"
    )
    print(
        f"  blocked: {blocked.wall_time_s:.2f} s wall; max |u_blocked - u_exact| "
        f"{du.max():.3g} N m"
    )
    memory = exact_qp.memory_bytes()
    steps = reference.num_steps
    print("\nmemory:")
    print(
        f"  exact program {memory['program'] / 1024:.0f} KiB (independent of TT), data along "
        f"the reference {memory['reference_data'] / 1024**2:.1f} MiB; built in "
        f"{build_time:.2f} s"
    )
    print(
        f"  condensed precompute, {condensed.num_blocks} blocks: "
        f"{condensed_bytes(condensed) / 1024**2:.1f} MiB; computed in {condense_time:.2f} s"
    )
    print(
        f"  condensed precompute without blocking ({HORIZON} blocks): "
        f"{steps * HORIZON * (HORIZON + 5) * 8 / 1024**3:.1f} GiB (not built)"
    )


if __name__ == "__main__":
    main()
