"""``compare tune classical``: the search space, the card and its refusal when it does not match."""

from __future__ import annotations

import json

import pytest

from classical.pipeline import ClassicalConfig
from compare.cli import main
from compare.errors import TuneError
from compare.tune import SPACE, TuneConfig, candidates, load_card, schema, tune, with_values
from sim.config import to_dict


def test_candidates_defaults_first_distinct_and_seeded():
    a, b = candidates(12, 0), candidates(12, 0)
    assert a == b and a[0] == {} and len(a) == 12
    assert len({json.dumps(v, sort_keys=True) for v in a}) == 12
    assert all(v[k] in SPACE[k] for v in a[1:] for k in v)
    assert candidates(12, 1) != a


def test_with_values_sets_nested_fields():
    cfg = with_values({"tracker.min_inliers": 6, "sfm.features.max_features": 4000,
                       "replan.needs_fix": False})
    assert cfg.tracker.min_inliers == 6 and cfg.sfm.features.max_features == 4000 and not cfg.replan.needs_fix
    assert cfg.pnp == ClassicalConfig().pnp
    with pytest.raises(TuneError, match="tracker.no_such_field"):
        with_values({"tracker.no_such_field": 1})


def _card(path, cfg, **over):
    card = {"kind": "classical-config", "schema": schema(), "values": {}, "config": to_dict(cfg)}
    card.update(over)
    path.write_text(json.dumps(card))


def test_card_round_trip_and_refusal(tmp_path):
    assert load_card(tmp_path / "classical.json") is None
    cfg = with_values({"tracker.gate_chi2": 30.0, "tracker.min_inliers": 6})
    _card(tmp_path / "classical.json", cfg)
    assert load_card(tmp_path / "classical.json") == cfg  # tuples (obstacle heights) come back as tuples
    _card(tmp_path / "classical.json", cfg, schema="0123456789abcdef")
    with pytest.raises(TuneError, match="tuned for another ClassicalConfig") as e:
        load_card(tmp_path / "classical.json")
    assert "\n" not in str(e.value)


def test_a_card_from_before_the_neutral_fields_loads_with_their_defaults(tmp_path):
    """A card tuned before ``NEUTRAL_FIELDS`` existed (its config lacks them, its schema is the
    older one) loads with their defaults, the behaviour it was tuned with; a card lacking any
    other field is refused."""
    from compare.tune import NEUTRAL_FIELDS

    cfg = with_values({"tracker.gate_chi2": 30.0})
    old = to_dict(cfg)
    for f in NEUTRAL_FIELDS:
        del old["tracker"][f.split(".")[1]]
    _card(tmp_path / "classical.json", cfg, schema="0123456789abcdef", config=old)
    assert load_card(tmp_path / "classical.json") == cfg
    del old["tracker"]["ratio"]
    _card(tmp_path / "classical.json", cfg, schema="0123456789abcdef", config=old)
    with pytest.raises(TuneError, match="tuned for another ClassicalConfig"):
        load_card(tmp_path / "classical.json")


def test_run_refuses_a_mismatched_card_before_writing(tmp_path, capsys):
    ck = tmp_path / "ck"
    ck.mkdir()
    _card(ck / "classical.json", ClassicalConfig(), schema="0123456789abcdef")
    out = tmp_path / "out"
    rc = main(["run", "--setting", "40-from-env", "--split", "val", "--episodes", "1", "--methods",
               "classical", "--checkpoints", str(ck), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "tuned for another ClassicalConfig" in err[0]
    assert not out.exists()


def test_tune_refuses_anything_but_val():
    with pytest.raises(TuneError, match="outside val"):
        TuneConfig(split="test")
    with pytest.raises(TuneError, match="outside val"):
        TuneConfig(split="seeds:200000-200009", buildings=2)
    with pytest.raises(TuneError, match="budget"):
        TuneConfig(budget=0)


@pytest.mark.slow
def test_tune_writes_a_card_that_run_uses(tmp_path):
    cfg = TuneConfig(budget=2, buildings=1, episodes=1)
    card = tune(cfg, tmp_path / "work", tmp_path / "ck" / "classical.json")
    trials = [json.loads(x) for x in (tmp_path / "work" / "trials.jsonl").read_text().splitlines()]
    assert [t["trial"] for t in trials] == [0, 1] and trials[0]["values"] == {}
    assert card["values"] in (trials[0]["values"], trials[1]["values"]) and card["wall_s"] > 0
    assert card["seeds"]["buildings"] == [100000] and "git_commit" in card
    assert load_card(tmp_path / "ck" / "classical.json") == with_values(card["values"])
    # the search is resumable: nothing left to run, the same card
    again = tune(cfg, tmp_path / "work", tmp_path / "ck" / "classical.json", resume=True)
    assert again["values"] == card["values"]
    with pytest.raises(TuneError, match="--resume"):
        tune(cfg, tmp_path / "work", tmp_path / "ck2.json")


def test_ties_are_broken_by_the_episode_cost_with_the_map_build():
    """Equal success and distance: the cheaper episode wins, its map's build time included (the
    first trial of a map configuration built its maps; later ones loaded them from the cache)."""
    from compare.tune import _rank_key, map_costs

    def trial(i, values, exec_s, map_s, success=0.9):
        m = {"success_rate": success, "mean_distance": 1.0, "executor_s_per_episode": exec_s,
             "map_s_median": map_s}
        return {"trial": i, "values": values, "metrics": m}

    big = {"sfm.features.max_features": 4000}
    trials = [trial(0, {}, 0.6, 1.5), trial(1, big, 0.5, 4.0),
              trial(2, {**big, "tracker.ratio": 0.8}, 0.3, 0.01),
              trial(3, {"tracker.ratio": 0.8}, 0.4, 0.01),
              trial(4, {"tracker.ratio": 0.95}, 0.2, 0.01, 0.8)]
    costs = map_costs(trials)
    assert sorted(costs.values()) == [1.5, 4.0]  # two map configurations, each its first trial's time
    best = min(trials, key=lambda t: _rank_key(t, costs))
    assert best["trial"] == 3  # 0.4 + 1.5 beats 0.3 + 4.0 (trial 2 loaded its maps), and success first
