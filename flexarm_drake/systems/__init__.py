"""The Drake systems: the arm (`plant`: `FlexibleArm`, a `TemplateSystem`, and
`SymbolicFlexibleArm`, its C++ form), the TVLQR controllers (`controllers`), the MPC
controllers (`mpc`: condensed QP solved by OSQP; `mpc_exact`: the unblocked sparse QP
solved by Clarabel), the sensor noise (`noise`), sampling helpers (`signals`) and the
Meshcat scene (`visualization`).

Imports only the layers below: `flexarm_drake.control` and `flexarm_drake.model`.
"""
