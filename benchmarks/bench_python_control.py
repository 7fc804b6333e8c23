"""python-control as an anchor: the same optimal transition and the same MPC, side by side.

Trajectory: the first transition of Task 2 (theta1 from 60 to -30 deg) compressed to
``--traj-duration`` seconds (holds of a tenth of it at both ends) at a coarser
``--traj-dt`` for both solvers, with Task 2's weights, dynamics (Euler) and terminal
weight (the DARE's, from the Newton result): the package's Newton solver
(`flexarm_drake.control.newton.solve_trajectory`, median of ``--repeats`` solves after a
warm-up) against python-control's ``solve_optimal_trajectory`` (shooting, its default
for a discrete system; scipy's default minimizer, BFGS with finite-difference
gradients; one solve). python-control's model is `arm_iosystem` interconnected with a
sample counter, so that its time-invariant cost can read the desired x_des[k], u_des[k].
Both start from the report's initial guess (the constant u_des[0]); both solutions are
scored by the same cost function and the same dynamics-constraint check.

MPC: Task 4's setting (the Task 2 trajectory at 1 kHz, the MPC weights, the TVLQR
cost-to-go as terminal weight, bounds [-30, 60] N m, the 0.4 initial perturbation)
with a ``--mpc-horizon``-step horizon over the first ``--mpc-steps`` samples. python-
control's MPC (``OptimalControlProblem.create_mpc_iosystem``, what
``create_mpc_iosystem`` returns; SLSQP) plans on the same prediction model as ours, the
reference's linearization, written as a python-control system with a sample counter;
the closed loop with `arm_iosystem` is simulated by ``input_output_response``. Ours is
the study's MPC with one move block per step (``move_blocks = horizon``: the unblocked
QP, the exact MPC's problem) in the Drake tracking diagram with a perfect sensor;
its wall time is the window's simulation after a warm-up run, its one-time
condensing is reported apart.

Prints one markdown table per part with the ratio python-control / ours of each pair,
all measured in this one run. Takes minutes (python-control's solves); ``--quick`` is a
smoke run of seconds on tiny problems.

Usage: ``python benchmarks/bench_python_control.py [--quick]``.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings

import control
import control.optimal as opt
import numpy as np

from flexarm_drake.control import newton
from flexarm_drake.control.iosys import arm_iosystem
from flexarm_drake.control.mpc_qp import extend_last, horizon_linearization
from flexarm_drake.control.tracking_problem import (
    STATE_NAMES,
    as_tracking_reference,
    default_weights,
)
from flexarm_drake.model.dynamics import discrete_dynamics
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.trajectories import build_problem, load_or_compute, problem_settings

TRANSITION_DEG = (60.0, 60.0, -30.0, -30.0)  # Task 2's first transition, with holds
U_BOUNDS = (-30.0, 60.0)
LEVEL = 0.4


def _clock(dt: float) -> control.NonlinearIOSystem:
    """A sample counter k[j+1] = k[j] + 1 (output k), for costs that vary with time."""
    return control.NonlinearIOSystem(
        lambda t, k, u, params: k + 1.0,
        lambda t, k, u, params: k,
        inputs=0,
        states=["k"],
        outputs=["k"],
        dt=dt,
        name="clock",
    )


def _sample(z: np.ndarray, last: int) -> int:
    return min(int(round(z[-1])), last)


def _max_dynamics_violation(x, u, x0, params, dt, method) -> float:
    """max |x[k+1] - f(x[k], u[k])| and |x[0] - x0| over the trajectory."""
    steps = discrete_dynamics(x[:, :-1], u[:, :-1], params, dt, method) - x[:, 1:]
    return float(max(np.abs(steps).max(), np.abs(x[:, 0] - x0).max()))


def _trajectory_cost(x, u, x_des, u_des, Q, R, QT) -> float:
    """The Newton solver's J: sum_{k<TT-1} 1/2 (e'Qe + e_u'R e_u) + 1/2 e_T' QT e_T."""
    e, e_u = x - x_des, u - u_des
    stage = np.einsum("ik,ij,jk->", e[:, :-1], Q, e[:, :-1])
    stage += np.einsum("ik,ij,jk->", e_u[:, :-1], R, e_u[:, :-1])
    return float(0.5 * (stage + e[:, -1] @ QT @ e[:, -1]))


def trajectory_part(dt: float, duration: float, repeats: int) -> dict:
    """Solve the short transition with both solvers; their measurements."""
    params = ArmParameters()
    knot_times = (0.0, 0.1 * duration, 0.9 * duration, duration)
    settings = problem_settings(
        "task2",
        params,
        {"theta1_knots_deg": TRANSITION_DEG, "knot_times_s": knot_times, "dt_s": dt},
    )
    settings["line_search_curve_samples"] = 0
    reference, arguments = build_problem(settings)
    x_des, u_des = reference.x, reference.u
    steps = x_des.shape[1]
    newton.solve_trajectory(x_des[:, :5], u_des[:, :5], **arguments)  # numba's cache load
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = newton.solve_trajectory(x_des, u_des, **arguments, keep_iterates=False)
        times.append(time.perf_counter() - start)
    Q, R, QT = arguments["Q"], arguments["R"], result.QT

    model = control.interconnect(
        [arm_iosystem(params, dt, arguments["method"]), _clock(dt)],
        inplist=["torque"],
        outlist=[*(f"arm.{name}" for name in STATE_NAMES), "clock.k"],
        dt=dt,
        name="arm_with_clock",
    )
    last = steps - 1

    def stage_cost(z, u):
        k = _sample(z, last)
        e, e_u = z[:4] - x_des[:, k], u - u_des[:, k]
        return 0.5 * (e @ Q @ e + e_u @ R @ e_u)

    def terminal_cost(z, u):
        e = z[:4] - x_des[:, last]
        return 0.5 * e @ QT @ e

    x0 = x_des[:, 0]
    start = time.perf_counter()
    with warnings.catch_warnings():  # its "unable to solve" warning: the status says it
        warnings.simplefilter("ignore")
        solution = opt.solve_optimal_trajectory(
            model,
            reference.t,
            np.append(x0, 0.0),
            stage_cost,
            terminal_cost=terminal_cost,
            initial_guess=np.full((1, steps), u_des[0, 0]),
            print_summary=False,
        )
    pc_time = time.perf_counter() - start
    x_pc = np.asarray(solution.states)[:4].reshape(4, steps)
    u_pc = np.asarray(solution.inputs).reshape(1, steps).copy()
    u_pc[:, -1] = u_des[:, -1]  # drives no step and has no cost (as Newton's)
    check = dict(x0=x0, params=params, dt=dt, method=arguments["method"])
    return {
        "steps": steps,
        "dt": dt,
        "duration": duration,
        "newton": {
            "time": statistics.median(times),
            "cost": _trajectory_cost(result.x, result.u, x_des, u_des, Q, R, QT),
            "iterations": result.iterations,
            "evaluations": None,
            "violation": _max_dynamics_violation(result.x, result.u, **check),
            "status": result.status,
        },
        "python-control": {
            "time": pc_time,
            "cost": _trajectory_cost(x_pc, u_pc, x_des, u_des, Q, R, QT),
            "iterations": int(solution.nit),
            "evaluations": int(solution.nfev),
            "violation": _max_dynamics_violation(x_pc, u_pc, **check),
            "status": f"success {solution.success}: {solution.message}",
        },
        "max_du": float(np.abs(u_pc[0, :-1] - result.u[0, :-1]).max()),
    }


def _python_control_mpc(reference, horizon: int, Q, R):
    """python-control's MPC on the reference's linearization; (its system, its problem)."""
    A, B, terminal_weights, _ = horizon_linearization(reference, horizon, Q, R, "lqr", None)
    x_ref = extend_last(np.asarray(reference.x_ref.T), horizon + 1)
    u_ref = extend_last(np.asarray(reference.u_ref[0]), horizon)
    r = float(R[0, 0])

    def update(t, z, u, params):
        # x[j+1] = x_ref[k+1] + A_k (x - x_ref[k]) + B_k (u - u_ref[k]): our QP's model.
        k = int(round(z[4]))
        x = x_ref[k + 1] + A[k] @ (z[:4] - x_ref[k]) + B[k] * (u[0] - u_ref[k])
        return np.append(x, z[4] + 1.0)

    def stage_cost(z, u):
        k = int(round(z[4]))
        e, e_u = z[:4] - x_ref[k], u[0] - u_ref[k]
        return e @ Q @ e + r * e_u * e_u

    def terminal_cost(z, u):
        # At the horizon's end k = start + N; the weight is that of the start sample.
        k = int(round(z[4]))
        e = z[:4] - x_ref[k]
        return e @ terminal_weights[k - horizon] @ e

    inputs = [*STATE_NAMES, "k"]
    model = control.NonlinearIOSystem(
        update,
        None,
        inputs=["torque"],
        states=inputs,
        outputs=inputs,
        dt=reference.dt,
        name="model",
    )
    problem = opt.OptimalControlProblem(
        model,
        np.arange(horizon + 1) * reference.dt,
        stage_cost,
        trajectory_constraints=[opt.input_range_constraint(model, [U_BOUNDS[0]], [U_BOUNDS[1]])],
        terminal_cost=terminal_cost,
    )
    solves = {"count": 0, "iterations": []}
    solve = problem.compute_trajectory

    def counted_solve(*args, **kwargs):
        result = solve(*args, **kwargs)
        solves["count"] += 1
        solves["iterations"].append(int(result.nit))
        return result

    problem.compute_trajectory = counted_solve  # counts the solves create_mpc_iosystem makes
    controller = problem.create_mpc_iosystem(inputs=inputs, outputs=["torque"], name="mpc")
    return controller, solves, u_ref


def mpc_part(horizon: int, num_steps: int) -> dict:
    """Run both MPCs over the first samples from the 0.4 perturbation; their measurements."""
    from flexarm_drake.diagrams import mpc_tracking
    from flexarm_drake.diagrams.tracking import perturbed_initial_state

    with tempfile.TemporaryDirectory() as scratch:
        stored = load_or_compute("task2", scratch, params=ArmParameters())
    full = as_tracking_reference(stored)
    # The window plus a horizon beyond it: both plan along the same samples.
    reference = full.truncated((num_steps + horizon + 1) * full.dt)
    Q, R = default_weights("mpc")
    x0 = perturbed_initial_state(full, LEVEL)  # the study's: scaled by the whole run
    dt = reference.dt

    controller, solves, u_ref = _python_control_mpc(reference, horizon, Q, R)
    loop = control.interconnect(
        [arm_iosystem(reference.params, dt, reference.method), _clock(dt), controller],
        inplist=[],
        outlist=[*(f"arm.{name}" for name in STATE_NAMES), "mpc.torque"],
        dt=dt,
        name="mpc_loop",
    )
    # The MPC's state is its last plan: start from u_ref[0 .. N].
    initial = np.concatenate([x0, [0.0], u_ref[: horizon + 1]])
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        response = control.input_output_response(loop, reference.t[:num_steps], X0=initial)
    pc_time = time.perf_counter() - start
    x_pc, u_pc = response.outputs[:4], response.outputs[4:5]

    start = time.perf_counter()
    tracking = mpc_tracking.build_mpc_tracking_diagram(
        reference,
        horizon=horizon,
        move_blocks=horizon,
        Q=Q,
        R=R,
        u_bounds=U_BOUNDS,
        sensor_noise=False,
    )
    build_time = time.perf_counter() - start
    mpc_tracking.simulate_mpc_tracking(tracking, x0, num_samples=num_steps)  # warm-up
    log = mpc_tracking.simulate_mpc_tracking(tracking, x0, num_samples=num_steps)

    x_ref = reference.x_ref[:, :num_steps]

    def tracking_cost(x):
        e = x - x_ref
        return float(np.einsum("ik,ij,jk->", e, Q, e) * dt)

    def violation(u):
        return float(max(0.0, (u - U_BOUNDS[1]).max(), (U_BOUNDS[0] - u).max()))

    qp_violation = np.nan_to_num(log.extras["qp_bound_violation"][:num_steps])
    return {
        "horizon": horizon,
        "steps": num_steps,
        "dt": dt,
        "python-control": {
            "per_step": pc_time / num_steps,
            "cost": tracking_cost(x_pc),
            "violation": violation(u_pc),
            "solves_per_step": solves["count"] / num_steps,
            "iterations": statistics.median(solves["iterations"]),
            "iterations_max": max(solves["iterations"]),
        },
        "ours": {
            "per_step": log.wall_time_s / num_steps,
            "cost": tracking_cost(log.x),
            "violation": violation(log.u),
            "qp_violation": float(qp_violation.max()),
            "build": build_time,
            "qp_solves": int(np.count_nonzero(log.extras["iterations"][:num_steps] > 0)),
        },
        "max_u": float(max(u_pc.max(), log.u.max())),
        "max_du": float(np.abs(u_pc - log.u).max()),
    }


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.3g}" if b else "—"


def print_trajectory_table(t: dict) -> None:
    n, p = t["newton"], t["python-control"]
    print(
        f"\nOptimal transition 60 -> -30 deg in {t['duration']:g} s at dt = {t['dt']:g} s "
        f"({t['steps']} samples)\n"
    )
    print("| what | Newton (ours) | python-control | python-control / ours |")
    print("| --- | --- | --- | --- |")
    print(
        f"| wall time [s] | {n['time']:.3g} | {p['time']:.3g} | {_ratio(p['time'], n['time'])} |"
    )
    print(f"| cost J | {n['cost']:.10g} | {p['cost']:.10g} | {p['cost'] / n['cost']:.10f} |")
    print(
        f"| iterations | {n['iterations']} | {p['iterations']} | "
        f"{_ratio(p['iterations'], n['iterations'])} |"
    )
    print(f"| cost evaluations | — | {p['evaluations']} | — |")
    print(f"| max dynamics violation | {n['violation']:.1e} | {p['violation']:.1e} | — |")
    print(f"| max input difference [N m] | — | {t['max_du']:.2g} | — |")
    print(f"\nNewton: {n['status']}\npython-control: {p['status']}")


def print_mpc_table(m: dict) -> None:
    p, o = m["python-control"], m["ours"]
    print(
        f"\nMPC, {m['horizon']}-step horizon, first {m['steps']} samples at dt = "
        f"{m['dt']:g} s from the {LEVEL:g} perturbation, bounds {list(U_BOUNDS)} N m\n"
    )
    print("| what | ours (move_blocks = horizon) | python-control | python-control / ours |")
    print("| --- | --- | --- | --- |")
    print(
        f"| wall time per step [ms] | {o['per_step'] * 1e3:.3g} | {p['per_step'] * 1e3:.4g} | "
        f"{_ratio(p['per_step'], o['per_step'])} |"
    )
    print(
        f"| tracking cost sum(e'Qe dt) | {o['cost']:.6g} | {p['cost']:.6g} | "
        f"{p['cost'] / o['cost']:.4f} |"
    )
    print(f"| max bound violation [N m] | {o['violation']:.2g} | {p['violation']:.2g} | — |")
    per_solve = p["per_step"] / p["solves_per_step"]
    print(
        f"| wall time per solve [ms] | {o['per_step'] * 1e3:.3g} | {per_solve * 1e3:.4g} | "
        f"{_ratio(per_solve, o['per_step'])} |"
    )
    print(f"| solves per step | 1 | {p['solves_per_step']:.3g} | — |")
    print(
        f"| SLSQP iterations per solve, median (max) | — | {p['iterations']:g} "
        f"({p['iterations_max']}) | — |"
    )
    print(
        f"\nours: diagram build with condensing {o['build']:.2f} s; {o['qp_solves']} QP "
        f"solves (the rest unconstrained optima); QP bound violation before the "
        f"projection {o['qp_violation']:.2g} N m.\nlargest torque {m['max_u']:.2f} N m; "
        f"largest torque difference between the two {m['max_du']:.2g} N m"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smoke run on tiny problems")
    parser.add_argument("--traj-dt", type=float, default=0.05, help="[s] (default 0.05)")
    parser.add_argument("--traj-duration", type=float, default=2.0, help="[s] (default 2)")
    parser.add_argument("--mpc-horizon", type=int, default=20, help="steps (default 20)")
    parser.add_argument("--mpc-steps", type=int, default=20, help="samples (default 20)")
    parser.add_argument("--repeats", type=int, default=5, help="Newton solves (median)")
    args = parser.parse_args()
    if args.quick:
        args.traj_dt, args.traj_duration, args.mpc_horizon, args.mpc_steps = 0.1, 1.0, 5, 3
    print(f"python-control {control.__version__}")
    print_trajectory_table(trajectory_part(args.traj_dt, args.traj_duration, args.repeats))
    print_mpc_table(mpc_part(args.mpc_horizon, args.mpc_steps))


if __name__ == "__main__":
    main()
