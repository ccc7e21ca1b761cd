"""OMGExtractor, the frozen manipulation classifier, and their life inside SB3."""

from __future__ import annotations

import copy
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.vec_env import DummyVecEnv

from affnav_sb3.extractors import ABLATIONS, OMGExtractor, omg_policy_kwargs
from affnav_sb3.extractors.omg import FrozenModule, FrozenOutputCache, roi_average_pool
from affnav_sb3.graph import MANIPULATIONS, OMGraph, hashed_word_vectors
from affnav_sb3.perception.manipulation import (
    ManipulationClassifier,
    average_precision,
    load_classifier,
    mean_average_precision,
    random_classifier,
    save_classifier,
    train_classifier,
)
from affnav_sb3.perception.resnet import ResNet18

REPO = Path(__file__).resolve().parents[1]
N_TOOLS, N_TARGETS, SIZE = 4, 3, 64
SMALL = dict(gcn_widths=(16, 16, 8), appearance_dim=8, semantic_dim=32, rgb_dim=32, hidden_dim=32)


def make_graph(n_tools: int = N_TOOLS, n_targets: int = N_TARGETS) -> OMGraph:
    manip = list(MANIPULATIONS)
    tools = ["Microwave", "Fridge", "SinkBasin", "Cabinet"][:n_tools] + [
        f"Tool{i}" for i in range(max(0, n_tools - 4))
    ]
    targets = [f"Target{i}" for i in range(n_targets)]
    rng = np.random.default_rng(0)
    return OMGraph.from_counts(
        manip,
        tools,
        targets,
        cooccurrence_counts=rng.integers(0, 3, (5, n_tools)),
        manipulation_totals=[3] * 5,
        interaction=rng.random((n_targets, n_tools)) < 0.5,
        node_vectors=hashed_word_vectors(manip + tools + targets, 12),
    )


def contract_space(
    n_manip: int = 5, n_tools: int = N_TOOLS, n_targets: int = N_TARGETS
) -> spaces.Dict:
    return spaces.Dict(
        rgb=spaces.Box(0, 255, (3, SIZE, SIZE), np.uint8),
        affordance=spaces.MultiDiscrete([n_manip, n_targets]),
        detections=spaces.Box(0.0, 1.0, (n_tools, 5), np.float32),
    )


#: The toy env's frames: a fixed pool, so that the frozen networks' exact output cache answers
#: after the first sight of each (the task pays on the detections, never on the pixels).
FRAMES = np.random.default_rng(7).integers(0, 256, (256, 3, SIZE, SIZE), dtype=np.uint8)


class ContractEnv(gym.Env):
    """A tiny env with the AffNav observation contract: reward for Done when tool 0 is seen."""

    metadata = {"render_modes": []}

    def __init__(self) -> None:
        self.observation_space = contract_space()
        self.action_space = spaces.Discrete(6)
        self._t = 0

    def _obs(self) -> dict[str, np.ndarray]:
        det = np.zeros((N_TOOLS, 5), np.float32)
        if self.np_random.random() < 0.5:
            x1, y1 = self.np_random.uniform(0, 0.5, 2)
            det[0] = (self.np_random.uniform(0.5, 1), x1, y1, x1 + 0.4, y1 + 0.3)
        rgb = FRAMES[self.np_random.integers(len(FRAMES))]
        aff = np.array([self.np_random.integers(5), self.np_random.integers(N_TARGETS)])
        return {"rgb": rgb, "affordance": aff, "detections": det}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self._t = 0
        self._last = self._obs()
        return self._last, {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        self._t += 1
        done = int(action) == 5
        reward = (5.0 if self._last["detections"][0, 0] > 0 else -1.0) if done else -0.01
        self._last = self._obs()
        return self._last, reward, done, self._t >= 20, {}


def batch(space: spaces.Dict, n: int, seed: int = 0) -> dict[str, th.Tensor]:
    """n preprocessed observations (what an extractor receives), with real detections."""
    space.seed(seed)
    raw = [space.sample() for _ in range(n)]
    rng = np.random.default_rng(seed)
    for o in raw:
        det = np.zeros_like(o["detections"])
        seen = rng.random(len(det)) < 0.6
        xy = np.sort(rng.random((len(det), 2, 2)), axis=1)
        det[:, 0] = rng.uniform(0.3, 1.0, len(det))
        det[:, 1], det[:, 3], det[:, 2], det[:, 4] = (
            xy[:, 0, 0],
            xy[:, 1, 0],
            xy[:, 0, 1],
            xy[:, 1, 1],
        )
        o["detections"] = det * seen[:, None]
    obs = {k: th.as_tensor(np.stack([o[k] for o in raw])) for k in space.spaces}
    return preprocess_obs(obs, space)  # type: ignore[return-value]


@pytest.fixture(scope="module")
def graph() -> OMGraph:
    return make_graph()


@pytest.fixture(scope="module")
def space() -> spaces.Dict:
    return contract_space()


# ------------------------------------------------------------------------ frozen cache
def test_classifier_cache_is_exact_and_bounded(graph: OMGraph, space: spaces.Dict) -> None:
    cached = OMGExtractor(space, graph, **SMALL, classifier_cache_size=6)
    plain = OMGExtractor(space, graph, **SMALL, classifier_cache_size=0)
    plain.load_state_dict(cached.state_dict())
    a, b = batch(space, 4, seed=1), batch(space, 4, seed=2)
    mixed = {k: th.cat([a[k][:2], b[k][:2]]) for k in a}
    with th.no_grad():
        for obs in (a, a, mixed, b):
            th.testing.assert_close(cached(obs), plain(obs), rtol=0, atol=0)
    cache = cached.classifier_cache
    # a: 4 misses; a again: 4 hits; mixed: 2 hits + 2 misses; b: 2 hits (seen in mixed) + 2.
    assert (cache.hits, cache.misses) == (4 + 2 + 2, 4 + 2 + 2)
    assert len(cache) == 6  # capacity bound, least recently used evicted first
    assert len(plain.classifier_cache) == 0


def test_cache_keys_stay_exact_for_unnormalised_frames() -> None:
    cache = FrozenOutputCache(8)

    def total(x: th.Tensor) -> tuple[th.Tensor]:
        return (x.flatten(1).sum(1),)

    # 0-255 floats (normalize_images=False) must not be quantised into the same key.
    a, b = th.full((1, 3, 2, 2), 100.0), th.full((1, 3, 2, 2), 200.0)
    assert cache(a, total)[0].item() == 1200.0 and cache(b, total)[0].item() == 2400.0
    assert (cache.hits, cache.misses) == (0, 2)
    assert cache(th.cat([b, a]), total)[0].tolist() == [2400.0, 1200.0]
    assert cache.hits == 2


def test_cache_ring_wrapping_over_its_own_hits() -> None:
    cache = FrozenOutputCache(4)

    def total(x: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return x.flatten(1).sum(1), -x.flatten(1).sum(1)

    frames = th.arange(8, dtype=th.float32).reshape(8, 1, 1, 1) / 255.0
    for batch_ in (frames[:4], frames[[3, 2, 4, 5]], frames[[6, 2, 7, 4]], frames):
        got = cache(batch_, total)
        expected = total(batch_)
        for g, e in zip(got, expected, strict=True):
            th.testing.assert_close(g, e)
    # 0-3 miss; 3, 2 hit, 4, 5 miss (overwriting 0, 1); 2, 4 hit, 6, 7 miss (overwriting 2
    # itself, read first, and 3); the whole 8 is too big a batch and bypasses the cache.
    assert (len(cache), cache.hits, cache.misses) == (4, 4, 8)
    # Too big a batch for the cache: computed directly, nothing stored or counted.
    assert cache(th.rand(5, 1, 2, 2), total)[0].shape == (5,)
    assert (len(cache), cache.hits, cache.misses) == (4, 4, 8)
    cache(frames[[4, 5, 6, 7]], total)
    assert cache.hits == 8  # what it held before the big batch is still there


# --------------------------------------------------------------------------- RoI pooling
def test_roi_average_pool_is_the_exact_box_mean() -> None:
    fmap = th.arange(16, dtype=th.float32).reshape(1, 1, 4, 4)  # value = 4*row + col
    boxes = th.tensor(
        [
            [
                [0.0, 0.0, 0.5, 0.5],  # top-left 2x2 cells: 0, 1, 4, 5
                [0.0, 0.0, 1.0, 1.0],  # everything
                [0.1, 0.1, 0.15, 0.15],  # inside cell (0, 0) only
                [0.0, 0.0, 0.375, 0.25],  # 1.5 cells wide, 1 tall: (0 + 0.5 * 1) / 1.5
                [0.3, 0.3, 0.3, 0.6],
            ]
        ]
    )  # zero width -> empty
    pooled, valid = roi_average_pool(fmap, boxes)
    th.testing.assert_close(pooled[0, :, 0], th.tensor([2.5, 7.5, 0.0, 1 / 3, 0.0]))
    assert valid.tolist() == [[True, True, True, True, False]]


def test_tool_nodes_are_zero_when_not_detected(graph: OMGraph, space: spaces.Dict) -> None:
    ext = OMGExtractor(space, graph, **SMALL)
    obs = batch(space, 3)
    obs["detections"][:, 1:] = 0.0
    obs["detections"][:, 0] = th.tensor([0.9, 0.1, 0.2, 0.6, 0.7])
    x = ext.node_features(obs["rgb"], obs["detections"])
    tools, targets = x[:, graph.tool_slice], x[:, graph.target_slice]
    assert th.all(tools[:, 1:] == 0)
    assert th.all(tools[:, 0].abs().sum(-1) > 0)
    assert th.all(targets == 0)  # targets are never detected (§3.1 (2))


# ----------------------------------------------------------------------------- extractor
def test_features_dim_matches_forward_and_ablations_change_it(
    graph: OMGraph, space: spaces.Dict
) -> None:
    obs = batch(space, 2)
    dims = {}
    for name, switches in ABLATIONS.items():
        ext = OMGExtractor(space, graph, **{**SMALL, "hidden_dim": None}, **switches)
        assert ext(obs).shape == (2, ext.features_dim)
        dims[name] = ext.features_dim
    n_nodes, f_out = graph.n_nodes, SMALL["gcn_widths"][-1]
    assert dims["graph"] - dims["rgb"] == n_nodes  # graph embedding: one value per node
    assert dims["affor"] - dims["rgb"] == 2 * f_out  # manipulation node + target node
    assert dims["all"] - dims["rgb"] == n_nodes + 2 * f_out
    # With the shared hidden layer the output is its width, the concatenation is fused_dim.
    ext = OMGExtractor(space, graph, **SMALL)
    assert ext.features_dim == SMALL["hidden_dim"] and ext.fused_dim == dims["all"]
    assert ext(obs).shape == (2, SMALL["hidden_dim"])
    assert not hasattr(OMGExtractor(space, graph, **SMALL, **ABLATIONS["rgb"]), "gcn")


def test_fast_first_layer_equals_padded_reference(graph: OMGraph, space: spaces.Dict) -> None:
    ext = OMGExtractor(space, graph, **SMALL)
    obs = batch(space, 5)
    with th.no_grad():
        fmap, _, a_hat, logits = ext.classify(obs["rgb"])
        fast = ext.gcn_output(a_hat, logits, fmap, obs["detections"])
        reference = ext.gcn(ext.node_features(obs["rgb"], obs["detections"]), ext.node_vectors)
    th.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("stage", [1, 3])
def test_appearance_stage_is_the_map_that_is_roi_pooled(graph, space, stage) -> None:
    ext = OMGExtractor(space, graph, **SMALL, appearance_stage=stage)
    obs = batch(space, 3)
    cls = ext.classifier.module
    with th.no_grad():
        maps, _, _ = cls.forward_maps(obs["rgb"])
        stage_map, *_ = ext.classify(obs["rgb"])
        tools = ext.tool_features(stage_map, obs["detections"])
        pooled, valid = roi_average_pool(maps[stage - 1], obs["detections"][..., 1:5])
    # The stage's map (stride 2^(stage+1)) is the one read, and its channels are projected.
    th.testing.assert_close(stage_map, maps[stage - 1])
    assert ext.appearance.in_features == cls.map_channels(stage) == maps[stage - 1].shape[1]
    detected = (valid & (obs["detections"][..., 0] > 0))[..., None]
    assert detected.any()
    th.testing.assert_close(tools[..., 5:], ext.appearance(pooled) * detected)
    with pytest.raises(ValueError, match="appearance_stage must be 1-4, got 5"):
        OMGExtractor(space, graph, **SMALL, appearance_stage=5)


def test_batch_samples_do_not_interact(graph: OMGraph, space: spaces.Dict) -> None:
    ext = OMGExtractor(space, graph, **SMALL, rgb_branch="cnn")
    obs = batch(space, 4)
    with th.no_grad():
        whole = ext(obs)
        single = th.cat([ext({k: v[i : i + 1] for k, v in obs.items()}) for i in range(4)])
    th.testing.assert_close(whole, single, rtol=1e-4, atol=1e-5)


def test_affordance_embedding_reads_the_right_nodes(graph: OMGraph, space: spaces.Dict) -> None:
    ext = OMGExtractor(space, graph, **{**SMALL, "hidden_dim": None}, **ABLATIONS["affor"])
    obs = batch(space, 3)
    with th.no_grad():
        fmap, _, a_hat, logits = ext.classify(obs["rgb"])
        h = ext.gcn_output(a_hat, logits, fmap, obs["detections"])
        out = ext(obs)
    m_idx = obs["affordance"][:, :5].argmax(1)
    g_idx = obs["affordance"][:, 5:].argmax(1)
    rows = th.arange(3)
    expected = th.cat([h[rows, m_idx], h[rows, graph.target_slice.start + g_idx]], dim=1)
    th.testing.assert_close(out[:, -expected.shape[1] :], expected)


def test_gradients_reach_trainables_and_never_the_frozen_classifier(
    graph: OMGraph, space: spaces.Dict
) -> None:
    ext = OMGExtractor(space, graph, **SMALL)
    ext.train()
    frozen_before = copy.deepcopy(ext.classifier.state_dict())
    encoder_before = copy.deepcopy(ext.encoder.state_dict())
    trainable_before = {n: p.detach().clone() for n, p in ext.named_parameters() if p.requires_grad}
    opt = th.optim.Adam([p for p in ext.parameters() if p.requires_grad], lr=1e-2)
    out = ext(batch(space, 6))
    out.square().mean().backward()
    for name, p in ext.named_parameters():
        if name.startswith(("classifier.", "encoder.")):
            assert not p.requires_grad and p.grad is None, name
        else:
            assert p.requires_grad and p.grad is not None, name
            assert p.grad.abs().sum() > 0, f"zero gradient for {name}"
    opt.step()
    for name, value in ext.classifier.state_dict().items():  # weights and BN buffers
        assert th.equal(value, frozen_before[name]), name
    for name, value in ext.encoder.state_dict().items():
        assert th.equal(value, encoder_before[name]), name
    changed = [
        n
        for n, p in ext.named_parameters()
        if p.requires_grad and not th.equal(p, trainable_before[n])
    ]
    assert len(changed) == len(trainable_before)
    assert not ext.classifier.training  # train() keeps the frozen part in eval mode


def test_frozen_module_survives_ortho_init(graph: OMGraph, space: spaces.Dict) -> None:
    class Env(ContractEnv):
        pass

    kwargs = omg_policy_kwargs(graph, **SMALL)
    th.manual_seed(3)
    reference = OMGExtractor(space, **kwargs["features_extractor_kwargs"])
    th.manual_seed(3)
    model = A2C(
        "MultiInputPolicy",
        Env(),
        policy_kwargs={**kwargs, "ortho_init": True},
        n_steps=4,
        device="cpu",
    )
    ext = model.policy.features_extractor
    for name, value in reference.classifier.state_dict().items():
        assert th.equal(ext.classifier.state_dict()[name], value), name
    for name, value in reference.encoder.state_dict().items():  # the other frozen network
        assert th.equal(ext.encoder.state_dict()[name], value), name
    for a, b in zip(reference.gcn.parameters(), ext.gcn.parameters(), strict=True):
        assert th.equal(a, b)  # bare parameters: ortho_init does not see them
    # ...while ordinary layers were re-initialised (orthogonal, zero bias).
    assert th.all(ext.semantic[0].bias == 0)


def test_trained_classifier_checkpoint_is_used(
    graph: OMGraph, space: spaces.Dict, tmp_path: Path
) -> None:
    clf = random_classifier(5, width=0.125, seed=7)
    path = save_classifier(clf, tmp_path / "clf.pt", metrics={"val_map": np.float32(0.5)})
    ext = OMGExtractor(space, graph, classifier_path=str(path), **SMALL)
    x = batch(space, 3)["rgb"]
    with th.no_grad():
        _, _, a_hat, logits = ext.classify(x)
        ref_features, ref_logits = load_classifier(path)(x)
    th.testing.assert_close(logits, ref_logits, rtol=1e-4, atol=1e-5)  # BN folded: same function
    th.testing.assert_close(a_hat, ref_features, rtol=1e-4, atol=1e-5)
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        OMGExtractor(space, graph, classifier_path=str(tmp_path / "nope.pt"), **SMALL)
    wrong = save_classifier(random_classifier(4, width=0.125), tmp_path / "four.pt")
    with pytest.raises(ValueError, match="5 manipulations but the classifier has 4"):
        OMGExtractor(space, graph, classifier_path=str(wrong), **SMALL)


@pytest.mark.parametrize(
    "space_args, message",
    [
        (dict(n_tools=6), "graph has 4 tools but 'detections' has 6 rows"),
        (dict(n_manip=4), "graph has 5 manipulations but 'affordance' has 4"),
        (dict(n_targets=9), "graph has 3 targets but 'affordance' has 9"),
    ],
)
def test_graph_and_space_disagreeing_is_an_error(
    graph: OMGraph, space_args: dict, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        OMGExtractor(contract_space(**space_args), graph, **SMALL)


def test_other_bad_inputs(graph: OMGraph, space: spaces.Dict) -> None:
    with pytest.raises(ValueError, match="unknown gcn_preset"):
        OMGExtractor(space, graph, gcn_preset="huge")
    with pytest.raises(ValueError, match="no 'image' entry"):
        OMGExtractor(space, graph, rgb_key="image")
    with pytest.raises(ValueError, match="Dict observation space"):
        OMGExtractor(space["rgb"], graph)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="phrase_vectors"):
        OMGExtractor(space, graph, phrase_vectors=np.zeros((5, 2, 7)), **SMALL)
    with pytest.raises(ValueError, match="unknown ablation"):
        omg_policy_kwargs(graph, ablation="none")


def test_custom_keys_and_phrase_vectors(graph: OMGraph) -> None:
    space = spaces.Dict(
        image=contract_space()["rgb"],
        goal=contract_space()["affordance"],
        boxes=contract_space()["detections"],
    )
    table = np.random.default_rng(0).random((5, N_TARGETS, 7)).astype(np.float32)
    ext = OMGExtractor(
        space,
        graph,
        rgb_key="image",
        affordance_key="goal",
        detections_key="boxes",
        phrase_vectors=table,
        **SMALL,
    )
    obs = batch(contract_space(), 4)
    renamed = {"image": obs["rgb"], "goal": obs["affordance"], "boxes": obs["detections"]}
    assert ext(renamed).shape == (4, SMALL["hidden_dim"])
    assert ext.semantic[0].in_features == 7
    # The semantic branch reads the phrase vector of each sample's (manipulation, target).
    m_idx = obs["affordance"][:, :5].argmax(1).numpy()
    g_idx = obs["affordance"][:, 5:].argmax(1).numpy()
    assert len({*zip(m_idx, g_idx)}) > 1  # the samples ask for different phrases
    with th.no_grad():
        semantic = ext.parts(renamed)[1]
        expected = ext.semantic(th.as_tensor(table[m_idx, g_idx]))
    th.testing.assert_close(semantic, expected)


def test_policy_kwargs_are_plain_data(graph: OMGraph) -> None:
    kwargs = omg_policy_kwargs(graph, ablation="graph", gcn_preset="paper")
    assert kwargs["net_arch"] == [] and kwargs["ortho_init"] is False
    assert kwargs["share_features_extractor"] is True
    assert kwargs["features_extractor_class"] is OMGExtractor
    fx = kwargs["features_extractor_kwargs"]
    assert fx["use_graph"] is True and fx["use_affordance"] is False
    # The graph travels as an OMGraph, whose repr is one short line (rl_zoo3 prints kwargs).
    assert isinstance(fx["graph"], OMGraph) and len(repr(kwargs)) < 1000
    assert pickle.loads(pickle.dumps(kwargs)) == kwargs


def done_preference(model: A2C, n: int = 200) -> float:
    """P(Done | tool 0 detected) - P(Done | not detected) over fresh toy observations."""
    env = ContractEnv()
    env.reset(seed=123)
    raw = [env._obs() for _ in range(n)]
    obs = {k: np.stack([o[k] for o in raw]) for k in raw[0]}
    with th.no_grad():
        dist = model.policy.get_distribution(model.policy.obs_to_tensor(obs)[0])
    done = dist.distribution.probs[:, 5].numpy()
    seen = obs["detections"][:, 0, 0] > 0
    return float(done[seen].mean() - done[~seen].mean())


def test_a2c_learns_saves_and_reloads_in_a_fresh_process(graph: OMGraph, tmp_path: Path) -> None:
    th.manual_seed(0)
    model = A2C(
        "MultiInputPolicy",
        DummyVecEnv([ContractEnv] * 4),
        n_steps=8,
        seed=0,
        device="cpu",
        policy_kwargs=omg_policy_kwargs(graph, **SMALL),
    )
    # The toy task pays for Done only when tool 0 is detected: a policy that learns it says
    # Done far more often when the tool node is lit. Untrained, the two are equal.
    assert abs(done_preference(model)) < 0.02
    # 8192 steps: with random frames, at 4096 the preference was 0.13 on an AMD EPYC and above 0.25
    # on an Intel Xeon (float sums in another order steer a short RL run elsewhere). With the
    # pooled frames it is 0.42 at 4096 and 0.84 at 8192 on the AMD EPYC.
    model.learn(8192)
    assert done_preference(model) > 0.25
    space = model.observation_space
    space.seed(1)
    raw = [space.sample() for _ in range(16)]
    obs = {k: np.stack([o[k] for o in raw]) for k in raw[0]}
    actions, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    np.savez(tmp_path / "obs.npz", **obs)

    script = textwrap.dedent(f"""
        import numpy as np
        from stable_baselines3 import A2C
        model = A2C.load({str(tmp_path / "model.zip")!r}, device="cpu")
        obs = dict(np.load({str(tmp_path / "obs.npz")!r}))
        actions, _ = model.predict(obs, deterministic=True)
        print(type(model.policy.features_extractor).__module__)
        print(",".join(map(str, actions.tolist())))
    """)
    out = subprocess.run(
        [sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, check=True
    )
    module, loaded_actions = out.stdout.strip().splitlines()[-2:]
    assert module == "affnav_sb3.extractors.omg"
    assert loaded_actions == ",".join(map(str, actions.tolist()))


# ------------------------------------------------------------------------ the classifier
def test_resnet18_shapes_and_width() -> None:
    net = ResNet18(width=0.25)
    maps = net.forward_maps(th.zeros(2, 3, 64, 64))
    assert [tuple(m.shape[1:]) for m in maps] == [(16, 16, 16), (32, 8, 8), (64, 4, 4), (128, 2, 2)]
    assert sum(isinstance(m, th.nn.Conv2d) for m in ResNet18().modules()) == 20  # 17 + 3 shortcuts
    assert sum(p.numel() for p in ResNet18().parameters()) == 11_176_512  # torchvision's, no fc


def test_folding_batchnorm_keeps_the_function() -> None:
    clf = random_classifier(5, width=0.25, seed=1)
    x = th.rand(3, 3, 64, 64)
    with th.no_grad():
        before = clf(x)
        folded = copy.deepcopy(clf)
        folded.backbone.fold_batchnorm()
        after = folded(x)
    assert not any(isinstance(m, th.nn.BatchNorm2d) for m in folded.modules())
    for a, b in zip(before, after, strict=True):
        th.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_frozen_module_ignores_train_and_apply() -> None:
    frozen = FrozenModule(th.nn.Sequential(th.nn.Linear(2, 2), th.nn.BatchNorm1d(2)))
    weight = frozen.module[0].weight.clone()
    frozen.train()
    frozen.apply(lambda m: th.nn.init.zeros_(m.weight) if isinstance(m, th.nn.Linear) else None)
    assert not frozen.training and not frozen.module[1].training
    assert th.equal(frozen.module[0].weight, weight)


def test_average_precision_by_hand() -> None:
    scores = np.array([[0.9, 0.1], [0.8, 0.2], [0.3, 0.3], [0.1, 0.4]])
    labels = np.array([[1, 0], [0, 0], [1, 0], [0, 0]])
    ap = average_precision(scores, labels)
    assert ap[0] == pytest.approx((1 / 1 + 2 / 3) / 2)  # positives at ranks 1 and 3
    assert np.isnan(ap[1])  # no positive example
    assert mean_average_precision(scores, labels) == pytest.approx(ap[0])


def test_train_classifier_learns_a_separable_task(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)

    def frames(n: int) -> tuple[np.ndarray, np.ndarray]:
        labels = (rng.random((n, 3)) < 0.5).astype(np.float32)
        x = rng.integers(0, 60, (n, 3, 32, 32)).astype(np.uint8)
        x += (labels[:, :, None, None] * 150).astype(np.uint8)  # label c lights channel c
        return x, labels

    x, y = frames(192)
    vx, vy = frames(64)
    model, metrics = train_classifier(
        x, y, vx, vy, epochs=3, batch_size=32, lr=3e-3, width=0.125, progress=False
    )
    assert isinstance(model, ManipulationClassifier) and not model.training
    assert metrics["val_map"] > 0.9, metrics
    assert len(metrics["history"]) == 3 and 0 <= metrics["best_epoch"] < 3
    assert len(metrics["val_ap"]) == 3
    path = save_classifier(model, tmp_path / "clf.pt", metrics)
    again = load_classifier(path)
    with th.no_grad():
        th.testing.assert_close(again(th.as_tensor(vx))[1], model(th.as_tensor(vx))[1])
    with pytest.raises(ValueError, match="labels must be"):
        train_classifier(x, y[:10], vx, vy, epochs=1, progress=False)
