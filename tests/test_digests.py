"""The digest cache under every dataset check: a file is read once per version, never trusted
after it changes, and a cache that cannot be written costs only speed."""

from __future__ import annotations

import hashlib
import os
import time

import pytest

from affnav_sb3.dataset import store


@pytest.fixture
def reads(tmp_path, monkeypatch):
    """A fresh cache in ``tmp_path``, and the list of files that ``sha256_file`` really read."""
    monkeypatch.setattr(store, "DIGESTS", tmp_path / "cache" / "digests.sqlite")
    monkeypatch.setattr(store, "_DIGEST_DB", {})
    monkeypatch.setattr(store, "_SETTLED_NS", 0)
    seen: list[str] = []
    real = store._read_sha256

    def counting(path):
        seen.append(os.fspath(path))
        return real(path)

    monkeypatch.setattr(store, "_read_sha256", counting)
    return seen


def big_file(path, byte: int = 1):
    path.write_bytes(bytes([byte]) * store.DIGEST_MIN_BYTES)
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_an_unchanged_file_is_read_once(tmp_path, reads):
    f = tmp_path / "table.npy"
    want = big_file(f)
    assert [store.sha256_file(f) for _ in range(3)] == [want] * 3
    assert reads == [str(f)]


def test_a_file_edited_in_place_and_redated_is_read_again(tmp_path, reads):
    f = tmp_path / "table.npy"
    big_file(f)
    store.sha256_file(f)
    st = os.stat(f)
    time.sleep(0.05)  # past the file system's clock tick, so that ctime moves
    with open(f, "r+b") as fh:  # same size, same inode
        fh.write(b"\x00\x00\x00\x00")
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))  # the mtime set back; ctime cannot be
    assert store.sha256_file(f) == hashlib.sha256(f.read_bytes()).hexdigest()
    assert reads == [str(f)] * 2


def test_a_replaced_file_is_read_again(tmp_path, reads):
    f = tmp_path / "table.npy"
    big_file(f)
    store.sha256_file(f)
    want = big_file(tmp_path / "new.npy", byte=2)
    os.replace(tmp_path / "new.npy", f)  # what write_atomic does
    assert store.sha256_file(f) == want
    assert len(reads) == 2


def test_small_and_just_written_files_are_always_read(tmp_path, reads, monkeypatch):
    small = tmp_path / "manifest.json"
    small.write_text("{}")
    store.sha256_file(small)
    store.sha256_file(small)
    assert reads == [str(small)] * 2
    monkeypatch.setattr(store, "_SETTLED_NS", 60 * 10**9)  # written under a minute ago: racy
    f = tmp_path / "table.npy"
    big_file(f)
    store.sha256_file(f)
    store.sha256_file(f)
    assert reads[2:] == [str(f)] * 2


def test_a_cache_that_cannot_be_opened_costs_only_speed(tmp_path, reads, monkeypatch):
    (tmp_path / "blocker").write_text("a file where the cache folder should be")
    monkeypatch.setattr(store, "DIGESTS", tmp_path / "blocker" / "digests.sqlite")
    f = tmp_path / "table.npy"
    want = big_file(f)
    assert [store.sha256_file(f), store.sha256_file(f)] == [want, want]
    assert len(reads) == 2
