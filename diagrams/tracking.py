"""The closed-loop tracking diagram shared by the LQR and MPC studies (optionally shown
and recorded in Meshcat).

    x_ref, u_ref TrajectorySources ----------------------------> reference loggers
    FlexibleArm "state" -> MeasurementNoise -> controller -> [Saturation] -> [ZeroOrderHold]
          ^                                                                       |
          +------------------------------ "torque" -------------------------------+

`build_tracking_diagram` wires any controller with an input port "measured_state" and
an output port "torque" (the TVLQR block, the MPC block) to the plant, the sensor
noise, an optional input saturation, and `VectorLogSink`s of the true state, the
measured state, the applied torque and the reference, all sampled at the reference's
t_k = k dt. `simulate_tracking` runs it from a given initial state and returns a
`TrackingLog`.

Timing. A discrete plant updates at t_k (offset 0) with the torque evaluated at t_k
from its state x[k], so x[k+1] = f(x[k], u[k]) exactly as the discrete model. The
loggers publish at t_k after the update of t_{k-1}, so they record x[k] and the u[k]
the next update will apply. A continuous plant (time_step 0) gets a `ZeroOrderHold` of
period dt in front of its input, so the torque computed at t_k is held over
[t_k, t_{k+1}) as in the discrete model, and Drake's integrator does the rest.
"""

from __future__ import annotations

import dataclasses
import math
import time
import types

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    LogVectorOutput,
    Saturation,
    TrajectorySource,
    ZeroOrderHold,
)

from flexarm_drake.dynamics import NUM_INPUTS, NUM_STATES
from flexarm_drake.noise import (
    MeasurementNoise,
    check_noise_level,
    check_seed,
    initial_state_perturbation,
    measurement_noise_samples,
)
from flexarm_drake.plant import FlexibleArm
from flexarm_drake.signals import centered_hold_trajectory
from flexarm_drake.tracking import TrackingLog, TrackingReference, tracking_metrics
from flexarm_drake.visualization import ArmVisualization, add_arm_visualization

# Integrator of a continuous plant: error-controlled third-order Runge-Kutta. Its steps
# are cut at every control sample (1 ms) anyway; the accuracy keeps the error of the
# integration well below that of forward Euler, the model the controller uses.
CONTINUOUS_INTEGRATOR = "runge_kutta3"
CONTINUOUS_ACCURACY = 1e-8
# Meshcat's period for a live view [s]: an exact binary fraction, so that every publish
# time k / 32 files under frame k of a recording (Meshcat takes floor(t * fps)).
DEFAULT_VISUALIZATION_PERIOD = 1.0 / 32.0
# Simulated time between progress reports [s].
PROGRESS_CHUNK_S = 1.0


def check_input_bounds(u_bounds) -> tuple[float, float] | None:
    """Return ``u_bounds`` as (u_min, u_max) floats, or None for no bounds.

    Raises
    ------
    ValueError
        Unless ``u_bounds`` is None or a pair of numbers with u_min < u_max (either may
        be infinite).
    """
    if u_bounds is None:
        return None
    try:
        u_min, u_max = (float(value) for value in u_bounds)
    except (TypeError, ValueError):
        raise ValueError(
            f"u_bounds must be None or a pair (u_min, u_max) in N m; got {u_bounds!r}"
        ) from None
    if math.isnan(u_min) or math.isnan(u_max) or not u_min < u_max:
        raise ValueError(f"u_bounds must satisfy u_min < u_max; got {u_bounds!r}")
    return u_min, u_max


@dataclasses.dataclass(frozen=True)
class TrackingDiagram:
    """A built tracking diagram and handles to the systems a run needs.

    Attributes
    ----------
    diagram : pydrake.systems.framework.Diagram
    plant : FlexibleArm
    controller : LeafSystem
        The feedback block ("measured_state" -> "torque").
    noise : MeasurementNoise
    loggers : Mapping
        VectorLogSinks by signal name: "x", "x_meas", "u", "x_ref", "u_ref".
    reference : TrackingReference
    u_bounds : tuple of float or None
    visualization : ArmVisualization or None
        The Meshcat visualization of the plant and of the reference ghost, when the
        diagram was built with a Meshcat.
    """

    diagram: object
    plant: object
    controller: object
    noise: object
    loggers: types.MappingProxyType
    reference: TrackingReference
    u_bounds: tuple[float, float] | None
    visualization: ArmVisualization | None = None


def default_plant(reference: TrackingReference):
    """The plant the reference is an exact trajectory of: the discrete model itself."""
    return FlexibleArm(reference.params, reference.dt, reference.method)


def build_tracking_diagram(
    reference: TrackingReference,
    controller,
    *,
    plant=None,
    noise_samples=None,
    u_bounds=None,
    meshcat=None,
    visualization_period: float = DEFAULT_VISUALIZATION_PERIOD,
) -> TrackingDiagram:
    """Wire the tracking diagram around ``controller``.

    Parameters
    ----------
    reference : TrackingReference
    controller : LeafSystem
        A fresh system with input port "measured_state" (4) and output "torque" (1).
    plant : FlexibleArm, optional
        The simulated plant (a fresh instance: a Drake system belongs to one diagram).
        None means `default_plant(reference)`. A discrete plant must step at the
        reference's dt; time_step 0 gives a continuous plant behind a zero-order hold.
    noise_samples : array_like, shape (4, TT), optional
        Measurement noise per sample; None means none (zeros).
    u_bounds : (float, float), optional
        Torque limits (u_min, u_max) [N m], applied by a Saturation block.
    meshcat : pydrake.geometry.Meshcat, optional
        Show the arm (posed from the plant's "state" output) and a ghost of the
        reference in Meshcat while simulating; `simulate_tracking` records it.
    visualization_period : float
        Meshcat's publish period [s] (1 / frame rate of the recording).

    Returns
    -------
    TrackingDiagram

    Raises
    ------
    ValueError
        On a plant that is not a FlexibleArm or steps at another rate, noise samples of
        the wrong shape, or invalid bounds.
    """
    bounds = check_input_bounds(u_bounds)
    if plant is None:
        plant = default_plant(reference)
    if not isinstance(plant, FlexibleArm):
        raise ValueError(f"plant must be a FlexibleArm or None; got {type(plant).__name__}")
    if plant.is_discrete and not math.isclose(plant.time_step, reference.dt, rel_tol=1e-12):
        raise ValueError(
            f"a discrete plant must step at the reference's dt = {reference.dt:g} s; got "
            f"time_step = {plant.time_step:g} s (use time_step=0 for a continuous plant)"
        )
    shape = (NUM_STATES, reference.num_steps)
    if noise_samples is None:
        noise_samples = np.zeros(shape)
    noise_samples = np.asarray(noise_samples, dtype=float)
    if noise_samples.shape != shape:
        raise ValueError(f"noise_samples must have shape {shape}; got {noise_samples.shape}")

    dt = reference.dt
    builder = DiagramBuilder()
    builder.AddNamedSystem("arm", plant)
    x_ref_source = builder.AddNamedSystem(
        "x_ref", TrajectorySource(centered_hold_trajectory(reference.x_ref, dt))
    )
    u_ref_source = builder.AddNamedSystem(
        "u_ref", TrajectorySource(centered_hold_trajectory(reference.u_ref, dt))
    )
    noise = builder.AddSystem(MeasurementNoise(noise_samples, dt))
    builder.AddSystem(controller)
    builder.Connect(plant.get_state_output_port(), noise.GetInputPort("state"))
    builder.Connect(
        noise.GetOutputPort("measured_state"), controller.GetInputPort("measured_state")
    )
    torque = controller.GetOutputPort("torque")
    if bounds is not None:
        saturation = builder.AddNamedSystem(
            "saturation", Saturation(np.array([bounds[0]]), np.array([bounds[1]]))
        )
        builder.Connect(torque, saturation.get_input_port())
        torque = saturation.get_output_port()
    applied = torque
    if not plant.is_discrete:
        hold = builder.AddNamedSystem("zero_order_hold", ZeroOrderHold(dt, NUM_INPUTS))
        builder.Connect(torque, hold.get_input_port())
        applied = hold.get_output_port()
    builder.Connect(applied, plant.get_torque_input_port())

    # The torque is logged before the hold: at t_k that is the value applied over
    # [t_k, t_{k+1}) (the hold's own output at t_k still shows the previous sample).
    logged_ports = {
        "x": plant.get_state_output_port(),
        "x_meas": noise.GetOutputPort("measured_state"),
        "u": torque,
        "x_ref": x_ref_source.get_output_port(),
        "u_ref": u_ref_source.get_output_port(),
    }
    loggers = {}
    for name, port in logged_ports.items():
        logger = LogVectorOutput(port, builder, dt)
        logger.set_name(f"log_{name}")
        loggers[name] = logger
    visualization = None
    if meshcat is not None:
        visualization = add_arm_visualization(
            builder,
            meshcat,
            plant.get_state_output_port(),
            x_ref_source.get_output_port(),
            params=reference.params,
            publish_period=visualization_period,
        )
    diagram = builder.Build()
    diagram.set_name("tracking")
    return TrackingDiagram(
        diagram=diagram,
        plant=plant,
        controller=controller,
        noise=noise,
        loggers=types.MappingProxyType(loggers),
        reference=reference,
        u_bounds=bounds,
        visualization=visualization,
    )


def scenario_disturbances(
    reference: TrackingReference,
    *,
    x0_noise_level: float,
    measurement_noise: float,
    seed: int,
    x0_noise_gain: float,
):
    """The seed's disturbances of one run: its initial state and its sensor noise.

    Parameters
    ----------
    reference : TrackingReference
    x0_noise_level, x0_noise_gain : float
        Level and gain of `flexarm_drake.noise.initial_state_perturbation`.
    measurement_noise : float
        Fraction of `flexarm_drake.noise.measurement_noise_samples`; 0 for none.
    seed : int
        Seed of both random streams.

    Returns
    -------
    x0 : numpy.ndarray, shape (4,)
        x_ref[:, 0] plus the perturbation.
    noise_samples : numpy.ndarray, shape (4, TT)

    Raises
    ------
    ValueError
        On a negative or non-finite level, fraction or gain, or a bad seed (naming it).
    """
    x0_noise_level = check_noise_level(x0_noise_level, "x0_noise_level")
    measurement_noise = check_noise_level(measurement_noise, "measurement_noise")
    x0_noise_gain = check_noise_level(x0_noise_gain, "x0_noise_gain")
    seed = check_seed(seed)
    x0 = reference.x_ref[:, 0] + initial_state_perturbation(
        reference.x_ref, x0_noise_level, seed=seed, gain=x0_noise_gain
    )
    noise_samples = measurement_noise_samples(reference.x_ref, measurement_noise, seed=seed)
    return x0, noise_samples


def simulate_tracking(
    tracking: TrackingDiagram, x0, *, extras=None, on_progress=None
) -> TrackingLog:
    """Simulate a tracking diagram from ``x0`` over the reference's duration.

    Parameters
    ----------
    tracking : TrackingDiagram
        A diagram from `build_tracking_diagram` (simulated once; build a new one per run).
    x0 : array_like, shape (4,)
        Initial state of the plant.
    extras : callable, optional
        Called with (tracking, root context) after the run; its mapping is stored in
        `TrackingLog.extras` (for controller-specific records).
    on_progress : callable(t), optional
        Called with the simulated time after every second of it (for progress bars).

    Returns
    -------
    TrackingLog
        Signals sampled at the reference's times t_k, k = 0 .. TT - 1.

    Raises
    ------
    RuntimeError
        If the loggers did not record one sample per reference sample.
    FloatingPointError
        If the state became non-finite.
    """
    reference = tracking.reference
    simulator = Simulator(tracking.diagram)
    context = simulator.get_mutable_context()
    tracking.plant.set_state(tracking.plant.GetMyContextFromRoot(context), x0)
    if not tracking.plant.is_discrete:
        integrator = ResetIntegratorFromFlags(simulator, CONTINUOUS_INTEGRATOR, reference.dt)
        integrator.set_target_accuracy(CONTINUOUS_ACCURACY)
    if tracking.visualization is not None:
        # A live view, recorded too: the recording is what `Meshcat.StaticHtml` saves.
        tracking.visualization.visualizer.StartRecording()
    start = time.perf_counter()
    simulator.Initialize()
    # Advance in whole seconds of simulated time (sample times, so the run is the same
    # as one AdvanceTo) to report progress.
    chunks = math.ceil(reference.duration / PROGRESS_CHUNK_S)
    for chunk in range(1, chunks + 1):
        simulator.AdvanceTo(min(chunk * PROGRESS_CHUNK_S, reference.duration))
        if on_progress is not None:
            on_progress(context.get_time())
    wall_time = time.perf_counter() - start
    if tracking.visualization is not None:
        tracking.visualization.visualizer.StopRecording()
        tracking.visualization.visualizer.PublishRecording()

    logs = {name: logger.FindLog(context) for name, logger in tracking.loggers.items()}
    t = logs["x"].sample_times().copy()
    if t.shape != (reference.num_steps,):
        raise RuntimeError(f"expected {reference.num_steps} logged samples, got {t.shape[0]}")
    signals = {name: log.data().copy() for name, log in logs.items()}
    if not np.all(np.isfinite(signals["x"])):
        raise FloatingPointError("the closed loop diverged to a non-finite state")
    metrics = tracking_metrics(signals["x"], signals["u"], reference.x_ref, reference.u_ref)
    records = {} if extras is None else dict(extras(tracking, context))
    return TrackingLog(
        t=t,
        x=signals["x"],
        x_meas=signals["x_meas"],
        u=signals["u"],
        x_ref=signals["x_ref"],
        u_ref=signals["u_ref"],
        metrics=metrics,
        x0=np.array(x0, dtype=float).reshape(NUM_STATES),
        wall_time_s=wall_time,
        extras=types.MappingProxyType(records),
    )
