"""flexarm-drake: optimal control of an underactuated flexible two-link arm in Drake.

The package is organised by topic: ``params`` (physical parameters), ``dynamics``
(the seed's equations, their discretization and analytic Jacobians), ``plant`` (the
arm as a Drake LeafSystem), ``multibody`` (the same arm as a MultibodyPlant model, the
independent check of the equations) and ``equilibria``. Diagrams that wire these
components together live in the sibling package ``diagrams``.
"""

from flexarm_drake.params import ArmParameters

__all__ = ["ArmParameters"]
__version__ = "0.1.0"
