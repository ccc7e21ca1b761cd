"""The simulator: catalogue, floorplans, scene, grid and interaction rules."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pybullet as pb
import pytest

from affnav_sb3.world import interactions as act
from affnav_sb3.world.build import build_scene
from affnav_sb3.world.catalog import get_type, pickupable_type_names, tool_type_names, type_names
from affnav_sb3.world.floorplans import floorplan_names, make_floorplan
from affnav_sb3.world.grid import GRID_STEP, NavGrid
from affnav_sb3.world.scene import _PARKED_Z, AgentState, Scene


def test_catalogue_sizes_and_required_types():
    assert len(type_names()) >= 60
    assert len(pickupable_type_names()) >= 45
    assert len(tool_type_names()) >= 20
    for name in (
        "Book",
        "TeddyBear",
        "ScrubBrush",
        "PaperTowelRoll",
        "WineBottle",
        "Toaster",
        "StoveBurner",
        "Faucet",
        "Safe",
        "Pan",
        "Pot",
        "GarbageCan",
    ):
        get_type(name)
    assert get_type("Pan").pickupable and get_type("Pan").is_tool
    assert get_type("Toaster").accepts == {"Bread", "BreadSliced"}


def test_unknown_type_lists_close_matches():
    with pytest.raises(ValueError, match="Toaster"):
        get_type("Toastr")


def test_floorplans_names_splits_and_sizes():
    names = floorplan_names()
    assert len(names) == 120
    for room in ("Kitchen", "LivingRoom", "Bedroom", "Bathroom"):
        splits = [make_floorplan(n).split for n in floorplan_names(room)]
        assert (splits.count("train"), splits.count("val"), splits.count("test")) == (20, 5, 5)
    for n in names:
        fp = make_floorplan(n)
        assert 3.0 <= fp.width <= 8.0 and 3.0 <= fp.depth <= 8.0


def test_absence_is_part_of_the_task():
    kitchens = [{p.type for p in make_floorplan(n).placements} for n in floorplan_names("Kitchen")]
    assert all(
        {"CounterTop", "SinkBasin", "Faucet", "StoveBurner", "Fridge"} <= k for k in kitchens
    )
    assert any("Toaster" not in k for k in kitchens) and any("Toaster" in k for k in kitchens)
    assert any(not {"Pan", "Pot"} & k for k in kitchens)


def test_unknown_floorplan():
    with pytest.raises(ValueError, match="FloorPlan1-30"):
        make_floorplan("FloorPlan99")


_HASH_SNIPPET = """
import hashlib, numpy as np
from affnav_sb3.world.build import build_scene
from affnav_sb3.world.scene import AgentState
s = build_scene("FloorPlan{n}", 3)
h = hashlib.sha256()
for o in s.objects:
    h.update(repr((o.type, [round(v, 6) for v in o.position], o.parent, o.state)).encode())
f = s.render(AgentState(1.0, 1.0, 90, 0), 64)
h.update(f.rgb.tobytes()); h.update(f.instance.tobytes())
print(h.hexdigest())
"""


@pytest.mark.parametrize("number", [2, 405])
def test_same_world_in_two_processes(number):
    code = _HASH_SNIPPET.format(n=number)
    out = [
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout.strip()
        for _ in range(2)
    ]
    assert out[0] == out[1] and len(out[0]) == 64


def test_variant_places_10_to_30_objects_on_compatible_receptacles():
    for variant in range(3):
        s = build_scene("FloorPlan301", variant)
        small = [o for o in s.objects if not o.fixed and o.position[2] > -1]
        assert 10 <= len(small) <= 30
        for o in small:
            assert s.objects[o.parent].kind.can_contain(o.type)
            # ... and by hand, not only the catalogue the placer itself reads: small objects
            # stand on furniture or in boxes, never on the floor, walls or each other.
            assert s.objects[o.parent].fixed or s.objects[o.parent].type == "Box", o.type
            family = {o.id, *s.ancestors(o.id), *s.children(o.id)}
            others = [q.body for q in small if q.id not in family]
            assert not any(
                pb.getClosestPoints(o.body, b, -0.002, physicsClientId=s.client) for b in others
            )


def test_render_shapes_and_segmentation():
    s = build_scene("FloorPlan1", 0)
    f = s.render(AgentState(2.0, 2.0, 0, 30), 96, depth=True)
    assert f.rgb.shape == (96, 96, 3) and f.rgb.dtype == np.uint8
    assert f.instance.shape == (96, 96) and f.depth.shape == (96, 96)
    assert f.instance.max() < len(s.objects)
    assert (f.depth > 0).all() and (f.depth < 13).all()
    # The pixels name objects, several of them, each in front of the camera (facing +x from
    # x = 2 here): no object wholly behind it is drawn.
    seen = s.render(AgentState(2.0, 2.0, 90, 0), 96).instance
    ids = {int(i) for i in np.unique(seen) if i >= 0}
    assert len(ids) >= 3
    for i in ids:
        (_, _, _), (x1, _, _) = pb.getAABB(s.objects[i].body, physicsClientId=s.client)
        assert x1 > 2.0 - 0.05, (s.objects[i].type, x1)


@pytest.fixture(scope="module")
def grid_scene():
    s = build_scene("FloorPlan205", None)
    return s, NavGrid(s.floorplan)


def test_grid_is_connected_and_outside_furniture(grid_scene):
    s, g = grid_scene
    d = g.distances_to([0])
    assert (d >= 0).all()
    col = pb.createCollisionShape(
        pb.GEOM_CYLINDER, radius=0.19, height=1.0, physicsClientId=s.client
    )
    probe = pb.createMultiBody(0, col, -1, [0, 0, -5], physicsClientId=s.client)
    bodies = [o.body for o in s.objects if o.position[2] < 1.4]
    for x, z in g.positions:
        pb.resetBasePositionAndOrientation(
            probe, [x, z, 0.55], [0, 0, 0, 1], physicsClientId=s.client
        )
        assert not any(
            pb.getClosestPoints(probe, b, 0.0, physicsClientId=s.client) for b in bodies
        ), (x, z)


def test_level_states_are_every_rotation_of_each_position_at_horizon_0(grid_scene):
    from affnav_sb3.world.grid import level_states
    from affnav_sb3.world.scene import ROTATIONS

    _, g = grid_scene
    positions = [0, 7, g.n_positions - 1]
    states = level_states(np.array(positions))
    assert [g.decode(int(s)) for s in states] == [(p, r, 0) for p in positions for r in ROTATIONS]
    assert list(states) == [g.state_id(p, r, 0) for p in positions for r in ROTATIONS]


def test_move_ahead_into_obstacle_stays_and_bfs_is_shortest(grid_scene):
    _, g = grid_scene
    blocked = [(s, a) for s in range(g.n_states) for a in [0] if g.transitions[s, 0] == s]
    assert blocked  # walls exist
    # MoveAhead goes one grid step the way the agent faces (yaw 0 along +z, 90 along +x, as in
    # AI2-THOR), keeping rotation and horizon, or stays where no position is there.
    where = {
        (round(x / GRID_STEP), round(z / GRID_STEP)): k for k, (x, z) in enumerate(g.positions)
    }
    for s in range(g.n_states):
        pos, rot, hor = g.decode(s)
        x, z = g.positions[pos]
        ahead = (round(x / GRID_STEP + np.sin(np.radians(rot))),
                 round(z / GRID_STEP + np.cos(np.radians(rot))))  # fmt: skip
        want = g.state_id(where[ahead], rot, hor) if ahead in where else s
        assert g.transitions[s, 0] == want, (s, g.decode(s))
    # BFS distances agree with a plain Python BFS from one goal position.
    goal = {g.n_positions // 2}
    d = g.distances_to(goal)
    goal_states = set(g.states_at(goal).tolist())
    for start in range(0, g.n_states, 97):
        seen, frontier, steps = {start}, [start], 0
        while not goal_states & set(frontier):
            frontier = {int(t) for s in frontier for t in g.transitions[s]} - seen
            seen |= frontier
            frontier = list(frontier)
            steps += 1
        assert d[start] == steps


# ---------------------------------------------------------------- interactions
def _kitchen_with(*types: str) -> Scene:
    for n in floorplan_names("Kitchen"):
        if set(types) <= {p.type for p in make_floorplan(n).placements}:
            return build_scene(n, None)
    raise AssertionError(f"no kitchen has {types}")


def _near(scene: Scene, obj_id: int) -> tuple[float, float]:
    g = NavGrid(scene.floorplan)
    order = np.argsort([scene.distance_to(obj_id, x, z) for x, z in g.positions])
    for k in order[:12]:
        x, z = g.positions[k]
        if obj_id in scene.visible_objects(x, z):
            return float(x), float(z)
    raise AssertionError(f"{scene.objects[obj_id].type} not visible from any place")


def _first(scene: Scene, type_name: str, pred=lambda o: True) -> int:
    return next(o.id for o in scene.objects if o.type == type_name and pred(o))


def test_toaster_heats_bread_only():
    s = _kitchen_with("Toaster")
    t = _first(s, "Toaster")
    here = _near(s, t)
    act.give(s, "Apple")
    before = s.snapshot()
    r = act.put(s, t, here)
    assert not r and r.reason == "Toaster accepts only Bread and BreadSliced"
    assert s.snapshot()[0] == before[0]  # unchanged: still held
    s.objects[s.held].position = (0.0, 0.0, -20.0)
    s.held = None
    bread = act.give(s, "Bread")
    assert act.put(s, t, here)
    assert s.objects[bread].state.temperature == "RoomTemp"
    assert act.toggle_on(s, t, here)
    assert s.objects[bread].state.temperature == "Hot"
    act.give(s, "Bread")
    assert act.put(s, t, here).reason == "no free space in Toaster"


def test_microwave_heats_only_closed_and_on():
    s = _kitchen_with("Microwave")
    m = _first(s, "Microwave")
    here = _near(s, m)
    potato = act.give(s, "Potato")
    assert act.put(s, m, here).reason == "Microwave is closed"
    assert act.open_object(s, m, here)
    assert act.put(s, m, here)
    assert act.toggle_on(s, m, here)
    assert s.objects[potato].state.temperature == "RoomTemp"  # open: no heat
    assert act.close_object(s, m, here)
    assert s.objects[potato].state.temperature == "Hot"


def test_stove_heats_through_a_vessel_only():
    s = _kitchen_with("StoveBurner", "Pot")
    pot = _first(s, "Pot")
    burner = s.objects[pot].parent
    here = _near(s, burner)
    egg = act.give(s, "Egg")
    assert act.put(s, pot, here)
    assert act.toggle_on(s, burner, here)
    assert s.objects[egg].state.temperature == "Hot"
    s = next(
        build_scene(n, None)
        for n in floorplan_names("Kitchen")
        if sum(p.type == "StoveBurner" for p in make_floorplan(n).placements)
        > sum(p.type in ("Pan", "Pot") for p in make_floorplan(n).placements)
    )
    bare = next(o.id for o in s.objects if o.type == "StoveBurner" and not s.children(o.id))
    act.give(s, "Bread")
    r = act.put(s, bare, _near(s, bare))
    assert not r and "accepts only Kettle, Pan and Pot" in r.reason


def test_fridge_cools_when_closed_and_faucet_cleans_the_basin():
    s = _kitchen_with("Fridge")
    f = _first(s, "Fridge")
    here = _near(s, f)
    apple = act.give(s, "Apple")
    act.open_object(s, f, here)
    assert act.put(s, f, here)
    assert s.objects[apple].state.temperature == "RoomTemp"
    assert act.close_object(s, f, here)
    assert s.objects[apple].state.temperature == "Cold"
    assert act.close_object(s, f, here).reason == "Fridge is already closed"
    sink, faucet = _first(s, "SinkBasin"), _first(s, "Faucet")
    assert act.faucet_basins(s, faucet) == [sink]
    here = _near(s, sink)
    mug = act.give(s, "Mug", dirty=True)
    assert act.put(s, sink, here)
    assert s.objects[mug].state.dirty
    assert act.toggle_on(s, faucet, here)
    assert not s.objects[mug].state.dirty


def test_failure_reasons_for_pickup_reach_and_slice():
    s = _kitchen_with("Fridge")
    f = _first(s, "Fridge")
    here = _near(s, f)
    assert act.pickup(s, f, here).reason == "Fridge cannot be picked up"
    assert act.put(s, f, here).reason == "hand is empty"
    far = max(
        ((float(x), float(z)) for x, z in NavGrid(s.floorplan).positions),
        key=lambda p: s.distance_to(f, *p),
    )
    assert "out of reach" in act.open_object(s, f, far).reason
    act.give(s, "Tomato")
    assert "already holding Tomato" in act.pickup(s, f, here).reason
    ctr = _first(s, "CounterTop")
    chere = _near(s, ctr)
    tomato = s.held
    assert act.put(s, ctr, chere)
    assert (
        act.slice_object(s, tomato, chere).reason == "slicing needs a Knife or ButterKnife in hand"
    )
    act.give(s, "Knife")
    assert act.slice_object(s, tomato, chere)
    assert s.objects[tomato].type == "TomatoSliced"
    assert act.toggle_on(s, ctr, chere).reason == "CounterTop cannot be toggled"


def test_snapshot_restore_is_exact():
    s = build_scene("FloorPlan1", 1)
    snap = s.snapshot()
    frame = s.render(AgentState(2.0, 2.0, 0, 30), 64).rgb
    f = _first(s, "Fridge")
    act.give(s, "Apple")
    here = _near(s, f)
    if not s.objects[f].state.is_open:
        assert act.open_object(s, f, here)
    assert act.put(s, f, here)
    assert s.snapshot() != snap  # there is something to undo
    s.restore(snap)
    after = s.snapshot()[1]
    assert after[: len(snap[1])] == snap[1] and s.held is None
    # The apple added since is parked out of sight, not left in the fridge.
    assert after[len(snap[1]) :] and all(
        pos[2] == _PARKED_Z for _, pos, _, _ in after[len(snap[1]) :]
    )
    assert np.array_equal(s.render(AgentState(2.0, 2.0, 0, 30), 64).rgb, frame)


def test_frame_hash_stable_within_process():
    a = build_scene("FloorPlan210", 2).render(AgentState(1.5, 1.5, 180, 0), 32).rgb
    b = build_scene("FloorPlan210", 2).render(AgentState(1.5, 1.5, 180, 0), 32).rgb
    assert hashlib.sha256(a).hexdigest() == hashlib.sha256(b).hexdigest()


def test_show_cli_builds_the_variant_and_renders_at_the_resolution(tmp_path, monkeypatch, capsys):
    from matplotlib.axes import Axes

    from affnav_sb3.world import show

    built, sizes, titles = [], [], []

    def build_spy(floorplan, variant):
        built.append((floorplan, variant))
        return build_scene(floorplan, variant)

    def render_spy(self, state, resolution, **kwargs):
        sizes.append(resolution)
        return render(self, state, resolution, **kwargs)

    def title_spy(self, label, *args, **kwargs):
        titles.append(label)
        return set_title(self, label, *args, **kwargs)

    render, set_title = Scene.render, Axes.set_title
    monkeypatch.setattr(show, "build_scene", build_spy)
    monkeypatch.setattr(Scene, "render", render_spy)
    monkeypatch.setattr(Axes, "set_title", title_spy)
    show.main(["FloorPlan1", "--variant", "2", "--resolution", "16", "--out", str(tmp_path)])
    assert built == [("FloorPlan1", 2)]  # not the default variant 0
    assert titles[0].startswith("FloorPlan1_2 (")  # the map names the scene built
    assert sizes == [16] * 8  # eight views of 16 px, not the default 128
    assert "wrote" in capsys.readouterr().out and (tmp_path / "views.png").stat().st_size > 0
