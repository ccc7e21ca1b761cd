"""The AffNav policy: bf16 features within a stated tolerance of fp32, unread frames left out,
and models saved with SB3's own policy class still loading."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import A2C

from affnav_sb3.envs.vector import make_train_env
from affnav_sb3.extractors.omg import omg_policy_kwargs
from affnav_sb3.features import attach
from affnav_sb3.policies import DTYPES, AffNavPolicy, resolve_dtype

ENV_ID = "AffNav/AffordanceNav-v0"
# bf16 keeps 8 bits of mantissa: one update's losses agree with fp32 to about 1%.
LOSS_RTOL = 0.05


def _model(dataset, bf16: bool, policy=AffNavPolicy, table: bool = True) -> A2C:
    th.manual_seed(0)
    env = make_train_env(ENV_ID, 4, 0, {"dataset": str(dataset), "detector": "gt"}, "vector")
    kwargs = omg_policy_kwargs(dataset / "graph.json", gcn_preset="cpu")
    if policy is AffNavPolicy:
        kwargs["bf16"] = bf16
    model = A2C(policy, env, n_steps=8, seed=0, policy_kwargs=kwargs, device="cpu")
    if table:
        attach(model.policy.features_extractor, dataset, 64, progress=False)
    return model


def _losses(model: A2C) -> dict[str, float]:
    model.learn(model.n_steps * model.n_envs)
    values = model.logger.name_to_value
    return {k: values[f"train/{k}"] for k in ("policy_loss", "value_loss", "entropy_loss")}


def test_one_bf16_update_gives_the_fp32_losses_within_tolerance(tiny_dataset):
    fp32, bf16 = _losses(_model(tiny_dataset, False)), _losses(_model(tiny_dataset, True))
    for key in fp32:
        assert bf16[key] == pytest.approx(fp32[key], rel=LOSS_RTOL, abs=1e-4), key
    assert fp32 != bf16  # the bf16 route really ran in bf16


def test_bf16_is_saved_with_the_policy(tiny_dataset, tmp_path):
    model = _model(tiny_dataset, True, table=False)
    model.save(tmp_path / "m.zip")
    assert A2C.load(tmp_path / "m.zip", device="cpu").policy.bf16 is True
    # The policy on its own (``policy.save``) keeps only its constructor parameters: bf16 must be
    # one of them, where A2C.load above rebuilds it from the model's policy_kwargs.
    model.policy.save(tmp_path / "policy.pt")
    assert AffNavPolicy.load(tmp_path / "policy.pt", device="cpu").bf16 is True


def test_an_unread_frame_is_left_out_and_changes_nothing(tiny_dataset):
    model = _model(tiny_dataset, False)
    policy, extractor = model.policy, model.policy.features_extractor
    assert extractor.unread_keys() == ("rgb",)
    obs = model.env.reset()
    tensors, _ = policy.obs_to_tensor(obs)
    assert "rgb" not in tensors  # predict's route never copies the frame
    tensors["rgb"] = th.as_tensor(obs["rgb"])
    seen = {}
    hook = extractor.register_forward_pre_hook(lambda m, a: seen.update(keys=set(a[0])))
    with th.no_grad():
        features = policy.extract_features(tensors)
        scrambled = dict(tensors, rgb=th.randint_like(tensors["rgb"], 0, 255))
        assert th.equal(policy.extract_features(scrambled), features)
    hook.remove()
    assert "rgb" not in seen["keys"]
    greedy, _ = model.predict(obs, deterministic=True)
    noise = np.random.default_rng(0).integers(0, 255, obs["rgb"].shape, dtype=np.uint8)
    assert np.array_equal(model.predict(dict(obs, rgb=noise), deterministic=True)[0], greedy)
    extractor.attach_feature_table("classifier", None)  # a network without a table: reads it
    assert extractor.unread_keys() == ()


def test_a_model_with_sb3s_own_policy_still_loads_and_predicts(tiny_dataset, tmp_path):
    model = _model(tiny_dataset, False, policy="MultiInputPolicy", table=False)
    model.save(tmp_path / "old.zip")
    loaded = A2C.load(tmp_path / "old.zip", device="cpu")
    obs = model.env.reset()
    a_saved, _ = model.predict(obs, deterministic=True)
    a_loaded, _ = loaded.predict(obs, deterministic=True)
    assert np.array_equal(a_saved, a_loaded)


@pytest.mark.parametrize("choice,resolved", [("auto", "fp32"), ("bf16", "bf16"), ("fp32", "fp32")])
def test_resolve_dtype(choice, resolved):
    assert choice in DTYPES
    assert resolve_dtype(choice) == resolved


def test_resolve_dtype_refuses_a_bad_choice():
    with pytest.raises(ValueError, match="valid: auto, bf16, fp32"):
        resolve_dtype("fp16")
