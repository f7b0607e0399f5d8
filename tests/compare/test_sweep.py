"""`compare sweep`: schema, nested axes, crossover, figures, determinism, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from compare.commands.common import Parser, UsageError
from compare.commands.sweep import add_arguments
from compare.commands.sweep import run as cmd
from compare.sweep import SweepError, crossover, sweep, sweep_crossovers
from sim.cache import Cache

SPLIT = "seeds:200000-200000"  # test building 0 (sim.splits.building_seed("test", 0))
KEYS = {"sweep", "axis", "values", "metric", "methods", "ci95", "crossover", "diagnostics", "config",
        "versions", "git_commit", "seeds", "skipped", "bootstrap"}


def _check_doc(doc: dict, out, n_values: int) -> None:
    assert KEYS <= set(doc)
    assert doc["bootstrap"] == {"unit": "building", "resamples": 2000,
                                "buildings": len(doc["seeds"]["buildings"])}
    assert len(doc["values"]) == n_values
    for m, ys in doc["methods"].items():
        assert len(ys) == n_values and len(doc["ci95"][m]) == n_values
        for y, ci in zip(ys, doc["ci95"][m], strict=True):
            assert (y is None) == (ci is None)
            if y is not None:
                assert 0.0 <= y <= 1.0 and ci[0] <= y + 1e-9 and y - 1e-9 <= ci[1]
    for counters in doc["diagnostics"].values():
        assert all(len(v) == n_values for v in counters.values())
    c = doc["crossover"]
    assert {"classical_vs_learned", "reference", "challenger"} <= set(c)
    assert c["classical_vs_learned"] == "not reached" or c["classical_vs_learned"] in doc["values"]
    assert json.loads((out / "sweep.json").read_text()) == doc
    for ext in ("png", "pdf"):
        assert (out / "figures" / f"{doc['sweep']}.{ext}").stat().st_size > 1000


# ----------------------------------------------------------------------------- bad input
BAD = [
    ("bogus", {}),
    ("mapping", {"images": "0,5"}),
    ("mapping", {"images": "5,x"}),
    ("mapping", {"images": "5,7.5"}),
    ("mapping", {"images": ""}),
    ("mapping", {"images": "5,5"}),
    ("path-following", {"images": "5,10", "p_fail": "0.1,0.2"}),
    ("path-following", {"p_fail": "0.1,0.2", "texture_richness": "0,1"}),
    ("path-following", {"p_fail": "0.5,1.5"}),
    ("path-following", {"texture_richness": "-0.5,1"}),
    ("path-following", {"texture_richness": "0,1", "texture_repetition": "0,1"}),
    ("path-following", {"texture_repetition": "0.5,2"}),
    ("mapping", {"texture_repetition": "0.5"}),
    ("mapping", {"p_fail": "0.1"}),
    ("mapping", {"split": "train"}),
    ("mapping", {"methods": "learned,magic"}),
    ("path-following", {"methods": "teleport"}),
    ("planning", {"episodes": 0}),
    ("mapping", {"sensing": "noisy"}),
    ("mapping", {"actuation": "drift"}),
    ("path-following", {"actuation": "skid"}),
]


@pytest.mark.parametrize(("kind", "kw"), BAD)
def test_bad_input_raises_one_line_and_writes_nothing(tmp_path, kind, kw):
    out = tmp_path / "out"
    with pytest.raises(SweepError) as e:
        sweep(kind, out=out, progress=False, **{"split": SPLIT, **kw})
    msg = str(e.value)
    assert msg and "\n" not in msg
    assert not out.exists()


def test_cli_options_reach_the_same_checks(tmp_path):
    p = Parser(prog="compare sweep")
    add_arguments(p)
    out = tmp_path / "out"
    for argv in (["mapping", "--images", "0,5"], ["mapping", "--episodes", "two"],
                 ["path-following", "--p-fail", "0.1,2"], ["nope"]):
        args = p.parse_args([*argv, "--split", SPLIT, "--out", str(out)])
        with pytest.raises((UsageError, SweepError), match=r"^[^\n]+$"):  # the CLI: exit 2, one line
            cmd(args)
    assert not out.exists()


def test_corrupt_checkpoint_is_refused(tmp_path):
    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / "mapper-free-space.json").write_text("{not json")
    (ck / "mapper-free-space.pt").write_bytes(b"garbage")
    with pytest.raises(SweepError, match=r"^checkpoint [^\n]*mapper-free-space[^\n]*$"):
        sweep("mapping", images="5", split=SPLIT, episodes=1, out=tmp_path / "out", checkpoints=ck,
              progress=False)
    assert not (tmp_path / "out").exists()


def test_crossover_is_the_first_value_where_classical_catches_up():
    vals = [5, 10, 20]
    c = crossover(vals, {"learned": [0.5, 0.6, 0.7], "classical": [0.1, 0.6, 0.9]}, "learned", "classical")
    assert c["classical_vs_learned"] == 10 and c["reference"] == "learned" and c["challenger"] == "classical"
    c = crossover(vals, {"learned": [0.5, None, 0.7], "classical": [0.1, 0.9, 0.2]}, "learned", "classical")
    assert c["classical_vs_learned"] == "not reached" and c["compared"] == [5, 20]


# ----------------------------------------------------------------------------- the sweeps
def test_missing_checkpoint_gives_nulls_and_a_reason(tmp_path, world, cache_dir, capsys):
    doc = sweep("planning", images="5,10", methods="learned,gt-map", split=SPLIT, episodes=2,
                out=tmp_path / "out", cache=Cache(cache_dir), checkpoints=tmp_path / "none", progress=False)
    _check_doc(doc, tmp_path / "out", 2)
    assert doc["methods"]["learned"] == [None, None]
    assert "mapper-planner" in doc["skipped"]["learned"]
    assert doc["methods"]["gt-map"] == [1.0, 1.0]  # the lattice's optimal plan: the upper bound
    assert doc["crossover"]["classical_vs_learned"] == "not reached"
    assert "learned skipped" in capsys.readouterr().out


@pytest.mark.slow
def test_mapping_sweep_is_deterministic_and_guards_its_directory(tmp_path, use_smoke_checkpoints, cache_dir):
    kw = dict(images="5,10", split=SPLIT, episodes=2, cache=Cache(cache_dir), progress=False)
    a, b = tmp_path / "a", tmp_path / "b"
    doc = sweep("mapping", out=a, **kw)
    _check_doc(doc, a, 2)
    assert doc["axis"] == "images" and doc["values"] == [5, 10] and doc["metric"] == "free_space_ap"
    assert set(doc["methods"]) == {"learned", "classical", "classical-rgbd"} and not doc["skipped"]
    assert all(y is not None for ys in doc["methods"].values() for y in ys)
    assert set(doc["diagnostics"]["classical"]) >= {"points", "map_failures"}
    assert doc["config"]["checkpoints"]["learned"]["sha256"]
    sweep("mapping", out=b, **kw)
    assert (a / "sweep.json").read_bytes() == (b / "sweep.json").read_bytes()  # same seed, same bytes
    before = (a / "sweep.json").read_bytes()
    with pytest.raises(SweepError, match="different sweep"):
        sweep("mapping", out=a, **{**kw, "images": "5,20"})
    assert (a / "sweep.json").read_bytes() == before
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "notes.txt").write_text("mine")
    with pytest.raises(SweepError, match="not a sweep"):
        sweep("mapping", out=tmp_path / "c", **kw)


def test_a_realistic_sweep_senses_its_registered_images_and_says_so(tmp_path, cache_dir):
    """The mapping sweep under ``realistic`` sensing maps from noisy, jittered registered images:
    another score than ``ideal`` on the same episodes, and its config records the sensing (an
    ``ideal`` sweep's config is as before)."""
    kw = dict(images="20", split=SPLIT, episodes=1, cache=Cache(cache_dir), progress=False,
              methods="classical")
    ideal = sweep("mapping", out=tmp_path / "i", **kw)
    real = sweep("mapping", out=tmp_path / "r", sensing="realistic", **kw)
    assert "sensing" not in ideal["config"] and real["config"]["sensing"] == "realistic"
    assert real["methods"]["classical"][0] is not None
    assert real["diagnostics"]["classical"]["points"] != ideal["diagnostics"]["classical"]["points"]


@pytest.mark.slow
def test_planning_sweep(tmp_path, use_smoke_checkpoints, cache_dir):
    doc = sweep("planning", images="5,10", split=SPLIT, episodes=2, out=tmp_path, cache=Cache(cache_dir),
                progress=False)
    _check_doc(doc, tmp_path, 2)
    assert doc["methods"]["gt-map"] == [1.0, 1.0]
    assert set(doc["methods"]) == {"learned", "learned-paper", "classical", "classical-rgbd", "gt-map"}
    assert doc["crossover"]["reference"] == "learned" and doc["crossover"]["challenger"] == "classical"
    for m in ("learned", "learned-paper", "classical", "classical-rgbd"):
        fails = doc["diagnostics"][m]["plan_failures"]
        assert all(0 <= f <= 2 for f in fails)
        reasons = [k for k in doc["diagnostics"][m] if k.startswith("reason: ")]
        assert sum(doc["diagnostics"][m][k][0] for k in reasons) == fails[0]
        assert not [k for k in reasons if "needs depth" in k], reasons  # the depth planner gets its depth


@pytest.mark.slow
def test_localization_sweep_and_maps(tmp_path, use_smoke_checkpoints, cache_dir):
    doc = sweep("localization", images="5,10", split=SPLIT, episodes=1, out=tmp_path, cache=Cache(cache_dir),
                progress=False)
    _check_doc(doc, tmp_path, 2)
    assert set(doc["methods"]) == {"learned", "sift"} and doc["crossover"]["challenger"] == "sift"
    z = np.load(tmp_path / "localization_maps.npz")
    assert {"quality", "extent", "ref_poses", "contribution", "building_seed"} <= set(z.files)
    q, c = z["quality"], z["contribution"]
    assert q.shape[0] == 4 and c.shape == (10, *q.shape[1:]) and z["ref_poses"].shape == (10, 3)
    assert int(z["building_seed"]) == 200000 and z["extent"].shape == (4,)
    valid = np.isfinite(q[0])
    assert valid.any() and np.isfinite(q[:, valid]).all()
    np.testing.assert_allclose(c[:, valid].sum(0), 1.0, atol=1e-4)  # weights sum to 1 per node
    assert doc["maps"]["images"] == 10


@pytest.mark.slow
def test_path_following_sweep_over_images(tmp_path, use_smoke_checkpoints, cache_dir):
    doc = sweep("path-following", images="5,10", split=SPLIT, episodes=2, out=tmp_path,
                cache=Cache(cache_dir), progress=False)
    _check_doc(doc, tmp_path, 2)
    assert set(doc["methods"]) == {"ours", "classical", "open-loop"} and not doc["skipped"]
    for v in (5, 10):
        s = json.loads((tmp_path / "runs" / f"images={v}" / "summary.json").read_text())
        assert s["setting"] == f"{v}-from-env"
        assert [doc["methods"][m][doc["values"].index(v)] for m in ("ours", "open-loop")] == [
            pytest.approx(s["methods"][m]["success_rate"]) for m in ("ours", "open-loop")]
    assert doc["crossover"]["reference"] == "ours"
    assert set(doc["diagnostics"]["classical"]) >= {"points", "map_failures"}
    assert doc["checkpoint_per_value"] == {"ours": ["policy-ours@env"] * 2}  # the env family's model
    for v in (5, 10):  # SPL and the mean final distance beside the success rate, as the runs' summaries
        s = json.loads((tmp_path / "runs" / f"images={v}" / "summary.json").read_text())["methods"]["ours"]
        vi = doc["values"].index(v)
        assert doc["spl"]["ours"][vi] == pytest.approx(s["spl"])
        assert doc["mean_distance"]["ours"][vi] == pytest.approx(s["mean_distance"])
    # every pair's crossover with its interval, from the runs' episodes (what sweep_crossovers reads)
    pairs = [(p["a"], p["b"]) for p in doc["crossovers"]["pairs"]]
    assert pairs == [("ours", "classical"), ("ours", "open-loop"), ("classical", "open-loop")]
    assert all(p["sentence"] and len(p["difference"]) == 2 for p in doc["crossovers"]["pairs"])
    assert sweep_crossovers(tmp_path)["pairs"] == doc["crossovers"]["pairs"]


def test_full_system_sweep_over_images_runs_the_full_system_and_its_crossovers(
        tmp_path, use_smoke_checkpoints, cache_dir):
    doc = sweep("full-system", images="5,10", methods="learned+ours,gt-map+open-loop", split=SPLIT,
                episodes=1, out=tmp_path, cache=Cache(cache_dir), progress=False)
    assert doc["sweep"] == "full-system" and doc["values"] == [5, 10] and not doc["skipped"]
    run_cfg = json.loads((tmp_path / "runs" / "images=10" / "config.json").read_text())
    assert run_cfg["config"]["task"] == "full-system" and run_cfg["config"]["setting"] == "10-from-env"
    assert doc["checkpoint_per_value"] == {"learned+ours": ["policy-ours@env"] * 2}  # the env family
    assert [(p["a"], p["b"]) for p in doc["crossovers"]["pairs"]] == [("learned+ours", "gt-map+open-loop")]


def test_path_following_sweep_over_p_fail_and_texture(tmp_path, world, cache_dir):
    doc = sweep("path-following", p_fail="0.0,0.4", methods="open-loop", split=SPLIT, episodes=2,
                out=tmp_path / "p", cache=Cache(cache_dir), progress=False)
    _check_doc(doc, tmp_path / "p", 2)
    assert doc["axis"] == "p_fail" and doc["values"] == [0.0, 0.4] and doc["config"]["images"] == [40]
    assert doc["methods"]["open-loop"][0] == 1.0  # the optimal plan replayed without noise succeeds
    assert (tmp_path / "p" / "runs" / "p_fail=0.4" / "summary.json").exists()
    doc = sweep("path-following", texture_richness="0.5,1", images="40", methods="open-loop", split=SPLIT,
                episodes=1, out=tmp_path / "t", cache=Cache(cache_dir), progress=False)
    assert doc["axis"] == "texture_richness" and doc["values"] == [0.5, 1.0]
    run_cfg = json.loads((tmp_path / "t" / "runs" / "texture_richness=0.5" / "config.json").read_text())
    assert run_cfg["config"]["world"]["building"]["texture_richness"] == 0.5
    doc = sweep("path-following", texture_repetition="0,1", texture_richness="0.5", images="40",
                methods="open-loop", split=SPLIT, episodes=1, out=tmp_path / "r", cache=Cache(cache_dir),
                progress=False)
    assert doc["axis"] == "texture_repetition" and doc["values"] == [0.0, 1.0]
    run_cfg = json.loads((tmp_path / "r" / "runs" / "texture_repetition=1" / "config.json").read_text())
    building = run_cfg["config"]["world"]["building"]
    assert building["texture_repetition"] == 1.0 and building["texture_richness"] == 0.5
