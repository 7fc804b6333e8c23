"""The same arm as a MultibodyPlant model (URDF generated from ArmParameters): Meshcat's
geometry and the tests' independent check of `flexarm_drake.model.dynamics`.

Both joints are revolute about -y (motion in the x-z plane, gravity along -z, a positive
angle swings the link toward +x); each link hangs along -z of its joint frame, centre of
mass r_i below the joint, inertia I_i about it, viscous joint damping f_i. The first
joint carries the only actuator (the torque u). With q = [theta1, theta2], M(q) =
CalcMassMatrix, C(q, v) = CalcBiasTerm, G(q) = -CalcGravityGeneralizedForces; the
damping F v is not part of the bias term.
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
    # Planar motion sees only iyy; izz = 1% of I keeps the inertia physically valid
    # (triangle inequality), as for a slender link about its own axis.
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
    """The URDF text of the arm (``params`` None: set 3).

    ``name`` is the robot (model instance) name, with links ``link1``, ``link2`` and
    joints ``joint1`` (actuated), ``joint2``; ``rgba`` the colour of the visual geometry
    (alpha < 1 for a translucent "ghost"). ValueError unless rgba is four numbers in [0, 1].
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
