"""flexarm-drake: optimal control of an underactuated flexible two-link arm in Drake.

The package is layered; each layer imports only the layers before it:

- `flexarm_drake.model`: parameters, equations, equilibria, MultibodyPlant, references;
- `flexarm_drake.control`: Newton's-like optimizer, LQR gains, the MPC's QP, the
  tracking problem's data;
- `flexarm_drake.systems`: the Drake systems (plant, controllers, noise, Meshcat scene);
- `flexarm_drake.diagrams`: the assemblies (open loop, tracking, animation replay),
  the repository's top-level ``diagrams/`` folder;
- `flexarm_drake.study`: command line, settings, tasks, report, plots, caches.

`flexarm_drake.io` (atomic file writes) is below them all. `tests/test_layers.py`
checks the rule.
"""

__version__ = "0.1.0"
