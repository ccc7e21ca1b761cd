"""``python -m affnav_sb3.experiments``: the paper's comparison (Tables 1-3, Figs. 5-6).

    python -m affnav_sb3.experiments --tables 1 2 3 --seeds 3 --protocol paper \
        --out results/experiments

Every needed (model, seed) is one *run*: train (``affnav_sb3.train``, same env, reward and A2C
settings for every method), pick the best checkpoint on the stratified val subset, evaluate it on
the whole test file with sampled and with greedy actions, and write one compact JSON
(``runs/<model>_s<seed>.json``: config hash, val curve overall and per manipulation, test
records). A finished run (same config hash) is skipped; a killed one resumes from its last
checkpoint. Runs go one after another in this process, or as Ray tasks (``--ray local`` or an
address; ``--workers N`` starts a local Ray with N CPUs). Then ``tables.md``, ``fig5a.png``,
``fig5b.png`` and ``fig6.png`` are written from the JSON files alone, so a later session can
continue from what is committed.

Every table reports ALL (macro), the paper's unweighted mean over the five manipulations, beside
ALL (per episode), and likewise L≥5; RANDOM and ``forward`` are floor rows of every table
(``forward`` runs once, ``runs/forward.json``: it has no training and no randomness). Paired tests
against BASELINE give the per-episode p and the p clustered by scene and by floorplan side by
side. With several ``--detectors``, Table D is our detector axis (not the paper's Table 4, which
is its real-world experiment). A run JSON that does not parse, or lacks its summary or records,
is set aside as ``<name>.json.corrupt`` and re-run.

The modules: :mod:`.protocols` (the methods, variants and protocols; run names and hashes),
:mod:`.runs` (one run, its JSON and its checks), :mod:`.tables` and :mod:`.figures` (the report
from the JSON files) and :mod:`.cli` (the command).
"""

from affnav_sb3.experiments.cli import main
from affnav_sb3.experiments.figures import (
    fig5_axis,
    fig6_episode,
    write_fig5,
    write_fig6,
    write_outcomes,
)
from affnav_sb3.experiments.protocols import (
    ALL_MODELS,
    DETECTION_READERS,
    DETECTORS,
    FIDELITY,
    FLOOR_AGENTS,
    FLOORS,
    MODELS,
    PROTOCOLS,
    TABLES,
    Protocol,
    config_hash,
    extractor_of,
    method_of,
    run_folder_of,
    run_name,
    training_hash,
)
from affnav_sb3.experiments.runs import (
    RUN_RECORD_KEYS,
    complete_run,
    floor_run,
    frozen_checkpoints,
    median_speed,
    run_one,
    run_problem,
    set_aside,
)
from affnav_sb3.experiments.tables import PAPER, paired_lines, run_lines, write_tables

__all__ = [
    "ALL_MODELS",
    "DETECTION_READERS",
    "DETECTORS",
    "FIDELITY",
    "FLOOR_AGENTS",
    "FLOORS",
    "MODELS",
    "PAPER",
    "PROTOCOLS",
    "RUN_RECORD_KEYS",
    "TABLES",
    "Protocol",
    "complete_run",
    "config_hash",
    "extractor_of",
    "fig5_axis",
    "fig6_episode",
    "floor_run",
    "frozen_checkpoints",
    "main",
    "median_speed",
    "method_of",
    "paired_lines",
    "run_folder_of",
    "run_lines",
    "run_name",
    "run_one",
    "run_problem",
    "set_aside",
    "training_hash",
    "write_fig5",
    "write_fig6",
    "write_outcomes",
    "write_tables",
]
