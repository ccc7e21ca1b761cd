"""rl_zoo3 config (``-conf zoo_configs/a2c_omg.py``): the A2C settings of ``a2c.yml`` plus the
OMG extractor, which a YAML ``policy_kwargs`` string cannot name.

    python -m rl_zoo3.train --algo a2c --env AffNav/AffordanceNav-v0 --gym-packages affnav_sb3 \\
        -conf zoo_configs/a2c_omg.py

The graph comes from the default dataset (``$AFFNAV_HOME/small``, built on first use).
rl_zoo3 execs this file's text, so it finds ``a2c.yml`` through affnav_sb3, not ``__file__``.
"""

import torch as th

from affnav_sb3.envs.affordance_nav import default_dataset
from affnav_sb3.extractors.omg import omg_policy_kwargs
from affnav_sb3.train import ENV_ID, load_hyperparams

_ALGO = "a2c"
_dataset = default_dataset()
_base = load_hyperparams(_ALGO, ENV_ID, None)
_base.pop("policy_kwargs", None)

hyperparams = {
    ENV_ID: {
        **_base,
        "env_kwargs": {"dataset": str(_dataset)},
        "policy_kwargs": {
            **omg_policy_kwargs(_dataset / "graph.json"),
            **(
                {"optimizer_class": th.optim.Adam, "optimizer_kwargs": {"eps": 1e-5}}
                if _ALGO == "a2c"
                else {}
            ),
        },
    }
}
