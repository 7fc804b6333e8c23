"""flexarm-drake: optimal control of an underactuated flexible two-link arm in Drake.

The package is organised by topic. The model: ``params`` (physical parameters),
``dynamics`` (the seed's equations, their discretization and analytic Jacobians),
``plant`` (the arm as a Drake LeafSystem), ``multibody`` (the same arm as a
MultibodyPlant model, the independent check of the equations) and ``equilibria``;
around it the solvers (``newton``, ``lqr``, ``mpc``, ...) and the study (``cli``,
``config``, ``tasks``, ...); the README's module table lists them all. Diagrams that
wire these components together live in the sibling package ``diagrams``.
"""

from flexarm_drake.params import ArmParameters

__all__ = ["ArmParameters"]
__version__ = "0.1.0"
