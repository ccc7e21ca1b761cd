"""What the comparison runs: the methods and fidelity variants, the protocols, and each run's
name, folder and hashes (what a finished or resumable run must match)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from affnav_sb3.metrics import FLAT_RULE
from affnav_sb3.rollout import EVAL_ENVS

if TYPE_CHECKING:
    from affnav_sb3.spec import RunSpec


#: Method -> ``--extractor`` of the training command (None: not trained).
MODELS = {
    "RANDOM": None,
    "BASELINE": "rgb",
    "OBJNAVIGATION": "objnav",
    "INTEXP": "intexp",
    "Ours(GRAPH)": "graph",
    "Ours(AFFOR)": "affor",
    "Ours(ALL)": "omg",
}
#: The fidelity axis: the choices the paper leaves open, each a run of a method with one
#: :class:`~affnav_sb3.spec.RunSpec` change (a field, or ``-params`` hyperparameters), set
#: against the method itself (issue 21). The defaults are the paper's, or SAVN's where it is
#: silent: binary B (Eq. 1), no branch norm, raw P, gradient clipping at 100 (SAVN's A3C).
FIDELITY: dict[str, tuple[str, dict[str, Any]]] = {
    "Ours(ALL)+clip0.5": ("Ours(ALL)", {"hyperparams": {"max_grad_norm": 0.5}}),
    "BASELINE+clip0.5": ("BASELINE", {"hyperparams": {"max_grad_norm": 0.5}}),
    "Ours(ALL)+cooccurrence": ("Ours(ALL)", {"adjacency": "cooccurrence"}),
    "Ours(ALL)+branchnorm": ("Ours(ALL)", {"branch_norm": True}),
    "Ours(ALL)+calibrated": ("Ours(ALL)", {"probabilities": "calibrated"}),
}
#: The methods whose policy reads the tool detections (the OMG's tool nodes); the others get
#: the same results with any detector, so they run once, with the ground truth.
DETECTION_READERS = (
    "Ours(GRAPH)",
    "Ours(ALL)",
    *(f for f, (b, _) in FIDELITY.items() if b == "Ours(ALL)"),
)
#: ``--detectors``: the env's detections (``affnav_sb3.train --detector``; learned = ``auto``).
DETECTORS = {"learned": "auto", "gt": "gt", "noisy": "noisy"}
TABLES = {
    1: ["RANDOM", "BASELINE", "OBJNAVIGATION", "INTEXP", "Ours(ALL)"],
    2: ["RANDOM", "BASELINE", "OBJNAVIGATION", "INTEXP", "Ours(ALL)"],
    3: ["BASELINE", "Ours(GRAPH)", "Ours(AFFOR)", "Ours(ALL)"],
}
#: The floors a learned model must clear, a row of every table: RANDOM, and ``forward``
#: (MoveAhead until blocked, then Done), which dense targets make a strong one.
FLOORS = ("RANDOM", "forward")
#: Floors that are reference agents of ``affnav_sb3.agents``: no training, deterministic, so one
#: run (``runs/<name>.json``) serves every seed.
FLOOR_AGENTS = {"forward": "forward"}


@dataclass(frozen=True)
class Protocol:
    """One experimental protocol: dataset preset, budget and evaluation sizes."""

    preset: str
    seeds: int
    steps: int
    eval_freq: int
    eval_episodes: int
    test_episodes: int | None  # None: the whole test file
    n_envs: int = 12
    n_steps: int | None = None  # None: the shipped config's
    frozen: str = "auto"  # --classifier/--encoder/--landscape: trained once per dataset
    features: str = "table"  # --features: offline tables (the speed) or live
    eval_envs: int = EVAL_ENVS  # test envs stepped together (sampled results depend on it)
    stop_when_flat: float = 0.0  # SR points (affnav_sb3.metrics.is_flat); 0: all the steps
    algo: str = "a2c"  # the learner (A2C stands in for the paper's A3C; PPO: --algo ppo)

    def run_spec(
        self,
        extractor: str,
        seed: int,
        dataset: Path,
        detector: str,
        threads: int = 2,
        changes: dict[str, Any] | None = None,
    ) -> RunSpec:
        """The training spec of one run: the learner's shipped settings and this budget.

        :param extractor: ``--extractor`` (a value of :data:`MODELS`).
        :param detector: ``--detector`` (a value of :data:`DETECTORS`).
        :param changes: a :data:`FIDELITY` variant's spec changes (``hyperparams``: -params).
        """
        changes = dict(changes or {})
        params = {"n_steps": self.n_steps} if self.n_steps else {}
        params.update(changes.pop("hyperparams", {}))
        # The run layer imports torch (about 2 s): loaded when a run is trained, so that
        # --report and --help start without it.
        from affnav_sb3.spec import make_spec

        return make_spec(
            algo=self.algo,
            params=params,
            n_envs=self.n_envs,
            n_timesteps=self.steps,
            extractor=extractor,
            dataset=str(dataset),
            seed=seed,
            eval_freq=self.eval_freq,
            eval_episodes=self.eval_episodes,
            save_freq=self.eval_freq,
            keep_checkpoints=1,  # enough to resume; the best model is saved on its own
            features=self.features,
            num_threads=threads,
            detector=detector,
            classifier=self.frozen,
            encoder=self.frozen,
            landscape=self.frozen,
            # fp32 whatever the CPU: the committed results (and their config hash, which this
            # class's fields make) were trained in fp32.
            dtype="fp32",
            stop_when_flat=self.stop_when_flat,
            **changes,
        )


PROTOCOLS = {
    # End to end in minutes on tiny data, for the test suite.
    "smoke": Protocol(
        "tiny", 1, 128, 64, 4, 6, n_envs=2, n_steps=16, frozen="none", features="live"
    ),
    # The benchmark preset (the paper's floorplan split, balanced episodes) at 300k steps per run:
    # about 4 minutes per run on a 2-core machine, so the pipeline and a first answer, not the
    # converged one.
    "quick": Protocol("bench", 3, 300_000, 50_000, 200, None),
    # 3 seeds on the full dataset (40 test scenes).
    "paper": Protocol("full", 3, 1_000_000, 100_000, 200, None),
    # Issue 21: every run for 5M env steps. A stop rule (metrics.is_flat, 1 point) stopped two
    # of three Ours(ALL) seeds on a plateau at 2.0M and 2.3M, before the jump in Cool SR that the
    # other runs made between 1.6M and 2.8M; an equal budget compares the models, a rule their
    # plateaus. Whether each curve ends flat is reported, not used to stop.
    "converged": Protocol("bench", 3, 5_000_000, 100_000, 200, None),
    # Issue 20: the sample efficiency of wider batches (--n-envs) over the first 1M env steps.
    # Its runs at 12 envs are the converged runs' first 1M steps: the same training (the
    # training hash leaves the budget out, and the learning rate is constant).
    "1m": Protocol("bench", 3, 1_000_000, 100_000, 200, None),
}


#: Every ``--models`` value, in table order.
ALL_MODELS = [*MODELS, *FIDELITY]


def method_of(model: str) -> str:
    """The method a :data:`FIDELITY` variant changes (a method is its own)."""
    return FIDELITY[model][0] if model in FIDELITY else model


def extractor_of(model: str) -> str | None:
    """``--extractor`` of a method or variant (None: not trained)."""
    return MODELS[method_of(model)]


def run_name(model: str, seed: int, detector: str = "gt") -> str:
    det = "" if detector == "gt" else f"_{detector}"
    return f"{model.replace('(', '_').replace(')', '')}{det}_s{seed}"


def run_folder_of(
    out: Path, model: str, seed: int, detector: str | None = None, algo: str = "a2c"
) -> Path:
    """The training folder of a run in an experiments ``--out`` (``train -f``'s first run).

    :param detector: a key of :data:`DETECTORS`; None: the learned detections for the methods
        that read them (:data:`DETECTION_READERS`), the ground truth for the others.
    :param algo: the protocol's learner (``--algo``)."""
    if detector is None:
        detector = "learned" if model in DETECTION_READERS else "gt"
    return out / "logs" / run_name(model, seed, detector) / algo / "AffNav-AffordanceNav-v0_1"


def config_hash(model: str, seed: int, proto: Protocol, dataset: Path, detector: str = "gt") -> str:
    """What a finished run must match to be skipped."""
    from affnav_sb3.models import dataset_identity

    ident = dataset_identity(dataset)
    # Runs made before --algo were A2C runs: their hashes leave the learner out.
    protocol = {k: v for k, v in proto.__dict__.items() if (k, v) != ("algo", "a2c")}
    key = {
        "model": model,
        "seed": seed,
        "protocol": protocol,
        "manifest": ident["manifest_sha256"],
        "version": __import__("affnav_sb3").__version__,
    }
    if detector != "gt":  # runs made before the detector axis read the ground truth
        key["detector"] = detector
    if proto.stop_when_flat:
        key["flat_rule"] = FLAT_RULE
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def training_hash(
    model: str, seed: int, proto: Protocol, dataset: Path, detector: str = "gt"
) -> str:
    """What a run's training folder must match to be resumed: :func:`config_hash` without the
    budget and the stop rule, which decide only how far a run trains (the learning rate is
    constant). A run stopped under one budget or rule is continued under another, not trained
    again."""
    plain = replace(proto, steps=0, stop_when_flat=0.0)
    return config_hash(model, seed, plain, dataset, detector)
