"""The actor-critic policy that AffNav runs train with: SB3's ``MultiInputActorCriticPolicy``
plus two things that only pay at wide batches on a CPU.

- **bf16 features.** With ``bf16=True`` the features extractor runs under
  ``torch.autocast(dtype=torch.bfloat16)``, forward and backward, so that its matrix products
  go through oneDNN's bf16 kernels (AMX tiles or AVX-512 BF16 where the CPU has them). The
  features are cast back to float32 before the action and value heads, so the distribution,
  the log-probabilities and the losses stay in float32.
- **No unread frames.** An extractor that reads a frame only through frozen networks, all of
  them reading offline tables, never reads ``rgb`` (its ``unread_keys()``); the policy leaves
  such keys out before SB3's ``preprocess_obs``, which would otherwise convert every uint8
  frame to float on every step, and before ``obs_to_tensor`` in ``predict``, which copies it.

Models saved with SB3's own policy class load and predict as before; ``bf16`` is saved with
the policy (``_get_constructor_parameters``), so a loaded model runs as it was trained.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import MultiInputActorCriticPolicy

#: ``dtype=`` choices of the run (``auto`` is fp32: see :func:`resolve_dtype`).
DTYPES = ("auto", "bf16", "fp32")


def resolve_dtype(choice: str) -> str:
    """``bf16`` or ``fp32`` for a ``dtype`` choice.

    ``auto`` is ``fp32``: on the OMG model, whose matrices are at most 1185 x 512, bf16 autocast
    measured no faster than fp32 on this project's AMX CPU at 64 envs (the casts cost what the
    bf16 kernels save; ``benchmarks/README.md``). ``bf16`` opts in.

    :param choice: one of :data:`DTYPES`.
    """
    if choice not in DTYPES:
        raise ValueError(f"unknown dtype {choice!r}; valid: {', '.join(DTYPES)}")
    return "fp32" if choice == "auto" else choice


class AffNavPolicy(MultiInputActorCriticPolicy):
    """``MultiInputActorCriticPolicy`` with bf16 features and unread keys left out (see the
    module docstring).

    :param bf16: run the features extractor under bf16 autocast.
    """

    def __init__(self, *args: Any, bf16: bool = False, **kwargs: Any) -> None:
        self.bf16 = bool(bf16)
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["bf16"] = self.bf16
        return data

    def _unread(self, features_extractor: Any) -> set[str]:
        if features_extractor is not None or self.share_features_extractor:
            extractors = [features_extractor or self.features_extractor]
        else:
            extractors = [self.pi_features_extractor, self.vf_features_extractor]
        keys = [set(getattr(e, "unread_keys", tuple)()) for e in extractors]
        return set.intersection(*keys)

    def obs_to_tensor(self, observation: Any) -> tuple[Any, bool]:
        # predict's route (evaluation): SB3 deep-copies and converts every key; the unread
        # frame was 8% of a test evaluation's time (py-spy, Ours(ALL) on bench).
        unread = self._unread(None)
        if unread and isinstance(observation, dict):
            observation = {k: v for k, v in observation.items() if k not in unread}
        return super().obs_to_tensor(observation)

    def extract_features(self, obs: Any, features_extractor: Any = None) -> Any:
        unread = self._unread(features_extractor)
        if unread and isinstance(obs, dict):
            obs = {k: v for k, v in obs.items() if k not in unread}
        # bf16 in the update only: the rollout's batch of n_envs is too narrow for bf16 to pay
        # for casting the weights on every step (measured), the update's n_steps x n_envs is not.
        enabled = self.bf16 and th.is_grad_enabled()
        with th.autocast(self.device.type, dtype=th.bfloat16, enabled=enabled):
            features = super().extract_features(obs, features_extractor)
        if isinstance(features, tuple):
            return tuple(f.float() for f in features)
        return features.float()
