from __future__ import annotations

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


def test_atomic_write_leaves_no_temp(tmp_path):
    atomic_write_bytes(tmp_path / "f", b"abc")
    assert [p.name for p in tmp_path.iterdir()] == ["f"]
