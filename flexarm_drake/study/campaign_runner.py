"""Closed-loop runs of a robustness campaign's draws (`flexarm_drake.study.campaign`).

A `DrawRunner` per process runs every draw on the same two diagrams: what a draw changes
(plant parameters, bounds, noise, initial state) is Context data of each run.
"""

from __future__ import annotations

import threading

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
from flexarm_drake.study.tasks.common import mpc_design, tvlqr_design


class DrawRunner:
    """Runs the draws of ``spec`` on diagrams built once (the MPC's on its first draw).

    Draws may run in several threads at once, as everything a draw sets is Context data.
    Building a diagram per draw would leak it (pydrake never frees Python LeafSystems,
    drake#22515).
    """

    def __init__(self, spec: CampaignSpec) -> None:
        self.spec = spec
        gains = lqr_tracking.compute_gains(spec.reference, **tvlqr_design(spec.tvlqr))
        self._diagrams = {
            "lqr": lqr_tracking.build_lqr_tracking_diagram(spec.reference, gains=gains)
        }
        self._build_lock = threading.Lock()

    def _diagram(self, controller: str):
        with self._build_lock:  # built once, whatever the threads that run draws
            if controller == "mpc" and "mpc" not in self._diagrams:
                # Built on the first MPC draw: most workers of a campaign run none.
                reference = self.spec.reference
                condensed = condense_tracking_qp(reference, **mpc_design(self.spec.mpc))
                self._diagrams["mpc"] = mpc_tracking.build_mpc_tracking_diagram(
                    reference, precomputed=condensed
                )
            return self._diagrams[controller]

    def simulate(self, controller: str, draw: Draw) -> TrackingLog:
        """Simulate ``controller`` ("lqr" or "mpc") on ``draw``.

        Raises
        ------
        ValueError
            On invalid plant parameters of the draw.
        FloatingPointError
            If the closed loop diverged to a non-finite state.
        """
        simulate = mpc_tracking.simulate_mpc_tracking if controller == "mpc" else simulate_tracking
        return simulate(
            self._diagram(controller),
            draw.x0,
            measurement_noise=draw.noise_fraction,
            noise_seed=draw.noise_seed,
            plant_params=draw.plant_parameters(self.spec.reference.params),
            u_bounds=draw.u_bounds,
        )

    def outcome(self, controller: str, draw: Draw) -> tuple[dict, TrackingLog | None]:
        """The outcome columns of one run and its log (None when it raised).

        A run that raises is a failed run with the exception as its reason, a non-finite
        state a diverged one; neither stops the caller.
        """
        try:
            log = self.simulate(controller, draw)
        except FloatingPointError as error:
            return failed_outcome("diverged", str(error), diverged=True), None
        except Exception as error:  # A draw's failure is data, not the campaign's end.
            return failed_outcome("failed", f"{type(error).__name__}: {error}"), None
        reference = self.spec.reference
        row = run_outcome(
            log.x,
            log.u,
            reference.x_ref,
            reference.dt,
            draw.u_bounds,
            fallback_count=log.extras.get("summary", {}).get("fallback_count", 0),
            criterion=self.spec.success,
        )
        return row, log

    def run_draw(self, index: int) -> list[dict]:
        """The table rows of draw ``index``: one per controller that runs it."""
        draw = draw_scenario(self.spec, index)
        return [
            {**draw.columns(), "controller": controller, **self.outcome(controller, draw)[0]}
            for controller in self.spec.controllers_of(index)
        ]
