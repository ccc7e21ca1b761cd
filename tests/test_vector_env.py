"""The batched VecEnv returns what N DummyVecEnv copies of the Gymnasium env return."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from affnav_sb3.envs.vector import AffordanceNavVecEnv, make_train_env

ENV_ID = "AffNav/AffordanceNav-v0"


def _same_info(a: dict, b: dict) -> bool:
    """Infos equal, arrays compared by value, the Monitor's wall-clock time left out."""
    if a.keys() != b.keys():
        return False
    for key in a:
        x, y = a[key], b[key]
        if key == "terminal_observation":
            if not all(np.array_equal(x[k], y[k]) for k in x):
                return False
        elif key == "episode":
            if {k: v for k, v in x.items() if k != "t"} != {k: v for k, v in y.items() if k != "t"}:
                return False
        elif x != y:
            return False
    return True


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    # Done one step in twelve: episodes end by Done and by the step limit, both auto-reset.
    return rng.choice(6, size=n, p=[0.4, 0.15, 0.15, 0.1, 0.12, 0.08])


@pytest.mark.parametrize(
    "split,detector",
    [("train", "learned"), ("train", "gt"), ("train", "noisy"), ("val", "learned"), ("test", "gt")],
)
def test_vector_env_equals_dummy_vec_env_step_for_step(tiny_dataset, split, detector):
    kwargs = {"dataset": str(tiny_dataset), "split": split, "detector": detector, "max_steps": 30}
    n, seed = 7, 3
    ref = make_vec_env(ENV_ID, n_envs=n, seed=seed, vec_env_cls=DummyVecEnv, env_kwargs=kwargs)
    vec = make_train_env(ENV_ID, n, seed, kwargs, vec_env="vector")
    assert isinstance(vec, AffordanceNavVecEnv)
    o_ref, o_vec = ref.reset(), vec.reset()
    assert all(np.array_equal(o_ref[k], o_vec[k]) for k in o_ref)
    rng = np.random.default_rng(0)
    ends = truncations = 0
    for t in range(1500):
        a = _actions(rng, n)
        o_ref, r_ref, d_ref, i_ref = ref.step(a)
        o_vec, r_vec, d_vec, i_vec = vec.step(a)
        for k in o_ref:
            assert o_vec[k].dtype == o_ref[k].dtype
            assert np.array_equal(o_ref[k], o_vec[k]), (t, k)
        assert np.array_equal(r_ref, r_vec), t
        assert np.array_equal(d_ref, d_vec), t
        assert all(_same_info(x, y) for x, y in zip(i_ref, i_vec, strict=True)), t
        ends += int(d_ref.sum())
        truncations += sum(i["TimeLimit.truncated"] for i in i_ref)
    # Many auto-resets were compared, after Done and after the step limit, not only moves.
    assert ends > 300 and truncations > 20
    ref.close()
    vec.close()


def test_get_attr_and_env_method_see_the_batched_state(tiny_dataset):
    """The envs inside hold the batched state, so get_attr reads the truth, and a reset through
    env_method is where the next batched step starts from (as in DummyVecEnv)."""
    kwargs = {"dataset": str(tiny_dataset), "detector": "gt"}
    vec = make_train_env(ENV_ID, 3, 0, kwargs, vec_env="vector")
    ref = make_train_env(ENV_ID, 3, 0, kwargs, vec_env="dummy")
    vec.reset()
    ref.reset()
    moves = np.zeros(3, dtype=np.int64)  # MoveAhead only: no episode ends
    for _ in range(40):
        vec.step(moves)
        ref.step(moves)
    for name in ("state", "path_length"):
        assert vec.get_attr(name) == ref.get_attr(name), name
    assert vec.get_attr("path_length") == [40, 40, 40]
    for e in (vec, ref):
        e.env_method("reset", seed=5, indices=[1])
    assert vec.get_attr("state") == ref.get_attr("state")
    turns = np.array([0, 2, 2], dtype=np.int64)
    (o_vec, r_vec, *_), (o_ref, r_ref, *_) = vec.step(turns), ref.step(turns)
    for key in o_ref:
        assert np.array_equal(o_vec[key], o_ref[key]), key
    assert np.array_equal(r_vec, r_ref)
    vec.close()
    ref.close()


@pytest.mark.parametrize(
    "kwargs,vec_env,message",
    [
        ({"backend": "live"}, "vector", "cache backend"),
        ({"extra_keys": ("segmentation",)}, "vector", "cache backend"),
        ({}, "bogus", "valid: auto, vector, dummy, subproc"),
    ],
)
def test_vector_env_refuses_what_it_cannot_batch(tiny_dataset, kwargs, vec_env, message):
    with pytest.raises(ValueError, match=message):
        make_train_env(ENV_ID, 2, 0, {"dataset": str(tiny_dataset), **kwargs}, vec_env=vec_env)


@pytest.mark.parametrize("kwargs", [{"backend": "live"}, {"extra_keys": ("segmentation",)}])
def test_the_vector_env_class_refuses_what_it_cannot_batch(tiny_dataset, kwargs):
    # Built directly, not through make_train_env (which refuses first).
    with pytest.raises(ValueError, match="batches the cache backend with no extra keys"):
        AffordanceNavVecEnv(2, {"dataset": str(tiny_dataset), **kwargs})


def test_auto_picks_the_vector_env_only_where_it_applies(tiny_dataset):
    base = {"dataset": str(tiny_dataset), "detector": "gt"}
    assert isinstance(make_train_env(ENV_ID, 2, 0, base, "auto"), AffordanceNavVecEnv)
    live = make_train_env(ENV_ID, 2, 0, {**base, "backend": "live"}, "auto")
    assert type(live) is DummyVecEnv
    live.close()


def test_vector_env_refuses_a_bad_action(tiny_dataset):
    vec = make_train_env(ENV_ID, 2, 0, {"dataset": str(tiny_dataset), "detector": "gt"}, "vector")
    vec.reset()
    with pytest.raises(ValueError, match="not an integer in 0-5"):
        vec.step(np.array([0, 9]))


def test_nearest_targets_is_the_set_at_the_shortest_distance(tiny_dataset):
    """The early-stopping search gives E* as defined: every target place whose states include
    one at the least BFS distance from the start."""
    from affnav_sb3.dataset.episodes import grid_for, nearest_targets
    from affnav_sb3.dataset.folder import Dataset

    rng = np.random.default_rng(0)
    checked = 0
    for rec in Dataset.load(tiny_dataset).scenes.values():
        grid = grid_for(rec["floorplan"])
        for targets in list(rec["targets"].values())[:6]:
            targets = sorted(targets)
            for start in rng.integers(grid.n_states, size=5).tolist():
                dist = grid.distances_from(start)
                # -1 marks an unreachable state: a target reached by none of its states is
                # never among the nearest.
                reach = [dist[grid.states_at([t])] for t in targets]
                per_target = [int(d[d >= 0].min()) if (d >= 0).any() else None for d in reach]
                reached = [d for d in per_target if d is not None]
                best = min(reached) if reached else None  # none reachable: E* is empty
                expected = [
                    t for t, d in zip(targets, per_target, strict=True) if reached and d == best
                ]
                assert nearest_targets(grid, start, targets) == expected
                checked += 1
    assert checked > 100


def test_the_per_scene_route_equals_the_gathered_one(tiny_dataset):
    """Above max_gather_bytes the rows are read per env from the scene caches: same results."""
    kwargs = {"dataset": str(tiny_dataset), "detector": "learned", "max_steps": 20}
    envs = [AffordanceNavVecEnv(5, kwargs, max_gather_bytes=b) for b in (8 << 30, 0)]
    assert [e.gathered for e in envs] == [True, False]
    for e in envs:
        e.seed(1)
    first = [e.reset() for e in envs]
    assert all(np.array_equal(first[0][k], first[1][k]) for k in first[0])
    rng = np.random.default_rng(1)
    for _ in range(400):
        a = _actions(rng, 5)
        (o1, r1, d1, _), (o2, r2, d2, _) = (e.step(a) for e in envs)
        assert all(np.array_equal(o1[k], o2[k]) for k in o1)
        assert np.array_equal(r1, r2) and np.array_equal(d1, d2)
