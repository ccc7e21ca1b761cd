"""The data layer: everything a dataset folder holds and how it is made and read.

- :mod:`~affnav_sb3.dataset.store`: the manifest, its schema and hashes, atomic writes;
- :mod:`~affnav_sb3.dataset.folder`: :class:`~affnav_sb3.dataset.folder.Dataset`, what the
  rest of the package reads;
- :mod:`~affnav_sb3.dataset.mining`, :mod:`~affnav_sb3.dataset.affordances`,
  :mod:`~affnav_sb3.dataset.episodes`: Algorithm 1's target mining, the affordance list and the
  episodes;
- :mod:`~affnav_sb3.dataset.frames`, :mod:`~affnav_sb3.dataset.detections`: the rendered
  frame cache and the ground-truth detections;
- :mod:`~affnav_sb3.dataset.object_prior`, :mod:`~affnav_sb3.dataset.landscape_labels`: the
  labels and priors the baselines are built from.

It imports only :mod:`affnav_sb3.world` and :mod:`affnav_sb3.planning`; the env reads it and
nothing in it imports the env (checked by import-linter, see ``pyproject.toml``).
"""
