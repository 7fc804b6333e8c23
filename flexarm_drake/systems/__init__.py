"""The Drake systems: the arm (`plant`), the controller interface and TVLQR
(`controllers`), the MPCs (`mpc`: condensed QP by OSQP; `mpc_exact`: the unblocked
sparse QP by Clarabel), sensor noise (`noise`), the joint encoders and the Kalman filter
(`estimation`), sample holds (`signals`) and the Meshcat scene (`visualization`).
Imports only `flexarm_drake.control` and `flexarm_drake.model`.
"""
