"""Task 4: MPC tracking of a reference trajectory, as a Drake diagram.

`build_mpc_tracking_diagram` wires an `MpcController` (condensed LTV QP solved by OSQP
through Drake's MathematicalProgram, see `flexarm_drake.systems.mpc`) into the shared tracking
diagram (`flexarm_drake.diagrams.tracking`): reference sources, the FlexibleArm, the measurement
noise, the controller and the loggers. The input bounds (a parameter of the controller's
Context) are constraints of the QP: the torque the plant receives is the controller's
own output, projected onto the bounds, and the records show by how much OSQP missed
them. The controller's "solve_record"
output is logged with the other signals; `mpc_run_log` turns a run's log into a
`TrackingLog` whose extras hold the per-solve records (`MpcSolveRecords.as_mapping`).
Build the diagram once and run it with `simulate_mpc_tracking` for every scenario;
`run` is the one-run shortcut under the report's disturbances (without sensor noise, on
a diagram with a perfect sensor).

`build_exact_mpc_tracking_diagram` wires the exact, unblocked MPC
(`flexarm_drake.systems.mpc_exact.ExactMpcController`, the sparse QP solved by Clarabel) into
the same diagram; its records have the same layout. Exact solves cost milliseconds, so
`simulate_mpc_window` runs a diagram over the first samples of its reference only (the
controller still sees the whole reference, so the law is the one of the full run).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from flexarm_drake.diagrams.tracking import (
    DEFAULT_VISUALIZATION_PERIOD,
    TrackingDiagram,
    build_tracking_diagram,
    perturbed_initial_state,
    set_run_conditions,
    simulate_tracking,
    validate_run_conditions,
)
from pydrake.systems.analysis import Simulator

from flexarm_drake.checks import check_non_negative
from flexarm_drake.control.mpc_qp import DEFAULT_HORIZON, CondensedTrackingQp
from flexarm_drake.control.tracking_problem import TrackingLog, as_tracking_reference
from flexarm_drake.model.dynamics import NUM_STATES
from flexarm_drake.systems.mpc import MpcController, records_from_log
from flexarm_drake.systems.mpc_exact import ExactMpcController, ExactTrackingQp
from flexarm_drake.systems.noise import DEFAULT_PERTURBATION_GAIN, DEFAULT_SEED


def _check_same_reference(other, reference, what: str) -> None:
    """Raise ValueError unless ``other`` holds ``reference``'s data (the same object or
    equal arrays: precomputed data may come with another copy of the reference)."""
    if other is reference:
        return
    if other.x_ref.shape != reference.x_ref.shape or not (
        (other.x_ref == reference.x_ref).all() and (other.u_ref == reference.u_ref).all()
    ):
        raise ValueError(f"{what} for another reference")


def build_mpc_tracking_diagram(
    reference,
    *,
    horizon: int = DEFAULT_HORIZON,
    u_bounds=None,
    x_bounds=None,
    Q=None,
    R=None,
    terminal="lqr",
    move_blocks=None,
    control_period=None,
    condensed: CondensedTrackingQp | None = None,
    solver_options=None,
    plant=None,
    sensor_noise: bool = True,
    meshcat=None,
    visualization_period: float = DEFAULT_VISUALIZATION_PERIOD,
) -> TrackingDiagram:
    """Build the MPC tracking diagram.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    horizon, Q, R, terminal, move_blocks, u_bounds, x_bounds, control_period,
    condensed, solver_options
        As for `flexarm_drake.systems.mpc.MpcController` (``condensed`` reuses precomputed QP
        data across scenarios; it must belong to ``reference``).
    plant, sensor_noise, meshcat, visualization_period
        As for `flexarm_drake.diagrams.tracking.build_tracking_diagram`.

    Returns
    -------
    TrackingDiagram
    """
    reference = as_tracking_reference(reference)
    if condensed is not None:
        _check_same_reference(condensed.reference, reference, "condensed was computed")
    controller = MpcController(
        reference,
        horizon=horizon,
        Q=Q,
        R=R,
        terminal=terminal,
        move_blocks=move_blocks,
        u_bounds=u_bounds,
        x_bounds=x_bounds,
        control_period=control_period,
        condensed=condensed,
        solver_options=solver_options,
    )
    return build_tracking_diagram(
        reference,
        controller,
        plant=plant,
        sensor_noise=sensor_noise,
        meshcat=meshcat,
        visualization_period=visualization_period,
    )


def build_exact_mpc_tracking_diagram(
    reference,
    *,
    horizon: int = DEFAULT_HORIZON,
    u_bounds=None,
    x_bounds=None,
    Q=None,
    R=None,
    terminal="lqr",
    control_period=None,
    qp: ExactTrackingQp | None = None,
    solver_options=None,
    unconstrained_first: bool = True,
    plant=None,
) -> TrackingDiagram:
    """Build the tracking diagram of the exact (unblocked) MPC.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    horizon, u_bounds, x_bounds, Q, R, terminal, control_period, qp, solver_options,
    unconstrained_first
        As for `flexarm_drake.systems.mpc_exact.ExactMpcController` (``qp`` reuses a built
        problem; it must belong to ``reference``).
    plant
        As for `flexarm_drake.diagrams.tracking.build_tracking_diagram`.

    Returns
    -------
    TrackingDiagram

    Raises
    ------
    ValueError
        If ``qp`` belongs to another reference, or on any bad argument of the controller.
    """
    reference = as_tracking_reference(reference)
    if qp is not None:
        _check_same_reference(qp.reference, reference, "qp was built")
    controller = ExactMpcController(
        reference,
        horizon=horizon,
        Q=Q,
        R=R,
        terminal=terminal,
        u_bounds=u_bounds,
        x_bounds=x_bounds,
        control_period=control_period,
        solver_options=solver_options,
        unconstrained_first=unconstrained_first,
        qp=qp,
    )
    return build_tracking_diagram(reference, controller, plant=plant)


@dataclasses.dataclass(frozen=True)
class WindowLog:
    """The first samples of a closed-loop run (`simulate_mpc_window`).

    Attributes
    ----------
    t : numpy.ndarray, shape (K,)
    x, u, x_ref, u_ref : numpy.ndarray, shapes (4, K), (1, K), (4, K), (1, K)
        As in `flexarm_drake.control.tracking_problem.TrackingLog`, for samples k = 0 .. K - 1.
    records : MpcSolveRecords
        The controller's solve records of those samples.
    wall_time_s : float
        Wall time of the simulation [s].
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    records: object
    wall_time_s: float


def simulate_mpc_window(tracking: TrackingDiagram, x0, num_samples: int, **conditions):
    """Simulate an MPC tracking diagram over its first ``num_samples`` samples only.

    Parameters
    ----------
    tracking : TrackingDiagram
        An MPC diagram (blocked or exact); its controller plans along the whole
        reference, so the samples are those of a full run.
    x0 : array_like, shape (4,)
    num_samples : int
        K, 1 <= K <= TT: samples k = 0 .. K - 1 are simulated and returned.
    **conditions
        ``measurement_noise``, ``noise_seed``, ``plant_params``, ``u_bounds`` as for
        `flexarm_drake.diagrams.tracking.set_run_conditions`.

    Returns
    -------
    WindowLog

    Raises
    ------
    ValueError
        On a bad ``num_samples`` or run condition.
    FloatingPointError
        If the state became non-finite.
    """
    steps = tracking.reference.num_steps
    if isinstance(num_samples, bool) or not isinstance(num_samples, (int, np.integer)):
        raise ValueError(f"num_samples must be an integer in [1, {steps}]; got {num_samples!r}")
    if not 1 <= num_samples <= steps:
        raise ValueError(f"num_samples must be in [1, {steps}]; got {num_samples}")
    simulator = Simulator(tracking.diagram)
    context = simulator.get_mutable_context()
    set_run_conditions(tracking, context, x0, **conditions)
    validate_run_conditions(tracking, context)
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(tracking.reference.t[num_samples - 1])
    wall_time = time.perf_counter() - start
    data = {
        name: logger.FindLog(context).data()[:, :num_samples].copy()
        for name, logger in tracking.loggers.items()
    }
    signals = data["signals"]  # [x; x_meas; u], see build_tracking_diagram
    if signals.shape[1] != num_samples:
        raise RuntimeError(f"expected {num_samples} logged samples, got {signals.shape[1]}")
    x = signals[:NUM_STATES]
    if not np.all(np.isfinite(x)):
        raise FloatingPointError("the closed loop diverged to a non-finite state")
    return WindowLog(
        t=tracking.reference.t[:num_samples].copy(),
        x=x,
        u=signals[2 * NUM_STATES :],
        x_ref=tracking.reference.x_ref[:, :num_samples].copy(),
        u_ref=tracking.reference.u_ref[:, :num_samples].copy(),
        records=records_from_log(data["solve_record"]),
        wall_time_s=wall_time,
    )


def mpc_run_log(log: TrackingLog) -> TrackingLog:
    """``log`` with its logged "solve_record" replaced by the `MpcSolveRecords` mapping."""
    records = records_from_log(log.extras["solve_record"])
    return dataclasses.replace(log, extras=records.as_mapping())


def simulate_mpc_tracking(tracking: TrackingDiagram, x0, **conditions) -> TrackingLog:
    """`flexarm_drake.diagrams.tracking.simulate_tracking` of an MPC diagram, records in
    ``extras``."""
    return mpc_run_log(simulate_tracking(tracking, x0, **conditions))


def run(
    reference,
    *,
    horizon: int = DEFAULT_HORIZON,
    u_bounds=None,
    x0_perturbation_level: float = 0.0,
    measurement_noise: float = 0.0,
    seed: int = DEFAULT_SEED,
    plant=None,
    plant_params=None,
    Q=None,
    R=None,
    terminal="lqr",
    move_blocks=None,
    x_bounds=None,
    control_period=None,
    condensed: CondensedTrackingQp | None = None,
    solver_options=None,
    x0_perturbation_gain: float = DEFAULT_PERTURBATION_GAIN,
    on_progress=None,
    meshcat=None,
    visualization_period: float = DEFAULT_VISUALIZATION_PERIOD,
) -> TrackingLog:
    """Simulate MPC tracking of ``reference`` over its whole duration.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
        x_ref (4, TT), u_ref (1, TT), t (TT,), e.g. the Task 2 result.
    horizon : int
        Prediction steps (the report's 400).
    u_bounds : (float, float), optional
        Torque limits [N m], constraints of the QP.
    x0_perturbation_level, measurement_noise, seed, plant, plant_params, x0_perturbation_gain,
    on_progress, meshcat, visualization_period
        As for `flexarm_drake.diagrams.lqr_tracking.run`.
    Q, R, terminal, move_blocks, x_bounds, control_period, condensed, solver_options
        As for `flexarm_drake.systems.mpc.MpcController` (None weights: the report's MPC weights
        Q = diag(16, 16, 6, 6), R = 1e-4).

    Returns
    -------
    TrackingLog
        ``extras`` holds the `MpcSolveRecords` arrays by name and their ``summary``.

    Raises
    ------
    ValueError
        On a bad reference, weights, horizon, bounds, noise level, seed or plant.
    """
    reference = as_tracking_reference(reference)
    x0 = perturbed_initial_state(reference, x0_perturbation_level, seed=seed, gain=x0_perturbation_gain)
    measurement_noise = check_non_negative(measurement_noise, "measurement_noise")
    tracking = build_mpc_tracking_diagram(
        reference,
        horizon=horizon,
        u_bounds=u_bounds,
        x_bounds=x_bounds,
        Q=Q,
        R=R,
        terminal=terminal,
        move_blocks=move_blocks,
        control_period=control_period,
        condensed=condensed,
        solver_options=solver_options,
        plant=plant,
        sensor_noise=measurement_noise > 0.0,
        meshcat=meshcat,
        visualization_period=visualization_period,
    )
    return simulate_mpc_tracking(
        tracking,
        x0,
        measurement_noise=measurement_noise,
        noise_seed=seed,
        plant_params=plant_params,
        on_progress=on_progress,
    )
