"""The package API the comparing benchmarks call, on this tree or on a baseline's.

A child of `code_tree` imports one tree's package; where the API changed, these
functions call what that tree has, told apart by its signatures:

- the initial-state perturbation keyword ``x0_perturbation_level`` (an older tree's
  ``x0_noise_level``);
- the MPC's precomputed QP data ``precomputed=`` (an older tree's ``condensed=``); the
  torque limits are ``u_bounds=`` of the builder on either;
- the MPC record field ``solver_run_time_s`` (an older tree's ``osqp_run_time_s``).
"""

from __future__ import annotations

import inspect

import numpy as np

from flexarm_drake.control.tracking_problem import as_tracking_reference
from flexarm_drake.diagrams import mpc_tracking
from flexarm_drake.diagrams.tracking import perturbed_initial_state
from flexarm_drake.model.params import ArmParameters
from flexarm_drake.systems.mpc import UNCONSTRAINED_OPTIMUM

_PERTURBATION = (
    "x0_perturbation"
    if "x0_perturbation_level" in inspect.signature(perturbed_initial_state).parameters
    else "x0_noise"
)
_PRECOMPUTED = (
    "precomputed"
    if "precomputed" in inspect.signature(mpc_tracking.build_mpc_tracking_diagram).parameters
    else "condensed"
)


def task2_reference(scratch):
    """The Task 2 trajectory as a tracking reference (solved once into ``scratch``)."""
    from flexarm_drake.study.trajectories import load_or_compute

    return as_tracking_reference(load_or_compute("task2", scratch, params=ArmParameters()))


def perturbation(level: float) -> dict:
    """The keyword of a tracking `run` for the initial perturbation ``level``."""
    return {f"{_PERTURBATION}_level": level}


def build_mpc(reference, precomputed, **options):
    """`build_mpc_tracking_diagram` with the precomputed condensed QP data."""
    return mpc_tracking.build_mpc_tracking_diagram(
        reference, **{_PRECOMPUTED: precomputed}, **options
    )


def run_mpc(reference, precomputed, level: float, **options):
    """`mpc_tracking.run` from the initial perturbation ``level``."""
    return mpc_tracking.run(
        reference, **{_PRECOMPUTED: precomputed}, **perturbation(level), **options
    )


def solver_run_time_s(extras) -> np.ndarray:
    """The QP solver's own run time per sample [s] from an MPC log's extras."""
    return extras["solver_run_time_s" if "solver_run_time_s" in extras else "osqp_run_time_s"]


def qp_solves(extras) -> np.ndarray:
    """Mask of the samples whose solve called the QP solver (no unconstrained optimum)."""
    return extras["solved"] & (extras["status"] != UNCONSTRAINED_OPTIMUM)
