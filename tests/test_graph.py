"""OMGraph (relations -> adjacency, save/load), the pure-torch GCN and the plotting CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th

from affnav_sb3.graph import GCN, GCN_PRESETS, MANIPULATIONS, OMGraph, hashed_word_vectors
from affnav_sb3.graph.show import main as show_main

REPO = Path(__file__).resolve().parents[1]


def tiny_graph() -> OMGraph:
    """Heat -- {Microwave, Toaster}; Bread -- {Toaster}; Fridge is isolated.

    Nodes: 0 Heat | 1 Microwave, 2 Toaster, 3 Fridge | 4 Bread.
    """
    return OMGraph.from_counts(
        manipulations=["Heat"],
        tools=["Microwave", "Toaster", "Fridge"],
        targets=["Bread"],
        cooccurrence_counts=[[3, 1, 0]],
        manipulation_totals=[4],
        interaction=[[0, 1, 0]],
        node_vectors=np.arange(5 * 2, dtype=np.float32).reshape(5, 2),
    )


def random_graph(seed: int = 0, n_tools: int = 7, n_targets: int = 6, dim: int = 8) -> OMGraph:
    rng = np.random.default_rng(seed)
    manip = list(MANIPULATIONS)
    tools = [f"T{i}" for i in range(n_tools)]
    targets = [f"G{i}" for i in range(n_targets)]
    return OMGraph.from_counts(
        manip,
        tools,
        targets,
        cooccurrence_counts=rng.integers(0, 4, (5, n_tools)),
        manipulation_totals=rng.integers(4, 8, 5),
        interaction=rng.random((n_targets, n_tools)) < 0.4,
        node_vectors=hashed_word_vectors(manip + tools + targets, dim),
    )


# ------------------------------------------------------------------------------- OMGraph
def test_cooccurrence_is_normalised_by_manipulation_totals() -> None:
    g = tiny_graph()
    np.testing.assert_allclose(g.cooccurrence, [[0.75, 0.25, 0.0]])
    g0 = OMGraph.from_counts(
        ["Heat", "Cool"], ["A"], ["B"], [[2], [0]], [0, 5], [[1]], node_vectors=np.zeros((4, 3))
    )
    np.testing.assert_array_equal(g0.cooccurrence, [[0.0], [0.0]])  # total 0 -> zero row


def test_binary_adjacency_is_symmetric_and_unweighted() -> None:
    g = tiny_graph()
    b = g.binary_adjacency()
    expected = np.zeros((5, 5), np.float32)
    for i, j in [(0, 1), (0, 2), (4, 2)]:  # Heat-Microwave, Heat-Toaster, Bread-Toaster
        expected[i, j] = expected[j, i] = 1
    np.testing.assert_array_equal(b, expected)
    w = g.weighted_adjacency()
    assert w[0, 1] == pytest.approx(0.75) and w[1, 0] == pytest.approx(0.75)
    assert g.node_names == ["Heat", "Microwave", "Toaster", "Fridge", "Bread"]
    assert g.node_kinds == ["manipulation", "tool", "tool", "tool", "target"]


def test_normalized_adjacency_by_hand() -> None:
    b_hat = tiny_graph().normalized_adjacency()
    # Degrees of B + I: Heat 3, Microwave 2, Toaster 3, Fridge 1, Bread 2.
    d = np.array([3, 2, 3, 1, 2], np.float64)
    a = np.eye(5)
    for i, j in [(0, 1), (0, 2), (4, 2)]:
        a[i, j] = a[j, i] = 1
    expected = a / np.sqrt(np.outer(d, d))
    np.testing.assert_allclose(b_hat, expected, rtol=1e-6)
    assert b_hat[0, 1] == pytest.approx(1 / np.sqrt(6))
    assert b_hat[3, 3] == pytest.approx(1.0)  # isolated node keeps only its self-loop
    np.testing.assert_allclose(b_hat, b_hat.T)


def test_save_load_roundtrip_is_atomic_and_exact(tmp_path: Path, monkeypatch) -> None:
    g = random_graph()
    g.meta["dataset"] = "unit-test"
    path = g.save(tmp_path / "sub" / "graph.json")
    assert sorted(p.name for p in path.parent.iterdir()) == ["graph.json"]  # no temp files left
    # A save that dies half-way (a full disk) leaves the last good graph, and no temp file.
    first = path.read_bytes()

    def half_then_fail(self: Path, text: str, *args, **kwargs) -> None:
        with open(self, "w", encoding="utf-8") as f:
            f.write(text[: len(text) // 2])
        raise OSError("disk full")

    with monkeypatch.context() as m:
        m.setattr(Path, "write_text", half_then_fail)
        other = random_graph()
        other.meta["dataset"] = "another"
        with pytest.raises(OSError, match="disk full"):
            other.save(path)
    assert path.read_bytes() == first
    assert sorted(p.name for p in path.parent.iterdir()) == ["graph.json"]
    loaded = OMGraph.load(path)
    assert loaded == g
    np.testing.assert_array_equal(loaded.normalized_adjacency(), g.normalized_adjacency())
    assert OMGraph.coerce(str(path)) == g
    assert OMGraph.coerce(g.to_dict()) == g
    assert OMGraph.from_dict(json.loads(g.to_json())) == g


def test_repr_is_short_and_names_the_content() -> None:
    import hashlib
    import pickle
    import pprint

    g = random_graph()
    digest = hashlib.sha256(
        json.dumps(g.to_dict(), sort_keys=True, separators=(",", ":")).encode()
    ).hexdigest()
    assert g.sha256 == digest
    assert repr(g) == f"OMGraph(5 manipulations, 7 tools, 6 targets, sha256={digest[:12]})"
    # rl_zoo3 pprints its hyperparameters: a graph in them must stay one short line.
    assert (
        pprint.pformat({"policy_kwargs": {"graph": g}})
        == f"{{'policy_kwargs': {{'graph': {g!r}}}}}"
    )
    # Equal content, equal hash; any change, another one; pickling and to_dict are untouched.
    assert random_graph().sha256 == g.sha256
    assert pickle.loads(pickle.dumps(g)) == g and pickle.loads(pickle.dumps(g)).sha256 == g.sha256
    assert OMGraph.from_dict(g.to_dict()).sha256 == g.sha256
    assert random_graph(seed=1).sha256 != g.sha256
    h = OMGraph.from_dict(g.to_dict())
    h.cooccurrence[0, 0] += 0.5
    assert h.sha256 != g.sha256
    h = OMGraph.from_dict({**g.to_dict(), "meta": {"a": 1, "b": 2}})
    assert h.sha256 == OMGraph.from_dict({**g.to_dict(), "meta": {"b": 2, "a": 1}}).sha256
    assert set(g.to_dict()) == {
        "format", "version", "manipulations", "tools", "targets", "cooccurrence",
        "interaction", "node_vectors", "meta",
    }  # fmt: skip


def test_from_counts_with_loaded_word_vectors() -> None:
    from affnav_sb3.perception.embeddings import WordVectors, load_word_vectors

    wv = load_word_vectors()
    args = (["Heat"], ["Microwave", "StoveBurner"], ["Bread"], [[1, 1]], [1], [[1, 0]])
    g = OMGraph.from_counts(*args, word_vectors=wv)  # what the docstring suggests
    for name, vector in zip(g.node_names, g.node_vectors, strict=True):
        np.testing.assert_array_equal(vector, wv.phrase(name))
    # A name outside the shipped vocabulary: one clear line naming the ways to add vectors.
    args = (["Heat"], ["Oven"], ["Pizza"], [[1]], [1], [[1]])
    with pytest.raises(KeyError) as err:
        OMGraph.from_counts(*args, word_vectors=wv)
    text = str(err.value)
    assert "'oven', 'pizza'" in text and "\n" not in text
    for option in ("load_word_vectors(", "from_mapping", "from_array", "from_sentence_transformer"):
        assert option in text
    assert "affnav_sb3.perception.embeddings and rerun" not in text  # no editing the package
    mine = WordVectors.from_mapping({"oven": np.ones(wv.dim), "pizza": -np.ones(wv.dim)})
    g = OMGraph.from_counts(*args, word_vectors=wv.extended(mine))
    np.testing.assert_array_equal(g.node_vectors[0], wv.phrase("Heat"))
    np.testing.assert_array_equal(g.node_vectors[2], -np.ones(wv.dim))


def test_from_counts_with_word_vector_table() -> None:
    names = ["Heat", "Microwave", "Bread"]
    table = {n: v for n, v in zip(names, hashed_word_vectors(names, 4), strict=True)}
    g = OMGraph.from_counts(
        ["Heat"], ["Microwave"], ["Bread"], [[1]], [1], [[1]], word_vectors=table
    )
    np.testing.assert_array_equal(g.node_vectors[2], table["Bread"])
    with pytest.raises(KeyError, match="Bread"):
        OMGraph.from_counts(
            ["Heat"],
            ["Microwave"],
            ["Bread"],
            [[1]],
            [1],
            [[1]],
            word_vectors={"Heat": table["Heat"], "Microwave": table["Microwave"]},
        )


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(cooccurrence=np.zeros((1, 2))), r"\(n_manipulations, n_tools\) = \(1, 3\)"),
        (dict(interaction=np.full((1, 3), 0.5)), "binary"),
        (dict(node_vectors=np.zeros((4, 2))), r"\|V\| = 5"),
        (dict(tools=["A", "A", "B"]), "duplicate"),
        (dict(cooccurrence=-np.ones((1, 3))), "non-negative"),
    ],
)
def test_invalid_graphs_are_rejected(change: dict, message: str) -> None:
    g = tiny_graph()
    fields = dict(
        manipulations=g.manipulations,
        tools=g.tools,
        targets=g.targets,
        cooccurrence=g.cooccurrence,
        interaction=g.interaction,
        node_vectors=g.node_vectors,
    )
    fields.update(change)
    with pytest.raises(ValueError, match=message):
        OMGraph(**fields)


def test_hashed_word_vectors_are_deterministic_unit_vectors() -> None:
    a = hashed_word_vectors(["Bread", "Toaster"], 16)
    b = hashed_word_vectors(["Toaster", "Bread"], 16)
    np.testing.assert_array_equal(a[0], b[1])
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, rtol=1e-6)
    assert not np.allclose(a[0], a[1])


# ------------------------------------------------------------------------------------ GCN
@pytest.mark.parametrize("preset", sorted(GCN_PRESETS))
def test_gcn_preset_gives_the_extractor_its_layers(preset: str) -> None:
    from gymnasium import spaces

    from affnav_sb3.extractors import OMGExtractor

    assert GCN_PRESETS["paper"] == (1024, 1024, 512)  # §3.1 (3)
    g = random_graph()
    space = spaces.Dict(
        rgb=spaces.Box(0, 255, (3, 64, 64), np.uint8),
        affordance=spaces.MultiDiscrete([g.n_manipulations, g.n_targets]),
        detections=spaces.Box(0.0, 1.0, (g.n_tools, 5), np.float32),
    )
    small = dict(appearance_dim=8, semantic_dim=8, rgb_dim=8, hidden_dim=8)
    ext = OMGExtractor(space, g, gcn_preset=preset, **small)
    # The network that is built, not the table: three layers of the preset's widths, chained,
    # the first also taking the word vectors, and a graph output of the last width.
    widths = GCN_PRESETS[preset]
    assert [layer.out_features for layer in ext.gcn.layers] == list(widths)
    in_dims = [layer.weight.shape[0] for layer in ext.gcn.layers]
    assert in_dims == [ext.visual_dim + g.word_dim, *widths[:-1]]
    out = ext.gcn(th.zeros(2, g.n_nodes, ext.visual_dim), th.as_tensor(g.node_vectors))
    assert out.shape == (2, g.n_nodes, widths[-1])
    assert ext.readout.in_features == widths[-1]
    with pytest.raises(ValueError, match="cpu"):
        OMGExtractor(space, g, gcn_preset="huge", **small)


def test_gcn_is_permutation_equivariant() -> None:
    th.manual_seed(0)
    adj = random_graph().normalized_adjacency()
    n = adj.shape[0]
    gcn = GCN(adj, in_features=6, widths=(16, 16, 8), static_features=3)
    x, static = th.randn(4, n, 6), th.randn(n, 3)
    perm = th.randperm(n)
    permuted = GCN(adj[perm][:, perm], in_features=6, widths=(16, 16, 8), static_features=3)
    permuted.load_state_dict({**gcn.state_dict(), "adjacency": permuted.adjacency})
    out = gcn(x, static)
    out_p = permuted(x[:, perm], static[perm])
    assert out.shape == (4, n, 8)
    th.testing.assert_close(out_p, out[:, perm], rtol=1e-5, atol=1e-6)


def test_gcn_matches_the_formula_and_is_batched() -> None:
    th.manual_seed(1)
    adj = th.as_tensor(random_graph().normalized_adjacency())
    n = adj.shape[0]
    gcn = GCN(adj, in_features=5, widths=(7, 7, 4), static_features=2)
    x, static = th.randn(3, n, 5), th.randn(n, 2)
    # Reference: H^{l+1} = ReLU(B_hat H^l W^l + b), with H^0 = [x || static] per sample.
    h = th.cat([x, static.expand(3, -1, -1)], dim=-1)
    for layer in gcn.layers:
        h = th.relu(adj @ h @ layer.weight + layer.bias)
    th.testing.assert_close(gcn(x, static), h, rtol=1e-5, atol=1e-6)
    per_sample = th.cat([gcn(x[i : i + 1], static) for i in range(3)])
    th.testing.assert_close(gcn(x, static), per_sample, rtol=1e-5, atol=1e-6)
    # The adjacency is a buffer: saved, moved, never trained.
    assert "adjacency" in gcn.state_dict()
    assert all(p is not gcn.adjacency for p in gcn.parameters())
    with pytest.raises(ValueError, match=f"\\(B, {n}, F\\)"):
        gcn(th.randn(3, n + 1, 5), static)


def test_gcn_uses_no_linear_modules() -> None:
    # SB3's ortho_init re-initialises nn.Linear/nn.Conv2d; the GCN must own its init.
    gcn = GCN(np.eye(4), in_features=3, widths=(8, 8, 4))
    assert not any(isinstance(m, (th.nn.Linear, th.nn.Conv2d)) for m in gcn.modules())


# ------------------------------------------------------------------------------------ show
def test_show_cli_writes_png(tmp_path: Path) -> None:
    g = random_graph()
    g.save(tmp_path / "graph.json")
    assert (
        show_main(["--graph", str(tmp_path / "graph.json"), "--out", str(tmp_path / "a.png")]) == 0
    )
    assert (tmp_path / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # --dataset DIR reads DIR/graph.json; run as a module like a user would.
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "affnav_sb3.graph.show",
            "--dataset",
            str(tmp_path),
            "--out",
            str(tmp_path / "b.png"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    assert "5 manipulations" in out.stdout
    assert (tmp_path / "b.png").stat().st_size > 1000


def test_show_cli_reports_missing_graph(tmp_path: Path, capsys) -> None:
    assert show_main(["--dataset", str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: no graph file at {tmp_path}")


@pytest.mark.parametrize(
    "text, message",
    [
        ("{not json", "is not valid JSON"),
        ("[1, 2]", "not an OMG graph: a JSON list"),
        ('{"tools": ["A"]}', "not an OMG graph: no manipulations, targets"),
        ({"format": "other"}, "not an OMG graph: format is 'other'"),
        ({"version": 99}, "graph format version 99 is newer than this code"),
    ],
)
def test_show_cli_reports_malformed_graph(tmp_path: Path, capsys, text, message: str):
    # A dict: a whole graph with that change, so that only the format or version is wrong.
    if isinstance(text, dict):
        text = json.dumps({**random_graph().to_dict(), **text})
    (tmp_path / "g.json").write_text(text)
    assert show_main(["--graph", str(tmp_path / "g.json"), "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "OMGraph.save" in err
    assert not (tmp_path / "x.png").exists()


def test_show_cli_reports_unwritable_out(tmp_path: Path, capsys) -> None:
    random_graph().save(tmp_path / "graph.json")
    (tmp_path / "a_file").write_text("")
    for out, message in ((tmp_path / "a_file" / "x.png", "cannot create"), (tmp_path, "folder")):
        assert show_main(["--dataset", str(tmp_path), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--out {out}" in err and message in err


def test_show_cli_title_reaches_the_figure(tmp_path: Path, monkeypatch) -> None:
    from matplotlib.axes import Axes

    titles: list[str] = []
    set_title = Axes.set_title

    def spy(self, label, *args, **kwargs):
        titles.append(label)
        return set_title(self, label, *args, **kwargs)

    monkeypatch.setattr(Axes, "set_title", spy)
    tiny_graph().save(tmp_path / "graph.json")
    argv = ["--graph", str(tmp_path / "graph.json"), "--out", str(tmp_path / "a.png")]
    assert show_main(argv) == 0
    # Without --title: the node and edge counts (Heat-Microwave, Heat-Toaster, Toaster-Bread).
    assert titles == ["Object-to-Manipulation Graph: 5 nodes, 3 edges"]
    assert show_main([*argv, "--title", "My kitchen OMG"]) == 0
    assert titles[1:] == ["My kitchen OMG"]
