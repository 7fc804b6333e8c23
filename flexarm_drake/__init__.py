"""flexarm-drake: optimal control of an underactuated flexible two-link arm in Drake.

Layers, each importing only those before it (checked by tests/test_layers.py):
`flexarm_drake.model` (parameters, equations, equilibria, references),
`flexarm_drake.control` (Newton's method, LQR gains, the MPC's QP),
`flexarm_drake.systems` (the Drake systems), `flexarm_drake.diagrams` (the assemblies,
the top-level ``diagrams/`` folder) and `flexarm_drake.study` (CLI, tasks, report).
`flexarm_drake.io` and `flexarm_drake.checks` are below them all.
"""

__version__ = "0.1.0"
