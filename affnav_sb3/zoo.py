"""Hyperparameters for rl_zoo3's ``-conf`` Python configs (``affnav_sb3.configs.a2c_omg`` in the
package, ``zoo_configs/*_omg.py`` in a checkout).

A YAML ``policy_kwargs`` string cannot name a custom extractor, so these add the OMG extractor,
built by :func:`affnav_sb3.train.extractor_setup` exactly as ``python -m affnav_sb3.train`` builds
it, to the shipped settings of ``affnav_sb3/configs/<algo>.yml``. The frozen networks follow
``$AFFNAV_CLASSIFIER`` and ``$AFFNAV_ENCODER`` (``auto``, the default, trains each once per
dataset; ``none`` leaves it untrained; or a checkpoint path), and the env's detections follow
``$AFFNAV_DETECTOR`` (``train --detector``: ``auto``, ``gt``, ``noisy`` or a checkpoint).
"""

from __future__ import annotations

import os

import torch as th


def zoo_hyperparams(algo: str) -> dict:
    """``{env_id: hyperparams}`` for rl_zoo3, with the OMG extractor in ``policy_kwargs``."""
    from affnav_sb3.collect import default_dataset
    from affnav_sb3.train import ENV_ID, detector_setup, extractor_setup, load_hyperparams

    dataset = default_dataset()
    base = load_hyperparams(algo, ENV_ID, None)
    base.pop("policy_kwargs", None)
    policy_kwargs, _ = extractor_setup(
        dataset,
        classifier=os.environ.get("AFFNAV_CLASSIFIER", "auto"),
        encoder=os.environ.get("AFFNAV_ENCODER", "auto"),
    )
    if algo == "a2c":  # the paper's Adam instead of SB3's default RMSprop
        policy_kwargs.update(optimizer_class=th.optim.Adam, optimizer_kwargs={"eps": 1e-5})
    # rl_zoo3 builds the model itself; this callback gives it the offline frozen features.
    callback = [{"affnav_sb3.features.FeatureTableCallback": {"dataset": str(dataset)}}]
    return {
        ENV_ID: {
            **base,
            "env_kwargs": {
                "dataset": str(dataset),
                **detector_setup(os.environ.get("AFFNAV_DETECTOR", "auto"), dataset),
            },
            "policy_kwargs": policy_kwargs,
            "callback": callback,
        }
    }
