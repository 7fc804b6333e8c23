"""Task 3: time-varying LQR tracking of a reference trajectory, as a Drake diagram.

`build_lqr_tracking_diagram` computes the TVLQR gains along the reference
(`flexarm_drake.control.lqr.tvlqr_gains`) and wires a `TimeVaryingLqrController` into the
shared tracking diagram (`flexarm_drake.diagrams.tracking`): reference sources, the FlexibleArm,
the measurement noise, the controller (its torque clipped to the input bounds of its
Context), and the loggers. Build it once and run it with
`flexarm_drake.diagrams.tracking.simulate_tracking` for every scenario; `run` is the one-run
shortcut: it builds the diagram and simulates it under the report's disturbances
(initial-state perturbation, sensor noise), returning a `TrackingLog`; a run without
sensor noise gets a diagram with a perfect sensor (no noise blocks).
"""

from __future__ import annotations

import dataclasses

from flexarm_drake.diagrams.tracking import (
    DEFAULT_VISUALIZATION_PERIOD,
    TrackingDiagram,
    build_tracking_diagram,
    perturbed_initial_state,
    simulate_tracking,
)

from flexarm_drake.checks import check_non_negative
from flexarm_drake.control.lqr import tvlqr_gains
from flexarm_drake.control.tracking_problem import TrackingLog, as_tracking_reference
from flexarm_drake.systems.controllers import AffineTvlqrController, TimeVaryingLqrController
from flexarm_drake.systems.noise import DEFAULT_PERTURBATION_GAIN, DEFAULT_SEED
from flexarm_drake.systems.plant import FlexibleArm


@dataclasses.dataclass(frozen=True)
class LqrGains:
    """TVLQR gains along a reference: K (TT, 1, 4) of u = u_ref + K dx, P (TT, 4, 4)."""

    K: object
    P: object


def compute_gains(reference, *, Q=None, R=None, QT=None) -> LqrGains:
    """TVLQR gains along ``reference`` for its own model (see `tvlqr_gains`)."""
    reference = as_tracking_reference(reference)
    K, P = tvlqr_gains(
        reference.x_ref,
        reference.u_ref,
        Q,
        R,
        QT,
        params=reference.params,
        dt=reference.dt,
        method=reference.method,
    )
    return LqrGains(K=K, P=P)


def build_lqr_tracking_diagram(
    reference,
    *,
    gains: LqrGains | None = None,
    Q=None,
    R=None,
    QT=None,
    plant=None,
    u_bounds=None,
    sensor_noise: bool = True,
    meshcat=None,
    visualization_period: float = DEFAULT_VISUALIZATION_PERIOD,
) -> TrackingDiagram:
    """Build the TVLQR tracking diagram.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
    gains : LqrGains, optional
        Precomputed gains (reused across scenarios); None computes them from Q, R, QT.
    Q, R, QT
        Weights for `tvlqr_gains` (None: the report's Q and R, the DARE terminal weight).
    u_bounds : (float, float), optional
        The controller's default torque limits [N m] (a run may set others).
    plant, sensor_noise, meshcat, visualization_period
        As for `flexarm_drake.diagrams.tracking.build_tracking_diagram`.

    Returns
    -------
    TrackingDiagram
    """
    reference = as_tracking_reference(reference)
    if gains is None:
        gains = compute_gains(reference, Q=Q, R=R, QT=QT)
    # Drake's C++ law, except beside a continuous plant: Drake asks every block of a
    # continuous diagram for time derivatives, which the stateless SymbolicVectorSystem
    # holding its bounds cannot give (it fails a check), so that diagram keeps the
    # Python block.
    controller_type = AffineTvlqrController
    if isinstance(plant, FlexibleArm) and not plant.is_discrete:
        controller_type = TimeVaryingLqrController
    controller = controller_type(
        gains.K, reference.x_ref, reference.u_ref, reference.dt, u_bounds=u_bounds
    )
    return build_tracking_diagram(
        reference,
        controller,
        plant=plant,
        sensor_noise=sensor_noise,
        meshcat=meshcat,
        visualization_period=visualization_period,
    )


def run(
    reference,
    *,
    x0_perturbation_level: float = 0.0,
    measurement_noise: float = 0.0,
    seed: int = DEFAULT_SEED,
    plant=None,
    plant_params=None,
    Q=None,
    R=None,
    QT=None,
    u_bounds=None,
    gains: LqrGains | None = None,
    x0_perturbation_gain: float = DEFAULT_PERTURBATION_GAIN,
    on_progress=None,
    meshcat=None,
    visualization_period: float = DEFAULT_VISUALIZATION_PERIOD,
) -> TrackingLog:
    """Simulate TVLQR tracking of ``reference`` over its whole duration.

    Parameters
    ----------
    reference : TrackingReference or anything `as_tracking_reference` accepts
        x_ref (4, TT), u_ref (1, TT), t (TT,), e.g. the Task 2 result.
    x0_perturbation_level : float
        Level of the report's initial-state perturbation (0, 0.2, 0.4 in the report);
        x0 = x_ref[:, 0] + `initial_state_perturbation`.
    measurement_noise : float
        Sensor noise as a fraction of max |x_ref,i| (the report's 0.002); 0 for none (the
        diagram then has a perfect sensor, ``sensor_noise=False``).
    seed : int
        Seed of both random streams (see `flexarm_drake.systems.noise`).
    plant : FlexibleArm, optional
        A fresh plant overriding the model (time_step=0 for a continuous plant); None
        simulates the reference's own discrete model.
    plant_params : ArmParameters, optional
        The simulated plant's parameters (a model mismatch); None: the plant's own.
    Q, R, QT
        Weights of the gains (None: the report's, with the DARE terminal weight).
    u_bounds : (float, float), optional
        Torque limits [N m] the controller's output is clipped to.
    gains : LqrGains, optional
        Precomputed gains; overrides Q, R, QT.
    x0_perturbation_gain : float
        The extra factor of the initial-state perturbation (the report's 2).
    on_progress : callable(t), optional
        Called with the simulated time every simulated second (for progress bars).
    meshcat, visualization_period
        Show and record the run in Meshcat, as for
        `flexarm_drake.diagrams.tracking.build_tracking_diagram` (None: no visualization).

    Returns
    -------
    TrackingLog

    Raises
    ------
    ValueError
        On a bad reference, weights, noise level, seed, plant or bounds.
    """
    reference = as_tracking_reference(reference)
    x0 = perturbed_initial_state(reference, x0_perturbation_level, seed=seed, gain=x0_perturbation_gain)
    measurement_noise = check_non_negative(measurement_noise, "measurement_noise")
    tracking = build_lqr_tracking_diagram(
        reference,
        gains=gains,
        Q=Q,
        R=R,
        QT=QT,
        plant=plant,
        u_bounds=u_bounds,
        sensor_noise=measurement_noise > 0.0,
        meshcat=meshcat,
        visualization_period=visualization_period,
    )
    return simulate_tracking(
        tracking,
        x0,
        measurement_noise=measurement_noise,
        noise_seed=seed,
        plant_params=plant_params,
        on_progress=on_progress,
    )
