"""Resolution: a :class:`~affnav_sb3.spec.RunSpec`'s choices -> trained, hashed checkpoints.

:func:`resolve` turns ``--classifier/--encoder/--landscape auto`` into the dataset's checkpoints
(training each once, under a lock, so that parallel runs train it once), ``--detector auto``
into the learned detector with its stored detections, and the extractor choice into the policy
kwargs. ``train``, ``zoo`` and ``experiments`` all resolve through it, so they train the same
thing. :func:`preflight` does every check that reads files but builds nothing, before any
network is trained.

**Checksum records.** Every network checkpoint is written with a ``<file>.sha256`` record
(``sha256sum`` format, by :func:`affnav_sb3.perception.manipulation.save_atomic`). When a
checkpoint is reused, :func:`check_record` compares the file with its record and refuses a
mismatch (a corrupt or changed file), naming the file and the command that retrains it.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import subprocess
from dataclasses import dataclass
from pathlib import Path

import torch as th

import affnav_sb3
from affnav_sb3.collect import default_dataset
from affnav_sb3.configs import frozen_budget
from affnav_sb3.dataset.learned_detections import checkpoint_sha, detections_dir
from affnav_sb3.envs.affordance_nav import CHECKPOINT as DETECTOR_FILE
from affnav_sb3.envs.affordance_nav import detector_kwargs
from affnav_sb3.extractors.omg import omg_policy_kwargs
from affnav_sb3.graph import OMGraph
from affnav_sb3.models import UsageError, dataset_identity
from affnav_sb3.perception.manipulation import checkpoint_sha256, load_checkpoint
from affnav_sb3.spec import EXTRACTORS, RunSpec, frozen_networks_read

log = logging.getLogger(__name__)

#: Per-preset training flags of the networks that ``auto`` trains (data, with its reasons).
#: Checkpoints that ``auto`` trains once per dataset.
FROZEN_FILES = {
    "classifier": "manipulation_classifier.pt",
    "encoder": "visual_encoder.pt",
    "landscape": "landscape.pt",
    "detector": DETECTOR_FILE,
}
#: The module that trains each network (``python -m affnav_sb3.perception.<module>``).
TRAINERS = {
    "classifier": "train_manipulation",
    "encoder": "train_encoder",
    "landscape": "train_landscape",
    "detector": "train_detector",
}
#: The ``task`` entry that a classifier-format checkpoint of each role holds.
TASKS = {"classifier": "manipulation", "encoder": "object_types"}
#: Extractor kwargs that are recorded in config.yml by hash or spec, not inlined.
BULKY_KWARGS = (
    "graph",
    "classifier_path",
    "encoder_path",
    "landscape_path",
    "prior",
    "word_vectors",
)


# ---------------------------------------------------------------------- checksum records
def record_path(path: Path) -> Path:
    """The ``<file>.sha256`` record beside a checkpoint."""
    return Path(path).with_name(Path(path).name + ".sha256")


def retrain_command(which: str, dataset: Path | str, path: Path | str) -> str:
    """The command that (re)trains one network of a dataset."""
    return f"python -m affnav_sb3.perception.{TRAINERS[which]} --dataset {dataset} --out {path}"


def check_record(path: Path, which: str, dataset: Path | str) -> None:
    """Refuse a checkpoint that differs from its SHA-256 record (absent record: accepted).

    :param which: the network's role (a key of :data:`TRAINERS`), for the retrain command.
    """
    record = record_path(path)
    if not record.is_file():
        return
    want = record.read_text().split(maxsplit=1)[0] if record.read_text().strip() else ""
    if checkpoint_sha256(path) != want:
        raise UsageError(
            f"{path} does not match its SHA-256 record {record.name} (corrupt or changed); "
            f"retrain it with: {retrain_command(which, dataset, path)}"
        )


def check_kind(path: Path, which: str) -> None:
    """Refuse a classifier-format checkpoint of the other role (a manipulation classifier given
    as ``--encoder``, or the reverse)."""
    try:
        task = load_checkpoint(path).get("task", "manipulation")
    except (ValueError, OSError, RuntimeError) as e:
        raise UsageError(f"--{which} {path}: {str(e).splitlines()[0]}") from None
    if task != TASKS[which]:
        other = next(k for k, t in TASKS.items() if t == task)
        raise UsageError(
            f"--{which} {path} holds the {other} (task {task!r}), not the {which} "
            f"(task {TASKS[which]!r}); pass the {which}'s checkpoint, or auto"
        )


def preflight(spec: RunSpec) -> None:
    """Every check of a spec that reads files but builds nothing (before any training)."""
    if spec.dataset is not None and not (Path(spec.dataset) / "manifest.json").is_file():
        raise UsageError(
            f"no dataset at {spec.dataset}; build one with: python -m "
            f"affnav_sb3.collect --preset small --out {spec.dataset}"
        )
    for which in ("classifier", "encoder", "landscape"):
        choice = getattr(spec, which)
        if choice in ("auto", "none"):
            continue
        if not Path(choice).is_file():
            raise UsageError(f"--{which} {choice}: no such file (or use auto, none)")
        if which in TASKS:
            check_kind(Path(choice), which)
    if spec.detector not in ("auto", "gt", "noisy") and not Path(spec.detector).is_file():
        raise UsageError(f"--detector {spec.detector}: no such file (or use auto, gt, noisy)")
    if spec.word_vectors is not None and not Path(spec.word_vectors).is_file():
        raise UsageError(f"--word-vectors {spec.word_vectors}: no such file")
    if spec.device.startswith("cuda"):
        import torch as th

        if not th.cuda.is_available():
            raise UsageError(f"--device {spec.device}: CUDA is not available here; use cpu")


# -------------------------------------------------------------------------- frozen networks
def _train_network(which: str, dataset: Path, path: Path, progress: bool) -> None:
    from affnav_sb3.perception import train_encoder, train_landscape, train_manipulation

    budget = frozen_budget(which, dataset)
    log.info("training the %s once for %s -> %s %s", which, dataset, path, " ".join(budget))
    if which == "landscape":
        flags = [] if progress else ["--quiet"]
        train_landscape.main(["--dataset", str(dataset), "--out", str(path), *budget, *flags])
    else:
        cli = train_manipulation if which == "classifier" else train_encoder
        flags = [] if progress else ["--no-progress"]
        cli.main(["--dataset", str(dataset), "--out", str(path), *budget, *flags])


def resolve_frozen(which: str, choice: str, dataset: Path, progress: bool = True) -> str | None:
    """A frozen network's checkpoint for ``--classifier`` / ``--encoder`` / ``--landscape``.

    ``auto`` -> the dataset's checkpoint, trained once (under a lock, so that parallel runs
    train it once) and checked against its SHA-256 record; ``none`` -> None (an untrained
    network, the explicit ablation); else a path (checked against its record, if it has one).

    :param which: ``"classifier"`` (the manipulation classifier), ``"encoder"`` (the generic
        visual encoder) or ``"landscape"`` (INTEXP's interaction landscape).
    """
    if choice == "none":
        return None
    if choice != "auto":
        if not Path(choice).is_file():
            raise UsageError(f"--{which} {choice}: no such file (or use auto, none)")
        check_record(Path(choice), which, dataset)
        return str(Path(choice).resolve())
    path = Path(dataset) / FROZEN_FILES[which]
    if not path.is_file():
        with open(path.with_suffix(".lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not path.is_file():
                _train_network(which, dataset, path, progress)
    check_record(path, which, dataset)
    return str(path.resolve())


def detector_setup(choice: str, dataset: Path, progress: bool = True) -> dict:
    """The env kwargs of ``--detector``, with a learned detector's rows stored first.

    ``auto`` trains ``DATASET/detector.pt`` once (from the generic encoder's backbone, which is
    trained first if needed) and stores its rows; a checkpoint path only gets its rows stored.
    """
    kwargs = detector_kwargs(choice, dataset)
    if kwargs["detector"] != "learned":
        return kwargs
    path = Path(kwargs["detector_checkpoint"])
    if path.is_file():
        check_record(path, "detector", dataset)
    if path.is_file() and (detections_dir(dataset, path) / "meta.json").is_file():
        return kwargs
    from affnav_sb3.perception import train_detector

    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # parallel runs train and store it once
        if not path.is_file() or not (detections_dir(dataset, path) / "meta.json").is_file():
            # The run's --num-threads (set before resolving), not the trainer's default.
            argv = ["--dataset", str(dataset), "--out", str(path)]
            argv += ["--num-threads", str(th.get_num_threads())]
            if not path.is_file():
                log.info("training the tool detector once for %s -> %s", dataset, path)
                argv += ["--backbone", resolve_frozen("encoder", "auto", dataset, progress)]
            train_detector.main(argv + ([] if progress else ["--no-progress"]))
    return kwargs


def find_detector(dataset: Path, sha256: str) -> Path | None:
    """The checkpoint in a dataset folder (top level) whose SHA-256 is ``sha256``: where a
    model's detector is after the dataset moved."""
    for path in sorted(Path(dataset).glob("*.pt")):
        if checkpoint_sha(path) == sha256:
            return path
    return None


def relocate_detector(det: dict, dataset: Path, sha256: str | None) -> dict:
    """A model's recorded detector kwargs, pointed at the checkpoint with the recorded SHA-256
    in ``dataset`` (where it is after the dataset moved), else at the recorded path.

    :param det: the env kwargs the model records (``detector``, ``detector_checkpoint``).
    :param sha256: the detector's recorded SHA-256 (None: a model from before the record).
    :raises UsageError: when neither holds that checkpoint.
    """
    if det.get("detector") != "learned" or sha256 is None:
        return det
    found = find_detector(dataset, sha256)
    if found is not None:
        return {**det, "detector_checkpoint": str(found.resolve())}
    old = Path(det.get("detector_checkpoint", ""))
    if old.is_file() and checkpoint_sha(old) == sha256:
        return det
    raise UsageError(
        f"the model's detector (SHA-256 {sha256[:12]}, trained as {old}) is not in {dataset}; "
        f"copy that checkpoint into {dataset}, or pass --detector"
    )


# -------------------------------------------------------------------------------- extractor
def with_word_vectors(graph: OMGraph, path: Path) -> OMGraph:
    """The graph with its node word vectors recomputed from a GloVe text file."""
    from affnav_sb3.perception.embeddings import load_word_vectors

    if not Path(path).is_file():
        raise UsageError(f"--word-vectors {path}: no such file")
    wv = load_word_vectors(path)
    data = graph.to_dict()
    data["node_vectors"] = [wv.phrase(n).tolist() for n in graph.node_names]
    return type(graph).from_dict(data)


def extractor_setup(
    dataset: Path,
    extractor: str = "omg",
    classifier: str = "auto",
    encoder: str = "auto",
    rgb_branch: str = "encoder",
    word_vectors: Path | str | None = None,
    progress: bool = True,
    landscape: str = "auto",
    adjacency: str = "binary",
    branch_norm: bool = False,
    probabilities: str = "raw",
) -> tuple[dict, dict]:
    """The policy kwargs of ``--extractor`` on a dataset, and their record for ``config.yml``.

    :param adjacency: the OMG extractors' ``B``; ``branch_norm`` and ``probabilities``
        (``calibrated``: Platt-scaled on the val frames) are their fidelity options too. Only
        values other than the paper's reach the kwargs, so default models are unchanged.
    """
    graph = OMGraph.load(Path(dataset) / "graph.json")
    if word_vectors is not None:
        graph = with_word_vectors(graph, Path(word_vectors))
    ablation = EXTRACTORS[extractor]
    if ablation in ("objnav", "intexp") and rgb_branch != "encoder":
        raise UsageError(f"--extractor {extractor} reads the generic encoder; drop --rgb-branch")
    # Only the networks that a branch reads are trained and recorded.
    read = frozen_networks_read(extractor, rgb_branch)
    uses_classifier, uses_encoder = "classifier" in read, "encoder" in read
    clf = resolve_frozen("classifier", classifier, dataset, progress) if uses_classifier else None
    enc = resolve_frozen("encoder", encoder, dataset, progress) if uses_encoder else None
    extra: dict = {}
    if ablation == "objnav":
        kwargs, extra = _objnav_kwargs(dataset, graph, enc, word_vectors)
    elif ablation == "intexp":
        from affnav_sb3.extractors.intexp import intexp_policy_kwargs

        land = resolve_frozen("landscape", landscape, dataset, progress)
        kwargs = intexp_policy_kwargs(graph, encoder_path=enc, landscape_path=land)
    else:
        options: dict = {}
        if adjacency != "binary":
            options["adjacency"] = adjacency
        if branch_norm:
            options["branch_norm"] = True
        if probabilities == "calibrated":
            from affnav_sb3.perception.calibration import calibration_for

            fit = calibration_for(dataset, clf)
            options["calibration"] = {"scale": fit["scale"], "bias": fit["bias"]}
        kwargs = omg_policy_kwargs(
            graph,
            classifier_path=clf,
            ablation=ablation,
            encoder_path=enc,
            rgb_branch=rgb_branch,
            **options,
        )
    ek = kwargs["features_extractor_kwargs"]
    record = {
        "class": kwargs["features_extractor_class"].__name__,
        "kwargs": {
            **{k: v for k, v in ek.items() if k not in BULKY_KWARGS},
            **extra,
            "graph_sha256": graph.sha256,
            "word_vectors": str(word_vectors) if word_vectors else "shipped MiniLM table",
            "classifier": _frozen_record(classifier, ek.get("classifier_path"), uses_classifier),
            "encoder": _frozen_record(encoder, ek.get("encoder_path"), uses_encoder),
        },
    }
    if ablation == "intexp":
        record["kwargs"]["landscape"] = _frozen_record(landscape, ek["landscape_path"], True)
    return kwargs, record


def _objnav_kwargs(dataset: Path, graph, encoder: str | None, word_vectors) -> tuple[dict, dict]:
    """OBJNAVIGATION's kwargs: its nodes are the encoder's object types, its adjacency the
    co-visibility prior of the training scenes (the frame caches are rendered first)."""
    from affnav_sb3.dataset.object_prior import MIN_SHARE, MIN_VIEWS, object_prior
    from affnav_sb3.extractors.objnav import objnav_policy_kwargs
    from affnav_sb3.perception.embeddings import load_word_vectors
    from affnav_sb3.perception.train_manipulation import object_type_names

    _render_train_frames(dataset)
    if encoder is None:
        types = object_type_names(dataset)
    else:
        types = list(load_checkpoint(encoder)["manipulations"])
    prior = object_prior(dataset, types)
    vectors = None if word_vectors is None else load_word_vectors(word_vectors).phrases(types)
    kwargs = objnav_policy_kwargs(graph, encoder, prior, object_types=types, word_vectors=vectors)
    record = {
        "prior_sha256": hashlib.sha256(prior.tobytes()).hexdigest(),
        "prior_rule": f"co-visible in >= {MIN_VIEWS} views and >= {MIN_SHARE:.0%} of the views "
        "of the rarer type, over the training scenes",
        "object_types": len(types),
    }
    return kwargs, record


def _render_train_frames(dataset: Path) -> None:
    from affnav_sb3.dataset.detections import detector_for_scene
    from affnav_sb3.dataset.folder import Dataset
    from affnav_sb3.dataset.frames import CacheBackend

    data = Dataset.load(dataset)
    cache = CacheBackend(Path(dataset), 64, lambda rec: detector_for_scene(rec, data.tools))
    for rec in data.scenes.values():
        if rec["split"] == "train":
            cache._load(rec)


def _frozen_record(choice: str, spec: dict | None, used: bool) -> dict | str:
    if not used:
        return "not used"
    if spec is None:
        return {"choice": "none (untrained, seeded)"}
    return {"choice": choice, "path": spec["path"], "sha256": spec["sha256"]}


# --------------------------------------------------------------------------------- resolve
@dataclass(frozen=True)
class Resolved:
    """What a spec's choices resolved to on one dataset.

    :param detector: the env kwargs of the detections.
    :param extractor_kwargs: the policy kwargs of the extractor (class and kwargs).
    :param extractor_record: their record for ``config.yml`` (checkpoints by path and SHA-256).
    """

    dataset: Path
    detector: dict
    extractor_kwargs: dict
    extractor_record: dict

    def detector_record(self) -> dict:
        """The detector's kind and a learned one's SHA-256."""
        if self.detector["detector"] != "learned":
            return dict(self.detector)
        return {**self.detector, "sha256": checkpoint_sha(self.detector["detector_checkpoint"])}

    def identities(self) -> dict:
        """The resolved identities that ``config.yml`` records beside the spec."""
        return {
            "extractor_config": self.extractor_record,
            "detector": self.detector_record(),
            **dataset_identity(self.dataset),
            "package_version": affnav_sb3.__version__,
            "git_commit": git_commit(),
        }


def dataset_of(spec: RunSpec) -> Path:
    """The spec's dataset folder (the default one, built on first use, when it names none)."""
    return Path(spec.dataset) if spec.dataset is not None else default_dataset()


def resolve(spec: RunSpec, progress: bool = True) -> Resolved:
    """Train (once per dataset) and hash what the spec's choices name.

    :param progress: progress bars of any network trained here.
    """
    preflight(spec)
    dataset = dataset_of(spec)
    detector = detector_setup(spec.detector, dataset, progress)
    kwargs, record = extractor_setup(
        dataset,
        spec.extractor,
        spec.classifier,
        spec.encoder,
        spec.rgb_branch,
        spec.word_vectors,
        progress,
        spec.landscape,
        spec.adjacency,
        spec.branch_norm,
        spec.probabilities,
    )
    return Resolved(dataset, detector, kwargs, record)


def git_commit() -> str | None:
    """The checkout's commit, or None outside a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None
