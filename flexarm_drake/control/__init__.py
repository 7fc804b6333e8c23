"""The control numerics, without Drake systems: the Newton's-like trajectory optimizer
(`newton`, its compiled passes in `newton_kernels`), the time-varying LQR gains
(`lqr`), the MPC's tracking QP along a reference (`mpc_qp`: move blocking and
condensing) and the tracking problem's data (`tracking_problem`: the reference and its
model, a run's log and its metrics).

Imports only `flexarm_drake.model` (and `flexarm_drake.io`).
"""
