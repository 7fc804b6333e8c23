"""Task 4: MPC tracking of a reference trajectory, as a Drake diagram.

`build_mpc_tracking_diagram` wires an `MpcController` (condensed LTV QP solved by OSQP
through Drake's MathematicalProgram, see `flexarm_drake.mpc`) into the shared tracking
diagram (`diagrams.tracking`): reference sources, the FlexibleArm, the measurement
noise, the controller and the loggers. The input bounds (a parameter of the controller's
Context) are constraints of the QP: the torque the plant receives is the controller's
own output, projected onto the bounds, and the records show by how much OSQP missed
them. The controller's "solve_record"
output is logged with the other signals; `mpc_run_log` turns a run's log into a
`TrackingLog` whose extras hold the per-solve records (`MpcSolveRecords.as_mapping`).
Build the diagram once and run it with `simulate_mpc_tracking` for every scenario;
`run` is the one-run shortcut under the seed's disturbances.
"""

from __future__ import annotations

import dataclasses

from diagrams.tracking import (
    DEFAULT_VISUALIZATION_PERIOD,
    TrackingDiagram,
    build_tracking_diagram,
    perturbed_initial_state,
    simulate_tracking,
)
from flexarm_drake.mpc import (
    DEFAULT_HORIZON,
    CondensedTrackingQp,
    MpcController,
    records_from_log,
)
from flexarm_drake.noise import DEFAULT_PERTURBATION_GAIN, DEFAULT_SEED
from flexarm_drake.tracking import TrackingLog, as_tracking_reference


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
    meshcat=None,
    visualization_period: float = DEFAULT_VISUALIZATION_PERIOD,
) -> TrackingDiagram:
    """Build the MPC tracking diagram.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    horizon, Q, R, terminal, move_blocks, u_bounds, x_bounds, control_period,
    condensed, solver_options
        As for `flexarm_drake.mpc.MpcController` (``condensed`` reuses precomputed QP
        data across scenarios; it must belong to ``reference``).
    plant, meshcat, visualization_period
        As for `diagrams.tracking.build_tracking_diagram`.

    Returns
    -------
    TrackingDiagram
    """
    reference = as_tracking_reference(reference)
    if condensed is not None and condensed.reference is not reference:
        # Same data under another object is fine; different data is not.
        other = condensed.reference
        if other.x_ref.shape != reference.x_ref.shape or not (
            (other.x_ref == reference.x_ref).all() and (other.u_ref == reference.u_ref).all()
        ):
            raise ValueError("condensed was computed for another reference")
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
        meshcat=meshcat,
        visualization_period=visualization_period,
    )


def mpc_run_log(log: TrackingLog) -> TrackingLog:
    """``log`` with its logged "solve_record" replaced by the `MpcSolveRecords` mapping."""
    records = records_from_log(log.extras["solve_record"])
    return dataclasses.replace(log, extras=records.as_mapping())


def simulate_mpc_tracking(tracking: TrackingDiagram, x0, **conditions) -> TrackingLog:
    """`diagrams.tracking.simulate_tracking` of an MPC diagram, records in ``extras``."""
    return mpc_run_log(simulate_tracking(tracking, x0, **conditions))


def run(
    reference,
    *,
    horizon: int = DEFAULT_HORIZON,
    u_bounds=None,
    x0_noise_level: float = 0.0,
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
    x0_noise_gain: float = DEFAULT_PERTURBATION_GAIN,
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
        Prediction steps (the seed's 400).
    u_bounds : (float, float), optional
        Torque limits [N m], constraints of the QP.
    x0_noise_level, measurement_noise, seed, plant, plant_params, x0_noise_gain,
    on_progress, meshcat, visualization_period
        As for `diagrams.lqr_tracking.run`.
    Q, R, terminal, move_blocks, x_bounds, control_period, condensed, solver_options
        As for `flexarm_drake.mpc.MpcController` (None weights: the seed's MPC weights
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
    x0 = perturbed_initial_state(reference, x0_noise_level, seed=seed, gain=x0_noise_gain)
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
