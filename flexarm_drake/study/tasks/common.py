"""What the tasks share: what a task returns to the CLI (`TaskResult`: its status, one
headline metric and its files), the run conditions of a tracking scenario (`Scenario`,
Tasks 3 and 4), the loading of the tracked trajectory and the designs' weights."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from flexarm_drake.control.tracking_problem import TrackingReference
from flexarm_drake.io import StrPath
from flexarm_drake.study.progress import Progress
from flexarm_drake.study.schema import SettingsLike

if TYPE_CHECKING:
    from flexarm_drake.study.trajectories import StoredTrajectory
import dataclasses
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from flexarm_drake.model.params import ArmParameters
from flexarm_drake.study.settings import MpcSettings, Task2Settings, TvlqrSettings


@dataclasses.dataclass(frozen=True)
class TaskResult:
    """Outcome of one task of the study.

    Attributes
    ----------
    name : str
        Task name, e.g. "task2".
    ok : bool
        True when the task did what it set out to do (e.g. Newton converged).
    status : str
        A reason in words ("converged in 5 iterations", "iteration limit reached").
    key_metric : str
        One headline figure for the summary table.
    files : tuple of Path
        Files the task wrote.
    wall_time_s : float
        Wall time of the task [s] (filled in by `run_task`).
    """

    name: str
    ok: bool
    status: str
    key_metric: str = ""
    files: tuple[Path, ...] = ()
    wall_time_s: float = 0.0

    def with_wall_time(self, seconds: float) -> TaskResult:
        return dataclasses.replace(self, wall_time_s=float(seconds))


@dataclasses.dataclass(frozen=True)
class Scenario:
    """The conditions of one closed-loop run of a tracking task (Tasks 3 and 4).

    Attributes
    ----------
    x0_perturbation_level : float
        Level of the report's initial-state perturbation (0: none).
    measurement_noise : float
        Sensor noise as a fraction of max |x_ref,i| (0: none).
    u_bounds : (float, float) or None
        Torque limits of the run [N m]; None: unbounded.
    plant_params : ArmParameters or None
        The simulated plant's parameters (a model mismatch); None: the model's.
    plant_time_step : float or None
        The simulated plant's time step [s] (0: continuous time); None: the reference's.
    plant_label : str or None
        How a title names a plant that is not the model.
    """

    x0_perturbation_level: float = 0.0
    measurement_noise: float = 0.0
    u_bounds: tuple[float, ...] | None = None  # (u_min, u_max)
    plant_params: ArmParameters | None = None
    plant_time_step: float | None = None
    plant_label: str | None = None

    @property
    def saturated(self) -> bool:
        """Whether the run has input bounds."""
        return self.u_bounds is not None

    def run_conditions(self, reference: TrackingReference, *, seed: int, gain: float) -> dict:
        """Keyword arguments of `flexarm_drake.diagrams.tracking.simulate_tracking`."""
        from flexarm_drake.diagrams.tracking import NO_BOUNDS, perturbed_initial_state

        return {
            "x0": perturbed_initial_state(
                reference, self.x0_perturbation_level, seed=seed, gain=gain
            ),
            "measurement_noise": self.measurement_noise,
            "noise_seed": seed,
            "plant_params": self.plant_params,
            "u_bounds": NO_BOUNDS if self.u_bounds is None else tuple(self.u_bounds),
        }


# A closed loop that ends farther from the reference than it started, and farther than
# this (norm of the state error, rad and rad/s), did not track: it diverged.
DIVERGENCE_FLOOR = 1.0


def diverged_runs(logs: Mapping) -> dict[str, str]:
    """{scenario: reason} of the tracking runs whose final error grew past the floor.

    ``logs`` maps scenario names to logs with ``metrics.initial_error_norm`` and
    ``metrics.final_error_norm``.
    """
    diverged = {}
    for name, log in logs.items():
        start, end = log.metrics.initial_error_norm, log.metrics.final_error_norm
        if not end <= max(start, DIVERGENCE_FLOOR):  # NaN counts as diverged too
            diverged[name] = f"final error norm {end:.3g} > initial {start:.3g}"
    return diverged


def tvlqr_weights(design: TvlqrSettings) -> dict:
    """Q, R and QT (None: the DARE solution) of a TVLQR design, as keyword arguments."""
    QT = None if design.QT == "dare" else np.diag(design.QT)
    return {"Q": np.diag(design.Q_diagonal), "R": np.array([[design.R]]), "QT": QT}


def mpc_weights(design: MpcSettings) -> tuple[np.ndarray, np.ndarray]:
    """(Q, R) of an MPC design as matrices."""
    return np.diag(design.Q_diagonal), np.array([[design.R]])


def tracked_part(
    reference: TrackingReference, duration_s: float | Literal["all"]
) -> TrackingReference:
    """The first ``duration_s`` seconds of ``reference`` ("all": all of it)."""
    return reference if duration_s == "all" else reference.truncated(duration_s)


def load_tracked_trajectory(
    out_dir: StrPath,
    *,
    params: ArmParameters,
    trajectory_settings: SettingsLike,
    reporter: Progress,
) -> tuple[StoredTrajectory, TrackingReference]:
    """The Task 2 trajectory that Tasks 3-6 track, stored or solved, and as a reference.

    Parameters
    ----------
    trajectory_settings : Task2Settings, mapping or None
        The ``[task2]`` settings, or overrides of their defaults (None: the defaults).

    Returns
    -------
    stored : flexarm_drake.study.trajectories.StoredTrajectory
    reference : flexarm_drake.control.tracking_problem.TrackingReference

    Raises
    ------
    UnconvergedTrajectoryError
        If the trajectory did not converge and ``trajectory_settings`` does not set
        ``track_unconverged``.
    """
    # Imported here: the trajectory solver's kernels are not needed to list the tasks.
    from flexarm_drake.control.tracking_problem import as_tracking_reference
    from flexarm_drake.study.trajectories import load_or_compute

    problem = Task2Settings.from_mapping(trajectory_settings)
    stored = load_or_compute(
        "task2", out_dir, params=params, settings=problem, log=reporter.detail
    )
    if not stored.converged and not problem.track_unconverged:
        raise UnconvergedTrajectoryError(
            f"the Task 2 trajectory did not converge ({stored.status}); set "
            "task2.track_unconverged = true to track it anyway"
        )
    return stored, as_tracking_reference(stored)


class UnconvergedTrajectoryError(RuntimeError):
    """A tracking task was given a Task 2 trajectory that did not converge."""
