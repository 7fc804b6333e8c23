"""Closed-loop runs of a robustness campaign's draws (`flexarm_drake.study.campaign`).

A `DrawRunner` is made once per process (a Dask worker, or the main process of a serial
campaign) and runs every draw given to it on the same two diagrams: the TVLQR gains and
the MPC's condensed QP data depend only on the reference and the weights, and what a
draw changes (plant parameters, bounds, noise, initial state) is set in the Context of
each run. `DrawRunner.simulate` is the one place that turns a draw into a simulation.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from flexarm_drake.control.mpc_qp import condense_tracking_qp
from flexarm_drake.control.tracking_problem import TrackingLog
from flexarm_drake.diagrams import lqr_tracking, mpc_tracking
from flexarm_drake.diagrams.tracking import simulate_tracking
from flexarm_drake.study.campaign import (
    CampaignSpec,
    Draw,
    draw_scenario,
    failed_outcome,
    run_outcome,
)


class DrawRunner:
    """Runs the draws of one campaign, reusing what every draw shares.

    The TVLQR and MPC tracking diagrams are built once (the MPC's on its first draw)
    and simulated for every draw: the plant's parameters, the input bounds, the sensor
    noise and the MPC's plan are Context data, so draws may run in several threads at
    once (a Dask worker with several threads). Building a diagram per draw would leak
    it (pydrake never frees Python LeafSystems, drake#22515).

    Parameters
    ----------
    spec : CampaignSpec
    """

    def __init__(self, spec: CampaignSpec):
        self.spec = spec
        reference = spec.reference
        QT = None if spec.lqr_QT == "dare" else np.diag(spec.lqr_QT)
        gains = lqr_tracking.compute_gains(
            reference, Q=np.diag(spec.lqr_Q_diagonal), R=np.array([[spec.lqr_R]]), QT=QT
        )
        self._diagrams = {"lqr": lqr_tracking.build_lqr_tracking_diagram(reference, gains=gains)}
        self._build_lock = threading.Lock()

    def _diagram(self, controller: str):
        with self._build_lock:  # built once, whatever the threads that run draws
            return self._built_diagram(controller)

    def _built_diagram(self, controller: str):
        if controller == "mpc" and "mpc" not in self._diagrams:
            # Built on the first MPC draw: most workers of a campaign run none.
            spec = self.spec
            condensed = condense_tracking_qp(
                spec.reference,
                horizon=spec.mpc_horizon_steps,
                Q=np.diag(spec.mpc_Q_diagonal),
                R=spec.mpc_R,
                terminal=spec.mpc_terminal,
                move_blocks=spec.mpc_move_blocks,
            )
            self._diagrams["mpc"] = mpc_tracking.build_mpc_tracking_diagram(
                spec.reference, horizon=spec.mpc_horizon_steps, precomputed=condensed
            )
        return self._diagrams[controller]

    def simulate(self, controller: str, draw: Draw) -> TrackingLog:
        """Simulate ``controller`` ("lqr" or "mpc") on ``draw``.

        Raises
        ------
        ValueError
            On an unknown controller or invalid plant parameters of the draw.
        FloatingPointError
            If the closed loop diverged to a non-finite state.
        """
        tracking = self._diagram(controller)
        conditions: dict[str, Any] = {
            "measurement_noise": draw.noise_fraction,
            "noise_seed": draw.noise_seed,
            "plant_params": draw.plant_parameters(self.spec.reference.params),
            "u_bounds": draw.u_bounds,
        }
        if controller == "mpc":
            return mpc_tracking.simulate_mpc_tracking(tracking, draw.x0, **conditions)
        return simulate_tracking(tracking, draw.x0, **conditions)

    def outcome(self, controller: str, draw: Draw) -> tuple[dict, TrackingLog | None]:
        """The outcome columns of one run and its log (None when it raised).

        A run that raises is a failed run with the exception as its reason; a
        non-finite state is a diverged one. Neither stops the caller.
        """
        try:
            log = self.simulate(controller, draw)
        except FloatingPointError as error:
            return failed_outcome("diverged", str(error), diverged=True), None
        except Exception as error:  # A draw's failure is data, not the campaign's end.
            return failed_outcome("failed", f"{type(error).__name__}: {error}"), None
        summary = log.extras.get("summary", {})
        row = run_outcome(
            log.x,
            log.u,
            self.spec.reference.x_ref,
            self.spec.reference.dt,
            draw.u_bounds,
            fallback_count=summary.get("fallback_count", 0),
            criterion=self.spec.success,
        )
        return row, log

    def run_draw(self, index: int) -> list[dict]:
        """The table rows of draw ``index``: one per controller that runs it."""
        draw = draw_scenario(self.spec, index)
        rows = []
        for controller in self.spec.controllers_of(index):
            outcome, _ = self.outcome(controller, draw)
            rows.append({**draw.columns(), "controller": controller, **outcome})
        return rows
