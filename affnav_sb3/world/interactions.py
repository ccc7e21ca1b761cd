"""Interactions and their physical checks: the simulator, not a planner, decides what succeeds.

Every action returns an :class:`InteractionResult`. A legal-but-impossible request (the
Microwave is closed, there is no room on the CounterTop) fails with a reason and leaves the world
unchanged; it never raises. State effects follow DESIGN.md and are applied after every change by
:func:`apply_effects`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from affnav_sb3.world.scene import VISIBILITY_DISTANCE, Scene

# Where a shape's support surface lies, as a share of its height (seats are lower than backs).
SURFACE_HEIGHT = {"sofa": 0.5}
# Receptacles whose contents rest on the inner bottom and may stick out at the top.
_OPEN_TOP = ("basin", "pan", "pot", "toaster", "cylinder")
_FAUCET_REACH = 0.35  # a basin this close to a faucet's footprint lies under its spout
_SPOT_STEP = 0.04
_KNIVES = ("Knife", "ButterKnife")


@dataclass(frozen=True)
class InteractionResult:
    success: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.success


OK = InteractionResult(True)


def _fail(reason: str) -> InteractionResult:
    return InteractionResult(False, reason)


def _reach(scene: Scene, obj_id: int, agent_xz: tuple[float, float]) -> InteractionResult:
    """The object must be within reach and visible, or inside something that is."""
    obj = scene.objects[obj_id]
    d = scene.distance_to(obj_id, *agent_xz)
    if d > VISIBILITY_DISTANCE:
        return _fail(f"{obj.type} is out of reach ({d:.2f} m > {VISIBILITY_DISTANCE} m)")
    fixed = obj.fixed or any(scene.objects[a].fixed for a in scene.ancestors(obj_id))
    seen = scene.visible_objects(*agent_xz, static=fixed)
    if obj_id not in seen and not any(a in seen for a in scene.ancestors(obj_id)):
        return _fail(f"{obj.type} is not visible from here")
    return OK


def _accept_list(types) -> str:
    names = sorted(types)
    if len(names) > 6:
        return ", ".join(names[:6]) + ", ..."
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def find_spot(
    scene: Scene, obj_id: int, receptacle_id: int, rng: np.random.Generator | None = None
) -> tuple[float, float, float] | None:
    """A collision-free pose for ``obj_id`` on or in ``receptacle_id``, or ``None``.

    Candidates lie on a grid over the support area: centre-out, or shuffled by ``rng``. Each is
    checked with pybullet's AABB overlap query and then a contact test against the bodies found.
    """
    obj = scene.objects[obj_id]
    for facing in (obj.facing, (obj.facing + 1) % 4):  # try the object turned a quarter too
        obj.facing = facing
        spot = _find_spot(scene, obj_id, receptacle_id, rng)
        if spot is not None:
            return spot
    obj.facing = (obj.facing + 3) % 4
    scene._sync_pose(obj)
    return None


def _find_spot(scene, obj_id, receptacle_id, rng):
    obj, rec = scene.objects[obj_id], scene.objects[receptacle_id]
    kind = rec.kind
    ex, ey = obj.extent
    h = obj.size[2]
    lo, hi = rec.aabb()
    if kind.receptacle == "on":
        z = rec.position[2] + rec.size[2] * SURFACE_HEIGHT.get(kind.shape, 1.0)
        area_lo, area_hi = lo[:2], hi[:2]
    else:
        margin = np.array([rec.extent[0], rec.extent[1]]) * 0.05
        area_lo, area_hi = lo[:2] + margin, hi[:2] - margin
        z = lo[2] + 0.02 if kind.shape in _OPEN_TOP else lo[2] + 0.05
        if kind.shape not in _OPEN_TOP and z + h > hi[2] - 0.03:
            return None
    xs = np.arange(area_lo[0] + ex / 2, area_hi[0] - ex / 2 + 1e-6, _SPOT_STEP)
    ys = np.arange(area_lo[1] + ey / 2, area_hi[1] - ey / 2 + 1e-6, _SPOT_STEP)
    if len(xs) == 0 or len(ys) == 0:
        return None
    cand = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    if rng is None:
        centre = (area_lo + area_hi) / 2
        cand = cand[np.argsort(np.abs(cand - centre).sum(1), kind="stable")]
    else:
        cand = cand[rng.permutation(len(cand))]
    allowed = {rec.body, obj.body, *scene.room_bodies[:1]}
    allowed |= {scene.objects[a].body for a in scene.ancestors(receptacle_id)}
    saved = obj.position
    # Static bodies moved by reset keep stale broadphase AABBs until collision detection runs.
    pb.performCollisionDetection(physicsClientId=scene.client)
    for cx, cy in cand[:400]:
        amin = [cx - ex / 2 + 1e-3, cy - ey / 2 + 1e-3, z + 1e-3]
        amax = [cx + ex / 2 - 1e-3, cy + ey / 2 - 1e-3, z + h - 1e-3]
        hits = pb.getOverlappingObjects(amin, amax, physicsClientId=scene.client) or []
        others = {uid for uid, _ in hits} - allowed
        if others:
            obj.position = (float(cx), float(cy), float(z))
            scene._sync_pose(obj)
            touching = any(
                pb.getClosestPoints(obj.body, uid, 0.0, physicsClientId=scene.client)
                for uid in others
            )
            obj.position = saved
            scene._sync_pose(obj)
            if touching:
                continue
        return float(cx), float(cy), float(z)
    return None


def pickup(scene: Scene, obj_id: int, agent_xz) -> InteractionResult:
    obj = scene.objects[obj_id]
    if scene.held is not None:
        return _fail(f"hand is already holding {scene.objects[scene.held].type}")
    if not obj.kind.pickupable:
        return _fail(f"{obj.type} cannot be picked up")
    if obj.parent is not None:
        p = scene.objects[obj.parent]
        if p.kind.openable and not p.state.is_open:
            return _fail(f"{obj.type} is inside {p.type}, which is closed")
    if not (r := _reach(scene, obj_id, agent_xz)):
        return r
    if scene.children(obj_id):
        return _fail(f"{obj.type} has objects on or in it")
    scene.move_object(obj_id, None, None)
    scene.held = obj_id
    return OK


def put(scene: Scene, receptacle_id: int, agent_xz) -> InteractionResult:
    """Put the held object on or in a receptacle."""
    rec = scene.objects[receptacle_id]
    if scene.held is None:
        return _fail("hand is empty")
    held = scene.objects[scene.held]
    if rec.kind.receptacle is None:
        return _fail(f"{rec.type} is not a receptacle")
    if not (r := _reach(scene, receptacle_id, agent_xz)):
        return r
    if rec.kind.openable and not rec.state.is_open:
        return _fail(f"{rec.type} is closed")
    if not rec.kind.can_contain(held.type):
        return _fail(f"{rec.type} accepts only {_accept_list(rec.kind.accepts)}")
    spot = find_spot(scene, held.id, receptacle_id)
    if spot is None:
        word = "on" if rec.kind.receptacle == "on" else "in"
        return _fail(f"no free space {word} {rec.type}")
    scene.move_object(held.id, spot, receptacle_id)
    scene.held = None
    apply_effects(scene)
    return OK


def _switch(
    scene: Scene, obj_id: int, agent_xz, attr: str, value: bool, able: str, words: tuple[str, str]
) -> InteractionResult:
    obj = scene.objects[obj_id]
    if not getattr(obj.kind, able):
        return _fail(f"{obj.type} cannot be {words[0]}")
    if getattr(obj.state, attr) == value:
        return _fail(f"{obj.type} is already {words[1]}")
    if not (r := _reach(scene, obj_id, agent_xz)):
        return r
    setattr(obj.state, attr, value)
    scene.refresh_look(obj_id)
    apply_effects(scene)
    return OK


def open_object(scene: Scene, obj_id: int, agent_xz) -> InteractionResult:
    return _switch(scene, obj_id, agent_xz, "is_open", True, "openable", ("opened", "open"))


def close_object(scene: Scene, obj_id: int, agent_xz) -> InteractionResult:
    return _switch(scene, obj_id, agent_xz, "is_open", False, "openable", ("closed", "closed"))


def toggle_on(scene: Scene, obj_id: int, agent_xz) -> InteractionResult:
    return _switch(scene, obj_id, agent_xz, "is_on", True, "toggleable", ("toggled", "on"))


def toggle_off(scene: Scene, obj_id: int, agent_xz) -> InteractionResult:
    return _switch(scene, obj_id, agent_xz, "is_on", False, "toggleable", ("toggled", "off"))


def slice_object(scene: Scene, obj_id: int, agent_xz) -> InteractionResult:
    obj = scene.objects[obj_id]
    if obj.kind.slices_into is None:
        return _fail(f"{obj.type} cannot be sliced")
    if scene.held is None or scene.objects[scene.held].type not in _KNIVES:
        return _fail("slicing needs a Knife or ButterKnife in hand")
    if not (r := _reach(scene, obj_id, agent_xz)):
        return r
    scene.set_type(obj_id, obj.kind.slices_into)
    return OK


def faucet_basins(scene: Scene, faucet_id: int) -> list[int]:
    """The basins under a faucet's spout."""
    fx, fy, _ = scene.objects[faucet_id].position
    return [
        o.id
        for o in scene.objects
        if o.kind.basin and scene.distance_to(o.id, fx, fy) <= _FAUCET_REACH
    ]


def apply_effects(scene: Scene) -> None:
    """Heat, cool and clean what the active sources act on (DESIGN.md's rules)."""
    for src in scene.objects:
        kind, st = src.kind, src.state
        if kind.heat_mode == "inside_closed_on" and st.is_on and not st.is_open:
            _set_temp(scene, scene.children(src.id), "Hot")
        elif kind.heat_mode == "inside_on" and st.is_on:
            _set_temp(scene, scene.children(src.id), "Hot")
        elif kind.heat_mode == "vessel_on" and st.is_on:
            for v in scene.children(src.id):
                if scene.objects[v].kind.vessel:
                    _set_temp(scene, scene.children(v), "Hot")
        elif kind.cold_source and not st.is_open:
            _set_temp(scene, scene.children(src.id), "Cold")
        elif kind.water_source and st.is_on:
            for basin in faucet_basins(scene, src.id):
                for c in scene.children(basin):
                    o = scene.objects[c]
                    if o.kind.cleanable and o.state.dirty:
                        o.state.dirty = False
                        scene.refresh_look(c)


def _set_temp(scene: Scene, ids, temperature: str) -> None:
    for i in ids:
        o = scene.objects[i]
        if o.kind.heatable if temperature == "Hot" else o.kind.coolable:
            o.state.temperature = temperature


ACTIONS = {
    "pickup": pickup,
    "put": put,
    "open": open_object,
    "close": close_object,
    "toggle_on": toggle_on,
    "toggle_off": toggle_off,
    "slice": slice_object,
}


def give(scene: Scene, type_name: str, **state) -> int:
    """Put a new object of ``type_name`` in the agent's (empty) hand and return its id.

    Parked objects of the same type are reused, so that repeated calls (one per executed plan)
    do not grow the pybullet world.
    """
    from affnav_sb3.world.scene import ObjectState

    if scene.held is not None:
        raise RuntimeError("give() needs an empty hand")
    spare = next(
        (
            o
            for o in scene.objects
            if o.type == type_name and o.position[2] < -1 and o.parent is None and not o.fixed
        ),
        None,
    )
    if spare is None:
        spare = scene.add_object(type_name, (0.0, 0.0, -20.0), 0)
        scene.refresh_segmentation()
    spare.state = ObjectState(**state)
    scene.refresh_look(spare.id)
    scene.held = spare.id
    return spare.id
