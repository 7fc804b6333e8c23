"""The arm's model: physical parameters (`params`), the report's equations, their
discretization and analytic Jacobians (`dynamics`), equilibria in closed form
(`equilibria`), the same arm as a Drake `MultibodyPlant` (`multibody`, the independent
check of the equations) and the reference curves of the study (`references`).

The bottom layer: it imports nothing else from the package but `flexarm_drake.io`.
"""
