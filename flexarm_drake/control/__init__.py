"""The control numerics, without Drake systems: the Newton's-like trajectory optimizer
(`newton`, compiled passes in `newton_kernels`), the TVLQR gains (`lqr`), the Kalman
filter's gains (`kalman`), the MPC's tracking QPs (`mpc_qp`, `exact_qp`) and the
tracking problem's data (`tracking_problem`). Imports only `flexarm_drake.model` (and
`flexarm_drake.io`).
"""
