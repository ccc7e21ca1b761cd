"""A training run's settings as one typed value: :class:`RunSpec`.

Every entry point builds one: ``python -m affnav_sb3.train`` from its flags and YAML file
(:func:`make_spec`), :func:`affnav_sb3.experiments.run_one` directly, and the rl_zoo3 configs
through :mod:`affnav_sb3.zoo`. The spec holds everything a run's result depends on and nothing
about where it is written (``-f``, ``-tb``) or shown (the progress bar). Its one constructor
validates every field and gives one line per bad field; it round-trips through YAML
(:meth:`RunSpec.to_dict`, :meth:`RunSpec.from_dict`), which is how ``config.yml`` stores it and
how ``--resume`` compares a command with the run it continues (:func:`spec_differences`).

Choices such as ``--classifier auto`` stay choices here; :mod:`affnav_sb3.resolve` turns them
into trained, hashed checkpoints.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from affnav_sb3 import ENV_IDS
from affnav_sb3.envs.affordance_nav import BACKENDS, AffordanceNavEnv
from affnav_sb3.extractors.omg import ADJACENCIES, RGB_BRANCHES
from affnav_sb3.models import ALGOS, UsageError, algo_class
from affnav_sb3.policy_kwargs import parse_policy_kwargs

ENV_ID = "AffNav/AffordanceNav-v0"
POLICIES = {
    "a2c": "MultiInputPolicy",
    "ppo": "MultiInputPolicy",
    "recurrent_ppo": "MultiInputLstmPolicy",
}
#: ``--extractor`` -> the paper's ablation (Table 3) of the OMG extractor, or a baseline of
#: Table 1 (OBJNAVIGATION, INTEXP) with its own extractor class.
EXTRACTORS = {
    "omg": "all",
    "rgb": "rgb",
    "graph": "graph",
    "affor": "affor",
    "objnav": "objnav",
    "intexp": "intexp",
}
FEATURES = ("table", "table-fp16", "live")
#: ``--vec-env``: ``vector`` batches the cache backend (:mod:`affnav_sb3.envs.vector`), ``auto``
#: picks it where it applies.
VEC_ENVS = ("dummy", "subproc", "vector", "auto")
DTYPES = ("auto", "bf16", "fp32")
#: ``--probabilities``: the classifier's raw P (the paper's), or Platt-scaled on val frames.
PROBABILITIES = ("raw", "calibrated")
#: The extractors of the OMG class (``--branch-norm``), and those that run its GCN
#: (``--adjacency``, ``--probabilities``).
OMG_EXTRACTORS = ("omg", "rgb", "graph", "affor")
GCN_EXTRACTORS = ("omg", "graph", "affor")
#: The frozen networks (``--classifier``, ``--encoder``, ``--landscape``).
FROZEN_NETWORKS = ("classifier", "encoder", "landscape")
#: Fields added after runs were first stored, with the value that reproduces those runs: a
#: ``config.yml`` without one still resumes.
LATER_FIELDS = {
    "adjacency": "binary",
    "branch_norm": False,
    "probabilities": "raw",
    "stop_when_flat": 0.0,
    "keep_checkpoints": 0,
}
#: The shipped default hyperparameters (package data, so that a wheel install has them).
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
#: Fields that ``--resume`` may change: how long and how fast, not what is trained.
RESUMABLE = (
    "n_timesteps",
    "stop_when_flat",
    "num_threads",
    "device",
    "log_interval",
    "keep_checkpoints",
)
#: Env kwargs that the run sets itself, and what to do instead.
RUN_ENV_KWARGS = {
    "dataset": "set the dataset with --dataset",
    "split": "the run sets the split (train, and val for its evaluations)",
    "backend": "set the backend with --backend",
    "detector": "set the detector with --detector",
    "detector_checkpoint": "set the detector with --detector",
}
#: SB3 hyperparameters with a range, beyond being a number.
POSITIVE = ("learning_rate", "n_steps", "batch_size", "n_epochs", "max_grad_norm", "clip_range")
NON_NEGATIVE = ("ent_coef", "vf_coef")
UNIT = ("gamma", "gae_lambda")
#: Keys of the rl-zoo YAML entry that are not constructor arguments of the algorithm.
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "policy_kwargs")


@dataclass(frozen=True)
class RunSpec:
    """Everything a training run depends on (see the module docstring).

    :param classifier: ``auto`` (trained once per dataset), ``none`` (untrained) or a path; the
        same for ``encoder`` and ``landscape``.
    :param detector: ``auto``, ``gt``, ``noisy`` or a detector checkpoint.
    :param dataset: dataset folder; None: the default ``small`` one.
    :param hyperparams: the algorithm's constructor arguments (YAML merged with ``-params``).
    :param policy_kwargs: the YAML's ``policy_kwargs``: a string (parsed without ``eval``) or
        a mapping; the extractor's kwargs are added by the resolution.
    :param eval_env_kwargs: the val env's kwargs; None: those of ``env_kwargs``.
    :param keep_checkpoints: the newest checkpoints kept (0: all).
    :param adjacency: the GCN's ``B``, ``binary`` (the paper's Eq. 1) or ``cooccurrence``.
    :param branch_norm: LayerNorm each branch before the fusion (an ablation).
    :param probabilities: the manipulation nodes' ``P``, ``raw`` or ``calibrated``.
    :param stop_when_flat: stop once the val curve is flat within this many SR points (see
        :func:`affnav_sb3.metrics.is_flat`); 0: train all ``n_timesteps``.
    """

    algo: str = "a2c"
    env: str = ENV_ID
    extractor: str = "omg"
    rgb_branch: str = "encoder"
    classifier: str = "auto"
    encoder: str = "auto"
    landscape: str = "auto"
    detector: str = "auto"
    word_vectors: str | None = None
    features: str = "table"
    dataset: str | None = None
    policy: str = "MultiInputPolicy"
    policy_kwargs: str | dict = "{}"
    hyperparams: dict = field(default_factory=dict)
    n_timesteps: int = 200_000
    n_envs: int = 12
    seed: int = 0
    env_kwargs: dict = field(default_factory=dict)
    eval_env_kwargs: dict | None = None
    eval_freq: int = 100_000
    eval_episodes: int = 200
    deterministic_eval: bool = False
    save_freq: int = 50_000
    keep_checkpoints: int = 0
    log_interval: int = -1
    vec_env: str = "auto"
    backend: str = "cache"
    num_threads: int = 2
    device: str = "cpu"
    dtype: str = "auto"
    adjacency: str = "binary"
    branch_norm: bool = False
    probabilities: str = "raw"
    stop_when_flat: float = 0.0

    def __post_init__(self) -> None:
        errors = field_errors(self)
        if errors:
            raise UsageError("\n".join(errors))

    def to_dict(self) -> dict[str, Any]:
        """Plain data (YAML-safe), every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Any, where: str = "the spec") -> RunSpec:
        """The spec a :meth:`to_dict` mapping describes; refuses unknown and missing fields.

        :param where: the source, named in the error (e.g. a ``config.yml``).
        """
        if not isinstance(data, dict):
            raise UsageError(f"{where}: expected a mapping of run settings")
        names = [f.name for f in dataclasses.fields(cls)]
        data = {**{k: v for k, v in LATER_FIELDS.items() if k not in data}, **data}
        unknown = sorted(set(data) - set(names))
        missing = [n for n in names if n not in data]
        if unknown or missing:
            raise UsageError(f"{where}: unknown fields {unknown}, missing fields {missing}")
        try:
            return cls(**data)
        except UsageError as e:
            raise UsageError(f"{where}: {str(e).splitlines()[0]}") from None

    def replace(self, **changes: Any) -> RunSpec:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


#: How each field is set on the command line, for the error lines.
FLAGS = {
    "n_timesteps": "-n",
    "hyperparams": "-params",
    "policy_kwargs": "policy_kwargs",
    "policy": "policy",
}


def flag(name: str) -> str:
    """The command-line flag of a spec field."""
    return FLAGS.get(name, "--" + name.replace("_", "-"))


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _choice(name: str, value: Any, valid: tuple[str, ...] | list[str]) -> str | None:
    if value in valid:
        return None
    return f"unknown {flag(name)} {value!r}; valid: {', '.join(valid)}"


def frozen_networks_read(extractor: str, rgb_branch: str) -> tuple[str, ...]:
    """The frozen networks that an extractor reads: only those are trained and recorded, and a
    checkpoint given for another is refused.

    :param extractor: an ``--extractor`` name.
    :param rgb_branch: the RGB branch's input (``--rgb-branch``).
    """
    reads = {
        "classifier": extractor in GCN_EXTRACTORS or rgb_branch == "classifier",
        "encoder": rgb_branch == "encoder",
        "landscape": extractor == "intexp",
    }
    return tuple(n for n in FROZEN_NETWORKS if reads[n])


def _checkpoint_choice(name: str, value: Any, words: tuple[str, ...]) -> str | None:
    if isinstance(value, str) and value:
        return None
    return f"{flag(name)} {value!r}: give a path or one of {', '.join(words)}"


def field_errors(spec: RunSpec) -> list[str]:
    """One line per bad field of ``spec`` (empty when it is valid). Reads no file."""
    errors = [
        _choice("algo", spec.algo, ALGOS),
        _choice("extractor", spec.extractor, tuple(EXTRACTORS)),
        _choice("rgb_branch", spec.rgb_branch, RGB_BRANCHES),
        _choice("features", spec.features, FEATURES),
        _choice("vec_env", spec.vec_env, VEC_ENVS),
        _choice("backend", spec.backend, BACKENDS),
        _choice("dtype", spec.dtype, DTYPES),
        _choice("adjacency", spec.adjacency, ADJACENCIES),
        _choice("probabilities", spec.probabilities, PROBABILITIES),
        *(_checkpoint_choice(n, getattr(spec, n), ("auto", "none")) for n in FROZEN_NETWORKS),
        _checkpoint_choice("detector", spec.detector, ("auto", "gt", "noisy")),
    ]
    if not isinstance(spec.env, str) or not spec.env.startswith("AffNav/"):
        ids = ", ".join(ENV_IDS)
        errors.append(f"unknown --env {spec.env!r}; affnav_sb3 registers {ids}")
    for name in ("n_timesteps", "n_envs", "num_threads", "eval_episodes"):
        value = getattr(spec, name)
        if not _is_int(value):
            errors.append(f"{flag(name)} {value!r}: must be an integer >= 1")
        elif value < 1:
            errors.append(f"{flag(name)} {value}: must be >= 1")
    for name in ("eval_freq", "save_freq", "log_interval"):
        if not _is_int(getattr(spec, name)):  # <= 0 disables, as in rl_zoo3
            errors.append(f"{flag(name)} {getattr(spec, name)!r}: must be an integer")
    if not _is_int(spec.keep_checkpoints) or spec.keep_checkpoints < 0:
        errors.append(
            f"--keep-checkpoints {spec.keep_checkpoints!r}: must be an integer >= 0 (0: all)"
        )
    if not _is_int(spec.seed) or not 0 <= spec.seed < 2**32:
        errors.append(f"--seed {spec.seed!r}: must be an integer in [0, 2**32)")
    for name, value, readers in (
        ("adjacency", spec.adjacency != "binary", GCN_EXTRACTORS),
        ("probabilities", spec.probabilities != "raw", GCN_EXTRACTORS),
        ("branch_norm", spec.branch_norm, OMG_EXTRACTORS),
    ):
        if value and spec.extractor in EXTRACTORS and spec.extractor not in readers:
            errors.append(
                f"{flag(name)}: --extractor {spec.extractor} does not read it; it applies to "
                f"{', '.join(readers)}"
            )
    if spec.extractor in EXTRACTORS and spec.rgb_branch in RGB_BRANCHES:
        read = frozen_networks_read(spec.extractor, spec.rgb_branch)
        # A checkpoint that nothing reads is a mistake; "auto" and "none" ask for nothing
        # particular, so one set of flags serves every extractor.
        for name in FROZEN_NETWORKS:
            if getattr(spec, name) in ("auto", "none") or name in read:
                continue
            readers = [e for e in EXTRACTORS if name in frozen_networks_read(e, spec.rgb_branch)]
            errors.append(
                f"{flag(name)} {getattr(spec, name)}: --extractor {spec.extractor} reads no "
                f"{name} with --rgb-branch {spec.rgb_branch}; "
                + (f"it applies to {', '.join(readers)}" if readers else "no extractor does")
            )
    if spec.dtype == "bf16" and spec.policy != POLICIES["a2c"]:
        errors.append(
            f"--dtype bf16: {spec.policy} has no bf16 features; it applies to "
            f"{POLICIES['a2c']} (--algo a2c or ppo)"
        )
    if spec.probabilities == "calibrated" and spec.classifier == "none":
        errors.append(
            "--probabilities calibrated: needs a trained classifier (not --classifier none)"
        )
    if not isinstance(spec.branch_norm, bool):
        errors.append(f"--branch-norm {spec.branch_norm!r}: must be true or false")
    if not _is_number(spec.stop_when_flat) or spec.stop_when_flat < 0:
        errors.append(
            f"--stop-when-flat {spec.stop_when_flat!r}: must be a number >= 0 (SR points)"
        )
    if not isinstance(spec.deterministic_eval, bool):
        errors.append(f"--deterministic-eval {spec.deterministic_eval!r}: must be true or false")
    for name in ("dataset", "word_vectors"):
        if getattr(spec, name) is not None and not isinstance(getattr(spec, name), str):
            errors.append(f"{flag(name)} {getattr(spec, name)!r}: must be a path")
    errors.append(_device_error(spec.device))
    errors += _env_kwargs_errors("env_kwargs", spec.env_kwargs)
    if spec.eval_env_kwargs is not None:
        errors += _env_kwargs_errors("eval_env_kwargs", spec.eval_env_kwargs)
    if not isinstance(spec.policy, str) or not spec.policy:
        errors.append(f"policy {spec.policy!r}: must be an SB3 policy name")
    errors += _policy_kwargs_errors(spec.policy_kwargs)
    if spec.algo in ALGOS:
        errors += hyperparam_errors(spec.algo, spec.hyperparams)
    return [e for e in errors if e]


def _device_error(device: Any) -> str | None:
    import torch as th

    valid = "cpu, cuda, cuda:N, mps, auto"
    if not isinstance(device, str):
        return f"unknown --device {device!r}; valid: {valid}"
    try:
        th.device("cpu" if device == "auto" else device)
    except RuntimeError:
        return f"unknown --device {device!r}; valid: {valid}"
    return None


def _env_kwargs_errors(name: str, kwargs: Any) -> list[str]:
    if not isinstance(kwargs, dict):
        return [f"{flag(name)} {kwargs!r}: must be key:value pairs"]
    params = set(inspect.signature(AffordanceNavEnv.__init__).parameters) - {"self"}
    errors = []
    for key in kwargs:
        if key in RUN_ENV_KWARGS:
            errors.append(f"{flag(name)}: {RUN_ENV_KWARGS[key]}")
        elif key not in params:
            valid = ", ".join(sorted(params - set(RUN_ENV_KWARGS)))
            errors.append(f"unknown {flag(name)} key {key!r}; valid: {valid}")
    return errors


def _policy_kwargs_errors(value: Any) -> list[str]:
    if not isinstance(value, str | dict):
        return [
            f"policy_kwargs {value!r}: must be a mapping or a string such as "
            '"dict(net_arch=[64, 64])"'
        ]
    try:
        parsed = parse_policy_kwargs(value) if isinstance(value, str) else value
    except UsageError as e:
        return [str(e).splitlines()[0]]
    arch = parsed.get("net_arch")
    if arch is None:
        return []

    def layers(v: Any) -> bool:
        return isinstance(v, list | tuple) and all(_is_int(n) and n >= 1 for n in v)

    ok = layers(arch) or (
        isinstance(arch, dict)
        and set(arch) <= {"pi", "vf", "qf"}
        and all(map(layers, arch.values()))
    )
    if ok:
        return []
    return [
        f"policy_kwargs net_arch {arch!r}: must be a list of layer sizes, or "
        "dict(pi=[...], vf=[...])"
    ]


def hyperparam_errors(algo: str, hp: Any, where: str = "") -> list[str]:
    """One line per unknown key or bad value of an algorithm's hyperparameters.

    :param where: appended to each line, e.g. ``" (in -params)"`` or ``" (in FILE)"``.
    """
    if not isinstance(hp, dict):
        return [f"hyperparameters{where}: expected a mapping, got {type(hp).__name__}"]
    params = inspect.signature(algo_class(algo).__init__).parameters
    valid = sorted(set(params) - {"self", "policy", "env", "_init_setup_model"})
    bad = sorted(set(hp) - set(valid) - set(ZOO_KEYS))
    errors = []
    if bad:
        errors.append(f"unknown hyperparameters {bad} for {algo}{where}; valid: {', '.join(valid)}")
    for key, value in hp.items():
        if key in ZOO_KEYS or key in bad:
            continue
        default = params[key].default
        if isinstance(default, bool) or not isinstance(default, int | float):
            continue
        if not _is_number(value):
            errors.append(f"hyperparameter {key}: {value!r} is not a number{where}")
        elif isinstance(default, int) and not _is_int(value):
            errors.append(f"hyperparameter {key}: {value!r} is not an integer{where}")
        elif key in POSITIVE and value <= 0:
            errors.append(f"hyperparameter {key}: {value!r} must be > 0{where}")
        elif key in NON_NEGATIVE and value < 0:
            errors.append(f"hyperparameter {key}: {value!r} must be >= 0{where}")
        elif key in UNIT and not 0 <= value <= 1:
            errors.append(f"hyperparameter {key}: {value!r} must be in [0, 1]{where}")
    return errors


def _zoo_key_errors(hp: dict, where: str) -> list[str]:
    """The rl-zoo keys of a YAML entry or ``-params``: n_envs and n_timesteps counts, policy."""
    errors = []
    if "n_envs" in hp and (not _is_int(hp["n_envs"]) or hp["n_envs"] < 1):
        errors.append(f"hyperparameter n_envs: {hp['n_envs']!r} must be an integer >= 1{where}")
    n = hp.get("n_timesteps", 1)
    if not _is_number(n) or n < 1 or float(n) != int(n):
        errors.append(f"hyperparameter n_timesteps: {n!r} must be an integer >= 1{where}")
    if "policy" in hp and not isinstance(hp["policy"], str):
        errors.append(f"hyperparameter policy: {hp['policy']!r} must be a policy name{where}")
    return errors


# ------------------------------------------------------------------- building from the CLI
def parse_params(items: list[str]) -> dict:
    """``key:value`` strings (``-params``, ``--env-kwargs``) -> a dict; values are Python
    literals where they parse as one, else strings."""
    out = {}
    for item in items:
        if ":" not in item:
            raise UsageError(
                f"malformed -params entry {item!r}; use key:value, e.g. learning_rate:3e-4"
            )
        key, value = item.split(":", 1)
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key] = value
    return out


def config_file(algo: str) -> Path:
    """The shipped hyperparameter file of an algorithm."""
    return CONFIG_DIR / f"{'ppo' if algo == 'recurrent_ppo' else algo}.yml"


def load_hyperparams(algo: str, env_id: str, conf: Path | None) -> dict:
    """The rl-zoo YAML entry of ``env_id`` (the shipped file of ``algo`` by default)."""
    path = conf or config_file(algo)
    try:
        table = (
            yaml.safe_load(Path(path).read_text())
            if str(path).endswith((".yml", ".yaml"))
            else None
        )
    except (OSError, yaml.YAMLError) as e:
        raise UsageError(f"cannot read hyperparameters from {path}: {e}".splitlines()[0]) from None
    if table is None:
        raise UsageError(f"{path}: expected a YAML file keyed by env id")
    if not isinstance(table, dict):
        raise UsageError(
            f"{path}: expected a YAML mapping keyed by env id, got {type(table).__name__}"
        )
    if env_id not in table:
        raise UsageError(f"{path} has no entry for {env_id}; it has {', '.join(map(str, table))}")
    if not isinstance(table[env_id], dict):
        raise UsageError(f"{path}: the entry of {env_id} must be a mapping of hyperparameters")
    return dict(table[env_id])


def make_spec(
    algo: str = "a2c",
    env: str = ENV_ID,
    conf_file: Path | None = None,
    params: dict | None = None,
    n_envs: int | None = None,
    n_timesteps: int | None = None,
    **fields: Any,
) -> RunSpec:
    """The spec of a run: the YAML file's entry (the shipped one by default), overridden by
    ``params`` (``-params``), then by the explicit arguments.

    :param n_envs: None: the YAML's (12 if it has none); the same for ``n_timesteps``.
    :param fields: any other :class:`RunSpec` field.
    """
    if algo not in ALGOS:
        raise UsageError(f"unknown --algo {algo!r}; valid: {', '.join(ALGOS)}")
    path = conf_file or config_file(algo)
    hp = load_hyperparams(algo, env, conf_file)
    params = dict(params or {})
    errors = []
    for given, where in ((hp, f" (in {path}; fix that value)"), (params, " (in -params)")):
        errors += _zoo_key_errors(given, where)
        errors += hyperparam_errors(algo, given, where)
        if "policy_kwargs" in given:  # RunSpec checks them again, without knowing the source
            errors += [e + where for e in _policy_kwargs_errors(given["policy_kwargs"])]
    if errors:
        raise UsageError("\n".join(errors))
    hp.update(params)
    from_yaml_envs = hp.pop("n_envs", 12)
    from_yaml_steps = hp.pop("n_timesteps", 2e5)
    policy = hp.pop("policy", POLICIES[algo])
    if algo == "recurrent_ppo":
        policy = POLICIES["recurrent_ppo"]
    # The env id's own backend (AffordanceNavLive-v0 registers live) unless one is given.
    fields.setdefault("backend", ENV_IDS.get(env, {}).get("backend", "cache"))
    return RunSpec(
        algo=algo,
        env=env,
        policy=policy,
        policy_kwargs=hp.pop("policy_kwargs", "{}"),
        hyperparams=hp,
        n_envs=from_yaml_envs if n_envs is None else n_envs,
        n_timesteps=int(float(from_yaml_steps)) if n_timesteps is None else n_timesteps,
        **fields,
    )


# ---------------------------------------------------------------------- resume and config.yml
def spec_differences(stored: RunSpec, given: RunSpec) -> list[tuple[str, Any, Any]]:
    """``(flag, stored value, given value)`` for every field that differs, except
    :data:`RESUMABLE` and the dataset (compared by its identity, as it may move)."""
    out = []
    for f in dataclasses.fields(RunSpec):
        if f.name in RESUMABLE or f.name == "dataset":
            continue
        a, b = getattr(stored, f.name), getattr(given, f.name)
        if f.name == "hyperparams":
            for key in sorted(set(a) | set(b)):
                if a.get(key) != b.get(key):
                    out.append((f"-params {key}", a.get(key), b.get(key)))
        elif a != b:
            out.append((flag(f.name), a, b))
    return out


def stored_spec(config: Path) -> RunSpec:
    """The spec that a run's ``config.yml`` holds.

    :raises UsageError: naming the file, when it does not parse or holds no valid spec.
    """
    fix = "restore it, or start a new run without --resume"
    try:
        data = yaml.safe_load(Path(config).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise UsageError(f"{config} does not parse ({str(e).splitlines()[0]}); {fix}") from None
    if not isinstance(data, dict) or "spec" not in data:
        raise UsageError(f"{config} holds no run spec (truncated, or an older version); {fix}")
    try:
        return RunSpec.from_dict(data["spec"], str(config))
    except UsageError as e:
        raise UsageError(f"{str(e).splitlines()[0]}; {fix}") from None
