"""rl_zoo3 config: the settings of ``ppo.yml`` plus the OMG extractor.

    python -m rl_zoo3.train --algo ppo --env AffNav/AffordanceNav-v0 --gym-packages affnav_sb3 \
        -conf zoo_configs/ppo_omg.py

The graph and the manipulation classifier come from the default dataset (``$AFFNAV_HOME/small``,
built on first use).
"""

from affnav_sb3.zoo import zoo_hyperparams

hyperparams = zoo_hyperparams("ppo")
