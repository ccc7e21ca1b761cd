"""Variants: seeded arrangements of small objects and randomised states in one floorplan."""

from __future__ import annotations

import numpy as np

from affnav_sb3.world.catalog import get_type, pickupable_type_names, spawn_settings
from affnav_sb3.world.floorplans import GENERATOR_VERSION
from affnav_sb3.world.scene import Scene

MIN_OBJECTS, MAX_OBJECTS = 10, 30


def populate(scene: Scene, variant: int) -> None:
    """Place 10-30 small objects on or in compatible receptacles, collision-free, and randomise
    the states of objects and openable furniture."""
    from affnav_sb3.world.interactions import find_spot

    fp = scene.floorplan
    rng = np.random.default_rng([GENERATOR_VERSION, fp.number, 7919, variant])
    spawn = spawn_settings()
    for obj in scene.objects:
        if obj.kind.openable and rng.random() < spawn["open"]:
            obj.state.is_open = True
            scene.refresh_look(obj.id)
    fixed_types = {o.type for o in scene.objects}
    candidates = [
        t
        for t in pickupable_type_names()
        if fp.room_type in get_type(t).rooms and t not in fixed_types
    ]
    target = int(rng.integers(MIN_OBJECTS, MAX_OBJECTS + 1))
    temps, probs = zip(*spawn["temperature"].items())
    placed = attempts = 0
    while placed < target and attempts < target * 6:
        attempts += 1
        type_name = str(candidates[int(rng.integers(len(candidates)))])
        kind = get_type(type_name)
        receptacles = [o.id for o in scene.objects if o.kind.can_contain(type_name)]
        if not receptacles:
            continue
        obj = scene.add_object(type_name, (0.0, 0.0, -20.0), int(rng.integers(4)))
        for rec in rng.permutation(receptacles):
            spot = find_spot(scene, obj.id, int(rec), rng)
            if spot is not None:
                scene.move_object(obj.id, spot, int(rec))
                break
        else:
            continue  # stays parked; a fresh object is tried
        if kind.cleanable:
            obj.state.dirty = bool(rng.random() < spawn["dirty"])
        if kind.heatable or kind.coolable:
            obj.state.temperature = str(rng.choice(temps, p=probs))
        scene.refresh_look(obj.id)
        placed += 1
