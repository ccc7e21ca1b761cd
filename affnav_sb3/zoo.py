"""Hyperparameters for rl_zoo3's ``-conf`` Python files (``zoo_configs/*_omg.py``).

A YAML ``policy_kwargs`` string cannot name a custom extractor, so these add the OMG extractor,
with the default dataset's graph and classifier, to the settings of ``zoo_configs/<algo>.yml``.
"""

from __future__ import annotations

import torch as th


def zoo_hyperparams(algo: str) -> dict:
    """``{env_id: hyperparams}`` for rl_zoo3, with the OMG extractor in ``policy_kwargs``."""
    from affnav_sb3.envs.affordance_nav import default_dataset
    from affnav_sb3.extractors.omg import omg_policy_kwargs
    from affnav_sb3.train import ENV_ID, load_hyperparams, resolve_classifier

    dataset = default_dataset()
    base = load_hyperparams(algo, ENV_ID, None)
    base.pop("policy_kwargs", None)
    policy_kwargs = omg_policy_kwargs(
        dataset / "graph.json", classifier_path=resolve_classifier("auto", dataset)
    )
    if algo == "a2c":  # the paper's Adam instead of SB3's default RMSprop
        policy_kwargs.update(optimizer_class=th.optim.Adam, optimizer_kwargs={"eps": 1e-5})
    return {
        ENV_ID: {**base, "env_kwargs": {"dataset": str(dataset)}, "policy_kwargs": policy_kwargs}
    }
