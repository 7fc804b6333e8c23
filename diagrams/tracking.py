"""The closed-loop tracking diagram shared by the LQR and MPC studies (optionally shown
and recorded in Meshcat).

    plant "state" -> GaussianMeasurementNoise -> controller -> [ZeroOrderHold]
      ^                                             |               |
      +--------------------- "torque" --------------|---------------+
    Multiplexer [x; x_meas; u] -> VectorLogSink "signals"

`build_tracking_diagram` wires any controller with an input port "measured_state", an
output port "torque" and input bounds in its Context (the TVLQR block, the MPC block)
to the plant, the sensor noise, and `VectorLogSink`s of the true state, the measured
state and the applied torque, and of every other output of the controller (the MPC's
solve records), all sampled at the reference's t_k = k dt. A diagram built with
``sensor_noise=False`` has a perfect sensor instead (measured_state = state, no noise
blocks, about a third less work per step): for runs that never add sensor noise.

Per step, the default diagram runs no Python but the controller's: the plant is
`SymbolicFlexibleArm` (the model's own equations in Drake's C++ expression
evaluator), the noise Drake's `RandomSource`, the TVLQR law Drake's
`TrajectoryAffineSystem` (`flexarm_drake.systems.controllers.AffineTvlqrController`). The
Python `FlexibleArm` may be passed as the plant (Runge-Kutta, continuous time, or
for comparison); the two give the same run to rounding.

A built diagram is run any number of times: everything a run changes is Context data.
`set_run_conditions` writes one run's initial state, sensor noise (level and seed),
plant parameters (a model mismatch) and input bounds into a Context;
`simulate_tracking` does that in a new `Simulator` and returns a `TrackingLog`; two
Simulators of one diagram are independent.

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
    Multiplexer,
    TrajectorySource,
    ZeroOrderHold,
)

from flexarm_drake.checks import check_input_bounds, check_seed
from flexarm_drake.control.tracking_problem import TrackingLog, TrackingReference, tracking_metrics
from flexarm_drake.model.dynamics import NUM_INPUTS, NUM_STATES
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.noise import (
    DEFAULT_PERTURBATION_GAIN,
    DEFAULT_SEED,
    GaussianMeasurementNoise,
    initial_state_perturbation,
    measurement_noise_scale,
)
from flexarm_drake.systems.plant import FlexibleArm, SymbolicFlexibleArm
from flexarm_drake.systems.signals import centered_hold_trajectory
from flexarm_drake.systems.visualization import ArmVisualization, add_arm_visualization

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
# The u_bounds of a run without input bounds.
NO_BOUNDS = (-math.inf, math.inf)

__all__ = [
    "NO_BOUNDS",
    "TrackingDiagram",
    "build_tracking_diagram",
    "check_input_bounds",
    "default_plant",
    "perturbed_initial_state",
    "read_tracking_log",
    "set_run_conditions",
    "simulate_tracking",
    "validate_run_conditions",
]


@dataclasses.dataclass(frozen=True)
class TrackingDiagram:
    """A built tracking diagram and handles to the systems a run needs.

    Attributes
    ----------
    diagram : pydrake.systems.framework.Diagram
    plant : SymbolicFlexibleArm or FlexibleArm
    controller : System
        The feedback block ("measured_state" -> "torque", bounds in its Context).
    noise : GaussianMeasurementNoise or None
        The sensor noise; None for a diagram with a perfect sensor (``sensor_noise=False``).
    loggers : Mapping
        VectorLogSinks: "signals" logs [x; x_meas; u] (a `Multiplexer` of the true
        state, the measured state and the applied torque), and one per other output
        port of the controller, under the port's name.
    reference : TrackingReference
    visualization : ArmVisualization or None
        The Meshcat visualization of the plant and of the reference ghost, when the
        diagram was built with a Meshcat.
    """

    diagram: object
    plant: object
    controller: object
    noise: GaussianMeasurementNoise | None
    loggers: types.MappingProxyType
    reference: TrackingReference
    visualization: ArmVisualization | None = None

    @property
    def u_bounds(self) -> tuple[float, float] | None:
        """The controller's default input bounds (those of a new Context), or None."""
        return self.controller.u_bounds


def default_plant(reference: TrackingReference):
    """The plant the reference is a trajectory of: the discrete model itself.

    A `SymbolicFlexibleArm` (the model in Drake's C++ expression evaluator) for the
    report's forward Euler, a `FlexibleArm` for Runge-Kutta.
    """
    if reference.method == "euler":
        return SymbolicFlexibleArm(reference.params, reference.dt, reference.method)
    return FlexibleArm(reference.params, reference.dt, reference.method)


def build_tracking_diagram(
    reference: TrackingReference,
    controller,
    *,
    plant=None,
    sensor_noise: bool = True,
    meshcat=None,
    visualization_period: float = DEFAULT_VISUALIZATION_PERIOD,
) -> TrackingDiagram:
    """Wire the tracking diagram around ``controller``.

    Parameters
    ----------
    reference : TrackingReference
    controller : LeafSystem
        A fresh system with input port "measured_state" (4), output "torque" (1) and
        the methods ``set_input_bounds(context, bounds)`` and ``validate_context``.
    plant : FlexibleArm, optional
        The simulated plant (a fresh instance: a Drake system belongs to one diagram).
        None means `default_plant(reference)`. A discrete plant must step at the
        reference's dt; time_step 0 gives a continuous plant behind a zero-order hold.
    sensor_noise : bool
        True: the controller measures through a `GaussianMeasurementNoise`, whose level
        and seed each run sets (0 for none). False: a perfect sensor, no noise blocks;
        its runs must have measurement_noise 0.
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
        On a plant that is not a FlexibleArm or steps at another rate, or a
        sensor_noise that is not a bool.
    """
    if not isinstance(sensor_noise, bool):
        raise ValueError(f"sensor_noise must be True or False; got {sensor_noise!r}")
    if plant is None:
        plant = default_plant(reference)
    if not isinstance(plant, (FlexibleArm, SymbolicFlexibleArm)):
        raise ValueError(
            "plant must be a FlexibleArm, a SymbolicFlexibleArm or None; got "
            f"{type(plant).__name__}"
        )
    if plant.is_discrete and not math.isclose(plant.time_step, reference.dt, rel_tol=1e-12):
        raise ValueError(
            f"a discrete plant must step at the reference's dt = {reference.dt:g} s; got "
            f"time_step = {plant.time_step:g} s (use time_step=0 for a continuous plant)"
        )

    dt = reference.dt
    builder = DiagramBuilder()
    builder.AddNamedSystem("arm", plant)
    noise = None
    measured = plant.get_state_output_port()
    if sensor_noise:
        noise = builder.AddSystem(GaussianMeasurementNoise(NUM_STATES, dt))
        builder.Connect(measured, noise.GetInputPort("state"))
        measured = noise.GetOutputPort("measured_state")
    builder.AddSystem(controller)
    builder.Connect(measured, controller.GetInputPort("measured_state"))
    torque = controller.GetOutputPort("torque")
    applied = torque
    if not plant.is_discrete:
        hold = builder.AddNamedSystem("zero_order_hold", ZeroOrderHold(dt, NUM_INPUTS))
        builder.Connect(torque, hold.get_input_port())
        applied = hold.get_output_port()
    builder.Connect(applied, plant.get_torque_input_port())

    # One logger for the loop's signals (a logger per signal costs a publish each per
    # step). The torque is logged before the hold: at t_k that is the value applied
    # over [t_k, t_{k+1}) (the hold's own output at t_k still shows the previous
    # sample). The reference is not logged: at t_k the sources give x_ref[:, k] and
    # u_ref[:, k] exactly (`read_tracking_log` takes them from the reference).
    signals = builder.AddNamedSystem(
        "loop_signals", Multiplexer([NUM_STATES, NUM_STATES, NUM_INPUTS])
    )
    builder.Connect(plant.get_state_output_port(), signals.get_input_port(0))
    builder.Connect(measured, signals.get_input_port(1))
    builder.Connect(torque, signals.get_input_port(2))
    logged_ports = {"signals": signals.get_output_port()}
    for index in range(controller.num_output_ports()):
        port = controller.get_output_port(index)
        if port.get_name() != "torque":
            logged_ports[port.get_name()] = port
    loggers = {}
    for name, port in logged_ports.items():
        logger = LogVectorOutput(port, builder, dt)
        logger.set_name(f"log_{name}")
        loggers[name] = logger
    visualization = None
    if meshcat is not None:
        # The reference ghost's pose.
        x_ref_source = builder.AddNamedSystem(
            "x_ref", TrajectorySource(centered_hold_trajectory(reference.x_ref, dt))
        )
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
        visualization=visualization,
    )


def perturbed_initial_state(
    reference: TrackingReference,
    x0_perturbation_level: float,
    *,
    seed: int = DEFAULT_SEED,
    gain: float = DEFAULT_PERTURBATION_GAIN,
) -> np.ndarray:
    """The report's perturbed initial state x_ref[:, 0] + `initial_state_perturbation`.

    Raises
    ------
    ValueError
        On a negative or non-finite level or gain, or a bad seed (naming it).
    """
    return reference.x_ref[:, 0] + initial_state_perturbation(
        reference.x_ref, x0_perturbation_level, seed=seed, gain=gain
    )


def set_run_conditions(
    tracking: TrackingDiagram,
    context,
    x0,
    *,
    measurement_noise: float = 0.0,
    noise_seed: int = DEFAULT_SEED,
    plant_params: ArmParameters | None = None,
    u_bounds=None,
) -> None:
    """Write one run's conditions into ``context``, a root context of the diagram.

    The context is first reset (time 0, every system's default state and parameters,
    empty logs), so a context may be reused for any number of runs.

    Parameters
    ----------
    tracking : TrackingDiagram
    context : pydrake.systems.framework.Context
        A context of ``tracking.diagram`` (e.g. ``Simulator.get_mutable_context()``).
    x0 : array_like, shape (4,)
        Initial state of the plant.
    measurement_noise : float
        Sensor noise as a fraction of max |x_ref,i| (the report's 0.002); 0 for none,
        and always 0 on a diagram with a perfect sensor (``sensor_noise=False``).
    noise_seed : int
        Seed of the noise stream (Drake's `RandomSource`, see
        `flexarm_drake.systems.noise.GaussianMeasurementNoise`), in [0, 2**32).
    plant_params : ArmParameters, optional
        The simulated plant's parameters (the controllers keep their nominal model);
        None means the plant's construction-time parameters.
    u_bounds : (float, float), optional
        Input bounds of this run [N m]; None means the controller's defaults, and
        (-inf, inf) none.

    Raises
    ------
    ValueError
        On any bad value, naming it, before anything is changed in ``context``;
        on a measurement_noise > 0 for a diagram with a perfect sensor.
    """
    reference = tracking.reference
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (NUM_STATES,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be a finite vector of shape (4,); got {x0!r}")
    noise_seed = check_seed(noise_seed)
    if noise_seed >= 2**32:
        raise ValueError(f"noise_seed must be < 2**32; got {noise_seed}")
    sigma = measurement_noise_scale(reference.x_ref, measurement_noise)
    if tracking.noise is None and np.any(sigma > 0.0):
        raise ValueError(
            "measurement_noise must be 0 for a diagram with a perfect sensor (built with "
            f"sensor_noise=False); got {measurement_noise!r}"
        )
    if plant_params is None:
        plant_params = tracking.plant.params
    if not isinstance(plant_params, ArmParameters):
        raise ValueError(
            f"plant_params must be an ArmParameters or None; got {type(plant_params).__name__}"
        )
    controller = tracking.controller
    controller_context = controller.GetMyMutableContextFromRoot(context)
    bounds = controller.u_bounds if u_bounds is None else u_bounds
    # Checked on a scratch context first, so that a bad value changes nothing.
    controller.set_input_bounds(controller.CreateDefaultContext(), bounds)

    # From a clean slate: the defaults of every system, empty logs, time 0.
    context.SetTime(0.0)
    tracking.diagram.SetDefaultContext(context)
    for logger in tracking.loggers.values():
        logger.FindMutableLog(context).Clear()
    controller.set_input_bounds(controller_context, bounds)
    plant_context = tracking.plant.GetMyMutableContextFromRoot(context)
    tracking.plant.set_parameters(plant_context, plant_params)
    tracking.plant.set_state(plant_context, x0)
    if tracking.noise is not None:
        tracking.noise.set_noise(
            tracking.noise.GetMyMutableContextFromRoot(context), sigma, noise_seed
        )


def validate_run_conditions(tracking: TrackingDiagram, context) -> None:
    """Raise ValueError if ``context`` holds values no run may start from.

    Checks the plant's parameters (a negative mass, NaN, ... set directly in the
    Context), the controller's bounds and the plant's state.
    """
    tracking.plant.validate_parameters(tracking.plant.GetMyContextFromRoot(context))
    tracking.controller.validate_context(tracking.controller.GetMyContextFromRoot(context))
    plant_context = tracking.plant.GetMyContextFromRoot(context)
    state = (
        plant_context.get_discrete_state_vector()
        if tracking.plant.is_discrete
        else plant_context.get_continuous_state_vector()
    ).CopyToVector()
    if not np.all(np.isfinite(state)):
        raise ValueError(f"the plant's initial state must be finite; got {state!r}")


def read_tracking_log(tracking: TrackingDiagram, context, *, wall_time_s: float = 0.0):
    """The `TrackingLog` of the run recorded in ``context`` (after the simulation).

    Controller outputs other than the torque are in ``extras`` by port name, as
    (n, TT) arrays.

    Raises
    ------
    RuntimeError
        If the loggers did not record one sample per reference sample.
    FloatingPointError
        If the state became non-finite.
    """
    reference = tracking.reference
    logs = {name: logger.FindLog(context) for name, logger in tracking.loggers.items()}
    t = logs["signals"].sample_times().copy()
    if t.shape != (reference.num_steps,):
        raise RuntimeError(f"expected {reference.num_steps} logged samples, got {t.shape[0]}")
    loop = logs["signals"].data()
    x = loop[:NUM_STATES].copy()
    x_meas = loop[NUM_STATES : 2 * NUM_STATES].copy()
    u = loop[2 * NUM_STATES :].copy()
    if not np.all(np.isfinite(x)):
        raise FloatingPointError("the closed loop diverged to a non-finite state")
    x_ref = reference.x_ref.copy()
    u_ref = reference.u_ref.copy()
    metrics = tracking_metrics(x, u, x_ref, u_ref)
    extras = {name: log.data().copy() for name, log in logs.items() if name != "signals"}
    return TrackingLog(
        t=t,
        x=x,
        x_meas=x_meas,
        u=u,
        x_ref=x_ref,
        u_ref=u_ref,
        metrics=metrics,
        x0=x[:, 0].copy(),
        wall_time_s=wall_time_s,
        extras=types.MappingProxyType(extras),
    )


def simulate_tracking(
    tracking: TrackingDiagram,
    x0,
    *,
    measurement_noise: float = 0.0,
    noise_seed: int = DEFAULT_SEED,
    plant_params: ArmParameters | None = None,
    u_bounds=None,
    on_progress=None,
) -> TrackingLog:
    """Simulate a tracking diagram from ``x0`` over the reference's duration.

    The diagram may be simulated any number of times; each call uses a new
    `Simulator` and Context (see `set_run_conditions` for the arguments).

    Parameters
    ----------
    tracking : TrackingDiagram
        A diagram from `build_tracking_diagram`.
    x0 : array_like, shape (4,)
        Initial state of the plant.
    measurement_noise, noise_seed, plant_params, u_bounds
        As for `set_run_conditions`.
    on_progress : callable(t), optional
        Called with the simulated time after every second of it (for progress bars).

    Returns
    -------
    TrackingLog
        Signals sampled at the reference's times t_k, k = 0 .. TT - 1.

    Raises
    ------
    ValueError
        On bad run conditions, before anything is simulated.
    RuntimeError
        If the loggers did not record one sample per reference sample.
    FloatingPointError
        If the state became non-finite.
    """
    reference = tracking.reference
    simulator = Simulator(tracking.diagram)
    context = simulator.get_mutable_context()
    set_run_conditions(
        tracking,
        context,
        x0,
        measurement_noise=measurement_noise,
        noise_seed=noise_seed,
        plant_params=plant_params,
        u_bounds=u_bounds,
    )
    validate_run_conditions(tracking, context)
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
    return read_tracking_log(tracking, context, wall_time_s=wall_time)
