"""The same arm as a MultibodyPlant model (URDF generated from ArmParameters).

It gives Meshcat its geometry and the tests an independent check of the hand-written
equations of `flexarm_drake.model.dynamics` (tests/test_multibody.py). Both joints are revolute
about -y (the arm moves in the x-z plane, gravity along -z, and a positive angle swings
the link toward +x, to the right in a side view from -y); each link hangs along -z
of its joint frame, with its centre of mass r_i below the joint, inertia I_i about the
centre of mass, and viscous joint damping f_i. The first joint carries the only
actuator, so the plant's actuation input is the report's torque u.

With q = [theta1, theta2] and v = q_dot, Drake's terms relate to the report's as
M(q) = CalcMassMatrix, C(q, v) = CalcBiasTerm, G(q) = -CalcGravityGeneralizedForces;
joint damping F v is applied in the dynamics but not part of the bias term.
"""

from __future__ import annotations

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex

from flexarm_drake.model.params import ArmParameters

LINK_RADIUS = 0.05  # visual radius of the link cylinders [m]
JOINT_RADIUS = 0.09  # visual radius of the joint spheres [m]
DEFAULT_RGBA = (0.15, 0.35, 0.75, 1.0)


def _inertial(mass: float, com_z: float, inertia: float) -> str:
    # A slender link about its own axis (z) has a small inertia; 1% of I keeps the
    # rotational inertia physically valid (triangle inequality) without mattering
    # for planar motion, which only sees iyy.
    return (
        f'<inertial><origin xyz="0 0 {com_z!r}"/><mass value="{mass!r}"/>'
        f'<inertia ixx="{inertia!r}" iyy="{inertia!r}" izz="{0.01 * inertia!r}" '
        f'ixy="0" ixz="0" iyz="0"/></inertial>'
    )


def _visuals(length: float, rgba: tuple[float, float, float, float], name: str) -> str:
    color = " ".join(repr(float(c)) for c in rgba)
    material = f'<material name="{name}_color"><color rgba="{color}"/></material>'
    return (
        f'<visual name="{name}_rod"><origin xyz="0 0 {-0.5 * length!r}"/>'
        f'<geometry><cylinder radius="{LINK_RADIUS!r}" length="{length!r}"/></geometry>'
        f"{material}</visual>"
        f'<visual name="{name}_joint"><geometry><sphere radius="{JOINT_RADIUS!r}"/>'
        f"</geometry>{material}</visual>"
    )


def _joint(name: str, parent: str, child: str, offset_z: float, damping: float) -> str:
    # Revolute about -y: a positive angle swings the child toward +x.
    return (
        f'<joint name="{name}" type="continuous"><parent link="{parent}"/>'
        f'<child link="{child}"/><origin xyz="0 0 {offset_z!r}"/><axis xyz="0 -1 0"/>'
        f'<dynamics damping="{damping!r}"/></joint>'
    )


def arm_urdf(
    params: ArmParameters | None = None,
    *,
    name: str = "flexible_arm",
    rgba: tuple[float, float, float, float] = DEFAULT_RGBA,
) -> str:
    """Return a URDF description of the arm.

    Parameters
    ----------
    params : ArmParameters, optional
        None means set 3.
    name : str
        Robot (model instance) name; link names are ``link1``, ``link2``, the joints
        ``joint1`` (actuated) and ``joint2``.
    rgba : tuple of 4 floats
        Colour of the visual geometry (alpha < 1 for a translucent "ghost" arm).

    Returns
    -------
    str
        The URDF text.
    """
    p = params or ArmParameters()
    if len(rgba) != 4 or not all(0.0 <= float(c) <= 1.0 for c in rgba):
        raise ValueError(f"rgba must be four numbers in [0, 1]; got {rgba!r}")
    return f"""<?xml version="1.0"?>
<robot name="{name}">
  <link name="link1">
    {_inertial(p.m1, -p.r1, p.I1)}
    {_visuals(p.l1, rgba, "link1")}
  </link>
  <link name="link2">
    {_inertial(p.m2, -p.r2, p.I2)}
    {_visuals(p.l2, rgba, "link2")}
  </link>
  {_joint("joint1", "world", "link1", 0.0, p.f1)}
  {_joint("joint2", "link1", "link2", -p.l1, p.f2)}
  <transmission name="joint1_transmission" type="SimpleTransmission">
    <actuator name="joint1_motor"/>
    <joint name="joint1"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
</robot>
"""


def add_arm(
    plant: MultibodyPlant,
    params: ArmParameters | None = None,
    *,
    name: str = "flexible_arm",
    rgba: tuple[float, float, float, float] = DEFAULT_RGBA,
) -> ModelInstanceIndex:
    """Add the arm to ``plant`` (not finalized) and return its ModelInstanceIndex."""
    (instance,) = Parser(plant).AddModelsFromString(arm_urdf(params, name=name, rgba=rgba), "urdf")
    return instance
