"""The pybullet scene: a floorplan and a variant built as bodies, rendered by TinyRenderer.

Poses and object states are owned here, in Python, and mirrored into pybullet; that keeps
:meth:`Scene.snapshot` / :meth:`Scene.restore` cheap and exact, which the affordance miner relies
on to execute every plan in a fresh copy of the scene.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pybullet as pb

from affnav_sb3.world.catalog import ObjectType, get_type
from affnav_sb3.world.floorplans import WALL_HEIGHT, Floorplan, make_floorplan
from affnav_sb3.world.shapes import parts

CAMERA_HEIGHT = 1.5
FIELD_OF_VIEW = 90.0
VISIBILITY_DISTANCE = 1.5
# Segmentation size for O(p): within 1.5 m even a Pan covers several pixels at 32x32.
VISIBILITY_RESOLUTION = 32
ROTATIONS = (0, 90, 180, 270)
HORIZONS = (-30, 0, 30)
_PARKED_Z = -20.0  # where bodies wait while held or unused
_ON_COLORS = {
    "Microwave": (1.0, 0.85, 0.2),
    "Toaster": (1.0, 0.35, 0.0),
    "StoveBurner": (0.95, 0.15, 0.05),
    "Faucet": (0.3, 0.7, 1.0),
    "CoffeeMachine": (0.1, 0.9, 0.2),
}
_OPEN_COLOR = (0.06, 0.06, 0.06)
_DIRT = np.array([0.35, 0.25, 0.12])


class AgentState(NamedTuple):
    """``(x, z, rotation, horizon)`` as in AI2-THOR: x and z on the floor (pybullet x and y),
    rotation in degrees clockwise from +z, horizon in degrees with positive looking down."""

    x: float
    z: float
    rotation: int
    horizon: int


@dataclass
class ObjectState:
    temperature: str = "RoomTemp"
    dirty: bool = False
    is_open: bool = False
    is_on: bool = False


@dataclass
class SceneObject:
    id: int
    type: str
    body: int
    size: tuple[float, float, float]
    facing: int
    position: tuple[float, float, float]  # footprint centre, bottom z
    fixed: bool  # part of the floorplan (furniture, appliances, fixed tools)
    parent: int | None = None
    state: ObjectState = field(default_factory=ObjectState)

    @property
    def kind(self) -> ObjectType:
        return get_type(self.type)

    @property
    def extent(self) -> tuple[float, float]:
        w, d, _ = self.size
        return (d, w) if self.facing % 2 else (w, d)

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        ex, ey = self.extent
        x, y, z = self.position
        return (
            np.array([x - ex / 2, y - ey / 2, z]),
            np.array([x + ex / 2, y + ey / 2, z + self.size[2]]),
        )


@dataclass
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    instance: np.ndarray  # (H, W) int32 object id, -1 for floor and walls
    depth: np.ndarray | None = None  # (H, W) float32 metres


def _quat(facing: int) -> list[float]:
    return list(pb.getQuaternionFromEuler([0.0, 0.0, facing * math.pi / 2]))


class Scene:
    """One floorplan's bodies in its own pybullet DIRECT client: a container of objects and
    their states, with rendering and visibility. Build a populated ``(floorplan, variant)``
    world with :func:`affnav_sb3.world.build.build_scene`.

    :param floorplan: a floorplan name such as ``"FloorPlan1"``.
    """

    def __init__(self, floorplan: str):
        self.floorplan: Floorplan = make_floorplan(floorplan)
        self.variant: int | None = None  # set by build_scene
        self.client = pb.connect(pb.DIRECT)
        self.objects: list[SceneObject] = []
        self.held: int | None = None  # the object in the agent's hand
        self._visible_cache: dict[tuple[float, float, int], frozenset[int]] = {}
        self._static_visible: dict[tuple[float, float], frozenset[int]] = {}
        self._moves = 0  # bumps when a movable object moves, invalidating visibility
        self._uid_to_obj: dict[int, int] = {}
        self._visual_cache: dict[tuple, int] = {}
        self._collision_cache: dict[tuple, int] = {}
        self._build_room()
        for p in self.floorplan.placements:
            parent = None if p.parent is None else p.parent
            self.add_object(p.type, (p.x, p.y, p.z), p.facing, p.size, fixed=True, parent=parent)
        self._seg_lut = np.full(1, -1, dtype=np.int32)
        self.refresh_segmentation()
        self._proj = pb.computeProjectionMatrixFOV(FIELD_OF_VIEW, 1.0, 0.05, 12.0)

    # ------------------------------------------------------------------ building
    @property
    def name(self) -> str:
        return f"{self.floorplan.name}_{self.variant}"

    def _shape_ids(self, geom: str, dims: tuple, rgba: tuple) -> tuple[int, int]:
        kw = {"physicsClientId": self.client}
        if geom == "box":
            vkw, ckw = {"halfExtents": dims}, {"halfExtents": dims}
            code = pb.GEOM_BOX
        elif geom == "cylinder":
            vkw, ckw = (
                {"radius": dims[0], "length": dims[1]},
                {"radius": dims[0], "height": dims[1]},
            )
            code = pb.GEOM_CYLINDER
        else:
            vkw = ckw = {"radius": dims[0]}
            code = pb.GEOM_SPHERE
        vkey = (geom, dims, rgba)
        if vkey not in self._visual_cache:
            self._visual_cache[vkey] = pb.createVisualShape(code, rgbaColor=rgba, **vkw, **kw)
        ckey = (geom, dims)
        if ckey not in self._collision_cache:
            self._collision_cache[ckey] = pb.createCollisionShape(code, **ckw, **kw)
        return self._visual_cache[vkey], self._collision_cache[ckey]

    def _multibody(self, part_list, colors, position, facing) -> int:
        vis, col, offs = [], [], []
        for prt, rgba in zip(part_list, colors):
            v, c = self._shape_ids(prt.geom, tuple(round(d, 5) for d in prt.dims), rgba)
            vis.append(v)
            col.append(c)
            offs.append(prt.offset)
        base = np.array(offs[0])
        rot = np.array(pb.getMatrixFromQuaternion(_quat(facing))).reshape(3, 3)
        n = len(part_list) - 1
        return pb.createMultiBody(
            baseMass=0,
            baseCollisionShapeIndex=col[0],
            baseVisualShapeIndex=vis[0],
            basePosition=list(np.array(position) + rot @ base),
            baseOrientation=_quat(facing),
            linkMasses=[0] * n,
            linkCollisionShapeIndices=col[1:],
            linkVisualShapeIndices=vis[1:],
            linkPositions=[list(np.array(o) - base) for o in offs[1:]],
            linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[pb.JOINT_FIXED] * n,
            linkJointAxis=[[0, 0, 1]] * n,
            physicsClientId=self.client,
        )

    def _build_room(self) -> None:
        fp = self.floorplan
        w, d, t = fp.width, fp.depth, 0.1
        floor = (*fp.floor_color, 1.0)
        wall = (*fp.wall_color, 1.0)
        slabs = [
            ((w / 2, d / 2, -0.05), (w / 2 + t, d / 2 + t, 0.05), floor),
            ((w / 2, -t / 2, WALL_HEIGHT / 2), (w / 2 + t, t / 2, WALL_HEIGHT / 2), wall),
            ((w / 2, d + t / 2, WALL_HEIGHT / 2), (w / 2 + t, t / 2, WALL_HEIGHT / 2), wall),
            ((-t / 2, d / 2, WALL_HEIGHT / 2), (t / 2, d / 2, WALL_HEIGHT / 2), wall),
            ((w + t / 2, d / 2, WALL_HEIGHT / 2), (t / 2, d / 2, WALL_HEIGHT / 2), wall),
        ]
        self.room_bodies = []
        for centre, half, rgba in slabs:
            v, c = self._shape_ids("box", half, rgba)
            self.room_bodies.append(
                pb.createMultiBody(0, c, v, list(centre), physicsClientId=self.client)
            )

    def add_object(
        self,
        type_name: str,
        position,
        facing: int,
        size=None,
        fixed=False,
        parent: int | None = None,
        state: ObjectState | None = None,
    ) -> SceneObject:
        """Create a body for ``type_name`` with its footprint centre-bottom at ``position``."""
        kind = get_type(type_name)
        size = tuple(size or kind.size)
        part_list = parts(kind.shape, size)
        colors = [(*(kind.accent if prt.accent else kind.color), 1.0) for prt in part_list]
        body = self._multibody(part_list, colors, position, facing)
        obj = SceneObject(
            len(self.objects),
            type_name,
            body,
            size,
            facing,
            tuple(position),
            fixed,
            parent,
            state or ObjectState(),
        )
        self.objects.append(obj)
        self._uid_to_obj[body] = obj.id
        return obj

    def refresh_segmentation(self) -> None:
        """Map every body to its object again; call after adding objects."""
        top = max(self._uid_to_obj) + 1
        self._seg_lut = np.full(top + 1, -1, dtype=np.int32)
        for uid, oid in self._uid_to_obj.items():
            self._seg_lut[uid] = oid

    # ------------------------------------------------------------------ state
    def move_object(self, obj_id: int, position, parent: int | None) -> None:
        """Move an object (``position=None`` parks it out of sight, e.g. while held)."""
        obj = self.objects[obj_id]
        obj.parent = parent
        self._moves += 1
        if position is None:
            obj.position = (obj.position[0], obj.position[1], _PARKED_Z)
        else:
            obj.position = tuple(float(v) for v in position)
        self._sync_pose(obj)

    def _sync_pose(self, obj: SceneObject) -> None:
        prts = parts(obj.kind.shape, obj.size)
        rot = np.array(pb.getMatrixFromQuaternion(_quat(obj.facing))).reshape(3, 3)
        base = np.array(obj.position) + rot @ np.array(prts[0].offset)
        pb.resetBasePositionAndOrientation(
            obj.body, list(base), _quat(obj.facing), physicsClientId=self.client
        )

    def set_type(self, obj_id: int, type_name: str) -> None:
        """Change an object's type in place (slicing); its colours follow the new type."""
        obj = self.objects[obj_id]
        obj.type = type_name
        self.refresh_look(obj_id)

    def refresh_look(self, obj_id: int) -> None:
        """Recolour an object so that its open, on and dirty states can be seen."""
        obj = self.objects[obj_id]
        kind = obj.kind
        for link, prt in enumerate(parts(kind.shape, obj.size), start=-1):
            base = np.array(kind.accent if prt.accent else kind.color)
            if prt.role == "door" and obj.state.is_open:
                base = np.array(_OPEN_COLOR)
            if prt.role == "indicator" and obj.state.is_on:
                base = np.array(_ON_COLORS.get(obj.type, (1.0, 1.0, 0.0)))
            if obj.state.dirty and kind.cleanable:
                base = 0.45 * base + 0.55 * _DIRT
            pb.changeVisualShape(
                obj.body, link, rgbaColor=[*base, 1.0], physicsClientId=self.client
            )

    def snapshot(self) -> tuple:
        return self.held, [(o.type, o.position, o.parent, copy.copy(o.state)) for o in self.objects]

    def restore(self, snapshot: tuple) -> None:
        """Return to a :meth:`snapshot`; objects added since then are parked."""
        self.held, snap = snapshot
        for obj in self.objects[len(snap) :]:
            if obj.position[2] != _PARKED_Z:
                self.move_object(obj.id, None, None)
        for obj, (type_name, position, parent, state) in zip(self.objects, snap):
            moved = obj.position != position
            look = obj.type != type_name or obj.state != state
            obj.parent, obj.state = parent, copy.copy(state)
            if moved:
                obj.position = position
                self._sync_pose(obj)
                self._moves += 1
            if look:
                obj.type = type_name
                self.refresh_look(obj.id)

    def children(self, obj_id: int) -> list[int]:
        return [o.id for o in self.objects if o.parent == obj_id]

    def ancestors(self, obj_id: int) -> list[int]:
        out, p = [], self.objects[obj_id].parent
        while p is not None:
            out.append(p)
            p = self.objects[p].parent
        return out

    # ------------------------------------------------------------------ rendering
    def camera(self, agent: AgentState) -> list[float]:
        r, h = math.radians(agent.rotation), math.radians(agent.horizon)
        eye = [agent.x, agent.z, CAMERA_HEIGHT]
        look = [math.sin(r) * math.cos(h), math.cos(r) * math.cos(h), -math.sin(h)]
        return pb.computeViewMatrix(eye, [e + v for e, v in zip(eye, look)], [0, 0, 1])

    def render(
        self, agent: AgentState, width: int = 64, height: int | None = None, depth: bool = False
    ) -> Frame:
        """Render the egocentric view: RGB, instance segmentation and optionally depth."""
        height = height or width
        _, _, rgba, zbuf, seg = pb.getCameraImage(
            width,
            height,
            self.camera(agent),
            self._proj,
            renderer=pb.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=[0.4, -0.6, 1.0],
            physicsClientId=self.client,
        )
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        seg = np.asarray(seg, dtype=np.int64).reshape(height, width)
        inst = np.where(seg >= 0, self._seg_lut[np.clip(seg, 0, len(self._seg_lut) - 1)], -1)
        out = Frame(np.ascontiguousarray(rgba[..., :3]), inst.astype(np.int32))
        if depth:
            near, far = 0.05, 12.0
            z = np.asarray(zbuf, dtype=np.float32).reshape(height, width)
            out.depth = (far * near / (far - (far - near) * z)).astype(np.float32)
        return out

    def distance_to(self, obj_id: int, x: float, z: float) -> float:
        """Horizontal distance from a floor point to an object's footprint."""
        lo, hi = self.objects[obj_id].aabb()
        dx = max(lo[0] - x, 0.0, x - hi[0])
        dy = max(lo[1] - z, 0.0, z - hi[1])
        return math.hypot(dx, dy)

    def visible_objects(
        self, x: float, z: float, resolution: int = VISIBILITY_RESOLUTION, static: bool = False
    ) -> frozenset[int]:
        """O(p): objects in the segmentation from (x, z) at any rotation and horizon, within
        :data:`VISIBILITY_DISTANCE`. Cached until a movable object moves.

        :param static: reuse the first answer for this place even after objects moved; right for
            asking about furniture, which never moves and is not hidden by small objects.
        """
        if static:
            place = (round(x, 3), round(z, 3))
            if place not in self._static_visible:
                self._static_visible[place] = self.visible_objects(x, z, resolution)
            return self._static_visible[place]
        key = (round(x, 3), round(z, 3), self._moves)
        if key in self._visible_cache:
            return self._visible_cache[key]
        seen: set[int] = set()
        for rot in ROTATIONS:
            for hor in HORIZONS:
                ids = np.unique(self.render(AgentState(x, z, rot, hor), resolution).instance)
                seen.update(int(i) for i in ids if i >= 0)
        out = frozenset(i for i in seen if self.distance_to(i, x, z) <= VISIBILITY_DISTANCE)
        self._visible_cache[key] = out
        return out

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
