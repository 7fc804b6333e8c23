"""Closed-loop runs of a robustness campaign's draws (`flexarm_drake.campaign`).

A `DrawRunner` is made once per process (a Dask worker, or the main process of a serial
campaign) and runs every draw given to it: the TVLQR gains and the MPC's condensed QP
data depend only on the reference and the weights, so they are computed once and
shared by all draws. `DrawRunner.simulate` is the one place that turns a draw into a
simulation; everything else (outcome, row) is independent of how the diagram is built.
"""

from __future__ import annotations

import numpy as np

from diagrams import lqr_tracking, mpc_tracking
from diagrams.tracking import simulate_tracking
from flexarm_drake.campaign import (
    CampaignSpec,
    Draw,
    draw_noise_samples,
    draw_scenario,
    failed_outcome,
    run_outcome,
)
from flexarm_drake.mpc import condense_tracking_qp
from flexarm_drake.plant import FlexibleArm
from flexarm_drake.tracking import TrackingLog


class DrawRunner:
    """Runs the draws of one campaign, reusing what every draw shares.

    Parameters
    ----------
    spec : CampaignSpec
    """

    def __init__(self, spec: CampaignSpec):
        self.spec = spec
        reference = spec.reference
        self._gains = lqr_tracking.compute_gains(
            reference, Q=np.diag(spec.lqr_Q_diagonal), R=np.array([[spec.lqr_R]])
        )
        self._condensed = None  # computed on the first MPC draw: many workers run none

    def _mpc_data(self):
        if self._condensed is None:
            spec = self.spec
            self._condensed = condense_tracking_qp(
                spec.reference,
                horizon=spec.mpc_horizon_steps,
                Q=np.diag(spec.mpc_Q_diagonal),
                R=spec.mpc_R,
                terminal="lqr",
                move_blocks=spec.mpc_move_blocks,
            )
        return self._condensed

    def simulate(self, controller: str, draw: Draw) -> TrackingLog:
        """Simulate ``controller`` ("lqr" or "mpc") on ``draw``.

        Raises
        ------
        ValueError
            On an unknown controller or invalid plant parameters of the draw.
        FloatingPointError
            If the closed loop diverged to a non-finite state.
        """
        spec = self.spec
        reference = spec.reference
        plant = FlexibleArm(
            draw.plant_parameters(reference.params), reference.dt, reference.method
        )
        noise = draw_noise_samples(spec, draw)
        # Today's diagrams hold the plant, noise and bounds as construction arguments,
        # so one diagram is built per run (see the README's Known limitations).
        if controller == "lqr":
            tracking = lqr_tracking.build_lqr_tracking_diagram(
                reference,
                gains=self._gains,
                plant=plant,
                noise_samples=noise,
                u_bounds=draw.u_bounds,
            )
            return simulate_tracking(tracking, draw.x0)
        if controller == "mpc":
            tracking = mpc_tracking.build_mpc_tracking_diagram(
                reference,
                horizon=spec.mpc_horizon_steps,
                condensed=self._mpc_data(),
                u_bounds=draw.u_bounds,
                plant=plant,
                noise_samples=noise,
            )
            return simulate_tracking(tracking, draw.x0, extras=mpc_tracking._records)
        raise ValueError(f"controller must be 'lqr' or 'mpc'; got {controller!r}")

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
