from __future__ import annotations

import gzip
import sys
import warnings

import numpy as np
import pytest

from affnav_sb3.perception.embeddings import (
    MANIPULATION_VERBS,
    UnknownWordError,
    WordVectors,
    load_word_vectors,
    required_vocabulary,
    split_words,
)


@pytest.fixture(scope="module")
def shipped() -> WordVectors:
    return load_word_vectors()


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


@pytest.mark.parametrize(
    ("name", "words"),
    [
        ("StoveBurner", ["stove", "burner"]),
        ("CD", ["cd"]),
        ("BasketBall", ["basket", "ball"]),
        ("TVStand", ["tv", "stand"]),
        ("ToiletPaperHanger", ["toilet", "paper", "hanger"]),
        ("AppleSliced", ["apple", "sliced"]),
        ("Apple", ["apple"]),
        ("heat bread", ["heat", "bread"]),
        ("put_Apple", ["put", "apple"]),
        ("FloorPlan201", ["floor", "plan", "201"]),
    ],
)
def test_split_words(name: str, words: list[str]) -> None:
    assert split_words(name) == words


def test_shipped_table_has_every_required_word(shipped: WordVectors) -> None:
    # required_vocabulary() reads the world catalogue when it exists, so this fails (and asks for
    # scripts/make_word_vectors.py to be rerun) when a new object type brings a new word.
    missing = [w for w in required_vocabulary() if w not in shipped]
    assert not missing, f"rerun scripts/make_word_vectors.py; missing {missing}"
    for verb in MANIPULATION_VERBS:
        assert verb in shipped


def test_shipped_table_shape_and_metadata(shipped: WordVectors) -> None:
    assert shipped.dim == 384
    assert shipped.meta["model"] == "sentence-transformers/all-MiniLM-L6-v2"
    assert shipped.meta["dim"] == "384"
    assert shipped.word("bread").dtype == np.float32


def test_vectors_are_unit_norm(shipped: WordVectors) -> None:
    norms = np.array([np.linalg.norm(shipped.word(w)) for w in shipped.words])
    np.testing.assert_allclose(norms, 1.0, atol=1e-5)


def test_phrase_is_mean_of_words(shipped: WordVectors) -> None:
    expected = (shipped.word("heat") + shipped.word("bread")) / 2
    np.testing.assert_allclose(shipped.phrase("heat bread"), expected, rtol=1e-6, atol=1e-7)
    stove = (shipped.word("stove") + shipped.word("burner")) / 2
    np.testing.assert_allclose(shipped.type_vector("StoveBurner"), stove, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(shipped.phrase("Bread"), shipped.word("bread"))


def test_lookup_is_case_insensitive_and_returns_copies(shipped: WordVectors) -> None:
    assert "Bread" in shipped and "bread" in shipped and 3 not in shipped
    v = shipped.word("Bread")
    v[:] = 0
    assert np.linalg.norm(shipped.word("bread")) > 0.99


def test_unknown_word_in_shipped_table_raises_with_suggestions(shipped: WordVectors) -> None:
    with pytest.raises(KeyError, match="toastr.*toaster"):
        shipped.word("toastr")
    with pytest.raises(KeyError, match="zzyzx"):
        shipped.type_vector("ZzyzxLamp")


@pytest.mark.parametrize("name", ["Oven", "Pizza", "PizzaOven"])
def test_unknown_word_names_the_ways_to_supply_vectors(shipped: WordVectors, name: str) -> None:
    with pytest.raises(UnknownWordError) as err:
        shipped.phrases(["Heat", name, "Bread"])
    text = str(err.value)
    assert text.startswith("no word vector for 'oven'" if "Oven" in name else "no word vector")
    assert "'pizza'" in text or name == "Oven"
    assert "\n" not in text and not text.startswith("'")  # one line, not a quoted KeyError repr
    for option in ("load_word_vectors(GLOVE_TXT)", "WordVectors.from_mapping({word: vector})",
                   "WordVectors.from_array(words, array)", "from_sentence_transformer(words)",
                   ".extended("):  # fmt: skip
        assert option in text
    assert isinstance(err.value, KeyError)  # what callers caught before


def test_own_vocabulary_from_mapping_and_array(shipped: WordVectors) -> None:
    oven, pizza = np.eye(384, dtype=np.float32)[:2]
    mine = WordVectors.from_mapping({"Oven": oven, "pizza": pizza, "StoveBurner": pizza})
    assert mine.strict and mine.dim == 384 and "oven" in mine
    np.testing.assert_array_equal(mine.phrase("PizzaOven"), (oven + pizza) / 2)
    # A whole name in the table is used as it is, not split into words.
    np.testing.assert_array_equal(mine.phrase("StoveBurner"), pizza)
    same = WordVectors.from_array(["oven", "pizza"], np.stack([oven, pizza]))
    np.testing.assert_array_equal(same.word("Pizza"), pizza)
    both = shipped.extended(mine)
    assert len(both) == len(shipped) + 3  # oven, pizza and stoveburner are new; none lost
    np.testing.assert_array_equal(both.phrase("Pizza"), pizza)
    np.testing.assert_array_equal(both.word("bread"), shipped.word("bread"))
    assert both.phrases(["Heat", "Oven"]).shape == (2, 384)
    with pytest.raises(ValueError, match="384-d .* 3-d"):
        shipped.extended({"oven": [1.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="one length"):
        WordVectors.from_mapping({"a": [1.0, 0.0], "b": [1.0]})
    with pytest.raises(ValueError, match="finite"):
        WordVectors.from_array(["a"], [[np.nan, 1.0]])
    with pytest.raises(ValueError, match="one row per word"):
        WordVectors.from_array(["a", "b"], [[1.0, 0.0]])


class _FakeEncoder:
    """Stands in for a loaded sentence-transformers model (no model here can be downloaded)."""

    def __init__(self) -> None:
        self.calls: list[list[str]] = []

    def encode(self, sentences: list[str], convert_to_numpy: bool = True) -> np.ndarray:
        self.calls.append(list(sentences))
        return np.array([[len(s), 1.0, 0.0] for s in sentences], dtype=np.float32)


def test_from_sentence_transformer_with_a_loaded_model() -> None:
    model = _FakeEncoder()
    wv = WordVectors.from_sentence_transformer(["Oven", "pizza", "oven"], model=model)
    assert wv.words == ["oven", "pizza"] and model.calls == [["oven"], ["pizza"]]  # one per call
    np.testing.assert_allclose(wv.word("pizza"), np.array([5.0, 1.0, 0.0]) / np.sqrt(26))
    np.testing.assert_allclose(np.linalg.norm(wv.phrases(["Oven", "Pizza"]), axis=1), 1.0)


def test_from_sentence_transformer_without_the_package(monkeypatch) -> None:
    # Hidden even where it is installed: None in sys.modules makes its import fail.
    monkeypatch.setitem(sys.modules, "sentence_transformers", None)
    with pytest.raises(ImportError, match="pip install sentence-transformers.*from_mapping"):
        WordVectors.from_sentence_transformer(["oven"])


def test_semantic_sanity(shipped: WordVectors) -> None:
    # Pairs checked by hand with a wide margin (about 0.57 vs 0.25, 0.65 vs 0.25). Note that
    # (apple, tomato) is NOT a safe pair for MiniLM: "apple" sits near "laptop" (the company).
    def cos(a: str, b: str) -> float:
        return cosine(shipped.word(a), shipped.word(b))

    assert cos("bread", "toaster") > cos("bread", "laptop") + 0.2
    assert cos("sink", "faucet") > cos("sink", "pillow") + 0.2


def test_glove_text_file(tmp_path) -> None:
    path = tmp_path / "tiny.6d.txt"
    path.write_text(
        "bread 1 0 0 0 0 0\ntoaster 0 2 0 0 0 0\nheat 0 0 0 3 4 0\n\n",
        encoding="utf-8",
    )
    wv = load_word_vectors(path)
    assert wv.dim == 6 and len(wv) == 3
    np.testing.assert_allclose(wv.word("toaster"), [0, 1, 0, 0, 0, 0])  # normalised by default
    np.testing.assert_allclose(wv.phrase("heat bread"), [0.5, 0, 0, 0.3, 0.4, 0])
    raw = load_word_vectors(path, normalize=False)
    np.testing.assert_allclose(raw.word("heat"), [0, 0, 0, 3, 4, 0])


def test_glove_unknown_words_are_zero_with_one_warning(tmp_path) -> None:
    path = tmp_path / "tiny.txt"
    path.write_text("bread 1 0 0\n", encoding="utf-8")
    wv = load_word_vectors(path)
    with pytest.warns(UserWarning, match="toaster"):
        vec = wv.type_vector("Toaster")
    np.testing.assert_array_equal(vec, np.zeros(3))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the one warning covers every later unknown word
        wv.word("microwave")
        wv.word("toaster")
    assert wv.missing == {"toaster", "microwave"}
    np.testing.assert_allclose(wv.phrase("bread toaster"), [0.5, 0, 0])


def test_word2vec_header_and_gzip(tmp_path) -> None:
    path = tmp_path / "vec.txt.gz"
    with gzip.open(path, "wt", encoding="utf-8") as f:
        f.write("2 4\nbread 1 0 0 0\nnew york 0 1 0 0\n")
    wv = load_word_vectors(path)
    assert wv.dim == 4 and wv.words == ["bread", "new york"]


def test_malformed_glove_file_names_the_line(tmp_path) -> None:
    path = tmp_path / "bad.txt"
    path.write_text("bread 1 0 0\ntoaster 1 x 0\n", encoding="utf-8")
    with pytest.raises(ValueError, match="bad.txt:2"):
        load_word_vectors(path)


def _script(name: str):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_make_word_vectors_writes_out_and_checks_it(tmp_path, monkeypatch, capsys) -> None:
    script = _script("make_word_vectors")

    def embed(words: list[str]) -> tuple[np.ndarray, dict[str, str]]:
        # Stands in for MiniLM (nothing can be downloaded here): word k is the k-th unit vector.
        return np.eye(len(words), dtype=np.float32), {"model": "eye", "dim": str(len(words))}

    monkeypatch.setattr(script, "embed", embed)
    monkeypatch.setattr(sys, "path", [*sys.path])  # main puts the checkout on it
    # Were --out ignored, the table would land here (the default), not on the shipped one.
    monkeypatch.setattr(script, "DEFAULT_OUT", tmp_path / "default.npz")
    out = tmp_path / "mine" / "table.npz"
    assert script.main(["--out", str(out)]) == 0
    assert not (tmp_path / "default.npz").exists()
    table = load_word_vectors(out)
    words = required_vocabulary()
    assert table.words == words and table.meta["model"] == "eye"
    np.testing.assert_array_equal(table.word(words[1]), np.eye(len(words))[1])
    assert f"wrote {out}: {len(words)} words x {len(words)}" in capsys.readouterr().out
    # --check compares without writing: 0 on the unchanged table...
    before = out.read_bytes()
    assert script.main(["--out", str(out), "--check"]) == 0
    assert out.read_bytes() == before
    assert "max abs difference 0.00e+00" in capsys.readouterr().out
    # ... 1 once a vector is edited (by 0.5 > its 1e-4 tolerance), or a word is dropped.
    edited = np.eye(len(words), dtype=np.float32)
    edited[0, 0] = 0.5
    script.write_table(out, words, edited, {"model": "eye"})
    assert script.main(["--out", str(out), "--check"]) == 1
    assert "max abs difference 5.00e-01" in capsys.readouterr().out
    script.write_table(out, words[1:], edited[1:], {"model": "eye"})
    assert script.main(["--out", str(out), "--check"]) == 1
    assert f"vocabulary differs: ['{words[0]}']" in capsys.readouterr().out


@pytest.mark.parametrize(
    "out",
    ["{p}/missing.npz", "{p}/missing/table.npz", "{p}"],
    ids=["no file", "no folder", "a folder"],
)
def test_make_word_vectors_check_without_a_table_is_one_line(out, tmp_path, monkeypatch) -> None:
    script = _script("make_word_vectors")

    def embed(words: list[str]) -> tuple[np.ndarray, dict[str, str]]:
        raise AssertionError("the model embedded the words")

    monkeypatch.setattr(script, "embed", embed)
    monkeypatch.setattr(sys, "path", [*sys.path])  # main puts the checkout on it
    out = out.format(p=tmp_path)
    with pytest.raises(SystemExit) as e:
        script.main(["--out", out, "--check"])
    assert e.value.code == f"error: --check: no table at {out} to compare with; run without --check"
    assert not any(tmp_path.iterdir())  # nothing written
