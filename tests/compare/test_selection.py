"""Base or fine-tune per setting (issue 40): the rule decided on val runs, the file a checkpoint
directory holds, what ``compare run`` loads under each ``--checkpoint-selection`` and what it
records."""

from __future__ import annotations

import hashlib
import json
import shutil

import pandas as pd
import pytest

from compare.cli import main
from compare.selection import RULE, SETTINGS, SelectionError, decide, table, unserved, write_selection
from learned.catalog import (
    REPO_ROOT,
    SELECTION_FILE,
    base_candidate,
    fine_tune_candidate,
    left_out,
    policy_checkpoint,
    read_selection,
    stale_selection,
)
from learned.checkpoint import CARD_FORMAT, CheckpointError, read_card


def _fake_checkpoint(d, name, weights: bytes):
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{name}.pt").write_bytes(weights)
    card = {"format": CARD_FORMAT, "name": name, "weights": {"sha256": hashlib.sha256(weights).hexdigest()}}
    (d / f"{name}.json").write_text(json.dumps(card))
    return card["weights"]["sha256"]


def _fake_run(d, ck, setting, loaded: dict[str, str], success: dict[str, list[int]], split="val", seed=0):
    """A finished path-following run directory: ``loaded`` {method: checkpoint name}; ``success``
    {method: final distance per episode} (two buildings)."""
    d.mkdir(parents=True)
    cards = {name: {"path": str(ck / name), "sha256": read_card(ck / name)["weights"]["sha256"]}
             for name in loaded.values()}
    conf = {"config": {"setting": setting, "task": "path-following", "methods": list(loaded), "episodes": 4,
                       "split": split, "seed": seed, "checkpoints": str(ck)}, "checkpoints": cards}
    (d / "config.json").write_text(json.dumps(conf))
    rows = [{"method": m, "episode_id": f"{split}/path-following/{i:05d}", "building_seed": 100000 + i // 2,
             "final_distance": fd} for m, fds in success.items() for i, fd in enumerate(fds)]
    pd.DataFrame(rows).to_parquet(d / "episodes.parquet")
    return d


@pytest.fixture
def two_candidates(tmp_path):
    ck = tmp_path / "ck"
    for k in ("gru", "ours"):
        _fake_checkpoint(ck, f"policy-{k}", f"{k} base".encode())
        _fake_checkpoint(ck, f"policy-{k}@10-from-path", f"{k} tuned".encode())
    # gru: base 3/4 reached, fine-tune 1/4; ours: base 2/4, fine-tune 2/4 (a tie)
    tuned = _fake_run(tmp_path / "tuned", ck, "10-from-path",
                      {"gru": "policy-gru@10-from-path", "ours": "policy-ours@10-from-path"},
                      {"gru": [0, 9, 9, 9], "ours": [0, 0, 9, 9]})
    base = _fake_run(tmp_path / "base", ck, "10-from-path", {"gru": "policy-gru", "ours": "policy-ours"},
                     {"gru": [0, 0, 0, 9], "ours": [9, 0, 9, 0]})
    return ck, tuned, base


def test_the_rule_serves_the_fine_tune_unless_the_base_is_ahead_on_val(two_candidates):
    ck, tuned, base = two_candidates
    doc = decide([tuned, base], ck)
    assert doc["rule"] == RULE and doc["split"] == "val"
    gru, ours = doc["choices"]["gru"]["10-from-path"], doc["choices"]["ours"]["10-from-path"]
    assert gru["serve"] == "base" and ours["serve"] == "fine-tune"  # a tie serves the fine-tune
    assert gru["base"]["val_success"] == 0.75 and gru["fine_tune"]["val_success"] == 0.25
    assert gru["fine_tune_minus_base"]["difference"] == pytest.approx(-0.5)
    assert gru["base"]["sha256"] == read_card(ck / "policy-gru")["weights"]["sha256"]
    assert "gru" in table(doc) and "base" in table(doc)


def test_an_env_count_without_its_fine_tune_weighs_the_family_model_against_the_nearest_count(tmp_path):
    ck = tmp_path / "ck"
    for k in ("gru", "ours"):
        _fake_checkpoint(ck, f"policy-{k}@env", f"{k} family".encode())
        _fake_checkpoint(ck, f"policy-{k}@40-from-env", f"{k} 40".encode())
    for n, results in ((20, {"gru": ([0, 0, 9, 9], [0, 9, 9, 9]), "ours": ([0, 9, 9, 9], [0, 9, 9, 9])}),
                       (40, {"gru": ([0, 0, 9, 9], [0, 0, 9, 9]), "ours": ([0, 0, 0, 9], [0, 9, 9, 9])})):
        s = f"{n}-from-env"
        tuned = {k: f"policy-{k}@40-from-env" for k in results}
        first = {k: a for k, (a, _) in results.items()}
        per_count = _fake_run(tmp_path / f"{s}-fine-tune", ck, s, tuned, first)
        family = _fake_run(tmp_path / f"{s}-base", ck, s, {k: f"policy-{k}@env" for k in results},
                           {k: v[1] for k, v in results.items()})
    doc = decide(sorted(tmp_path.glob("*-from-env-*")), ck)
    assert list(doc["choices"]["gru"]) == ["20-from-env", "40-from-env"]
    twenty = doc["choices"]["gru"]["20-from-env"]
    assert twenty["fine_tune"]["name"] == "policy-gru@40-from-env"
    assert twenty["base"]["name"] == "policy-gru@env"
    assert twenty["serve"] == "fine-tune"  # 2/4 against 1/4
    # a tie serves the model trained for the count: the family model at 20, the fine-tune at 40
    assert doc["choices"]["ours"]["20-from-env"]["serve"] == "base"
    assert doc["choices"]["gru"]["40-from-env"]["serve"] == "fine-tune"
    assert doc["choices"]["ours"]["40-from-env"]["serve"] == "fine-tune"
    write_selection(doc, ck)
    assert policy_checkpoint("gru", "20-from-env", ck).name == "policy-gru@40-from-env"
    assert policy_checkpoint("ours", "20-from-env", ck).name == "policy-ours@env"
    assert policy_checkpoint("gru", "80-from-env", ck).name == "policy-gru@env"  # undecided: the family
    assert per_count.exists() and family.exists()


def test_the_file_decides_what_a_setting_loads_and_stale_weights_are_refused(two_candidates):
    ck, tuned, base = two_candidates
    # no file: the fine-tune wherever it exists (what the directory served before)
    assert policy_checkpoint("gru", "10-from-path", ck).name == "policy-gru@10-from-path"
    write_selection(decide([tuned, base], ck), ck)
    assert read_selection(ck)["choices"]["gru"]["10-from-path"]["serve"] == "base"
    assert policy_checkpoint("gru", "10-from-path", ck).name == "policy-gru"
    assert policy_checkpoint("ours", "10-from-path", ck).name == "policy-ours@10-from-path"
    assert policy_checkpoint("gru", "10-from-path", ck, "fine-tune").name == "policy-gru@10-from-path"
    assert policy_checkpoint("ours", "10-from-path", ck, "base").name == "policy-ours"
    assert policy_checkpoint("gru", "5-from-path", ck).name == "policy-gru"  # no fine-tune there
    with pytest.raises(CheckpointError, match="not one of val, fine-tune, base"):
        policy_checkpoint("gru", "10-from-path", ck, "best")
    _fake_checkpoint(ck, "policy-gru@10-from-path", b"retrained")  # retrained after the decision
    with pytest.raises(CheckpointError, match="other weights of policy-gru@10-from-path.*compare select"):
        policy_checkpoint("gru", "10-from-path", ck)
    assert policy_checkpoint("gru", "10-from-path", ck, "fine-tune").name == "policy-gru@10-from-path"
    (ck / SELECTION_FILE).write_text('{"choices": {"gru": {"10-from-path": {"serve": "best"}}}}')
    with pytest.raises(CheckpointError, match="not a selection file"):
        read_selection(ck)


def test_the_start_view_calibration_is_kept_unless_the_served_weights_do_better_without_it_on_val(tmp_path):
    from types import SimpleNamespace

    from compare.methods import calibrated
    from compare.selection import CALIBRATION_RULE
    from learned.catalog import start_view_calibration
    from sim.calibration import CalibratedExecutor

    ck = tmp_path / "ck"
    for setting in ("10-from-path", "5-from-path"):
        _fake_checkpoint(ck, f"policy-ours@{setting}", f"tuned {setting}".encode())
    _fake_checkpoint(ck, "policy-ours", b"base")
    runs = []
    # 10 from path: the fine-tune serves (3/4 against 1/4) and is better without the calibration
    # (4/4); 5 from path: the base serves and ties without it (the calibration stays)
    for setting, tuned_s, base_s, off_s in (("10-from-path", [0, 0, 0, 9], [0, 9, 9, 9], [0, 0, 0, 0]),
                                           ("5-from-path", [9, 9, 9, 9], [0, 0, 9, 9], [0, 9, 0, 9])):
        t, b = f"policy-ours@{setting}", "policy-ours"
        off_t, off_b = (off_s, tuned_s) if setting == "10-from-path" else (tuned_s, off_s)
        plain = "ours-no-calibration"
        runs.append(_fake_run(tmp_path / f"{setting}-ft", ck, setting, {"ours": t, plain: t},
                              {"ours": tuned_s, plain: off_t}))
        runs.append(_fake_run(tmp_path / f"{setting}-base", ck, setting, {"ours": b, plain: b},
                              {"ours": base_s, plain: off_b}))
    doc = decide(runs, ck)
    assert doc["calibration_rule"] == CALIBRATION_RULE
    c10, c5 = doc["choices"]["ours"]["10-from-path"], doc["choices"]["ours"]["5-from-path"]
    assert c10["serve"] == "fine-tune" and c10["calibration"]["serve"] == "off"
    assert c10["calibration"]["val_success_on"] == 0.75 and c10["calibration"]["val_success_off"] == 1.0
    assert c10["calibration"]["off_minus_on"]["difference"] == pytest.approx(0.25)
    assert c5["serve"] == "base" and c5["calibration"]["serve"] == "on"  # a tie keeps it
    assert "calibration off (on 75.0%, off 100.0%)" in table(doc)
    assert start_view_calibration("ours", "10-from-path", ck)  # no file yet: on
    write_selection(doc, ck)
    assert not start_view_calibration("ours", "10-from-path", ck)
    assert start_view_calibration("ours", "5-from-path", ck)
    assert start_view_calibration("ours", "10-from-path", ck, "fine-tune")  # not the val selection: on
    assert doc["sensing"] == "ideal"  # decided under ideal sensing: not applied under realistic
    assert start_view_calibration("ours", "10-from-path", ck, sensing="realistic")
    # the ours row follows the file; an ablation row that names its calibration keeps it
    inner = SimpleNamespace(reset=lambda *a, **k: None, act=lambda o: 0)

    def factory(ctx):
        return inner

    factory.kind = "ours"
    ctx = SimpleNamespace(setting="10-from-path", checkpoints=ck, selection="val")
    assert calibrated(factory, decided=True)(ctx) is inner
    assert isinstance(calibrated(factory)(ctx), CalibratedExecutor)
    ctx5 = SimpleNamespace(**{**vars(ctx), "setting": "5-from-path"})
    assert isinstance(calibrated(factory, decided=True)(ctx5), CalibratedExecutor)
    with pytest.raises(SelectionError, match="decided under ideal sensing"):  # not over the other mode's
        write_selection({**doc, "sensing": "realistic"}, ck)
    assert read_selection(ck)["sensing"] == "ideal"
    conf = json.loads((runs[0] / "config.json").read_text())  # one mode per decision
    conf["config"]["sensing"] = {"mode": "realistic"}
    (runs[0] / "config.json").write_text(json.dumps(conf))
    with pytest.raises(SelectionError, match="several modes"):
        decide(runs, ck)
    for r in runs[1:]:  # all realistic now: the command refuses to write over the ideal decision
        conf = json.loads((r / "config.json").read_text())
        conf["config"]["sensing"] = {"mode": "realistic"}
        (r / "config.json").write_text(json.dumps(conf))
    before = (ck / SELECTION_FILE).read_bytes()
    assert main(["select", "--runs", *map(str, runs), "--checkpoints", str(ck)]) == 2
    assert (ck / SELECTION_FILE).read_bytes() == before
    _fake_checkpoint(ck, "policy-ours@10-from-path", b"retrained")  # decided on other weights
    with pytest.raises(CheckpointError, match="compare select"):
        start_view_calibration("ours", "10-from-path", ck)


def test_the_pointer_window_widens_only_where_the_served_weights_do_better_with_it_on_val(tmp_path):
    """The matched pointer's window (two entries ahead instead of the card's one) is decided like
    the calibration: for the served candidate, on the same val episodes, under one sensing mode;
    the ``ours`` row's policy then runs with it, batched or not, and nowhere else."""
    from compare.methods import PATH_METHODS, served_options
    from compare.selection import WINDOW_RULE
    from learned.catalog import pointer_window

    ck = tmp_path / "ck"
    _fake_checkpoint(ck, "policy-ours", b"base")
    for setting in ("10-from-path", "5-from-path"):
        _fake_checkpoint(ck, f"policy-ours@{setting}", f"tuned {setting}".encode())
    card, wide = "ours-no-calibration", "ours-ahead-2-no-calibration"
    runs = []
    # 10 from path: the fine-tune serves, and does better with the wide window (4/4 against
    # 2/4); 5 from path: the fine-tune serves and ties with it (the card's window stays)
    for setting, rows in (("10-from-path", {"ours": [0, 0, 0, 9], card: [0, 0, 9, 9], wide: [0, 0, 0, 0]}),
                          ("5-from-path", {"ours": [0, 0, 0, 9], card: [0, 9, 0, 9], wide: [9, 0, 0, 9]})):
        t = f"policy-ours@{setting}"
        runs.append(_fake_run(tmp_path / f"{setting}-ft", ck, setting, dict.fromkeys(rows, t), rows))
        runs.append(_fake_run(tmp_path / f"{setting}-base", ck, setting, dict.fromkeys(rows, "policy-ours"),
                              {m: [9, 9, 9, 9] for m in rows}))
    doc = {**decide(runs, ck), "sensing": "realistic"}
    assert doc["window_rule"] == WINDOW_RULE
    per = doc["choices"]["ours"]
    w10, w5 = per["10-from-path"]["window"], per["5-from-path"]["window"]
    assert w10["ahead"] == 2 and w10["val_success_card"] == 0.5 and w10["val_success_wide"] == 1.0
    assert w10["wide_minus_card"]["difference"] == pytest.approx(0.5)
    assert w5["ahead"] is None  # a tie keeps the card's window
    assert "window +2 (card 50.0%, wide 100.0%)" in table(doc) and "window card" in table(doc)
    write_selection(doc, ck)
    assert pointer_window("ours", "10-from-path", ck, sensing="realistic") == 2
    assert pointer_window("ours", "5-from-path", ck, sensing="realistic") is None
    assert pointer_window("ours", "10-from-path", ck, sensing="ideal") is None  # the other mode's decision
    assert pointer_window("ours", "10-from-path", ck, "fine-tune", sensing="realistic") is None
    ours = PATH_METHODS["ours"]
    assert served_options(ours, "10-from-path", ck, "val", realistic=True) == {"pointer_match_ahead": 2}
    assert served_options(ours, "10-from-path", ck, "val", realistic=False) == {}
    assert served_options(PATH_METHODS["gru"], "10-from-path", ck, "val", realistic=True) == {}
    from compare.methods import EXTRA_PATH_METHODS  # the network alone keeps ours' window as decided

    alone = EXTRA_PATH_METHODS[card]
    assert served_options(alone, "10-from-path", ck, "val", True) == {"pointer_match_ahead": 2}
    assert served_options(alone, "10-from-path", ck, "fine-tune", True) == {}
    conf = json.loads((runs[0] / "config.json").read_text())  # a card row that ran a decided window
    conf["checkpoint_served"] = {card: {"pointer_match_ahead": 2}}
    (runs[0] / "config.json").write_text(json.dumps(conf))
    with pytest.raises(SelectionError, match="not the card's"):
        decide(runs, ck)
    _fake_checkpoint(ck, "policy-ours@10-from-path", b"retrained")  # decided on other weights
    with pytest.raises(CheckpointError, match="compare select"):
        pointer_window("ours", "10-from-path", ck, sensing="realistic")


def test_a_row_whose_calibration_val_turned_off_runs_in_the_batch_when_sensed(tmp_path):
    from compare.run import RunConfig, batched_methods
    from sim.sensing import REALISTIC

    ck = tmp_path / "ck"
    base = _fake_checkpoint(ck, "policy-ours", b"base")
    tuned = _fake_checkpoint(ck, "policy-ours@10-from-path", b"tuned")
    cfg = RunConfig(setting="10-from-path", methods=("ours",), episodes=1, split="val", sensing=REALISTIC,
                    checkpoints=str(ck))
    assert batched_methods(cfg) == set()  # calibrated: one episode at a time
    choice = {"serve": "fine-tune", "base": {"name": "policy-ours", "sha256": base},
              "fine_tune": {"name": "policy-ours@10-from-path", "sha256": tuned},
              "calibration": {"serve": "off"}}
    doc = {"sensing": "realistic", "choices": {"ours": {"10-from-path": choice}}}
    (ck / SELECTION_FILE).write_text(json.dumps(doc))
    assert batched_methods(cfg) == {"ours"}
    (ck / SELECTION_FILE).write_text(json.dumps({**doc, "sensing": "ideal"}))  # decided under the other mode
    assert batched_methods(cfg) == set()


def test_a_selection_is_decided_on_paired_val_runs_of_the_current_weights(two_candidates, tmp_path):
    ck, tuned, base = two_candidates
    with pytest.raises(SelectionError, match="no val run of its base"):
        decide([tuned], ck)
    test = _fake_run(tmp_path / "test", ck, "10-from-path", {"gru": "policy-gru"}, {"gru": [0, 0, 0, 0]},
                     split="test")
    with pytest.raises(SelectionError, match="split 'test'; a selection is decided on val only"):
        decide([tuned, test], ck)
    other = _fake_run(tmp_path / "other", ck, "10-from-path", {"gru": "policy-gru", "ours": "policy-ours"},
                      {"gru": [0, 0, 0, 0], "ours": [0, 0, 0, 0]}, seed=1)
    with pytest.raises(SelectionError, match="other episodes or settings"):
        decide([tuned, other], ck)
    _fake_checkpoint(ck, "policy-ours", b"retrained")
    with pytest.raises(SelectionError, match="other weights of policy-ours"):
        decide([tuned, base], ck)


def test_compare_select_refuses_a_test_run_in_one_line_and_writes_nothing(two_candidates, tmp_path, capsys):
    ck, tuned, _ = two_candidates
    test = _fake_run(tmp_path / "test", ck, "10-from-path", {"gru": "policy-gru"}, {"gru": [0, 0, 0, 0]},
                     split="test")
    assert main(["select", "--runs", str(tuned), str(test), "--checkpoints", str(ck)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "decided on val only" in err[0]
    assert not (ck / SELECTION_FILE).exists()


def test_a_selection_leaves_out_the_fine_tunes_it_serves_nowhere_and_still_serves_its_choice(
        two_candidates, tmp_path, capsys):
    from compare.commands.checkpoints import unfinished

    ck, tuned, base = two_candidates  # gru's base wins at 10-from-path, ours's fine-tune
    _fake_checkpoint(ck, "policy-gru@env", b"gru family")
    _fake_checkpoint(ck, "policy-gru@40-from-env", b"gru 40")
    runs = [tuned, base]
    for n, fam, per in ((40, [0, 0, 0, 9], [0, 9, 9, 9]), (80, [0, 9, 9, 9], [0, 0, 9, 9])):
        runs.append(_fake_run(tmp_path / f"{n}-base", ck, f"{n}-from-env", {"gru": "policy-gru@env"},
                              {"gru": fam}))
        runs.append(_fake_run(tmp_path / f"{n}-tuned", ck, f"{n}-from-env", {"gru": "policy-gru@40-from-env"},
                              {"gru": per}))
    doc = decide(runs, ck)
    # policy-gru@40-from-env loses at 40 but serves 80: only gru's 10-from-path fine-tune serves nowhere
    assert doc["choices"]["gru"]["40-from-env"]["serve"] == "base"
    assert doc["choices"]["gru"]["80-from-env"]["serve"] == "fine-tune"
    assert unserved(doc, ck) == ["policy-gru@10-from-path"]
    args = ["select", "--runs", *map(str, runs), "--checkpoints", str(ck), "--leave-out-unserved"]
    assert main([*args, "--dry-run"]) == 0
    assert "would leave out policy-gru@10-from-path" in capsys.readouterr().out
    assert (ck / "policy-gru@10-from-path.pt").exists() and not (ck / SELECTION_FILE).exists()
    sha = read_card(ck / "policy-gru@10-from-path")["weights"]["sha256"]
    assert main(args) == 0
    assert "left out 1 checkpoints" in capsys.readouterr().out
    assert not list(ck.glob("policy-gru@10-from-path.*"))
    gone = left_out(ck)
    assert list(gone) == ["policy-gru@10-from-path"] and gone["policy-gru@10-from-path"]["sha256"] == sha
    assert "--models policy-gru@10-from-path" in gone["policy-gru@10-from-path"]["train"]
    assert "rejected at 10-from-path (serves policy-gru: 75.0% against 25.0%" in \
        gone["policy-gru@10-from-path"]["why"]
    assert stale_selection(ck) == []
    _fake_checkpoint(ck, "policy-gru@path", b"a path family model")  # would serve a missing fine-tune
    for mode in ("val", "fine-tune"):  # the choice stands: the base it chose
        assert policy_checkpoint("gru", "10-from-path", ck, mode).name == "policy-gru"
    assert policy_checkpoint("gru", "80-from-env", ck).name == "policy-gru@40-from-env"
    assert policy_checkpoint("ours", "10-from-path", ck).name == "policy-ours@10-from-path"
    _fake_checkpoint(ck, "policy-gru", b"gru retrained")  # the base the choice kept is still checked
    assert stale_selection(ck) == ["policy-gru"]
    with pytest.raises(CheckpointError, match="other weights of policy-gru;"):
        policy_checkpoint("gru", "10-from-path", ck)
    _fake_checkpoint(ck, "policy-gru", b"gru base")
    # deciding again on the pruned directory keeps the record (the fine-tune has no candidate now)
    assert main(["select", "--runs", *map(str, runs), "--checkpoints", str(ck)]) == 0
    assert "10-from-path" not in read_selection(ck)["choices"]["gru"]
    assert list(left_out(ck)) == ["policy-gru@10-from-path"]
    # `compare checkpoints --unfinished` leaves it out unless --models names it
    models = ("policy-gru", "policy-gru@10-from-path")
    assert unfinished(models, ck, "cpu", "ideal", "lattice", log=lambda m: None) == ("policy-gru",)
    assert unfinished(models, ck, "cpu", "ideal", "lattice", named=True, log=lambda m: None) == models


def test_compare_run_loads_and_records_what_the_selection_serves(tmp_path, world, smoke_checkpoints):
    from compare.run import RunConfig, run

    ck = tmp_path / "ck"
    shutil.copytree(smoke_checkpoints, ck)
    sha = {n: read_card(ck / n)["weights"]["sha256"] for n in ("policy-gru", "policy-gru@10-from-path")}
    doc = {"choices": {"gru": {"10-from-path": {"serve": "base", "base": {"sha256": sha["policy-gru"]},
                                                "fine_tune": {"sha256": sha["policy-gru@10-from-path"]}}}}}
    write_selection(doc, ck)
    kw = dict(setting="10-from-path", methods=("gru",), episodes=1, split="seeds:200000-200000",
              checkpoints=str(ck))
    loaded = {}
    for mode in ("val", "fine-tune"):
        run(RunConfig(**kw, selection=mode), tmp_path / mode, progress=False)
        conf = json.loads((tmp_path / mode / "config.json").read_text())
        loaded[mode] = set(conf["checkpoints"])
        assert conf["checkpoint_selection"]["mode"] == mode
    assert loaded == {"val": {"policy-gru"}, "fine-tune": {"policy-gru@10-from-path"}}
    conf = json.loads((tmp_path / "val" / "config.json").read_text())
    want = hashlib.sha256((ck / SELECTION_FILE).read_bytes()).hexdigest()
    assert conf["checkpoint_selection"]["sha256"] == want
    assert "selection" not in conf["config"]  # the default: runs from before the field resume


def test_a_run_records_whether_ours_ran_behind_its_calibration(tmp_path, smoke_checkpoints):
    from compare.run import RunConfig, _served

    ck = tmp_path / "ck"
    shutil.copytree(smoke_checkpoints, ck)
    sha = {n: read_card(ck / n)["weights"]["sha256"] for n in ("policy-ours", "policy-ours@10-from-path")}
    cfg = RunConfig(setting="10-from-path", methods=("ours", "gru", "ours-no-calibration"), episodes=1,
                    split="val", checkpoints=str(ck))
    served, _ = _served(cfg)
    assert served["ours"]["start_view_calibration"] is True and "start_view_calibration" not in served["gru"]
    assert "start_view_calibration" not in served["ours-no-calibration"]
    choice = {"serve": "fine-tune", "base": {"sha256": sha["policy-ours"]},
              "fine_tune": {"sha256": sha["policy-ours@10-from-path"]}, "calibration": {"serve": "off"}}
    write_selection({"sensing": "ideal", "choices": {"ours": {"10-from-path": choice}}}, ck)
    served, _ = _served(cfg)
    assert served["ours"]["start_view_calibration"] is False
    assert served["ours"]["checkpoint"] == "policy-ours@10-from-path"
    assert served["ours"]["pointer_match_ahead"] == "card" and "pointer_match_ahead" not in served["gru"]
    window = {"ahead": 2}  # and its matched pointer's window, as decided
    write_selection({"sensing": "ideal", "choices": {"ours": {"10-from-path": {**choice, "window": window}}}},
                    ck)
    assert _served(cfg)[0]["ours"]["pointer_match_ahead"] == 2


def test_the_shipped_selection_was_decided_on_val_on_the_shipped_weights():
    doc = read_selection(REPO_ROOT / "checkpoints")
    assert doc is not None and doc["split"] == "val" and doc["rule"] == RULE
    for kind, per in doc["choices"].items():
        for setting, c in per.items():
            ck = REPO_ROOT / "checkpoints"
            tuned = fine_tune_candidate(kind, setting, ck)
            gone = left_out(ck).get(c["fine_tune"]["name"])
            if gone is not None:  # left out: its record holds the weights it was decided on
                assert gone["sha256"] == c["fine_tune"]["sha256"] and c["serve"] == "base", (kind, setting)
            pairs = (("base", base_candidate(kind, setting, ck)),) + (() if gone else (("fine_tune", tuned),))
            for key, stem in pairs:
                card = read_card(stem)
                assert c[key]["sha256"] == card["weights"]["sha256"], (kind, setting, key)
                assert c[key]["name"] == stem.name, (kind, setting, key)
            b, t = c["base"]["val_success"], c["fine_tune"]["val_success"]
            own = c["fine_tune"]["name"] == f"policy-{kind}@{setting}"
            assert c["serve"] == ("base" if b > t or (b == t and not own) else "fine-tune"), (kind, setting)


@pytest.mark.slow
def test_compare_select_runs_both_candidates_on_val_and_writes_the_decision(tmp_path, smoke_checkpoints,
                                                                           capsys):
    ck = tmp_path / "ck"
    shutil.copytree(smoke_checkpoints, ck)
    work = tmp_path / "select"
    args = ["select", "--episodes", "1", "--workers", "1", "--workdir", str(work), "--checkpoints", str(ck)]
    assert main(args) == 0
    doc = read_selection(ck)
    made = sorted(p.name for p in work.iterdir())
    assert made == sorted(f"{s}-{m}" for s in SETTINGS for m in ("base", "fine-tune"))
    # a choice for every kind and setting the smoke set holds a per-count model and its family's
    # base of (ours-paper has no policy-ours-paper@env), none for the others
    held = {(k, s) for k in doc["choices"] for s in doc["choices"][k]}
    want = {(k, s) for k in ("ours", "ours-paper", "gru", "nearest-neighbor") for s in SETTINGS
            if (tuned := fine_tune_candidate(k, s, ck)).with_suffix(".pt").exists()
            and base_candidate(k, s, ck).with_suffix(".pt").exists() and base_candidate(k, s, ck) != tuned}
    assert held == want and ("gru", "40-from-env") not in held
    assert f"wrote {ck / SELECTION_FILE}" in capsys.readouterr().out
    # decided from the runs it made: the same document from --runs
    again = decide(sorted(work.iterdir()), ck)
    assert again["choices"] == doc["choices"]
