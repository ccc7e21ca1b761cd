"""The two frozen networks in every model, offline feature tables, self-contained models, and the
training flags that choose them (each flag is shown to change what it says)."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml

import affnav_sb3  # noqa: F401
from affnav_sb3.dataset.episodes import stratified_subset
from affnav_sb3.extractors import OMGExtractor
from affnav_sb3.graph import MANIPULATIONS, OMGraph
from affnav_sb3.models import UsageError, check_dataset
from affnav_sb3.perception.manipulation import load_classifier

UNTRAINED = ["--classifier", "none", "--encoder", "none"]


def smallest_scene(dataset: Path, split: str) -> str:
    """The scene of a split with the fewest agent states: feature tables build per scene."""
    from affnav_sb3.dataset.folder import Dataset

    data = Dataset.load(dataset)
    names = [n for n, r in data.scenes.items() if r["split"] == split]
    if split != "train":  # a fixed split's env needs episodes in the scene
        names = [n for n in names if any(e["scene"] == n for e in data.episodes[split])]
    offsets = data.frame_offsets
    order = list(data.manifest["scenes"]) + [""]
    size = {n: offsets[order[order.index(n) + 1]] - offsets[n] for n in names}
    return min(names, key=size.get)


def _extractor(env, tiny_dataset, nets, **kw) -> OMGExtractor:
    return OMGExtractor(
        env.observation_space,
        OMGraph.load(tiny_dataset / "graph.json"),
        classifier_path=str(nets["classifier"]),
        encoder_path=str(nets["encoder"]),
        **kw,
    )


def test_encoder_knows_object_types_not_manipulations(frozen_nets) -> None:
    enc, clf = load_classifier(frozen_nets["encoder"]), load_classifier(frozen_nets["classifier"])
    assert enc.task == "object_types" and clf.task == "manipulation"
    assert "Fridge" in enc.manipulations and "Heat" not in enc.manipulations
    assert clf.manipulations == ["Heat", "Cool", "Wash", "Put", "Store"]


@pytest.mark.parametrize("split", ["train", "val", "test"])
def test_table_rows_equal_live_outputs(split, tiny_dataset, frozen_nets) -> None:
    from affnav_sb3.features import FeatureTable

    scene = smallest_scene(tiny_dataset, split)
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split=split, scenes=[scene])
    ext = _extractor(env, tiny_dataset, frozen_nets)
    obs, _ = env.reset(seed=3)
    frames, index = [], []
    rng = np.random.default_rng(0)
    for _ in range(24):
        frames.append(obs["rgb"])
        index.append(int(obs["frame_index"][0]))
        obs, _, term, trunc, _ = env.step(int(rng.integers(5)))  # never Done
        if term or trunc:
            obs, _ = env.reset()
    x = th.as_tensor(np.stack(frames)).float() / 255.0
    tables = {
        n: FeatureTable(tiny_dataset, ext, n, 64, progress=False) for n in ext.frozen_networks
    }
    assert set(tables) == {"classifier", "encoder"}
    for name, table in tables.items():
        live = ext.network_rows(name, x).numpy()
        np.testing.assert_allclose(table[np.array(index)], live, atol=1e-6, rtol=0)
    # Attached, the extractor reads the table and gives the same features as from frames.
    batch = {k: th.as_tensor(np.stack([v] * 2)) for k, v in obs.items()}
    from stable_baselines3.common.preprocessing import preprocess_obs

    batch = preprocess_obs(batch, env.observation_space)
    with th.no_grad():
        from_frames = ext(batch)
        for name, table in tables.items():
            ext.attach_feature_table(name, table, table.key)
        from_table = ext(batch)
    th.testing.assert_close(from_table, from_frames, atol=1e-5, rtol=1e-5)


def test_a_table_of_other_networks_is_refused(tiny_dataset, frozen_nets) -> None:
    from affnav_sb3.features import FeatureTable

    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset)
    trained = _extractor(env, tiny_dataset, frozen_nets)
    untrained = OMGExtractor(env.observation_space, tiny_dataset / "graph.json")
    assert trained.network_key("classifier") != untrained.network_key("classifier")
    table = FeatureTable(tiny_dataset, untrained, "classifier", 64, progress=False)  # lazy: unbuilt
    with pytest.raises(ValueError, match="other frozen networks"):
        trained.attach_feature_table("classifier", table, table.key)
    # The rgb ablation shares the OMG model's encoder, so both read one encoder table.
    rgb = _extractor(env, tiny_dataset, frozen_nets, use_graph=False, use_affordance=False)
    assert rgb.network_key("encoder") == trained.network_key("encoder")


def test_float16_rows_equal_float32_rows_and_are_never_misread(
    tiny_dataset, frozen_nets, monkeypatch
) -> None:
    import shutil

    from affnav_sb3 import features
    from affnav_sb3.dataset.store import DatasetError

    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset)
    ext = _extractor(env, tiny_dataset, frozen_nets)
    scene = smallest_scene(tiny_dataset, "train")
    start = env.unwrapped.data.frame_offsets[scene]
    rows = np.arange(start, start + 64)
    for name in ext.frozen_networks:
        full = features.FeatureTable(tiny_dataset, ext, name, 64, progress=False)
        half = features.FeatureTable(tiny_dataset, ext, name, 64, False, np.float16)
        assert half.folder != full.folder and half.folder.name.endswith("_float16")
        got, want = half[rows], full[rows]
        assert got.dtype == np.float32 and np.load(half.folder / f"{scene}.npy").dtype == np.float16
        assert np.abs(want).max() > 0.01  # rows worth comparing
        # float16 keeps 11 significant bits: half an ulp is 2**-11 of the value (2**-25 absolute
        # below float16's smallest normal, 6.1e-5).
        np.testing.assert_allclose(got, want, rtol=2**-11, atol=2**-25)
    # A float32 file under a float16 table, with a sidecar that matches its bytes, is refused.
    path = half.folder / f"{scene}.npy"
    shutil.copy(full.folder / f"{scene}.npy", path)
    sidecar = f"{half.key} {features.sha256_file(path)}\n"
    path.with_suffix(".sha256").write_text(sidecar)
    monkeypatch.setattr(features, "_VERIFIED", {})
    again = features.FeatureTable(tiny_dataset, ext, name, 64, False, np.float16)
    with pytest.raises(DatasetError, match="holds float32 rows, its folder float16"):
        again[rows]


def test_features_table_fp16_is_what_the_model_trains_and_evaluates_on(
    tiny_dataset, tmp_path, monkeypatch
) -> None:
    import affnav_sb3.train as train_mod
    from affnav_sb3.evaluate import ModelAgent

    trained_on, real = [], train_mod.attach

    def attach(*a, **k):
        trained_on.append(inspect.signature(real).bind(*a, **k).arguments["dtype"])
        return real(*a, **k)

    monkeypatch.setattr(train_mod, "attach", attach)
    run = _train(tiny_dataset, tmp_path, *UNTRAINED, "--detector", "gt", "--features", "table-fp16")
    assert trained_on == [np.float16]  # the tables that training attached
    assert yaml.safe_load((run / "config.yml").read_text())["spec"]["features"] == "table-fp16"
    env = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val", detector="gt")
    agent = ModelAgent(run / "best_model.zip", env=env)
    assert agent.model.affnav["features"] == "table-fp16"
    tables = agent.model.policy.features_extractor._tables
    assert tables and {t.dtype for t in tables.values()} == {np.dtype(np.float16)}


def test_a2c_gives_the_same_losses_from_table_and_from_frames(tiny_dataset, frozen_nets) -> None:
    from stable_baselines3 import A2C
    from stable_baselines3.common.env_util import make_vec_env

    from affnav_sb3.extractors import omg_policy_kwargs
    from affnav_sb3.features import attach

    scene = [smallest_scene(tiny_dataset, "train")]
    runs = []
    for route in ("table", "live"):
        env = make_vec_env(
            "AffNav/AffordanceNav-v0",
            n_envs=2,
            seed=0,
            env_kwargs={"dataset": str(tiny_dataset), "scenes": scene},
        )
        kwargs = omg_policy_kwargs(
            tiny_dataset / "graph.json",
            classifier_path=frozen_nets["classifier"],
            encoder_path=frozen_nets["encoder"],
        )
        model = A2C("MultiInputPolicy", env, n_steps=8, seed=0, policy_kwargs=kwargs)
        if route == "table":
            attach(model.policy.features_extractor, tiny_dataset, 64, progress=False)
        # The table route reads no frame, so that it cannot fall back to the live one unseen.
        unread = () if route == "live" else ("rgb",)
        assert model.policy.features_extractor.unread_keys() == unread
        model.learn(48)
        runs.append(
            (
                {k: v for k, v in model.logger.name_to_value.items() if k.startswith("train/")},
                th.cat([p.detach().reshape(-1) for p in model.policy.parameters()]),
            )
        )
    (losses_t, params_t), (losses_l, params_l) = runs
    assert losses_t.keys() == losses_l.keys() and "train/policy_loss" in losses_t
    for k in losses_t:
        assert losses_t[k] == pytest.approx(losses_l[k], rel=1e-4, abs=1e-6), k
    th.testing.assert_close(params_t, params_l, atol=1e-5, rtol=1e-5)


def _train(tiny_dataset, logs, *extra) -> Path:
    """Train through the CLI's ``main`` (as a user does) and return the new run folder."""
    from affnav_sb3.train import main

    logs = Path(logs)
    before = set(logs.glob("*/*_*"))
    main(
        ["--dataset", str(tiny_dataset), "-f", str(logs), "-n", "64", "--n-envs", "2"]
        + ["--eval-freq", "64", "--eval-episodes", "2", "--no-progress", "--features", "live"]
        + ["-params", "n_steps:16", *extra]
    )
    (run,) = set(logs.glob("*/*_*")) - before
    return run


_PREDICT_IN_A_FRESH_PROCESS = """
import json, sys, numpy as np
from affnav_sb3.evaluate import evaluate
from affnav_sb3.models import load_model
model, dataset, obs = sys.argv[1], sys.argv[2], np.load(sys.argv[3])
m = load_model(model)
actions = m.predict({k: obs[k] for k in obs.files}, deterministic=True)[0]
res = evaluate(model, "val", dataset, 4, deterministic=True, n_envs=2, detector="auto")
print(json.dumps({"actions": actions.tolist(), "records": res["records"]}))
"""


def _moved_dataset_setup(tiny_dataset: Path, tmp_path: Path, monkeypatch) -> Path:
    """A copy of the dataset whose frame cache (under ``$AFFNAV_CACHE``, keyed by folder name and
    manifest) is the fixture's, so that moving the copy re-renders nothing."""
    import hashlib
    import shutil

    cache = tmp_path / "cache"
    sha = hashlib.sha256((tiny_dataset / "manifest.json").read_bytes()).hexdigest()
    key = cache / f"{tiny_dataset.resolve().name}-{sha[:16]}"
    key.mkdir(parents=True)
    (tiny_dataset / "frames").mkdir(exist_ok=True)
    (key / "frames").symlink_to(tiny_dataset / "frames")
    monkeypatch.setenv("AFFNAV_CACHE", str(cache))
    copy = tmp_path / "a" / tiny_dataset.name
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("frames", "features"))
    return copy


def test_trained_model_holds_its_checkpoints_and_describes_itself(
    tiny_dataset, frozen_nets, tmp_path, monkeypatch
) -> None:
    import shutil

    from affnav_sb3.evaluate import evaluate

    clf, enc = tmp_path / "clf.pt", tmp_path / "enc.pt"
    shutil.copy(frozen_nets["classifier"], clf)
    shutil.copy(frozen_nets["encoder"], enc)
    data = _moved_dataset_setup(tiny_dataset, tmp_path, monkeypatch)
    run = _train(data, tmp_path / "logs", "--classifier", str(clf), "--encoder", str(enc))
    cfg = yaml.safe_load((run / "config.yml").read_text())
    from affnav_sb3.perception.manipulation import checkpoint_sha256

    record = cfg["extractor_config"]["kwargs"]
    assert record["classifier"]["sha256"] == checkpoint_sha256(clf)
    assert record["encoder"]["sha256"] == checkpoint_sha256(enc)
    assert record["graph_sha256"] == OMGraph.load(tiny_dataset / "graph.json").sha256
    assert cfg["package_version"] == affnav_sb3.__version__ and len(cfg["manifest_sha256"]) == 64
    assert (run / "config.yml").stat().st_size < 20_000  # the graph is referenced, not inlined

    from affnav_sb3.models import load_model

    model = load_model(run / "final_model.zip")
    ext = model.policy.features_extractor
    for net, path in ((ext.classifier, clf), (ext.encoder, enc)):
        want = load_classifier(path).for_inference().state_dict()
        got = net.module.state_dict()
        assert want.keys() == got.keys()
        for k in want:  # the frozen weights in the model are the checkpoint's, unchanged
            assert th.equal(want[k], got[k]), k

    # What this process predicts, greedy: on real val observations, and on val episodes.
    env = gym.make("AffNav/AffordanceNav-v0", dataset=data, split="val", **model.affnav["detector"])
    frames = [env.reset(options={"episode_id": k})[0] for k in range(6)]
    obs = {k: np.stack([o[k] for o in frames]) for k in frames[0]}
    np.savez(tmp_path / "obs.npz", **obs)
    here = model.predict(obs, deterministic=True)[0].tolist()
    records = evaluate(
        str(run / "final_model.zip"), "val", data, 4, deterministic=True, n_envs=2, detector="auto"
    )
    env.close()

    # Then the checkpoints go and the dataset moves: a fresh process acts the same.
    clf.unlink()
    enc.unlink()
    moved = tmp_path / "b" / data.name
    moved.parent.mkdir()
    data.rename(moved)
    out = subprocess.run(
        [sys.executable, "-c", _PREDICT_IN_A_FRESH_PROCESS, str(run / "final_model.zip")]
        + [str(moved), str(tmp_path / "obs.npz")],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "AFFNAV_HOME": str(tmp_path / "nowhere")},
    )
    assert out.returncode == 0, out.stderr[-2000:]
    there = json.loads(out.stdout.strip().splitlines()[-1])
    assert there["actions"] == here
    assert there["records"] == records["records"]
    assert {r["scene"] for r in there["records"]} and not data.exists()


def test_evaluate_follows_the_models_detector_after_the_dataset_moves(
    tiny_dataset, tmp_path, monkeypatch
) -> None:
    from affnav_sb3.evaluate import evaluate

    data = _moved_dataset_setup(tiny_dataset, tmp_path, monkeypatch)
    run = _train(data, tmp_path / "logs", *UNTRAINED, "-n", "32", "--eval-freq", "-1")
    moved = tmp_path / "b" / data.name
    moved.parent.mkdir()
    data.rename(moved)
    assert len(evaluate(str(run / "final_model.zip"), "val", moved, 1, n_envs=1)["records"]) == 1


def test_classifier_none_is_recorded_and_untrained(tiny_dataset, tmp_path) -> None:
    from affnav_sb3.models import load_model
    from affnav_sb3.perception.manipulation import CPU_WIDTH, random_classifier

    run = _train(tiny_dataset, tmp_path, "--classifier", "none", "--encoder", "none")
    record = yaml.safe_load((run / "config.yml").read_text())["extractor_config"]["kwargs"]
    assert record["classifier"] == {"choice": "none (untrained, seeded)"}
    assert record["encoder"] == {"choice": "none (untrained, seeded)"}
    # The saved frozen weights are a fresh seeded network's (classifier seed 0, encoder seed 1),
    # not trained ones: nothing trained them, before or during the run.
    ext = load_model(run / "final_model.zip").policy.features_extractor
    for net, n, seed in ((ext.classifier, len(MANIPULATIONS), 0), (ext.encoder, 1, 1)):
        want = random_classifier(n, width=CPU_WIDTH, seed=seed).for_inference().state_dict()
        got = net.module.state_dict()
        assert want.keys() == got.keys()
        for k in want:
            assert th.equal(want[k], got[k]), k


def test_rgb_branch_and_extractor_flags_choose_the_networks(tiny_dataset, tmp_path) -> None:
    from affnav_sb3.models import load_model

    run = _train(tiny_dataset, tmp_path / "a", "--rgb-branch", "classifier", "--classifier", "none")
    ext = load_model(run / "final_model.zip").policy.features_extractor
    assert ext.encoder is None and ext.classifier is not None and ext.rgb_branch == "classifier"
    run = _train(tiny_dataset, tmp_path / "b", "--extractor", "rgb", "--encoder", "none")
    ext = load_model(run / "final_model.zip").policy.features_extractor
    assert ext.classifier is None and ext.encoder is not None and not ext.uses_gcn
    record = yaml.safe_load((run / "config.yml").read_text())["extractor_config"]["kwargs"]
    assert record["classifier"] == "not used"


def test_word_vectors_reach_the_graph_and_the_semantic_branch(tiny_dataset, tmp_path) -> None:
    from affnav_sb3.models import load_model
    from affnav_sb3.perception.embeddings import load_word_vectors

    shipped = load_word_vectors()
    rng = np.random.default_rng(0)
    glove = tmp_path / "glove.txt"
    glove.write_text(
        "".join(f"{w} {' '.join(f'{v:.4f}' for v in rng.normal(size=8))}\n" for w in shipped.words)
    )
    run = _train(
        tiny_dataset,
        tmp_path,
        "--word-vectors",
        str(glove),
        "--classifier",
        "none",
        "--encoder",
        "none",
    )
    ext = load_model(run / "final_model.zip").policy.features_extractor
    assert ext.node_vectors.shape[1] == 8 and ext.manipulation_vectors.shape[1] == 8
    assert ext.semantic[0].in_features == 16
    # Every node's vector is the file's (the mean of its words' rows), not the shipped one.
    graph = OMGraph.load(tiny_dataset / "graph.json")
    want = th.as_tensor(load_word_vectors(glove).phrases(graph.node_names))
    th.testing.assert_close(ext.node_vectors, want, atol=0, rtol=0)
    th.testing.assert_close(ext.manipulation_vectors, want[: graph.n_manipulations], atol=0, rtol=0)
    th.testing.assert_close(ext.target_vectors, want[graph.target_slice], atol=0, rtol=0)


def test_minus_one_disables_eval_and_save(tiny_dataset, tmp_path) -> None:
    run = _train(
        tiny_dataset,
        tmp_path,
        *("--eval-freq", "-1", "--save-freq", "-1", "--classifier", "none", "--encoder", "none"),
    )
    assert not (run / "checkpoints").exists() and not (run / "evaluations.npz").exists()
    assert (run / "final_model.zip").is_file()


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--classifier", "/does/not/exist.pt"], "--classifier /does/not/exist.pt: no such file"),
        (["--encoder", "/nope.pt"], "--encoder /nope.pt: no such file"),
        (["--rgb-branch", "vit"], "unknown --rgb-branch 'vit'; valid: encoder, classifier, cnn"),
        (["-n", "0"], "-n 0: must be >= 1"),
        (["--n-envs", "0"], "--n-envs 0: must be >= 1"),
        (["--num-threads", "0"], "--num-threads 0: must be >= 1"),
        (["--device", "bogus"], "unknown --device 'bogus'"),
    ],
)
def test_bad_frozen_and_size_flags_are_one_line(flags, message, tiny_dataset, tmp_path) -> None:
    from affnav_sb3.train import main

    with pytest.raises(SystemExit) as e:  # in this process: any other exception fails
        main(["--dataset", str(tiny_dataset), "-f", str(tmp_path), "--no-progress", *flags])
    line = str(e.value.code)
    assert line.startswith("error: " + message) and "\n" not in line, line


def _edited_copy(dataset: Path, out: Path, file: str) -> Path:
    """A copy of ``dataset`` whose ``file`` (graph.json or affordances.json) says something more,
    re-hashed in the manifest, so that the copy is a valid dataset of its own."""
    import shutil

    from affnav_sb3.dataset import store

    ignore = shutil.ignore_patterns("frames", "features", "detections", "*.pt")
    shutil.copytree(dataset, out, ignore=ignore)
    data = json.loads((out / file).read_text())
    (data["meta"] if file == "graph.json" else data)["edited"] = True
    (out / file).write_text(json.dumps(data))
    manifest = store.load_manifest(out, verify=False)
    store.write_manifest(
        out, {k: v for k, v in manifest.items() if k not in ("files", "format_version")}
    )
    store.load_manifest(out)  # a dataset that checks out
    return out


@pytest.fixture(scope="module")
def small_run(tiny_dataset, tmp_path_factory) -> Path:
    """A real saved model of the tiny dataset, with checkpoints (untrained frozen networks, and
    ground-truth detections, which a dataset copy has without a detector of its own)."""
    logs = tmp_path_factory.mktemp("small_run")
    return _train(tiny_dataset, logs, *UNTRAINED, "--save-freq", "32", "--detector", "gt")


@pytest.mark.parametrize(
    "file, what", [("graph.json", "another graph"), ("affordances.json", "another affordance list")]
)
def test_a_model_refuses_a_dataset_with_another_graph(
    file, what, small_run, tiny_dataset, tmp_path
) -> None:
    from affnav_sb3.evaluate import main as evaluate_main
    from affnav_sb3.train import main as train_main

    other = _edited_copy(tiny_dataset, tmp_path / "other", file)
    model = str(small_run / "final_model.zip")
    with pytest.raises(SystemExit, match=f"^error: the model was trained on a dataset with {what}"):
        evaluate_main(
            ["--agent", model, "--split", "val", "--dataset", str(other), "--episodes", "1"]
        )
    resume = ["--dataset", str(other), "-f", str(small_run.parent.parent), "--resume"]
    resume += [*UNTRAINED, "--detector", "gt", "--no-progress", "-n", "96"]
    # --resume compares the dataset's identity first: the edited copy is another dataset.
    with pytest.raises(SystemExit, match="^error: --resume: .* was trained on another dataset"):
        train_main(resume)
    assert not list(small_run.glob("checkpoints/model_96_steps.zip"))  # nothing trained


def test_a_model_refuses_another_observation_space(small_run, tiny_dataset) -> None:
    from affnav_sb3.evaluate import ModelAgent
    from affnav_sb3.models import load_model
    from affnav_sb3.train import main as train_main

    model = small_run / "final_model.zip"
    det = load_model(model).affnav["detector"]
    agent = ModelAgent(model)
    agent.bind(gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val", **det))
    env = gym.make(
        "AffNav/AffordanceNav-v0", dataset=tiny_dataset, split="val", image_size=32, **det
    )
    with pytest.raises(UsageError, match="observation space .* differs from the env's"):
        agent.bind(env)
    resume = ["--dataset", str(tiny_dataset), "-f", str(small_run.parent.parent), "--resume"]
    resume += [*UNTRAINED, "--detector", "gt", "--no-progress", "-n", "96"]
    # --resume compares the run's spec first (its env kwargs); SB3's own check, on loading the
    # checkpoint with the env, or ours would say it otherwise.
    with pytest.raises(
        SystemExit,
        match="^error: (.*[Oo]bservation spaces? .*(differ|do not match)|--resume: .* was "
        "started with .*--env-kwargs \\{\\}; pass that, not .*--env-kwargs \\{'image_size': 32\\})",
    ):
        train_main([*resume, "--env-kwargs", "image_size:32"])
    # Its own dataset and space are accepted: the check itself, then a real evaluation.
    check_dataset(load_model(model), tiny_dataset)
    from affnav_sb3.evaluate import evaluate

    assert len(evaluate(str(model), "val", tiny_dataset, 2, n_envs=1)["records"]) == 2


def test_stratified_subset_covers_every_manipulation_and_scene(tiny_dataset) -> None:
    from affnav_sb3.dataset.store import read_jsonl

    episodes = read_jsonl(tiny_dataset, "episodes/val.jsonl")
    picked = stratified_subset(episodes, 20)
    assert len(picked) == 20 and picked == sorted(set(picked))
    sub = [episodes[k] for k in picked]
    assert {e["scene"] for e in sub} == {e["scene"] for e in episodes}
    for m in {e["manipulation"] for e in episodes}:
        share = sum(e["manipulation"] == m for e in episodes) / len(episodes)
        assert abs(sum(e["manipulation"] == m for e in sub) - 20 * share) <= 1
    assert stratified_subset(episodes, 10_000) == list(range(len(episodes)))


def test_eval_env_kwargs_reach_only_the_val_env(tiny_dataset, tmp_path, monkeypatch) -> None:
    from affnav_sb3 import callbacks

    val_records, train_lengths = [], []
    real_run, real_step = callbacks.run_fixed_episodes, callbacks.AffNavEvalCallback._on_step

    def run_fixed_episodes(predict, envs, ids, **kw):
        assert all(e.unwrapped.split == "val" for e in envs)
        records = real_run(predict, envs, ids, **kw)
        val_records.extend(records)
        return records

    def on_step(self):
        train_lengths.extend(i["path_length"] for i in self.locals["infos"])
        return real_step(self)

    monkeypatch.setattr(callbacks, "run_fixed_episodes", run_fixed_episodes)
    monkeypatch.setattr(callbacks.AffNavEvalCallback, "_on_step", on_step)
    run = _train(
        tiny_dataset,
        tmp_path,
        *("--classifier", "none", "--encoder", "none", "--eval-env-kwargs", "max_steps:2"),
        *("--eval-freq", "32", "--eval-episodes", "6"),
    )
    cfg = yaml.safe_load((run / "config.yml").read_text())
    assert cfg["eval_env_kwargs"]["max_steps"] == 2 and "max_steps" not in cfg["env_kwargs"]
    # Every val episode of every evaluation during training stopped within 2 steps ...
    evals = np.load(run / "evaluations.npz")["timesteps"]
    assert len(evals) >= 2 and len(val_records) == 6 * len(evals)
    assert max(r["path_length"] for r in val_records) == 2
    # ... while the training envs kept the protocol's limit.
    assert max(train_lengths) > 2


def test_progress_flags_show_and_hide_the_bar(tiny_dataset, tmp_path) -> None:
    base = [sys.executable, "-m", "affnav_sb3.train", "--dataset", str(tiny_dataset), "-n", "32"]
    base += ["--n-envs", "2", "--eval-freq", "-1", "--save-freq", "-1", "--classifier", "none"]
    base += ["--encoder", "none", "--features", "live", "-params", "n_steps:16"]
    shown = subprocess.run(base + ["-f", str(tmp_path / "a"), "-P"], capture_output=True, text=True)
    hidden = subprocess.run(
        base + ["-f", str(tmp_path / "b"), "--no-progress"], capture_output=True, text=True
    )
    assert shown.returncode == 0 and hidden.returncode == 0, shown.stderr[-1000:]
    assert "training:" in shown.stderr and "training:" not in hidden.stderr
