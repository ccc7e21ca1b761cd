"""The OBJNAVIGATION and INTEXP baselines (ObjNavExtractor, IntExpExtractor) and the object prior
of the training scenes that OBJNAVIGATION's graph is built on."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C
from stable_baselines3.common.preprocessing import preprocess_obs

from affnav_sb3.dataset.object_prior import MIN_PIXELS, covisibility_counts, object_prior
from affnav_sb3.dataset.store import DatasetError
from affnav_sb3.extractors.frozen import FRAME_KEY
from affnav_sb3.extractors.intexp import (
    IntExpExtractor,
    frozen_landscape,
    intexp_policy_kwargs,
    landscape_spec,
    random_landscape,
)
from affnav_sb3.extractors.objnav import (
    ObjNavExtractor,
    normalized_prior,
    objnav_policy_kwargs,
)
from affnav_sb3.graph import MANIPULATIONS, OMGraph, hashed_word_vectors
from affnav_sb3.perception.landscape import save_landscape
from affnav_sb3.perception.manipulation import random_classifier, save_classifier

N_TOOLS, N_TARGETS, SIZE, N_FRAMES = 4, 3, 64, 32
TYPES = ["Microwave", "Fridge", "SinkBasin", "Cabinet", "Bread", "Apple"]
WIDTH = 0.125  # the smallest ResNets: the frozen networks' cost dominates these tests
COMMON = dict(semantic_dim=16, rgb_dim=16, hidden_dim=24, encoder_width=WIDTH)
SMALL: dict[str, dict[str, Any]] = {
    "objnav": dict(node_dim=8, gcn_widths=(16, 16, 1), graph_dim=12, **COMMON),
    "intexp": dict(landscape_dim=12, landscape_width=WIDTH, **COMMON),
}
KINDS = list(SMALL)
#: A2C steps (lr 3e-3) after which each baseline has learned the toy task below, measured on an
#: AMD EPYC: a Done preference of 0.55 for objnav and 0.87 for intexp (0.23 at 2048 steps).
LEARN_STEPS, LEARN_RATE = {"objnav": 1024, "intexp": 4096}, 3e-3


def make_graph() -> OMGraph:
    manip = list(MANIPULATIONS)
    tools = TYPES[:N_TOOLS]
    targets = [f"Target{i}" for i in range(N_TARGETS)]
    rng = np.random.default_rng(0)
    return OMGraph.from_counts(
        manip,
        tools,
        targets,
        cooccurrence_counts=rng.integers(0, 3, (5, N_TOOLS)),
        manipulation_totals=[3] * 5,
        interaction=rng.random((N_TARGETS, N_TOOLS)) < 0.5,
        node_vectors=hashed_word_vectors(manip + tools + targets, 12),
    )


def contract_space(frame_index: bool = True) -> spaces.Dict:
    entries = dict(
        rgb=spaces.Box(0, 255, (3, SIZE, SIZE), np.uint8),
        affordance=spaces.MultiDiscrete([5, N_TARGETS]),
        detections=spaces.Box(0.0, 1.0, (N_TOOLS, 5), np.float32),
    )
    if frame_index:  # as the AffNav env: the frame's row in the dataset's frame order
        entries[FRAME_KEY] = spaces.Box(0.0, float(N_FRAMES - 1), (1,), np.float32)
    return spaces.Dict(entries)


def prior_matrix(n: int = len(TYPES)) -> np.ndarray:
    a = np.zeros((n, n), np.float32)
    for i, j in ((0, 1), (0, 4), (1, 5), (2, 3), (3, 4)):
        if j < n:
            a[i, j] = a[j, i] = 1.0
    return a


def objnav_data() -> dict[str, Any]:
    return dict(
        prior=prior_matrix(), object_types=TYPES, word_vectors=hashed_word_vectors(TYPES, 10)
    )


def make(kind: str, space: spaces.Dict, **kw: Any):
    kw = {**SMALL[kind], **kw}
    if kind == "objnav":
        return ObjNavExtractor(space, make_graph(), **{**objnav_data(), **kw})
    return IntExpExtractor(space, make_graph(), **kw)


def policy_kwargs(kind: str, **kw: Any) -> dict[str, Any]:
    if kind == "objnav":
        data = objnav_data()
        return objnav_policy_kwargs(
            make_graph(),
            kw.pop("encoder_path", None),
            data["prior"],
            TYPES,
            data["word_vectors"],
            **{**SMALL[kind], **kw},
        )
    return intexp_policy_kwargs(make_graph(), **{**SMALL[kind], **kw})


def batch(space: spaces.Dict, n: int, seed: int = 0) -> dict[str, th.Tensor]:
    """n preprocessed observations, with distinct frame indices."""
    space.seed(seed)
    raw = [space.sample() for _ in range(n)]
    obs = {k: th.as_tensor(np.stack([o[k] for o in raw])) for k in space.spaces}
    if FRAME_KEY in obs:
        obs[FRAME_KEY] = th.as_tensor(
            np.random.default_rng(seed).permutation(N_FRAMES)[:n, None].astype(np.float32)
        )
    return preprocess_obs(obs, space)  # type: ignore[return-value]


def trainable_and_frozen(ext) -> tuple[dict[str, th.nn.Parameter], dict[str, th.nn.Parameter]]:
    frozen_ids = {id(p) for net in ext.frozen_networks.values() for p in net.parameters()}
    named = dict(ext.named_parameters())
    return (
        {k: p for k, p in named.items() if id(p) not in frozen_ids},
        {k: p for k, p in named.items() if id(p) in frozen_ids},
    )


def encoder_checkpoint(path: Path, types: list[str] = TYPES, task: str = "object_types") -> Path:
    """A saved generic encoder over ``types`` (untrained weights; what matters is the file)."""
    net = random_classifier(len(types), width=WIDTH, seed=5)
    net.task, net.manipulations = task, list(types)
    return save_classifier(net, path)


# ------------------------------------------------------------------------------ extractors
@pytest.mark.parametrize("kind", KINDS)
def test_forward_shapes_and_features_dim(kind: str) -> None:
    space = contract_space()
    ext = make(kind, space)
    out = ext(batch(space, 5))
    assert out.shape == (5, ext.features_dim) and ext.features_dim == 24
    assert th.isfinite(out).all() and (out >= 0).all()  # the shared FC ends in a ReLU
    raw = make(kind, space, hidden_dim=None)
    parts = {"objnav": 16 + 16 + 12, "intexp": 16 + 16 + 12}[kind]  # rgb, semantic, own stream
    assert raw.features_dim == raw.fused_dim == parts
    assert raw(batch(space, 3)).shape == (3, parts)
    # Samples of a batch do not interact.
    b = batch(space, 4)
    one = {k: v[1:2] for k, v in b.items()}
    th.testing.assert_close(ext(b)[1:2], ext(one), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
def test_gradients_reach_every_trainable_parameter_and_no_frozen_one(kind: str) -> None:
    th.manual_seed(0)
    space = contract_space()
    ext = make(kind, space)
    trainable, frozen = trainable_and_frozen(ext)
    assert trainable and frozen
    assert all(p.requires_grad for p in trainable.values())
    assert not any(p.requires_grad for p in frozen.values())
    ext.train()  # SB3's set_training_mode(True): the frozen networks must stay in eval mode
    assert not any(m.training for net in ext.frozen_networks.values() for m in net.modules())
    (ext(batch(space, 8)) ** 2).sum().backward()
    for name, p in trainable.items():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert all(p.grad is None for p in frozen.values())


@pytest.mark.parametrize("kind", KINDS)
def test_frozen_outputs_from_a_feature_table_equal_those_from_frames(kind: str) -> None:
    space = contract_space()
    ext = make(kind, space)
    assert (
        set(ext.frozen_networks)
        == {"objnav": {"encoder"}, "intexp": {"encoder", "landscape"}}[kind]
    )
    # A table of every frame (row = frame_index), as python -m affnav_sb3.features writes it.
    space.seed(7)
    frames = th.as_tensor(np.stack([space["rgb"].sample() for _ in range(N_FRAMES)]))
    x = frames.float() / 255.0
    tables = {name: ext.network_rows(name, x).numpy() for name in ext.frozen_networks}
    for name, table in tables.items():
        assert table.shape == (N_FRAMES, ext.network_dim(name))
    if kind == "intexp":
        assert ext.frozen_layouts["landscape"] == {"landscape": (7, 16, 16)}
    obs = batch(space, 6)
    obs["rgb"] = x[obs[FRAME_KEY].reshape(-1).long()]  # each observation shows its frame
    with th.no_grad():
        from_frames = ext(obs)
        live = ext.frozen_outputs(obs, "rgb")
        for name, table in tables.items():
            ext.attach_feature_table(name, table, ext.network_key(name))
        ext.clear_frozen_caches()
        from_table = ext(obs)
        read = ext.frozen_outputs(obs, "rgb")
    for name in tables:
        for out in live[name]:
            th.testing.assert_close(read[name][out], live[name][out], atol=1e-6, rtol=0)
    th.testing.assert_close(from_table, from_frames, atol=1e-5, rtol=1e-5)
    assert all(len(c) == 0 for c in ext._caches.values())  # nothing frozen ran
    with pytest.raises(ValueError, match="other frozen networks"):
        ext.attach_feature_table("encoder", tables["encoder"], "0" * 64)


def test_extractors_share_the_generic_encoder_table(tmp_path: Path) -> None:
    from affnav_sb3.extractors import OMGExtractor

    space = contract_space()
    path = encoder_checkpoint(tmp_path / "enc.pt")
    objnav = make("objnav", space, encoder_path=str(path), object_types=None)
    intexp = make("intexp", space, encoder_path=str(path))
    omg = OMGExtractor(
        space, make_graph(), encoder_path=str(path), use_graph=False, use_affordance=False
    )  # BASELINE
    assert objnav.object_types == TYPES  # the nodes are the encoder's outputs
    keys = {e.network_key("encoder") for e in (objnav, intexp, omg)}
    assert len(keys) == 1
    # The untrained encoders agree too (OMG's is seeded classifier_seed + 1 = 1, one output).
    untrained = OMGExtractor(space, make_graph(), use_graph=False, use_affordance=False)
    intexp = make("intexp", space, encoder_width=untrained.encoder.module.width)
    assert intexp.network_key("encoder") == untrained.network_key("encoder")


#: The toy env's frames: a fixed pool, so that the frozen networks' exact output cache answers
#: after the first sight of each (the task pays on the affordance entry, never on the pixels).
FRAMES = np.random.default_rng(7).integers(0, 256, (256, 3, SIZE, SIZE), dtype=np.uint8)


class ContractEnv(gym.Env):
    """The AffNav observation contract. Done pays only for manipulation 0 (the affordance
    entry, which every baseline reads), so a policy that learns says Done more often there."""

    def __init__(self) -> None:
        self.observation_space = contract_space()
        self.action_space = spaces.Discrete(6)

    def _obs(self) -> dict[str, np.ndarray]:
        det = np.zeros((N_TOOLS, 5), np.float32)
        if self.np_random.random() < 0.5:
            det[0] = (0.9, 0.1, 0.1, 0.5, 0.4)
        return {
            "rgb": FRAMES[self.np_random.integers(len(FRAMES))],
            "affordance": np.array([self.np_random.integers(2) * 3, 0]),  # Heat or Put
            "detections": det,
            FRAME_KEY: np.array([self.np_random.integers(N_FRAMES)], np.float32),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t, self._last = 0, self._obs()
        return self._last, {}

    def step(self, action: int):
        self._t += 1
        done = int(action) == 5
        paid = self._last["affordance"][0] == 0
        reward = (5.0 if paid else -1.0) if done else -0.01
        self._last = self._obs()
        return self._last, reward, done, self._t >= 20, {}


def done_preference(model: A2C, n: int = 200) -> float:
    """P(Done | manipulation 0) - P(Done | another) over fresh observations of the toy env."""
    env = ContractEnv()
    env.reset(seed=123)
    raw = [env._obs() for _ in range(n)]
    obs = {k: np.stack([o[k] for o in raw]) for k in raw[0]}
    with th.no_grad():
        dist = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0])
    done = dist.distribution.probs[:, 5].numpy()
    paid = obs["affordance"][:, 0] == 0
    return float(done[paid].mean() - done[~paid].mean())


@pytest.mark.parametrize("kind", KINDS)
def test_a2c_learns_saves_and_reloads_without_the_checkpoints(kind: str, tmp_path: Path) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    paths = {"encoder_path": encoder_checkpoint(tmp_path / "enc.pt")}
    if kind == "intexp":
        paths["landscape_path"] = save_landscape(random_landscape(WIDTH), tmp_path / "land.pt")
    kwargs = policy_kwargs(kind, **paths)
    fx = kwargs["features_extractor_kwargs"]
    assert kwargs["net_arch"] == [] and kwargs["share_features_extractor"] is True
    assert all(isinstance(fx[k], dict) and "sha256" in fx[k] for k in paths)  # specs, not paths
    th.manual_seed(0)
    model = A2C(
        "MultiInputPolicy",
        DummyVecEnv([ContractEnv] * 4),
        n_steps=8,
        seed=0,
        device="cpu",
        learning_rate=LEARN_RATE,
        policy_kwargs=kwargs,
    )
    ext = model.policy.features_extractor
    trainable, frozen = trainable_and_frozen(ext)
    before = {k: p.detach().clone() for k, p in {**trainable, **frozen}.items()}
    # Untrained, Done is as likely for either manipulation; learned, far likelier where it pays.
    assert abs(done_preference(model)) < 0.02
    model.learn(LEARN_STEPS[kind])
    assert model.num_timesteps == LEARN_STEPS[kind]
    assert done_preference(model) > 0.25  # it learned the task
    assert all(th.equal(before[k], p) for k, p in frozen.items())  # the frozen nets did not
    space = model.observation_space
    space.seed(1)
    raw = [space.sample() for _ in range(8)]
    obs = {k: np.stack([o[k] for o in raw]) for k in raw[0]}
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    for p in paths.values():
        Path(p).unlink()  # the weights of the frozen networks travel in the zip
    loaded = A2C.load(tmp_path / "model.zip", device="cpu")
    again = loaded.policy.features_extractor
    assert type(again) is type(ext) and not again._weights_pending
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    for k, v in ext.state_dict().items():
        assert th.equal(again.state_dict()[k], v), k


def test_untrained_landscape_spec_without_its_file_waits_for_weights(tmp_path: Path) -> None:
    path = save_landscape(random_landscape(WIDTH, seed=4), tmp_path / "land.pt")
    spec = landscape_spec(path)
    assert spec["n_outputs"] == 7 and spec["width"] == WIDTH and len(spec["sha256"]) == 64
    loaded, pending = frozen_landscape(spec)
    assert not pending
    path.unlink()
    shell, pending = frozen_landscape(spec)
    assert pending and shell.state_dict().keys() == loaded.state_dict().keys()
    space = contract_space()
    ext = make("intexp", space, landscape_path=spec)
    with pytest.raises(RuntimeError, match="no weights"):
        ext(batch(space, 2))
    with pytest.raises(FileNotFoundError, match="land.pt"):
        make("intexp", space, landscape_path=str(path))


def test_prior_normalisation_and_objnav_first_layer() -> None:
    a = prior_matrix()
    b = normalized_prior(a + np.eye(len(TYPES)) * 7, len(TYPES))  # the diagonal is ignored
    deg = a.sum(1) + 1
    np.testing.assert_allclose(b, (a + np.eye(len(TYPES))) / np.sqrt(np.outer(deg, deg)), 1e-6)
    # The structured first layer equals the plain GCN on [score_embed(s) || word_embed(E)].
    space = contract_space()
    for score_input in ("type", "all"):
        ext = make("objnav", space, score_input=score_input)
        logits = th.randn(3, len(TYPES))
        s = th.sigmoid(logits)
        s_in = s[:, :, None] if score_input == "type" else s[:, None, :].expand(-1, len(TYPES), -1)
        ref = ext.gcn(ext.score_embed(s_in), static=ext.word_embed(ext.type_vectors))
        th.testing.assert_close(ext.gcn_output(logits), ref, atol=1e-5, rtol=1e-5)


def _one_line(excinfo: pytest.ExceptionInfo) -> str:
    text = str(excinfo.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(prior=np.zeros((5, 5))), r"prior has shape \(5, 5\), expected \(6, 6\)"),
        (dict(prior=np.triu(np.ones((6, 6)))), "prior must be symmetric"),
        (dict(prior=-prior_matrix()), "prior must be finite and non-negative"),
        (dict(prior=None), "needs prior="),
        (dict(word_vectors=np.zeros((5, 10))), r"word_vectors has shape \(5, 10\)"),
        (dict(word_vectors=None), "needs word_vectors="),
        (dict(object_types=None), "needs object_types"),
        (dict(object_types=["A", "A"], prior=np.zeros((2, 2))), "non-empty and unique"),
        (dict(preset="huge"), "unknown preset 'huge'"),
        (dict(score_input="mean"), "score_input must be one of"),
    ],
)
def test_objnav_bad_inputs_are_one_line(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message) as e:
        make("objnav", contract_space(), **kwargs)
    _one_line(e)


def test_object_type_count_mismatch_and_other_bad_inputs_are_one_line(tmp_path: Path) -> None:
    space = contract_space()
    enc = encoder_checkpoint(tmp_path / "enc.pt")
    for types in (TYPES[:5], TYPES[::-1]):
        with pytest.raises(ValueError) as e:
            make("objnav", space, encoder_path=str(enc), object_types=types, prior=prior_matrix(5))
        assert "do not match the encoder's 6 output names" in _one_line(e)
    unnamed = random_classifier(6, width=WIDTH, seed=5)
    unnamed.task = "object_types"  # an encoder checkpoint that does not name its outputs
    unnamed = save_classifier(unnamed, tmp_path / "unnamed.pt")
    with pytest.raises(ValueError) as e:
        make(
            "objnav",
            space,
            encoder_path=str(unnamed),
            object_types=TYPES[:5],
            prior=prior_matrix(5),
            word_vectors=np.zeros((5, 3)),
        )
    assert "5 object types but the encoder has 6 outputs" in _one_line(e)
    clf = encoder_checkpoint(tmp_path / "clf.pt", list(MANIPULATIONS), task="manipulation")
    with pytest.raises(ValueError) as e:
        make("objnav", space, encoder_path=str(clf), object_types=None)
    assert "'manipulation' network" in _one_line(e)
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        make("objnav", space, encoder_path=str(tmp_path / "nope.pt"))
    with pytest.raises(ValueError) as e:
        make("intexp", space, landscape_grid=4)
    assert "landscape_grid must be between 6" in _one_line(e)
    with pytest.raises(ValueError) as e:
        ObjNavExtractor(spaces.Box(0, 1, (3,)), make_graph(), **objnav_data())
    assert "ObjNavExtractor needs a Dict observation space" in _one_line(e)
    with pytest.raises(ValueError) as e:
        IntExpExtractor(space["rgb"], make_graph())
    assert "IntExpExtractor needs a Dict" in _one_line(e)


# ----------------------------------------------------------------------------- object prior
@pytest.fixture(scope="module")
def prior_scenes(tiny_dataset) -> tuple[Path, list[str], list[str]]:
    """The two smallest training scenes of tiny (a bedroom and a bathroom), their frame cache
    rendered (about 13 s), and every object type of the dataset."""
    from affnav_sb3.dataset.detections import detector_for_scene
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.dataset.frames import CacheBackend

    data = Dataset.load(tiny_dataset)
    train = [n for n, r in data.scenes.items() if r["split"] == "train"]
    scenes = sorted(train, key=lambda n: len(data.scenes[n]["positions"]))[:2]
    cache = CacheBackend(
        tiny_dataset, 64, lambda rec: detector_for_scene(rec, data.tools), show_progress=False
    )
    for name in scenes:
        cache._load(data.scenes[name])
    types = sorted({o["type"] for r in data.scenes.values() for o in r["objects"]})
    return Path(tiny_dataset), scenes, types


def test_covisibility_counts_equal_a_per_view_count(prior_scenes) -> None:
    root, scenes, types = prior_scenes
    step = 7  # every 7th view, counted the obvious way, against the function on those views
    ref = np.zeros((len(types), len(types)), np.int64)
    for name in scenes:
        record = json.loads((root / "scenes" / name / "scene.json").read_text())
        type_of = {o["id"]: types.index(o["type"]) for o in record["objects"]}
        for view in np.load(root / "frames" / f"{name}_64.inst.npy")[::step]:
            ids, counts = np.unique(view[view >= 0], return_counts=True)
            seen = sorted({type_of[int(i)] for i in ids[counts >= MIN_PIXELS]})
            ref[np.ix_(seen, seen)] += 1
    assert ref.sum() > 0
    assert np.array_equal(_strided_counts(root, scenes, types, step), ref)
    full = covisibility_counts(root, types, scenes)
    assert np.all(full >= ref) and np.array_equal(full, full.T)


def _strided_counts(root: Path, scenes: list[str], types: list[str], step: int) -> np.ndarray:
    """covisibility_counts on every ``step``-th view, through a copy of the frame cache."""
    import tempfile

    from affnav_sb3.dataset.store import sha256_file

    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp)
        shutil.copy(root / "manifest.json", copy / "manifest.json")
        (copy / "frames").mkdir()
        for name in scenes:
            shutil.copytree(root / "scenes" / name, copy / "scenes" / name)
            inst = np.load(root / "frames" / f"{name}_64.inst.npy")[::step]
            path = copy / "frames" / f"{name}_64.inst.npy"
            np.save(path, inst)
            (copy / "frames" / f"{name}_64.sha256").write_text(f"x {sha256_file(path)} x\n")
        return covisibility_counts(copy, types, scenes)


def test_visibility_threshold_is_the_classifiers() -> None:
    # The dataset layer cannot import perception (DESIGN.md's one-way flow): the two copies of
    # "an object is in view" must agree.
    from affnav_sb3.perception.train_manipulation import MIN_OBJECT_PIXELS

    assert MIN_PIXELS == MIN_OBJECT_PIXELS


def test_object_prior_is_symmetric_deterministic_and_non_trivial(prior_scenes) -> None:
    root, scenes, types = prior_scenes
    prior = object_prior(root, types, scenes)
    assert prior.dtype == np.float32 and prior.shape == (len(types), len(types))
    assert np.array_equal(prior, prior.T) and not prior.diagonal().any()
    assert set(np.unique(prior)) <= {0.0, 1.0}
    assert np.array_equal(prior, object_prior(root, types, list(reversed(scenes))))
    co = covisibility_counts(root, types, scenes)
    seen = co.diagonal() > 0
    assert prior[seen].sum(1).min() >= 1  # every type seen in these scenes is linked
    assert not prior[~seen].any()  # a type never seen has no edge
    assert 0 < prior.sum() / 2 < seen.sum() * (seen.sum() - 1) / 2  # edges: not none, not all
    # The rule, written out (module docstring): at least 3 co-visible views, and at least 40%
    # of the views of the rarer of the two types.
    views = np.diag(co)
    rule = (co >= 3) & (co >= 0.4 * np.minimum(views[:, None], views[None, :]))
    np.fill_diagonal(rule, False)
    assert np.array_equal(prior, rule.astype(np.float32))
    # A bedroom and a bathroom: their own types are never in one view, so never linked.
    own = []
    for name in scenes:
        record = json.loads((root / "scenes" / name / "scene.json").read_text())
        own.append({types.index(o["type"]) for o in record["objects"]})
    only_a, only_b = sorted(own[0] - own[1]), sorted(own[1] - own[0])
    assert only_a and only_b and not prior[np.ix_(only_a, only_b)].any()
    # A stricter share never adds an edge, and here removes some.
    strict = object_prior(root, types, scenes, min_share=0.8)
    assert np.all(strict <= prior) and strict.sum() < prior.sum()
    # It fits the extractor as plain data.
    ext = ObjNavExtractor(
        contract_space(),
        make_graph(),
        prior=prior.tolist(),
        object_types=types,
        word_vectors=hashed_word_vectors(types, 10),
        **SMALL["objnav"],
    )
    assert ext.n_nodes == len(types) and ext(batch(contract_space(), 2)).shape == (2, 24)


def test_object_prior_refuses_missing_or_altered_frames(prior_scenes, tmp_path: Path) -> None:
    root, scenes, types = prior_scenes
    shutil.copy(root / "manifest.json", tmp_path / "manifest.json")
    shutil.copytree(root / "scenes", tmp_path / "scenes")
    with pytest.raises(DatasetError) as e:
        object_prior(tmp_path, types, scenes[:1])
    assert "no frame cache for scene" in _one_line(e) and "--frames 64" in str(e.value)
    (tmp_path / "frames").mkdir()
    for suffix in (".inst.npy", ".sha256"):
        shutil.copy(root / "frames" / f"{scenes[0]}_64{suffix}", tmp_path / "frames")
    assert np.array_equal(
        object_prior(tmp_path, types, scenes[:1]), object_prior(root, types, scenes[:1])
    )
    inst = np.load(tmp_path / "frames" / f"{scenes[0]}_64.inst.npy")
    np.save(tmp_path / "frames" / f"{scenes[0]}_64.inst.npy", inst[::-1])
    with pytest.raises(DatasetError, match="does not match"):
        object_prior(tmp_path, types, scenes[:1])
    with pytest.raises(ValueError, match="min_share"):
        object_prior(root, types, scenes, min_share=0.0)
    with pytest.raises(ValueError, match="duplicates"):
        object_prior(root, ["Bed", "Bed"], scenes)
