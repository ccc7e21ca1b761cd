"""rl_zoo3 config: the shipped ``ppo.yml`` settings plus the OMG extractor (see
:mod:`affnav_sb3.zoo`)."""

from affnav_sb3.zoo import zoo_hyperparams

hyperparams = zoo_hyperparams("ppo")
