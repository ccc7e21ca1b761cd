"""Hyperparameters for rl_zoo3's ``-conf`` Python configs (``affnav_sb3.configs.a2c_omg`` in the
package, ``zoo_configs/*_omg.py`` in a checkout).

A YAML ``policy_kwargs`` string cannot name a custom extractor, so these build the same
:class:`~affnav_sb3.spec.RunSpec` as ``python -m affnav_sb3.train`` with its defaults, resolve it
(:func:`affnav_sb3.resolve.resolve`) and hand rl_zoo3 its hyperparameters with the extractor in
``policy_kwargs``. The frozen networks follow ``$AFFNAV_CLASSIFIER`` and ``$AFFNAV_ENCODER``
(``auto``, the default, trains each once per dataset; ``none`` leaves it untrained; or a
checkpoint path), and the env's detections follow ``$AFFNAV_DETECTOR`` (``train --detector``:
``auto``, ``gt``, ``noisy`` or a checkpoint). They are checked before anything is built.

Every registered env id has an entry (``--env AffNav/AffordanceNav-128-v0`` too), built when
rl_zoo3 reads it: only the id being run is resolved.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping

from affnav_sb3 import ENV_IDS
from affnav_sb3.models import UsageError
from affnav_sb3.resolve import preflight, resolve
from affnav_sb3.spec import ENV_ID, RunSpec, make_spec
from affnav_sb3.train import env_kwargs_of, policy_of

#: Environment variable -> the spec field it sets.
ENV_VARS = {
    "AFFNAV_CLASSIFIER": "classifier",
    "AFFNAV_ENCODER": "encoder",
    "AFFNAV_DETECTOR": "detector",
}


def zoo_spec(algo: str, environ: Mapping[str, str] = os.environ, env: str = ENV_ID) -> RunSpec:
    """The spec of an rl_zoo3 run: the shipped settings and the environment's choices.

    :param env: the env id rl_zoo3 runs (``--env``).
    :raises UsageError: naming the environment variable, before anything is trained or built.
    """
    choices = {field: environ.get(var, "auto") for var, field in ENV_VARS.items()}
    try:
        spec = make_spec(algo=algo, env=env, **choices)
        preflight(spec)
    except UsageError as e:
        line = str(e).splitlines()[0]
        for var, field in ENV_VARS.items():
            line = line.replace(f"--{field} ", f"${var}=")
        raise UsageError(line) from None
    return spec


def _config_spec(algo: str, env: str) -> RunSpec:
    """:func:`zoo_spec` for a config module: a bad variable is one line, not a traceback
    through rl_zoo3."""
    try:
        return zoo_spec(algo, env=env)
    except UsageError as e:
        raise SystemExit(f"error: {e}") from None


class ZooHyperparams(Mapping):
    """rl_zoo3's ``hyperparams``: an entry per registered env id, built when it is read.

    :param algo: the learner whose shipped settings the entries carry.
    """

    def __init__(self, algo: str) -> None:
        self.algo = algo

    def __iter__(self) -> Iterator[str]:
        return iter(ENV_IDS)

    def __len__(self) -> int:
        return len(ENV_IDS)

    def __getitem__(self, env_id: str) -> dict:
        if env_id not in ENV_IDS:
            raise KeyError(env_id)
        spec = _config_spec(self.algo, env_id)
        resolved = resolve(spec)
        policy, policy_kwargs = policy_of(spec, resolved.extractor_kwargs)
        if not isinstance(policy, str):  # rl_zoo3 records the policy by name: SB3's own
            policy_kwargs.pop("bf16", None)
        env_kwargs, _ = env_kwargs_of(spec, resolved)
        # rl_zoo3 builds the model itself; this callback gives it the offline frozen features.
        table = {"dataset": str(resolved.dataset), "features": spec.features}
        callback = (
            [] if spec.features == "live" else [{"affnav_sb3.features.FeatureTableCallback": table}]
        )
        return {
            **spec.hyperparams,
            "n_envs": spec.n_envs,
            "n_timesteps": spec.n_timesteps,
            "policy": spec.policy,
            "env_kwargs": env_kwargs,
            "policy_kwargs": policy_kwargs,
            "callback": callback,
        }


def zoo_hyperparams(algo: str) -> ZooHyperparams:
    """``{env_id: hyperparams}`` for rl_zoo3, with the OMG extractor in ``policy_kwargs``.

    The environment variables are checked here, when the config module is imported.
    """
    _config_spec(algo, ENV_ID)
    return ZooHyperparams(algo)
