"""The typed training configs: presets build, ranges are checked in one place, the CLI
derives its flags from them (a flag of another model is an unknown flag), and the card
records the config."""

from __future__ import annotations

import json
from dataclasses import asdict, fields

import pytest

from learned.configs import (
    PER_SETTING,
    FreeSpaceTrainConfig,
    LocalizationTrainConfig,
    MapPlanTrainConfig,
    PolicyTrainConfig,
    TrainingConfigError,
)
from learned.loops import LOOPS, configure


def test_every_model_has_its_presets_and_they_build():
    assert set(LOOPS) >= {"mapper-free-space", "mapper-planner", "synthesizer-localization", "policy-ours",
                          "policy-gru", *PER_SETTING}
    for model, (cls, presets, fn) in LOOPS.items():
        assert set(presets) == {"smoke", "cpu", "gpu"}, model
        for cfg in presets.values():
            assert type(cfg) is cls and callable(fn)
            assert type(cfg)(**{f.name: getattr(cfg, f.name) for f in fields(cfg)}) == cfg  # checks pass
            json.dumps(asdict(cfg))  # plain data for the card
    assert LOOPS["policy-nearest-neighbor"][1]["cpu"].run_trainer.iterations == 6000
    assert configure("policy-ours@all-from-path", "cpu").run_trainer.iterations == 1000


@pytest.mark.parametrize(("cls", "kw", "name"), [
    (FreeSpaceTrainConfig, {"image_res": 48}, "image_res"),
    (FreeSpaceTrainConfig, {"fuse_blocks": 65}, "fuse_blocks"),
    (MapPlanTrainConfig, {"free_space_loss": -1.0}, "free_space_loss"),
    (MapPlanTrainConfig, {"planner_transition": "teleport"}, "planner_transition"),
    (LocalizationTrainConfig, {"pairs": 0}, "pairs"),
    (PolicyTrainConfig, {"attention_sharpness": 0.0}, "attention_sharpness"),
    (PolicyTrainConfig, {"lr": 0.0}, "lr"),
    (PolicyTrainConfig, {"kind": "gru", "pointer_loss": 1.0}, "pointer_loss"),
    (PolicyTrainConfig, {"kind": "gru", "match_loss": 1.0}, "match_loss"),
])
def test_an_out_of_range_value_is_a_one_line_error_naming_it(cls, kw, name):
    with pytest.raises(TrainingConfigError, match=f"{cls.__name__}.{name} = ") as e:
        cls(**kw)
    assert isinstance(e.value, ValueError) and "\n" not in str(e.value)


def test_a_flag_of_another_model_is_an_unknown_flag(tmp_path, capsys):
    from compare.cli import main

    for argv in (["mapper-planner", "--augment", "perturb"], ["policy-ours", "--vi-iterations", "9"],
                 ["synthesizer-localization", "--stay-at-goal"],
                 ["mapper-free-space", "--train-images", "path"]):
        assert main(["train", *argv, "--out", str(tmp_path / "z")]) == 2
        err = capsys.readouterr().err
        assert "unrecognized arguments" in err and argv[1] in err and err.count("\n") == 1, err
    assert not (tmp_path / "z").exists()


def test_an_out_of_range_flag_names_the_flag_and_the_field(tmp_path, capsys):
    from compare.cli import main

    assert main(["train", "mapper-planner", "--free-space-loss", "-2", "--out", str(tmp_path / "z")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("compare: error: --free-space-loss -2: MapPlanTrainConfig.free_space_loss = -2.0")
    assert err.count("\n") == 1 and not (tmp_path / "z").exists()


def test_flags_override_the_preset_and_unset_flags_keep_it():
    from compare.train_args import parse_train

    run, cfg = parse_train("mapper-planner", ["--preset", "smoke", "--out", "x", "--vi-iterations", "9",
                                              "--iterations", "3"])
    want = configure("mapper-planner", "smoke")
    assert (run.preset, cfg.vi_iterations, cfg.trainer.iterations) == ("smoke", 9, 3)
    assert cfg.free_space_loss == want.free_space_loss and cfg.image_res == want.image_res
    _, cfg = parse_train("policy-ours@all-from-path", ["--out", "x", "--no-aux-loss", "--lr", "1e-3"])
    assert not cfg.aux_loss and cfg.lr == 1e-3 and cfg.pointer_match == "window"  # the recipe's
    _, cfg = parse_train("policy-gru", ["--out", "x", "--encoder", "resnet", "--augment", "perturb-half"])
    assert (cfg.encoder, cfg.augment, cfg.kind) == ("resnet", "perturb-half", "gru")



def test_a_range_field_takes_two_integers_and_keeps_its_checks():
    from compare.train_args import TrainArgsError, parse_train

    _, cfg = parse_train("mapper-planner", ["--out", "x", "--n-images", "5", "30"])
    assert cfg.n_images == (5, 30) and isinstance(cfg.n_images, tuple)
    with pytest.raises(TrainArgsError, match="n_images"):
        parse_train("mapper-planner", ["--out", "x", "--n-images", "30", "5"])
    with pytest.raises(TrainArgsError, match="expected 2 arguments"):
        parse_train("mapper-planner", ["--out", "x", "--n-images", "30"])


@pytest.mark.slow
def test_the_card_carries_the_training_config(world, tmp_path):
    from compare.cli import main
    from learned.checkpoint import read_card

    assert main(["train", "mapper-free-space", "--preset", "smoke", "--iterations", "2", "--fuse-blocks", "1",
                 "--out", str(tmp_path / "fs")]) == 0
    card = read_card(tmp_path / "fs" / "final")
    want = asdict(configure("mapper-free-space", "smoke", iterations=2, fuse_blocks=1))
    assert card["training_config"] == json.loads(json.dumps(want))
    assert card["trainer"] == card["training_config"]["trainer"] and card["config"]["fuse_blocks"] == 1


# ----------------------------------------------------------------------------- issue 40: equal budget
@pytest.mark.parametrize("preset", ["cpu", "gpu"])
def test_every_policy_trains_as_long_as_ours_in_every_setting_on_its_schedule_and_data(preset):
    """Within a memory setting, base + fine-tune of every baseline that reads images (and of
    the paper's policy) equals ours', with ours' schedule (learning rate, its drops, ramp) and
    data (references, augmentation, validation episodes); learned action execution, one model
    for every setting, trains as long as ours does where ours trains longest."""
    from learned.configs import (
        OURS_ONLY,
        PER_SETTING_PRESETS,
        POLICY_KIND_PRESETS,
        ours_total_iterations,
        total_iterations,
    )

    ours = ours_total_iterations(preset)
    assert set(ours) == {"5-from-path", "10-from-path", "all-from-path", "40-from-env", "env", "path"}
    for kind in ("ours", "gru", "nearest-neighbor", "ours-paper"):
        assert total_iterations(f"policy-{kind}", preset) == POLICY_KIND_PRESETS["policy-ours"][
            preset].run_trainer.iterations, kind
    for setting, n in ours.items():
        want = PER_SETTING_PRESETS[f"policy-ours@{setting}"][preset]
        for kind in ("gru", "nearest-neighbor", "ours-paper"):
            m = f"policy-{kind}@{setting}"
            got = PER_SETTING_PRESETS[m][preset]
            assert total_iterations(m, preset) == n, m
            a, b = got.run_trainer, want.run_trainer
            sched = ("iterations", "lr", "lr_step", "lr_gamma", "batch_size")
            assert [getattr(a, k) for k in sched] == [getattr(b, k) for k in sched], m
            same = ("run_ramp", "references", "counts", "val_episodes", "episodes", "buildings")
            assert [getattr(got, k) for k in same] == [getattr(want, k) for k in same], m
            assert got.base == f"policy-{kind}" and got.model_name == m
            if kind != "ours-paper":
                assert got.augment == want.augment and got.kind == kind
                for f in OURS_ONLY:  # the pointer options of ours are not theirs
                    assert getattr(got, f) == getattr(PolicyTrainConfig(), f), (m, f)
    la = POLICY_KIND_PRESETS["policy-learned-action"][preset].run_trainer.iterations
    assert la == max(ours.values()) >= min(ours.values())
    assert all(LOOPS[m][1][preset] == PER_SETTING_PRESETS[m][preset] for m in PER_SETTING)


@pytest.mark.parametrize("preset", ["smoke", "cpu", "gpu"])
def test_the_paper_presets_are_the_papers_methods_on_the_shipped_budget(preset):
    from learned.configs import MAP_PLAN_PAPER_PRESETS, PAPER_MAP_PLAN, PAPER_POLICY

    ours = LOOPS["policy-ours"][1][preset]
    for m in ("policy-ours-paper", *(f"policy-ours-paper@{s}" for s in
                                     ("5-from-path", "10-from-path", "all-from-path", "40-from-env"))):
        cfg = LOOPS[m][1][preset]
        assert {k: getattr(cfg, k) for k in PAPER_POLICY} == PAPER_POLICY, m
        assert cfg.kind == "ours" and cfg.model_name == m and cfg.trainer == ours.trainer
    assert LOOPS["policy-ours-paper"][1][preset].base is None  # from scratch, as policy-ours
    mp = LOOPS["mapper-planner-paper"][1][preset]
    assert mp is MAP_PLAN_PAPER_PRESETS[preset] and mp.model_name == "mapper-planner-paper"
    assert {k: getattr(mp, k) for k in PAPER_MAP_PLAN} == PAPER_MAP_PLAN
    shipped = LOOPS["mapper-planner"][1][preset]
    assert (mp.trainer, mp.buildings, mp.n_images, mp.map_cells, mp.vi_iterations) == (
        shipped.trainer, shipped.buildings, shipped.n_images, shipped.map_cells, shipped.vi_iterations)
    assert shipped.free_space_loss > 0 and shipped.ego_projection == "ground"  # what the paper's leaves out
