"""Shipped default hyperparameters (rl-zoo YAML) and rl_zoo3 configs that name the OMG extractor:

    python -m rl_zoo3.train --algo a2c --env AffNav/AffordanceNav-v0 --gym-packages affnav_sb3 \
        -conf affnav_sb3.configs.a2c_omg

The editable copies live in the repository's ``zoo_configs/``.
"""
