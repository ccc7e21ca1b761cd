"""rl_zoo3 config: the settings of ``a2c.yml`` plus the OMG extractor.

    python -m rl_zoo3.train --algo a2c --env AffNav/AffordanceNav-v0 --gym-packages affnav_sb3 \
        -conf zoo_configs/a2c_omg.py

The graph and the manipulation classifier come from the default dataset (``$AFFNAV_HOME/small``,
built on first use).
"""

from affnav_sb3.zoo import zoo_hyperparams

hyperparams = zoo_hyperparams("a2c")
