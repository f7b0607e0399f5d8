"""Which policy a run or a sweep over image counts serves (issue 45): never a model of the other
setting family, and a model trained for another count is named, not used silently."""

from __future__ import annotations

import json
import shutil

import pytest

from compare.run import RunConfig, run
from compare.sweep import SweepError, sweep
from compare.sweep.common import _resolve

TEST0 = "seeds:200000-200000"


def _subset(smoke, ck, names):
    ck.mkdir(parents=True)
    for n in names:
        for ext in (".pt", ".json"):
            shutil.copy(smoke / f"{n}{ext}", ck / f"{n}{ext}")
    return ck


def test_a_sweep_lists_the_checkpoint_of_every_count_and_refuses_the_other_family(tmp_path,
                                                                                  smoke_checkpoints):
    ck = _subset(smoke_checkpoints, tmp_path / "ck", ("policy-ours", "policy-ours@40-from-env"))
    cfg = _resolve("path-following", "5,40,160", None, None, TEST0, 1, 0, "ours,open-loop", ck)[0]
    assert [e["name"] for e in cfg.served["ours"]] == ["policy-ours@40-from-env"] * 3
    assert [e["setting"] for e in cfg.served["ours"]] == ["5-from-env", "40-from-env", "160-from-env"]
    assert cfg.served["ours"][0]["trained_on"] == {"family": "env", "counts": [40, 40]}
    assert "open-loop" not in cfg.served
    for ext in (".pt", ".json"):
        shutil.copy(smoke_checkpoints / f"policy-ours@env{ext}", ck / f"policy-ours@env{ext}")
    cfg = _resolve("path-following", "5,40", None, None, TEST0, 1, 0, "ours", ck)[0]
    assert [e["name"] for e in cfg.served["ours"]] == ["policy-ours@env"] * 2

    # a model of the path family under an environment model's name: refused before anything runs
    card = json.loads((ck / "policy-ours@env.json").read_text())
    card["seeds"]["reference_setting"] = "all-from-path"
    (ck / "policy-ours@env.json").write_text(json.dumps(card))
    out = tmp_path / "sweep"
    with pytest.raises(SweepError, match="trained on all-from-path path images") as e:
        sweep("path-following", images="20,40", methods="ours", split=TEST0, episodes=1, out=out,
              checkpoints=ck, progress=False)
    assert "\n" not in str(e.value) and "images = 20" in str(e.value)
    assert not out.exists()


def test_a_run_with_a_model_trained_for_another_count_says_so_and_records_it(tmp_path, smoke_checkpoints,
                                                                             capsys):
    ck = _subset(smoke_checkpoints, tmp_path / "ck", ("policy-ours", "policy-ours@40-from-env"))
    cfg = RunConfig(setting="20-from-env", methods=("ours", "open-loop"), episodes=1, split=TEST0,
                    checkpoints=str(ck))
    run(cfg, tmp_path / "run", progress=False)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("run:")]
    assert err == ["run: ours: ours at 20-from-env runs policy-ours@40-from-env, trained on 40-from-env"]
    conf = json.loads((tmp_path / "run" / "config.json").read_text())
    served = conf["checkpoint_served"]
    assert set(served) == {"ours"} and served["ours"]["checkpoint"] == "policy-ours@40-from-env"
    assert served["ours"]["trained_on"] == {"family": "env", "counts": [40, 40]}
    assert "policy-ours" not in conf["checkpoints"]  # never the all-from-path model
    run(RunConfig(setting="40-from-env", methods=("ours",), episodes=1, split=TEST0, checkpoints=str(ck)),
        tmp_path / "run40", progress=False)
    assert not [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("run:")]


@pytest.mark.slow
def test_the_family_check_pairs_the_family_model_with_the_per_count_one(tmp_path, smoke_checkpoints):
    from compare.families import COUNTS, check, table

    doc = check(TEST0, 1, tmp_path / "check", checkpoints=smoke_checkpoints, progress=False)
    rows = [r for r in doc["rows"] if r["kind"] == "ours"]  # the smoke set has no gru/nn @40-from-env
    assert [r["images"] for r in rows] == list(COUNTS)
    assert {r["family"]["checkpoint"] for r in rows} == {"policy-ours@env"}
    assert {r["per_count"]["checkpoint"] for r in rows} == {"policy-ours@40-from-env"}
    for r in rows:
        d = r["family_minus_per_count"]["difference"]
        assert d == pytest.approx(r["family"]["success"] - r["per_count"]["success"])
        assert r["targets"]["at_least_per_count"] == (d >= 0)
    assert "within_2_points_at_40" in rows[COUNTS.index(40)]["targets"]
    assert table(doc).count("\n") == len(doc["rows"]) + 1
    sel = tmp_path / "check" / "ck-family"
    assert not (sel / "selection.json").exists() and not (sel / "policy-ours@40-from-env.json").exists()
