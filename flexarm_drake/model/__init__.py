"""The arm's model, the bottom layer: parameters (`params`), equations, discretization
and Jacobians (`dynamics`), equilibria (`equilibria`), the arm as a `MultibodyPlant`
(`multibody`) and the study's reference curves (`references`).
"""
