"""The converged protocol's flatness rule and the fidelity options (issue 21): each option
changes what it should, is refused where nothing reads it, and is recorded in ``config.yml``."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.preprocessing import preprocess_obs

from affnav_sb3.extractors import OMGExtractor
from affnav_sb3.graph import OMGraph
from affnav_sb3.metrics import is_flat
from affnav_sb3.models import UsageError
from affnav_sb3.perception.calibration import calibration_for, fit_platt
from affnav_sb3.spec import make_spec
from affnav_sb3.train import build_parser, spec_from_args, train

ENV_ID = "AffNav/AffordanceNav-v0"
UNTRAINED = ["--classifier", "none", "--encoder", "none", "--features", "live", "--detector", "gt"]
TINY = ["-n", "64", "--n-envs", "2", "--eval-freq", "32", "--eval-episodes", "2"]
TINY += ["--save-freq", "-1", "--num-threads", "1", "--no-progress", "-params", "n_steps:16"]


# ------------------------------------------------------------------------- the flatness rule
# The first 10 evaluations of a BASELINE run on bench (val SR, 200 episodes each), which the
# old rule on maxima stopped at 1M steps: its last two were under the lucky 0.41 at 800k.
BASELINE_BENCH = [0.11, 0.165, 0.31, 0.34, 0.34, 0.33, 0.33, 0.41, 0.365, 0.375]
RISING_WITH_A_SPIKE = list(np.linspace(0.2, 0.4, 20) + 0.15 * (np.arange(20) == 10))


@pytest.mark.parametrize(
    "curve, points, flat",
    [
        (np.linspace(0.1, 0.5, 20), 1.0, False),  # rising 2 points per eval: not flat
        ([0.1, 0.3, *([0.40] * 18)], 1.0, True),  # plateau: flat
        ([0.1, 0.3, *([0.40] * 13), *([0.408] * 5)], 1.0, True),  # +0.8 point: flat
        ([0.1, 0.3, *([0.40] * 13), *([0.412] * 5)], 1.0, False),  # +1.2: not flat
        ([0.1, 0.3, *([0.40] * 13), *([0.412] * 5)], 2.0, True),  # ... within 2
        ([0.1, 0.5, *([0.30] * 18)], 1.0, True),  # peaked early, then fell: flat
        ([0.40] * 19, 1.0, False),  # fewer than 20 evaluations: never flat
        ([0.40] * 15 + [0.30] * 5, 0.0, False),  # 0 turns the rule off (it falls: else flat)
        (BASELINE_BENCH, 1.0, False),  # 10 evaluations: too few
        (BASELINE_BENCH + [0.375] * 10, 1.0, True),  # then a plateau: flat
        (RISING_WITH_A_SPIKE, 1.0, False),  # one lucky evaluation does not stop a rising curve
    ],
)
def test_flatness_rule_on_hand_made_curves(curve, points, flat) -> None:
    assert is_flat(curve, points) is flat


# ---------------------------------------------------------------------- the options, one by one
def _obs(env, n: int = 6) -> dict[str, th.Tensor]:
    rows = []
    obs, _ = env.reset(seed=1)
    for i in range(n):
        rows.append(obs)
        obs, *_ = env.step(i % 3)
    batch = {k: th.as_tensor(np.stack([r[k] for r in rows])) for k in rows[0]}
    return preprocess_obs(batch, env.observation_space)


@pytest.fixture(scope="module")
def env(tiny_dataset):
    e = gym.make("AffNav/AffordanceNav-v0", dataset=tiny_dataset, detector="gt")
    yield e
    e.close()


def _ext(env, tiny_dataset, **kw) -> OMGExtractor:
    th.manual_seed(0)
    return OMGExtractor(env.observation_space, OMGraph.load(tiny_dataset / "graph.json"), **kw)


def test_cooccurrence_adjacency_puts_the_counts_on_the_edges(env, tiny_dataset) -> None:
    g = OMGraph.load(tiny_dataset / "graph.json")
    binary, cooc = _ext(env, tiny_dataset), _ext(env, tiny_dataset, adjacency="cooccurrence")
    assert np.allclose(binary.gcn.adjacency.numpy(), g.normalized_adjacency())
    assert np.allclose(cooc.gcn.adjacency.numpy(), g.normalized_adjacency(weighted=True))
    m, t = g.n_manipulations, g.tool_slice
    # Put and Store share a binary neighbourhood; their weights tell them apart.
    assert not np.allclose(cooc.gcn.adjacency[:m, t], binary.gcn.adjacency[:m, t])
    obs = _obs(env)
    with th.no_grad():
        assert not th.allclose(binary(obs), cooc(obs))
    with pytest.raises(ValueError, match="adjacency must be one of"):
        _ext(env, tiny_dataset, adjacency="dense")


def test_branch_norm_normalises_every_part(env, tiny_dataset) -> None:
    plain, normed = _ext(env, tiny_dataset), _ext(env, tiny_dataset, branch_norm=True)
    assert plain.branch_norms is None and len(normed.branch_norms) == 5  # rgb, sem, graph, 2 nodes
    obs = _obs(env)
    with th.no_grad():
        parts = normed.parts(obs)
        fused = normed.fuse(obs)
    widths = [p.shape[1] for p in parts]
    assert fused.shape[1] == sum(widths) == plain.fused_dim
    start = 0
    for w, part in zip(widths, parts, strict=True):  # (x - mean) / sqrt(var + eps), per sample
        mean, var = part.mean(1, keepdim=True), part.var(1, unbiased=False, keepdim=True)
        want = (part - mean) / th.sqrt(var + 1e-5)
        assert th.allclose(fused[:, start : start + w], want, atol=1e-4)
        start += w
    assert not th.allclose(th.cat(parts, 1), fused)


def test_calibration_rescales_the_logits_of_p(env, tiny_dataset) -> None:
    raw = _ext(env, tiny_dataset)
    n = raw.n_manipulations
    scale, bias = [0.5] * n, [float(i) - 2 for i in range(n)]
    cal = _ext(env, tiny_dataset, calibration={"scale": scale, "bias": bias})
    z = th.randn(4, n)
    want = th.sigmoid(z * th.tensor(scale) + th.tensor(bias))
    assert th.allclose(cal.probabilities(z), want) and th.allclose(
        raw.probabilities(z), z.sigmoid()
    )
    obs = _obs(env)
    with th.no_grad():
        assert not th.allclose(raw(obs), cal(obs))
    # The calibration travels in the kwargs, not the state dict: old models still load.
    assert "logit_scale" not in cal.state_dict()
    with pytest.raises(ValueError, match="calibration needs"):
        _ext(env, tiny_dataset, calibration={"scale": [1.0], "bias": [0.0]})


def test_platt_fit_recovers_a_known_miscalibration() -> None:
    rng = np.random.default_rng(0)
    true_z = rng.normal(0, 2, size=(20_000, 2))
    labels = (rng.random(true_z.shape) < 1 / (1 + np.exp(-true_z))).astype(float)
    # A classifier whose logits are twice too confident and shifted down by 3 (class 0).
    shown = true_z * np.array([2.0, 1.0]) + np.array([-3.0, 0.0])
    scale, bias = fit_platt(shown, labels)
    assert scale == pytest.approx([0.5, 1.0], abs=0.05)
    assert bias == pytest.approx([1.5, 0.0], abs=0.1)
    with pytest.raises(ValueError, match="need"):
        fit_platt(np.zeros((3, 2)), np.zeros((3, 1)))


def test_calibration_fit_is_stored_and_tied_to_its_checkpoint(tiny_dataset, frozen_nets, tmp_path):
    clf = tmp_path / "clf.pt"
    clf.write_bytes(frozen_nets["classifier"].read_bytes())
    fit = calibration_for(tiny_dataset, clf)
    stored = tmp_path / "clf.calibration.json"
    assert json.loads(stored.read_text()) == fit and fit["val_frames"] > 0
    assert fit["nll_calibrated"] <= fit["nll_raw"] + 1e-9  # the fit never makes val NLL worse
    # A stored fit of this checkpoint is read, not fitted again (a marked scale comes back) ...
    stored.write_text(json.dumps({**fit, "scale": [7.0] * len(fit["scale"])}))
    assert calibration_for(tiny_dataset, clf)["scale"] == [7.0] * len(fit["scale"])
    # ... and one of another checkpoint is fitted again, and replaced.
    stored.write_text(json.dumps({**fit, "classifier_sha256": "another"}))
    assert calibration_for(tiny_dataset, clf) == fit == json.loads(stored.read_text())


def test_gradient_clipping_defaults_to_savn() -> None:
    assert make_spec("a2c").hyperparams["max_grad_norm"] == 100.0


def _grad_norm(model) -> float:
    """The norm of the gradient the last update applied (SB3 leaves it, clipped, on the
    parameters: ``zero_grad`` runs before the next backward, not after the step)."""
    grads = [p.grad.norm() for p in model.policy.parameters() if p.grad is not None]
    return float(th.linalg.vector_norm(th.stack(grads)))


def test_gradient_clipping_is_recorded_and_bounds_the_update(tiny_dataset, tmp_path) -> None:
    from stable_baselines3 import A2C

    from affnav_sb3.envs.vector import make_train_env

    argv = ["--dataset", str(tiny_dataset), "-f", str(tmp_path), *UNTRAINED, *TINY]
    run = Path(train(build_parser().parse_args([*argv, "max_grad_norm:0.001"]))["run"])
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["spec"]["hyperparams"]["max_grad_norm"] == 0.001
    env = make_train_env(ENV_ID, 2, 0, {"dataset": str(tiny_dataset), "detector": "gt"})
    model = A2C.load(run / "final_model.zip", env=env, device="cpu")
    assert model.max_grad_norm == 0.001
    model.learn(model.n_steps * model.n_envs)  # one update
    assert _grad_norm(model) <= 0.001 * (1 + 1e-4)
    model.max_grad_norm = 100.0  # SAVN's: the next update is left as it is
    model.learn(model.n_steps * model.n_envs)
    assert 0.01 < _grad_norm(model) < 100.0
    env.close()


# ------------------------------------------------------------------------- refusals, as a table
@pytest.mark.parametrize(
    "argv, message",
    [
        (["--adjacency", "dense"], "unknown --adjacency 'dense'; valid: binary, cooccurrence"),
        (["--probabilities", "tempered"], "unknown --probabilities 'tempered'; valid: raw"),
        (["--extractor", "rgb", "--adjacency", "cooccurrence"], "does not read it"),
        (["--extractor", "objnav", "--branch-norm"], "--branch-norm: --extractor objnav"),
        (["--extractor", "intexp", "--probabilities", "calibrated"], "applies to omg, graph"),
        (["--probabilities", "calibrated", "--classifier", "none"], "needs a trained classifier"),
        (["--stop-when-flat", "-1"], "--stop-when-flat -1.0: must be a number >= 0"),
    ],
)
def test_fidelity_flags_refuse_bad_input(argv, message) -> None:
    with pytest.raises(UsageError, match=message.replace("(", r"\(")):
        spec_from_args(build_parser().parse_args(argv))


# --------------------------------------------------------------- recorded, and reaching the model
def test_options_are_recorded_and_reach_the_trained_model(tiny_dataset, tmp_path) -> None:
    from stable_baselines3 import A2C

    argv = ["--dataset", str(tiny_dataset), "-f", str(tmp_path), *UNTRAINED]
    argv += ["--adjacency", "cooccurrence", "--branch-norm", *TINY]
    run = Path(train(build_parser().parse_args(argv))["run"])
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["spec"]["adjacency"] == "cooccurrence" and config["spec"]["branch_norm"]
    assert config["spec"]["hyperparams"]["max_grad_norm"] == 100.0
    kwargs = config["extractor_config"]["kwargs"]
    assert kwargs["adjacency"] == "cooccurrence" and kwargs["branch_norm"] is True
    model = A2C.load(run / "final_model.zip")
    assert model.max_grad_norm == 100.0  # the learner's, not only the recorded value
    ext = model.policy.features_extractor
    g = OMGraph.load(tiny_dataset / "graph.json")
    assert ext.branch_norms is not None
    assert np.allclose(ext.gcn.adjacency.numpy(), g.normalized_adjacency(weighted=True))


def test_calibrated_probabilities_reach_the_trained_model(tiny_dataset, frozen_nets, tmp_path):
    from stable_baselines3 import A2C

    clf = tmp_path / "clf.pt"
    clf.write_bytes(frozen_nets["classifier"].read_bytes())
    argv = ["--dataset", str(tiny_dataset), "-f", str(tmp_path), *UNTRAINED, *TINY]
    argv += ["--classifier", str(clf), "--probabilities", "calibrated"]
    run = Path(train(build_parser().parse_args(argv))["run"])
    config = yaml.safe_load((run / "config.yml").read_text())
    fit = calibration_for(tiny_dataset, clf)
    assert config["spec"]["probabilities"] == "calibrated"
    want = {"scale": fit["scale"], "bias": fit["bias"]}
    assert config["extractor_config"]["kwargs"]["calibration"] == want
    ext = A2C.load(run / "final_model.zip").policy.features_extractor
    z = th.linspace(-3, 3, 7)[:, None].expand(-1, len(fit["scale"]))
    want_p = th.sigmoid(z * th.tensor(fit["scale"]) + th.tensor(fit["bias"]))
    th.testing.assert_close(ext.probabilities(z), want_p.float())
    assert not th.allclose(ext.probabilities(z), z.sigmoid(), atol=1e-3)


def test_a_config_from_before_the_options_still_resumes(tiny_dataset, tmp_path) -> None:
    from dataclasses import replace

    from affnav_sb3.models import dataset_identity
    from affnav_sb3.spec import RunSpec, stored_spec
    from affnav_sb3.train import check_resume

    given = make_spec("a2c", dataset=str(tiny_dataset))
    spec = given.to_dict()
    for key in ("adjacency", "branch_norm", "probabilities", "stop_when_flat"):
        del spec[key]
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "model_64_steps.zip").write_bytes(b"")
    ident = dataset_identity(tiny_dataset)
    (run / "config.yml").write_text(yaml.safe_dump({"spec": spec, **ident}))
    old = stored_spec(run / "config.yml")
    assert isinstance(old, RunSpec) and old.adjacency == "binary" and old.stop_when_flat == 0.0
    assert old.branch_norm is False and old.probabilities == "raw"  # the paper's, as made then
    # The same command resumes it; an option the run was not made with is refused.
    assert check_resume(run, given).name == "model_64_steps.zip"
    with pytest.raises(UsageError, match="--branch-norm False; pass that, not --branch-norm True"):
        check_resume(run, replace(given, branch_norm=True))


def test_a_flat_run_stops_before_its_budget(tiny_dataset, tmp_path) -> None:
    # 100 points of tolerance: flat as soon as there are 20 evaluations (640 steps of 1280).
    argv = ["--dataset", str(tiny_dataset), "-f", str(tmp_path), *UNTRAINED, *TINY]
    argv[argv.index("64")] = "1280"
    result = train(build_parser().parse_args([*argv, "--stop-when-flat", "100"]))
    assert result["stopped_flat"] and result["timesteps"] == 640
    evals = np.load(Path(result["run"]) / "evaluations.npz")
    assert len(evals["timesteps"]) == 20
