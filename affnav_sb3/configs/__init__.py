"""Shipped default hyperparameters (rl-zoo YAML) and rl_zoo3 configs that name the OMG extractor:

    python -m rl_zoo3.train --algo a2c --env AffNav/AffordanceNav-v0 --gym-packages affnav_sb3 \
        -conf affnav_sb3.configs.a2c_omg

The editable copies live in the repository's ``zoo_configs/``. ``frozen_budgets.yml`` holds
the training budgets of the frozen networks and the detector per preset, read here.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import yaml

#: The frozen networks' training budgets per preset (data, with their reasons).
BUDGETS = "frozen_budgets.yml"


def preset_budget(preset: str | None, which: str) -> list[str]:
    """The trainer flags of the ``which`` network (classifier, encoder, landscape, detector) for
    datasets of ``preset`` (``frozen_budgets.yml``; none listed: the trainer's defaults)."""
    budgets = yaml.safe_load(resources.files(__name__).joinpath(BUDGETS).read_text())
    return [str(flag) for flag in budgets.get(preset, {}).get(which, [])]


def frozen_budget(which: str, dataset: Path) -> list[str]:
    """:func:`preset_budget` of ``dataset``'s preset (its manifest's ``preset``).

    :param which: classifier, encoder, landscape or detector.
    :param dataset: the dataset folder.
    """
    preset = json.loads((Path(dataset) / "manifest.json").read_text()).get("preset")
    return preset_budget(preset, which)
