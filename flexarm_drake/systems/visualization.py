"""Showing the arm in Meshcat: `add_arm_visualization` poses the URDF arm (and a
translucent "ghost" of a reference) from 4-vector state ports. `workspace_box` is the
rectangle every view frames (Meshcat's and the matplotlib previews'); `arm_points` and
`tip_positions` are the forward kinematics the views share.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike
from pydrake.geometry import (
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    SceneGraph,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.primitives import MatrixGain, Multiplexer
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from flexarm_drake.checks import check_positive
from flexarm_drake.model.multibody import DEFAULT_RGBA, add_arm
from flexarm_drake.model.params import ArmParameters

ARM_NAME = "flexible_arm"
GHOST_NAME = "reference_arm"
GHOST_RGBA = (0.95, 0.55, 0.1, 0.35)
GHOST_PATH_RGBA = (0.95, 0.55, 0.1, 0.8)
ARM_PATH_RGBA = (0.1, 0.6, 0.2, 1.0)
VISUALIZER_PREFIX = "visualizer"
WORKSPACE_MARGIN_FRACTION = 0.1
WORKSPACE_TOP_FRACTION = 0.25
# Meshcat's side view: a narrow perspective camera far along -y, nearly orthographic
# (Meshcat gives an orthographic camera's extra window width all to the right).
SIDE_VIEW_FOV_DEG = 20.0
SIDE_VIEW_MIN_ASPECT = 4.0 / 3.0
CAMERA_PATH = "/Cameras/default/rotated"


class MeshcatUnavailableError(RuntimeError):
    """Meshcat's server could not be started (for example, no free port)."""


def open_meshcat(port: int | None = None) -> Meshcat:
    """Start a Meshcat server on localhost (``port`` None: the first free one from 7000);
    `MeshcatUnavailableError`, with Drake's reason, if it cannot start."""
    try:
        return Meshcat(MeshcatParams(host="localhost", port=None if port is None else int(port)))
    except RuntimeError as error:
        where = f"port {port}" if port is not None else "any port from 7000"
        raise MeshcatUnavailableError(
            f"Meshcat could not start on localhost ({where}): {error}"
        ) from error


@dataclasses.dataclass(frozen=True)
class ArmVisualization:
    """What `add_arm_visualization` added: ``plant``, the geometry model outside the
    diagram (keep it alive as long as the diagram), and the ``visualizer``."""

    plant: MultibodyPlant
    visualizer: MeshcatVisualizer


def add_arm_visualization(
    builder: DiagramBuilder,
    meshcat: Meshcat,
    arm_state_port: OutputPort,
    reference_state_port: OutputPort | None = None,
    *,
    params: ArmParameters | None = None,
    publish_period: float = 1.0 / 60.0,
) -> ArmVisualization:
    """Wire Meshcat visualization of the arm (and a ghost of the reference) into ``builder``.

    ``arm_state_port`` and the optional ``reference_state_port`` give the 4-vector
    states of the arm and of the translucent ghost; ``params`` the geometry (None: set
    3); ``publish_period`` the visualizer's period [s] of simulation time (1 / frame
    rate of a recording).
    """
    check_positive(publish_period, "publish_period", "positive")
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    add_arm(plant, params, name=ARM_NAME, rgba=DEFAULT_RGBA)
    if reference_state_port is not None:
        add_arm(plant, params, name=GHOST_NAME, rgba=GHOST_RGBA)
    plant.Finalize()

    to_pose = builder.AddNamedSystem("positions_to_poses", MultibodyPositionToGeometryPose(plant))
    states, selection = arm_state_port, np.eye(4)[:2]
    if reference_state_port is not None:
        # [x_arm; x_ref] (8) -> [q_arm; q_ghost] (4), in the plant's position order.
        stack = builder.AddNamedSystem("stack_states", Multiplexer([4, 4]))
        builder.Connect(arm_state_port, stack.get_input_port(0))
        builder.Connect(reference_state_port, stack.get_input_port(1))
        states, selection = stack.get_output_port(), np.eye(8)[[0, 1, 4, 5]]
    selector = builder.AddNamedSystem("select_positions", MatrixGain(selection))
    builder.Connect(states, selector.get_input_port())
    builder.Connect(selector.get_output_port(), to_pose.get_input_port())
    pose_port = scene_graph.get_source_pose_port(plant.get_source_id())
    builder.Connect(to_pose.get_output_port(), pose_port)

    visualizer_params = MeshcatVisualizerParams(
        publish_period=publish_period, prefix=VISUALIZER_PREFIX
    )
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, visualizer_params)
    return ArmVisualization(plant, visualizer)


@dataclasses.dataclass(frozen=True)
class ViewBox:
    """A rectangle of the arm's plane [m]: world x to the right, world z up."""

    xmin: float
    xmax: float
    zmin: float
    zmax: float

    @property
    def width(self) -> float:
        return self.xmax - self.xmin

    @property
    def height(self) -> float:
        return self.zmax - self.zmin

    @property
    def center(self) -> tuple[float, float]:
        """(x, z) of the middle of the box [m]."""
        return 0.5 * (self.xmin + self.xmax), 0.5 * (self.zmin + self.zmax)


def workspace_box(params: ArmParameters | None = None, *states: np.ndarray | None) -> ViewBox:
    """The part of the arm's plane that a view of it should frame.

    The hanging arm's workspace with L = l1 + l2: x in [-1.1 L, 1.1 L], z in
    [-1.1 L, 0.25 L] (the pivot at the origin), grown with the same margin to hold the
    elbow and tip of every state given ((4,) or (4, TT); None skipped). ValueError if a
    state does not have 4 rows or is not finite.
    """
    p = params or ArmParameters()
    reach = p.l1 + p.l2
    margin = WORKSPACE_MARGIN_FRACTION * reach
    xmin, xmax = -reach - margin, reach + margin
    zmin, zmax = -reach - margin, WORKSPACE_TOP_FRACTION * reach
    for index, x in enumerate(states):
        if x is None:
            continue
        x = np.asarray(x, dtype=float)
        if x.ndim not in (1, 2) or x.shape[0] != 4 or not np.all(np.isfinite(x)):
            raise ValueError(
                f"states[{index}] must be a finite array of shape (4,) or (4, TT); "
                f"got shape {x.shape}"
            )
        points_x, points_z = arm_points(x.reshape(4, -1), p)[:, 1:]  # elbows and tips
        xmin, xmax = min(xmin, points_x.min() - margin), max(xmax, points_x.max() + margin)
        zmin, zmax = min(zmin, points_z.min() - margin), max(zmax, points_z.max() + margin)
    return ViewBox(float(xmin), float(xmax), float(zmin), float(zmax))


def side_view_distance(box: ViewBox, min_aspect: float = SIDE_VIEW_MIN_ASPECT) -> float:
    """Distance [m] from the arm's plane of a `SIDE_VIEW_FOV_DEG` camera that frames
    ``box`` in any window at least ``min_aspect`` times as wide as it is tall."""
    visible_height = max(box.height, box.width / min_aspect)
    return 0.5 * visible_height / math.tan(math.radians(0.5 * SIDE_VIEW_FOV_DEG))


def set_side_view(
    meshcat: Meshcat, params: ArmParameters | None = None, box: ViewBox | None = None
) -> None:
    """Point Meshcat's camera along +y at ``box`` (None: `workspace_box` of ``params``),
    z up and x to the right as in the previews; hide the grid, axes and background.
    The settings are part of the scene, so `Meshcat.StaticHtml` pages open this view."""
    box = box or workspace_box(params)
    distance = side_view_distance(box)
    camera = Meshcat.PerspectiveCamera(
        fov=SIDE_VIEW_FOV_DEG, near=0.1 * distance, far=10.0 * distance
    )
    meshcat.SetCamera(camera, CAMERA_PATH)
    center_x, center_z = box.center
    meshcat.SetCameraPose(
        camera_in_world=[center_x, -distance, center_z], target_in_world=[center_x, 0.0, center_z]
    )
    for path in ("/Grid", "/Axes", "/Background"):
        meshcat.SetProperty(path, "visible", False)


def arm_points(x: np.ndarray, params: ArmParameters | None = None) -> np.ndarray:
    """x and z [m] of the shoulder, elbow and tip for states (4, N): shape (2, 3, N)."""
    p = params or ArmParameters()
    theta1, absolute2 = x[0], x[0] + x[1]
    elbow_x, elbow_z = p.l1 * np.sin(theta1), -p.l1 * np.cos(theta1)
    tip_x, tip_z = elbow_x + p.l2 * np.sin(absolute2), elbow_z - p.l2 * np.cos(absolute2)
    zero = np.zeros_like(elbow_x)
    return np.array([[zero, elbow_x, tip_x], [zero, elbow_z, tip_z]])


def tip_positions(x: ArrayLike, params: ArmParameters | None = None) -> np.ndarray:
    """World positions (3, TT) of the tip of the second link for states x (4, TT)."""
    tip_x, tip_z = arm_points(np.asarray(x, dtype=float).reshape(4, -1), params)[:, 2]
    return np.vstack([tip_x, np.zeros_like(tip_x), tip_z])


def show_motion(
    meshcat: Meshcat,
    params: ArmParameters | None,
    x: np.ndarray,
    x_ref: np.ndarray | None = None,
    *,
    tip_paths: bool = True,
) -> None:
    """Frame the side view on the motion x (and x_ref), (4, TT), and draw their tip paths
    (lines of at most 2000 points)."""
    set_side_view(meshcat, params, workspace_box(params, x, x_ref))
    if not tip_paths:
        return
    for name, states, rgba in (("arm", x, ARM_PATH_RGBA), ("reference", x_ref, GHOST_PATH_RGBA)):
        if states is not None:
            points = tip_positions(states, params)
            stride = max(1, math.ceil(points.shape[1] / 2000))
            meshcat.SetLine(f"tip_path/{name}", points[:, ::stride], 2.0, Rgba(*rgba))
