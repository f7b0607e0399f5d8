from __future__ import annotations

import io

import pytest

from sim.cache import Cache, atomic_write_bytes
from sim.splits import SPLITS, SplitError, building_seed, resolve_buildings, split_of_seed


def test_splits_disjoint():
    names = list(SPLITS)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not set(SPLITS[a]) & set(SPLITS[b])


def test_resolve():
    r = resolve_buildings("test", 3)
    assert [x.seed for x in r] == [building_seed("test", i) for i in range(3)]
    assert split_of_seed(r[0].seed) == "test"
    s = resolve_buildings("seeds:300000-300004", 10, for_eval=True)
    assert [x.seed for x in s] == list(range(300000, 300005))


def test_test_is_fifty_buildings_nobody_tuned_to_and_val_twenty():
    """Test draws over seeds 200010-200059; the ten that were test while the suite was built
    (200000-200009) are no test buildings any more, but stay addressable for evaluation."""
    from sim.episodes import DEFAULT_BUILDINGS

    test = [r.seed for r in resolve_buildings("test", DEFAULT_BUILDINGS["test"], for_eval=True)]
    assert test == list(range(200010, 200060))
    assert [r.seed for r in resolve_buildings("val", DEFAULT_BUILDINGS["val"], for_eval=True)] == \
        list(range(100000, 100020))
    old = resolve_buildings("seeds:200000-200009", 10, for_eval=True)
    assert [r.seed for r in old] == list(range(200000, 200010))
    assert {split_of_seed(r.seed) for r in old} == {"seeds"} and split_of_seed(200010) == "test"


@pytest.mark.parametrize("spec", ["seeds:5-20", "seeds:99999-100005", "train"])
def test_train_overlap_refused_for_eval(spec):
    with pytest.raises(SplitError, match="train"):
        resolve_buildings(spec, 2, for_eval=True)


@pytest.mark.parametrize("spec", ["tset", "seeds:9-3", "seeds:a-b"])
def test_bad_split(spec):
    with pytest.raises(SplitError, match="seed|split"):
        resolve_buildings(spec, 1)


def test_cache_roundtrip_and_corruption(tmp_path):
    c = Cache(tmp_path)
    built = []

    def build():
        built.append(1)
        return b"payload-" + bytes(range(50))

    ident = (lambda b: b, lambda b: b)
    a = c.get_or_build("x.bin", build, *ident)
    b = c.get_or_build("x.bin", build, *ident)
    assert a == b and len(built) == 1
    p = tmp_path / "x.bin"
    raw = p.read_bytes()
    for bad in (raw[:-5], raw[:-1] + b"\x00", b"", raw.replace(b"payload", b"paYload")):
        p.write_bytes(bad)
        assert c.read("x.bin") is None and not p.exists()
        assert c.get_or_build("x.bin", build, *ident) == a
    assert len(built) == 5
    # a payload that passes the checksum but fails to load is rebuilt too
    def bad_load(_):
        raise ValueError("nope")

    assert c.get_or_build("x.bin", build, lambda b: b, bad_load) == a


def test_an_array_entry_is_memory_mapped_checked_and_rebuilt_when_corrupt(tmp_path):
    import numpy as np

    c = Cache(tmp_path)
    want = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    built = []

    def build():
        built.append(1)
        return want.copy()

    def check(a):
        if a.shape != want.shape:
            raise ValueError("shape")

    first = c.get_or_build_array("r.npy", build, check)
    hit = c.get_or_build_array("r.npy", build, check)
    assert isinstance(hit, np.memmap) and not hit.flags.writeable and len(built) == 1
    np.testing.assert_array_equal(first, want)
    np.testing.assert_array_equal(hit, want)
    # the same file format as before: a plain np.save payload behind the checksummed header
    assert np.load(io.BytesIO(c.read("r.npy"))).tolist() == want.tolist()
    p = tmp_path / "r.npy"
    raw = p.read_bytes()
    for bad in (raw[:-5], raw[:-1] + b"\x07", b""):
        p.write_bytes(bad)
        assert c.read_array("r.npy") is None and not p.exists()
        np.testing.assert_array_equal(c.get_or_build_array("r.npy", build, check), want)
    assert len(built) == 4
    # a checksummed array that does not fit what the caller expects is rebuilt too
    buf = io.BytesIO()
    np.save(buf, want[:2])
    c.write("r.npy", buf.getvalue())
    np.testing.assert_array_equal(c.get_or_build_array("r.npy", build, check), want)
    assert len(built) == 5 and c.read_array("r.npy").shape == want.shape


def test_atomic_write_leaves_no_temp(tmp_path):
    atomic_write_bytes(tmp_path / "f", b"abc")
    assert [p.name for p in tmp_path.iterdir()] == ["f"]


def test_evictable_entries_keep_to_their_budget_least_recently_used_first(tmp_path):
    """Five 1 kB evictable entries in a 2.5 kB budget: the two most recently used stay (a hit
    counts as a use), a plain entry is never evicted, and an evicted entry is rebuilt."""
    import os

    from sim.cache import LRU_DIR

    c = Cache(tmp_path, lru_bytes=2500)
    built = []

    def entry(name):
        def build():
            built.append(name)
            return name.encode() * (1000 // len(name))
        return c.get_or_build(name, build, lambda b: b, lambda b: b, evictable=True)

    c.get_or_build("plain", lambda: b"x" * 5000, lambda b: b, lambda b: b)
    for k, name in enumerate(["a0", "b1", "c2"]):
        entry(name)  # then given distinct old times in the order written, whatever the clock
        os.utime(tmp_path / LRU_DIR / name, ns=(10**18 + k, 10**18 + k))
    assert sorted(p.name for p in (tmp_path / LRU_DIR).iterdir()) == ["b1", "c2"]
    entry("b1")  # a hit: b1 is now the most recently used
    assert built == ["a0", "b1", "c2"]
    entry("d3")
    assert sorted(p.name for p in (tmp_path / LRU_DIR).iterdir()) == ["b1", "d3"]
    assert (tmp_path / "plain").exists()
    entry("a0")  # evicted before: rebuilt, and the same bytes
    assert built == ["a0", "b1", "c2", "d3", "a0"] and entry("a0") == b"a0" * 500


@pytest.mark.parametrize("raw", ["0", "-1", "lots", "nan", "1e7"])
def test_a_bad_lru_budget_is_one_line_naming_it(raw, monkeypatch):
    from sim.cache import LRU_ENV_VAR, CacheError

    monkeypatch.setenv(LRU_ENV_VAR, raw)
    with pytest.raises(CacheError, match=LRU_ENV_VAR) as e:
        Cache()
    assert "\n" not in str(e.value)
