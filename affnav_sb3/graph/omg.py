"""The Object-to-Manipulation Graph (paper §3.1 (1)): relations -> graph object -> adjacency.

The graph is constant per dataset. It has three kinds of nodes, always in this order:

    [manipulations (Heat, Cool, ...) | tool types (Microwave, ...) | target types (Bread, ...)]

and two kinds of edges:

- manipulation -- tool: the *co-occurrence* relation. ``cooccurrence[m, t]`` is how often tool type
  ``t`` was visible at a target place of an affordance with manipulation ``m``, divided by the
  number of target places of manipulation ``m`` (the paper's "normalize this co-occurrence matrix
  according to the total number of occurrences of activities"). These edges carry weights.
- target -- tool: the *interaction* relation. ``interaction[g, t]`` is 1 when the simulator let
  target type ``g`` interact successfully with tool type ``t`` (e.g. Bread put in a Fridge), else
  0. These edges are binary by definition.

Eq. (1) of the paper runs the GCN on a *binary* adjacency matrix ``B``: an edge exists where the
co-occurrence weight is positive or the interaction is 1. The co-occurrence weights are kept in
the object for analysis, plotting and the optional ``weighted=True`` variant of
:meth:`OMGraph.normalized_adjacency`, which is not the paper's default.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from affnav_sb3.atomic import write_atomic

if TYPE_CHECKING:  # for the annotation only: the graph needs no perception code to run
    from affnav_sb3.perception.embeddings import WordVectors

GRAPH_FORMAT = "affnav_sb3.omg"
GRAPH_FORMAT_VERSION = 1


@dataclass
class OMGraph:
    """An Object-to-Manipulation Graph: node lists, the two relations and per-node word vectors.

    :param manipulations: manipulation names; their order is the affordance's manipulation index.
    :param tools: tool-object type names; their order is the row order of the detections array.
    :param targets: target-object type names; their order is the affordance's target index.
    :param cooccurrence: ``(n_manipulations, n_tools)`` float, normalised co-occurrence weights.
    :param interaction: ``(n_targets, n_tools)`` binary interaction relation.
    :param node_vectors: ``(|V|, d_word)`` word vector of every node, in :attr:`node_names` order.
    """

    manipulations: list[str]
    tools: list[str]
    targets: list[str]
    cooccurrence: np.ndarray
    interaction: np.ndarray
    node_vectors: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.manipulations = [str(n) for n in self.manipulations]
        self.tools = [str(n) for n in self.tools]
        self.targets = [str(n) for n in self.targets]
        self.cooccurrence = np.asarray(self.cooccurrence, dtype=np.float32)
        self.interaction = np.asarray(self.interaction, dtype=np.float32)
        self.node_vectors = np.asarray(self.node_vectors, dtype=np.float32)
        self.meta = dict(self.meta)
        self._validate()

    def _validate(self) -> None:
        for kind, names in (
            ("manipulations", self.manipulations),
            ("tools", self.tools),
            ("targets", self.targets),
        ):
            if not names:
                raise ValueError(f"OMGraph needs at least one of {kind}")
            if len(set(names)) != len(names):
                raise ValueError(f"OMGraph {kind} contain duplicate names: {names}")
        m, t, g = self.n_manipulations, self.n_tools, self.n_targets
        if self.cooccurrence.shape != (m, t):
            raise ValueError(
                f"cooccurrence has shape {self.cooccurrence.shape}, expected "
                f"(n_manipulations, n_tools) = ({m}, {t})"
            )
        if self.interaction.shape != (g, t):
            raise ValueError(
                f"interaction has shape {self.interaction.shape}, expected "
                f"(n_targets, n_tools) = ({g}, {t})"
            )
        if self.node_vectors.ndim != 2 or self.node_vectors.shape[0] != self.n_nodes:
            raise ValueError(
                f"node_vectors has shape {self.node_vectors.shape}, expected "
                f"(|V|, d_word) with |V| = {self.n_nodes}"
            )
        if not np.all(np.isfinite(self.cooccurrence)) or np.any(self.cooccurrence < 0):
            raise ValueError("cooccurrence must be finite and non-negative")
        if not np.all(np.isin(self.interaction, (0.0, 1.0))):
            raise ValueError("interaction must be binary (0 or 1)")
        if not np.all(np.isfinite(self.node_vectors)):
            raise ValueError("node_vectors must be finite")

    # ----------------------------------------------------------------------------- structure
    @property
    def n_manipulations(self) -> int:
        return len(self.manipulations)

    @property
    def n_tools(self) -> int:
        return len(self.tools)

    @property
    def n_targets(self) -> int:
        return len(self.targets)

    @property
    def n_nodes(self) -> int:
        return self.n_manipulations + self.n_tools + self.n_targets

    @property
    def word_dim(self) -> int:
        return int(self.node_vectors.shape[1])

    @property
    def node_names(self) -> list[str]:
        """All node names in graph order: manipulations, then tools, then targets.

        A type may appear twice (e.g. Pan as a tool for a StoveBurner and as a Wash target):
        they are different nodes, told apart by :attr:`node_kinds`.
        """
        return [*self.manipulations, *self.tools, *self.targets]

    @property
    def node_kinds(self) -> list[str]:
        """``"manipulation"``, ``"tool"`` or ``"target"`` for every node, in graph order."""
        return (
            ["manipulation"] * self.n_manipulations
            + ["tool"] * self.n_tools
            + ["target"] * self.n_targets
        )

    @property
    def tool_slice(self) -> slice:
        return slice(self.n_manipulations, self.n_manipulations + self.n_tools)

    @property
    def target_slice(self) -> slice:
        return slice(self.n_manipulations + self.n_tools, self.n_nodes)

    def weighted_adjacency(self) -> np.ndarray:
        """Symmetric ``(|V|, |V|)`` matrix with co-occurrence weights on manipulation--tool
        edges and 1 on target--tool edges; no self-loops."""
        a = np.zeros((self.n_nodes, self.n_nodes), dtype=np.float32)
        m, t = slice(0, self.n_manipulations), self.tool_slice
        a[m, t] = self.cooccurrence
        a[self.target_slice, t] = self.interaction
        return np.maximum(a, a.T)

    def binary_adjacency(self) -> np.ndarray:
        """The paper's binary adjacency ``B`` (Eq. 1): 1 on every manipulation--tool pair with a
        positive co-occurrence and every target--tool pair with interaction 1; symmetric, no
        self-loops, no manipulation--target or same-kind edges."""
        return (self.weighted_adjacency() > 0).astype(np.float32)

    def normalized_adjacency(self, weighted: bool = False) -> np.ndarray:
        """``B_hat = D^-1/2 (B + I) D^-1/2`` with ``D`` the row sums of ``B + I`` (Kipf & Welling).

        :param weighted: use the co-occurrence weights instead of the binary ``B``. The paper
            uses the binary matrix; this switch exists for experiments only.
        """
        b = self.weighted_adjacency() if weighted else self.binary_adjacency()
        b = b + np.eye(self.n_nodes, dtype=np.float32)
        # Self-loops make every degree >= 1, so the inverse square root is always defined.
        d_inv_sqrt = 1.0 / np.sqrt(b.sum(axis=1))
        return (d_inv_sqrt[:, None] * b * d_inv_sqrt[None, :]).astype(np.float32)

    # -------------------------------------------------------------------------- constructors
    @classmethod
    def from_counts(
        cls,
        manipulations: Sequence[str],
        tools: Sequence[str],
        targets: Sequence[str],
        cooccurrence_counts: np.ndarray | Sequence[Sequence[float]],
        manipulation_totals: Sequence[float] | np.ndarray,
        interaction: np.ndarray | Sequence[Sequence[float]],
        node_vectors: np.ndarray | None = None,
        word_vectors: WordVectors | Mapping[str, np.ndarray] | None = None,
        meta: Mapping[str, Any] | None = None,
    ) -> OMGraph:
        """Build a graph from raw mined counts.

        :param cooccurrence_counts: ``(n_manipulations, n_tools)``: number of target places of
            manipulation ``m`` at which tool type ``t`` was visible.
        :param manipulation_totals: number of target places (occurrences) of each manipulation;
            each row of the counts is divided by it. A manipulation with total 0 gets a zero row.
        :param interaction: ``(n_targets, n_tools)`` interaction relation; any non-zero is an edge.
        :param node_vectors: ``(|V|, d_word)`` word vectors in node order. If omitted,
            ``word_vectors`` gives them: a :class:`~affnav_sb3.perception.embeddings.WordVectors`
            (``load_word_vectors()``, the shipped table, or your own vocabulary's, see that
            module), whose :meth:`~affnav_sb3.perception.embeddings.WordVectors.phrase` averages
            the words of a CamelCase name; or a ``{node name: vector}`` mapping.
        """
        counts = np.asarray(cooccurrence_counts, dtype=np.float64)
        totals = np.asarray(manipulation_totals, dtype=np.float64).reshape(-1)
        if counts.ndim != 2 or totals.shape[0] != counts.shape[0]:
            raise ValueError(
                f"manipulation_totals has {totals.shape[0]} entries but cooccurrence_counts has "
                f"{counts.shape[0] if counts.ndim == 2 else counts.shape} rows"
            )
        if np.any(totals < 0) or np.any(counts < 0):
            raise ValueError("counts and totals must be non-negative")
        norm = np.divide(
            counts, totals[:, None], out=np.zeros_like(counts), where=totals[:, None] > 0
        )
        inter = (np.asarray(interaction, dtype=np.float64) != 0).astype(np.float32)
        names = [*manipulations, *tools, *targets]
        if node_vectors is None:
            if word_vectors is None:
                raise ValueError("from_counts needs node_vectors or word_vectors")
            if hasattr(word_vectors, "phrases"):  # a WordVectors table (duck-typed, see above)
                node_vectors = word_vectors.phrases(names)
            else:
                missing = [n for n in names if n not in word_vectors]
                if missing:
                    raise KeyError(
                        f"no word vector for nodes {missing}; give the mapping a vector for "
                        "every node name, or pass a WordVectors table (see "
                        "affnav_sb3.perception.embeddings) that averages CamelCase words"
                    )
                node_vectors = np.stack([np.asarray(word_vectors[n], np.float32) for n in names])
        return cls(
            manipulations=list(manipulations),
            tools=list(tools),
            targets=list(targets),
            cooccurrence=norm.astype(np.float32),
            interaction=inter,
            node_vectors=np.asarray(node_vectors, np.float32),
            meta=dict(meta or {}),
        )

    # ------------------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python form (lists and floats only): JSON-able and safe to put in SB3
        ``policy_kwargs``, which are pickled into ``model.zip``."""
        return {
            "format": GRAPH_FORMAT,
            "version": GRAPH_FORMAT_VERSION,
            "manipulations": list(self.manipulations),
            "tools": list(self.tools),
            "targets": list(self.targets),
            "cooccurrence": self.cooccurrence.tolist(),
            "interaction": self.interaction.astype(int).tolist(),
            "node_vectors": self.node_vectors.tolist(),
            "meta": dict(self.meta),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> OMGraph:
        """:raises ValueError: for anything but a :meth:`to_dict` form, naming what is wrong."""
        if not isinstance(data, Mapping):
            raise ValueError(f"not an OMG graph: a JSON {type(data).__name__}, expected an object")
        fields = (
            "manipulations",
            "tools",
            "targets",
            "cooccurrence",
            "interaction",
            "node_vectors",
        )
        missing = [k for k in fields if k not in data]
        if missing:
            raise ValueError(f"not an OMG graph: no {', '.join(missing)}")
        fmt = data.get("format", GRAPH_FORMAT)
        if fmt != GRAPH_FORMAT:
            raise ValueError(f"not an OMG graph: format is {fmt!r}, expected {GRAPH_FORMAT!r}")
        version = int(data.get("version", GRAPH_FORMAT_VERSION))
        if version > GRAPH_FORMAT_VERSION:
            raise ValueError(
                f"graph format version {version} is newer than this code ({GRAPH_FORMAT_VERSION})"
            )
        return cls(
            manipulations=list(data["manipulations"]),
            tools=list(data["tools"]),
            targets=list(data["targets"]),
            cooccurrence=np.asarray(data["cooccurrence"], np.float32),
            interaction=np.asarray(data["interaction"], np.float32),
            node_vectors=np.asarray(data["node_vectors"], np.float32),
            meta=dict(data.get("meta", {})),
        )

    @classmethod
    def coerce(cls, graph: OMGraph | Mapping[str, Any] | str | os.PathLike[str]) -> OMGraph:
        """Accept a graph, its :meth:`to_dict` form, or a path to a saved JSON file."""
        if isinstance(graph, OMGraph):
            return graph
        if isinstance(graph, Mapping):
            return cls.from_dict(graph)
        if isinstance(graph, (str, os.PathLike)):
            return cls.load(graph)
        raise TypeError(f"cannot make an OMGraph from {type(graph).__name__}")

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @property
    def sha256(self) -> str:
        """SHA-256 of the graph's content (its :meth:`to_dict`, as canonical JSON): equal for
        equal graphs, whatever the key order of ``meta``."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    def __repr__(self) -> str:
        # Short, because rl_zoo3 pprints hyperparameters, and the dataclass repr of a real graph
        # (97 nodes x 384-d vectors) is pages long.
        return (
            f"OMGraph({self.n_manipulations} manipulations, {self.n_tools} tools, "
            f"{self.n_targets} targets, sha256={self.sha256[:12]})"
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the graph as JSON atomically (temporary file in the same folder, then rename),
        so a reader never sees a half-written file."""
        path = Path(path)
        write_atomic(path, self.to_json())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> OMGraph:
        with open(path, encoding="utf-8") as f:
            return cls.from_dict(json.load(f))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OMGraph):
            return NotImplemented
        return (
            self.manipulations == other.manipulations
            and self.tools == other.tools
            and self.targets == other.targets
            and np.array_equal(self.cooccurrence, other.cooccurrence)
            and np.array_equal(self.interaction, other.interaction)
            and np.array_equal(self.node_vectors, other.node_vectors)
            and self.meta == other.meta
        )


def hashed_word_vectors(names: Sequence[str], dim: int = 384) -> np.ndarray:
    """Deterministic unit vectors derived from each name's SHA-256: a stand-in for real word
    vectors in toy environments and tests (no model, no download). Same name, same vector.

    :return: ``(len(names), dim)`` float32.
    """
    out = np.empty((len(names), dim), dtype=np.float32)
    for i, name in enumerate(names):
        seed = int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")
        v = np.random.default_rng(seed).standard_normal(dim)
        out[i] = v / np.linalg.norm(v)
    return out
