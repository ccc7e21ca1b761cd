"""How the train split draws episodes: balanced by manipulation (the default) or by scene."""

from __future__ import annotations

from collections import Counter

import pytest
from gymnasium.utils import seeding
from scipy.stats import chi2

from affnav_sb3.dataset.episodes import has_start, sample_episode
from affnav_sb3.envs.affordance_nav import SAMPLINGS, AffordanceNavEnv
from affnav_sb3.planning import MANIPULATIONS

RESETS = 3000
# chi-square with 4 degrees of freedom exceeds 18.47 with probability 0.001 under the null.
CHI2_4DF_999 = 18.47


def _env(root, **kwargs) -> AffordanceNavEnv:
    return AffordanceNavEnv(root, detector="gt", **kwargs)


def _draws(env: AffordanceNavEnv, n: int, seed: int = 0) -> list[dict]:
    env.reset(seed=seed)
    out = [env.episode]
    for _ in range(n - 1):
        env.reset()
        out.append(env.episode)
    return out


def _chi2(counts: Counter, expected: dict[str, float]) -> float:
    n = sum(counts.values())
    assert set(counts) <= set(expected)
    return sum((counts.get(k, 0) - n * p) ** 2 / (n * p) for k, p in expected.items())


def _choices(env: AffordanceNavEnv, name: str) -> list[str]:
    """The affordances an episode in train scene ``name`` can ask, from the dataset itself
    (not the env's own tables): the training affordances it has targets of and a start for."""
    rec = env.data.scenes[name]
    return [a for a in rec["targets"] if a in env.data.affordances and has_start(rec, a)]


def _affording(env: AffordanceNavEnv, affordance: str) -> set[str]:
    """The train scenes where an episode can ask ``affordance``."""
    return {n for n in env.scene_names if affordance in _choices(env, n)}


def _scene_frequencies(env: AffordanceNavEnv) -> dict[str, float]:
    """The manipulation frequencies of sampling="scene": a scene uniformly, then one of its
    affordances uniformly."""
    freq: Counter = Counter()
    for name in env.scene_names:
        rec, choices = env.data.scenes[name], _choices(env, name)
        for a in choices:
            freq[rec["affordance_pairs"][a][0]] += 1 / len(choices) / len(env.scene_names)
    return dict(freq)


def test_default_sampling_is_balanced_by_manipulation(tiny_dataset) -> None:
    env = _env(tiny_dataset)
    assert env.sampling == "manipulation"
    counts = Counter(e["manipulation"] for e in _draws(env, RESETS))
    assert set(counts) == set(MANIPULATIONS)
    uniform = {m: 1 / len(MANIPULATIONS) for m in MANIPULATIONS}
    assert _chi2(counts, uniform) < CHI2_4DF_999, counts
    # The old rule's frequencies are far from uniform on this data, so the test can tell them
    # apart: sampling by scene gives Heat and Cool a few percent each.
    assert _chi2(counts, _scene_frequencies(env)) > 10 * CHI2_4DF_999, counts


def test_scene_sampling_keeps_the_old_frequencies(tiny_dataset) -> None:
    env = _env(tiny_dataset, sampling="scene")
    counts = Counter(e["manipulation"] for e in _draws(env, RESETS))
    assert _chi2(counts, _scene_frequencies(env)) < CHI2_4DF_999, counts


def test_scene_sampling_is_the_old_rule_draw_for_draw(tiny_dataset) -> None:
    """The earlier reset, written out: a scene, then an affordance, then the start."""
    env = _env(tiny_dataset, sampling="scene")
    got = _draws(env, 200, seed=11)
    rng, _ = seeding.np_random(11)
    for ep in got:
        name = env.scene_names[int(rng.integers(len(env.scene_names)))]
        choices = _choices(env, name)
        aff = choices[int(rng.integers(len(choices)))]
        ref = sample_episode(env.data.scenes[name], aff, rng, with_nearest=False)
        assert (ep["scene"], ep["affordance"], ep["start"]) == (name, aff, ref["start"])


def _uniform_p(counts: Counter, keys: list[str]) -> float:
    """The chi-square p-value of ``counts`` against a uniform draw over ``keys``."""
    return chi2.sf(_chi2(counts, {k: 1 / len(keys) for k in keys}), len(keys) - 1)


def test_balanced_sampling_draws_affordances_then_scenes_uniformly(tiny_dataset) -> None:
    env = _env(tiny_dataset)
    draws = _draws(env, RESETS, seed=3)
    # Within a manipulation, each affordance is drawn about equally often (the scenes afford
    # different numbers of them; sampling by scene would favour the scenes' common ones).
    kinds = {
        a: p[0] for rec in env.data.scenes.values() for a, p in rec["affordance_pairs"].items()
    }
    offered = {a for n in env.scene_names for a in _choices(env, n)}
    for m in ("Put", "Store"):
        affs = sorted(a for a in offered if kinds[a] == m)
        counts = Counter(e["affordance"] for e in draws if e["manipulation"] == m)
        assert set(counts) == set(affs), (m, counts)
        assert _uniform_p(counts, affs) > 0.001, (m, counts)
    # Within an affordance, each scene that affords it is drawn about equally often: one
    # chi-square pooled over the affordances of several scenes (a few draws each).
    shared = {a: names for a in offered if len(names := sorted(_affording(env, a))) > 1}
    assert shared  # the tiny data have affordances of several scenes
    stat = dof = 0
    for a, names in shared.items():
        counts = Counter(e["scene"] for e in draws if e["affordance"] == a)
        if counts:
            stat += _chi2(counts, {n: 1 / len(names) for n in names})
            dof += len(names) - 1
    assert chi2.sf(stat, dof) > 0.001, (stat, dof)
    # Every affordance's episodes come from scenes that afford it.
    assert all(e["scene"] in _affording(env, e["affordance"]) for e in draws)


@pytest.mark.parametrize("sampling", SAMPLINGS)
def test_sampling_is_seeded(tiny_dataset, sampling: str) -> None:
    a, b = _env(tiny_dataset, sampling=sampling), _env(tiny_dataset, sampling=sampling)
    key = [(e["scene"], e["affordance"], e["start"]) for e in _draws(a, 50, seed=7)]
    assert key == [(e["scene"], e["affordance"], e["start"]) for e in _draws(b, 50, seed=7)]
    assert key != [(e["scene"], e["affordance"], e["start"]) for e in _draws(b, 50, seed=8)]


@pytest.mark.parametrize("sampling", SAMPLINGS)
def test_affordance_option_works_with_either_sampling(tiny_dataset, sampling: str) -> None:
    env = _env(tiny_dataset, sampling=sampling)
    aff = env._manip_affs["Put"][0]
    env.reset(seed=0)
    scenes = set()
    for _ in range(60):
        env.reset(options={"affordance": aff})
        assert env.episode["affordance"] == aff
        scenes.add(env.episode["scene"])
    assert scenes == _affording(env, aff)
    with pytest.raises(ValueError, match="No train scene affords 'heat bred'"):
        env.reset(options={"affordance": "heat bred"})


@pytest.mark.parametrize("bad", ["uniform", "Manipulation", "", None, 1])
def test_bad_sampling_is_one_line(tiny_dataset, bad) -> None:
    with pytest.raises(ValueError) as err:
        _env(tiny_dataset, sampling=bad)
    text = str(err.value)
    assert "\n" not in text and repr(bad) in text
    assert all(choice in text for choice in SAMPLINGS)
