"""One tab's 3-D scene: the FR3 drawn from its MJCF and the law's quantities around it.

Every node is created through the tab's own `client.scene`, so two tabs never see each other's
session. The arm's geometry is sent once, when the tab connects (one mesh per body, built by
mjviser's geom converters); afterwards a frame carries only the bodies' poses, computed here by
MuJoCo forward kinematics from the session's joint positions, and the overlays' points.
See docs/viewer.md for why this and not `mjviser.ViserMujocoScene`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
import viser
from mjviser.conversions import get_body_name, group_geoms_by_visual_compat, merge_geoms

from app.live.snapshot import Snapshot, snapshot_fields
from controller import Path, Polyline
from robot.model import JOINT_NAMES

HANDLE_SCALE = 0.08
"""Size of the hand handle's gizmo (m): the length of its two arrows."""
HANDLE_LABEL = "hand handle: drag its arrows"
"""The label drawn over the hand handle (on top of the arm, so that it is found)."""
PATH_COLOR = (76, 141, 255)
"""The path's colour: the feedback page's blue circle (#4c8dff)."""
PATH_THICKNESS = 4.0
"""The path's line width (screen px)."""
PATH_CHEVRONS = (0.125, 0.375, 0.625, 0.875)
"""Where along the path (s) an arrowhead shows the direction to trace."""
SEE_THROUGH = {"forearm": 0.45}
"""Geoms drawn translucent, by name, with their opacity: the forearm encloses the EE, the hand
handle and the near half of the circle, which the first camera would not show through it."""

_VISIBLE_GEOM_GROUPS = (0, 1, 2)
"""MuJoCo's default visible geom groups; higher groups hold collision or helper geoms."""


@dataclass(frozen=True, slots=True)
class ArrowStyle:
    """How one vector of the snapshot is drawn from the EE: `scale` metres per unit of the
    vector (m/N for forces, s for velocities), in `color` (RGB)."""

    scale: float
    color: tuple[int, int, int]


ARROWS: dict[str, ArrowStyle] = {
    "f": ArrowStyle(0.015, (220, 50, 47)),
    "v_h": ArrowStyle(1.0, (38, 139, 210)),
    "v_r": ArrowStyle(1.0, (60, 170, 60)),
    "v_s": ArrowStyle(1.0, (230, 140, 20)),
}
"""Arrows for the force (1.5 cm per N) and the three velocity commands (1 cm per cm/s): long
enough to leave the forearm, which hides the EE. Keyed by their Snapshot field."""
snapshot_fields(*ARROWS)

_MIN_ARROW = 1e-3
"""Arrows shorter than this (m) are hidden: a fixed-size head on a zero vector would mislead."""

TRAIL_POINTS = 400
"""At most this many trail points are sent per frame (the session's trail is strided down)."""


class ArmNodes:
    """The FR3's geoms as one mesh per body, posed each frame from joint positions."""

    def __init__(self, scene: viser.SceneApi, model: mujoco.MjModel, root: str = "/arm") -> None:
        """Add every visible geom of `model` under `root`; `model` is only read."""
        self._model = model
        self._data = mujoco.MjData(model)
        self._qpos = np.array([model.joint(name).qposadr[0] for name in JOINT_NAMES])
        mujoco.mj_kinematics(model, self._data)
        geoms: dict[int, list[int]] = {}
        see_through: list[tuple[int, float]] = []
        for g in range(model.ngeom):
            if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
                scene.add_grid(
                    f"{root}/floor",
                    width=2.0,
                    height=2.0,
                    cell_size=0.1,
                    section_size=0.5,
                    position=model.geom_pos[g],
                    plane_opacity=0.2,
                )
            elif model.geom_rgba[g, 3] > 0 and model.geom_group[g] in _VISIBLE_GEOM_GROUPS:
                if model.geom(g).name in SEE_THROUGH:
                    see_through.append((g, SEE_THROUGH[model.geom(g).name]))
                else:
                    geoms.setdefault(int(model.geom_bodyid[g]), []).append(g)
        for g, _ in see_through:
            geoms.setdefault(int(model.geom_bodyid[g]), [])
        self._frames: list[tuple[int, viser.FrameHandle]] = []
        self._all_frames: list[viser.FrameHandle] = []
        for body, ids in geoms.items():
            name = f"{root}/{get_body_name(model, body)}"
            frame = scene.add_frame(
                name, show_axes=False, position=self._data.xpos[body], wxyz=self._data.xquat[body]
            )
            self._all_frames.append(frame)
            for k, sub in enumerate(group_geoms_by_visual_compat(model, ids) if ids else ()):
                scene.add_mesh_trimesh(f"{name}/geoms{k}", merge_geoms(model, sub))
            for g, opacity in see_through:
                if model.geom_bodyid[g] == body:
                    _add_translucent(scene, f"{name}/{model.geom(g).name}", model, g, opacity)
            if model.body_weldid[body] != 0:
                self._frames.append((body, frame))
        self.names = tuple(f"{root}/{get_body_name(model, b)}" for b in geoms)
        """Scene-node names of the bodies drawn."""

    @property
    def visible(self) -> bool:
        """Whether the arm is drawn."""
        return self._all_frames[0].visible

    @visible.setter
    def visible(self, on: bool) -> None:
        for frame in self._all_frames:
            frame.visible = on

    def update(self, q: np.ndarray) -> None:
        """Pose the moving bodies at joint positions `q` (rad, (7,), JOINT_NAMES order)."""
        data = self._data
        data.qpos[self._qpos] = q
        mujoco.mj_kinematics(self._model, data)
        for body, frame in self._frames:
            frame.position = data.xpos[body]
            frame.wxyz = data.xquat[body]


def _add_translucent(
    scene: viser.SceneApi, name: str, model: mujoco.MjModel, geom: int, opacity: float
) -> None:
    """Geom `geom` of `model` as one translucent mesh in its flat colour (its material's, else
    its own, as mjviser colours it), in its body's frame."""
    mesh = merge_geoms(model, [geom])
    material = model.geom_matid[geom]
    rgba = model.mat_rgba[material] if material >= 0 else model.geom_rgba[geom]
    r, g, b = (round(255 * float(np.clip(c, 0.0, 1.0))) for c in rgba[:3])
    scene.add_mesh_simple(
        name,
        np.asarray(mesh.vertices, dtype=np.float32),
        np.asarray(mesh.faces, dtype=np.uint32),
        color=(r, g, b),
        opacity=opacity,
        cast_shadow=False,
        receive_shadow=False,
    )


class SessionScene:
    """Everything one tab's scene shows of its session, updated from `Session.snapshot()`."""

    def __init__(
        self,
        scene: viser.SceneApi,
        model: mujoco.MjModel,
        path: Path,
        on_drag: Callable[[str, np.ndarray], None],
    ) -> None:
        """Build the nodes. `on_drag(phase, position)` gets the hand handle's drags: phase
        "start", "update" or "end", position in m (world, (3,)); the gizmo moves only in the
        horizontal plane."""
        self.arm = ArmNodes(scene, model)
        self._scene = scene
        self.draw_path(path)
        self._trail = scene.add_line_segments(
            "/trail", np.zeros((1, 2, 3)), (200, 30, 160), thickness=2.0, thickness_units="screen"
        )
        self._goal = scene.add_icosphere("/goal", radius=0.004, color=(60, 170, 60))
        self._sphere = scene.add_icosphere(
            "/sphere_s",
            radius=1.0,
            color=(60, 170, 60),
            opacity=0.15,
            subdivisions=2,
            scale=0.015,
            cast_shadow=False,
            receive_shadow=False,
        )
        self._arrows = {
            name: scene.add_arrows(
                f"/arrows/{name}",
                np.zeros((1, 2, 3)),
                style.color,
                shaft_radius=0.0015,
                head_radius=0.004,
                head_length=0.008,
                visible=False,
            )
            for name, style in ARROWS.items()
        }
        self._spring = scene.add_line_segments(
            "/spring",
            np.zeros((1, 2, 3)),
            (120, 120, 120),
            thickness=1.5,
            thickness_units="screen",
        )
        self.handle = scene.add_transform_controls(
            "/handle",
            scale=HANDLE_SCALE,
            active_axes=(True, True, False),
            disable_rotations=True,
            depth_test=False,
        )
        self.handle_label = scene.add_label(
            "/handle/label", HANDLE_LABEL, position=(0.0, 0.0, 0.02), anchor="bottom-left"
        )

        @self.handle.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            # async: viser awaits these in order on its loop, so "end" never overtakes an
            # "update"; on_drag only hands a position to the session, it does not block.
            on_drag(event.phase, np.asarray(event.target.position, dtype=float))

    def draw_path(self, path: Path) -> None:
        """Draw `path` (replacing the one drawn): a polyline's own vertices, a circle's 128, in
        PATH_COLOR, with an arrowhead at each of PATH_CHEVRONS pointing the way to trace."""
        if isinstance(path, Polyline):
            ring = np.vstack([path.points, path.points[:1]]) if path.closed else path.points
        else:
            ring = np.array([path.point(s) for s in np.linspace(0.0, 1.0, 129)])
        self.path = path
        self.path_node = self._scene.add_line_segments(
            "/path",
            np.stack([ring[:-1], ring[1:]], axis=1),
            PATH_COLOR,
            thickness=PATH_THICKNESS,
            thickness_units="screen",
        )
        heads = np.array(
            [[path.point(s) - 0.008 * path.tangent(s), path.point(s)] for s in PATH_CHEVRONS]
        )
        self._scene.add_arrows(
            "/path_direction",
            heads.astype(np.float32),
            PATH_COLOR,
            shaft_radius=0.001,
            head_radius=0.005,
            head_length=0.01,
        )

    def update(self, snap: Snapshot, handle_free: bool) -> None:
        """Draw one snapshot. The gizmo is moved to
        the snapshot's handle (the EE when released) only when `handle_free`, i.e. while the
        person is not dragging it."""
        x = np.asarray(snap.x, dtype=float)
        self.arm.update(snap.q)
        self._goal.position = np.asarray(snap.x_d, dtype=float)
        self._sphere.position = x
        self._sphere.scale = max(float(snap.rho), 1e-4)
        for name, style in ARROWS.items():
            tip = x + style.scale * np.asarray(getattr(snap, name), dtype=float)
            arrow = self._arrows[name]
            arrow.visible = math.dist(tip, x) > _MIN_ARROW
            if arrow.visible:
                arrow.points = np.array([[x, tip]], dtype=np.float32)
        trail = np.asarray(snap.trail, dtype=float).reshape(-1, 3)
        if len(trail) > TRAIL_POINTS:
            trail = trail[:: math.ceil(len(trail) / TRAIL_POINTS)]
        self._trail.visible = len(trail) >= 2
        if self._trail.visible:
            self._trail.points = np.stack([trail[:-1], trail[1:]], axis=1).astype(np.float32)
        hand = np.asarray(snap.handle, dtype=float)
        self._spring.points = np.array([[x, hand]], dtype=np.float32)
        if handle_free:
            self.handle.position = hand
