"""rl_zoo3 config: the shipped ``a2c.yml`` settings plus the OMG extractor (see
:mod:`affnav_sb3.zoo`)."""

from affnav_sb3.zoo import zoo_hyperparams

hyperparams = zoo_hyperparams("a2c")
