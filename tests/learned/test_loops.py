"""Every training loop on its smoke preset learns on one tiny building (an overfit test),
and `compare train` drives them."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from learned.checkpoint import CheckpointError
from learned.loops import (
    POLICY_PRESETS,
    PRESETS,
    MapPlanConfig,
    MapPlanModel,
    smoke_losses,
    train,
)
from learned.mapper import MapperConfig
from learned.planner import PlannerConfig
from learned.pretrained import load_model, read_curves
from sim.episodes import EpisodeConfig, make_episode
from sim.splits import BuildingRef

_RENAMED = {"encoder_kind": "encoder", "obs_augment": "augment", "reference_setting": "references",
            "transition": "planner_transition", "reward": "planner_reward"}


def _kw(kw):
    return {_RENAMED.get(k, k): v for k, v in kw.items()}


def train_policy(kind, preset, out, **kw):
    """``policy-KIND`` on ``preset`` with config overrides (the old keyword names too)."""
    return train(f"policy-{kind}", preset, out, **_kw(kw))


def train_mapper_free_space(preset, out, **kw):
    return train("mapper-free-space", preset, out, **_kw(kw))


def train_mapper_planner(preset, out, **kw):
    return train("mapper-planner", preset, out, **_kw(kw))


@pytest.fixture(autouse=True)
def _threads():
    n = torch.get_num_threads()
    torch.set_num_threads(min(2, n))  # at most 2; 1 in a pytest-xdist worker (tests/conftest.py)
    yield
    torch.set_num_threads(n)


@pytest.mark.slow
@pytest.mark.parametrize("loop", [train_mapper_free_space, train_mapper_planner])
def test_mapper_loops_lower_their_loss(loop, world, tmp_path):
    hist, trainer = loop("smoke", tmp_path / "run", resume=False, buildings=[world.building.seed],
                         iterations=60)
    first, last = smoke_losses(hist)
    assert last < 0.8 * first, (first, last)
    card = json.loads((tmp_path / "run" / "final.json").read_text())
    assert card["iterations"] == 60 and card["config"]
    key = {"train_mapper_free_space": "val_free_space_ap", "train_mapper_planner": "val_greedy_optimal"}
    curves = read_curves(tmp_path / "run")
    k = key[loop.__name__]
    assert card["metrics"][k] == pytest.approx(curves[f"val/{k}"][-1][1], rel=1e-6)  # the last validation
    if loop is train_mapper_planner:  # the plans' success, what its best checkpoint is kept by
        best = json.loads((tmp_path / "run" / "best.json").read_text())
        assert best["selected"]["metric"] == "val_plan_success"
        top = max(v for _, v in curves["val/val_plan_success"])
        assert best["selected"]["value"] == pytest.approx(top, rel=1e-6)


@pytest.mark.slow
def test_policy_dagger_loop_overfits_two_episodes(world, tmp_path):
    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(2)]
    hist, trainer = train_policy("ours", "smoke", tmp_path / "pol", resume=False,
                                 buildings=[world.building.seed], iterations=60, episodes=eps)
    conv = trainer.model.encoder.convs[0].weight  # trained channels-last (the faster oneDNN path)
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    first, last = smoke_losses(hist)
    assert last < 0.7 * first, (first, last)
    card = json.loads((tmp_path / "pol" / "final.json").read_text())
    curves = read_curves(tmp_path / "pol")
    for k in ("val_success", "val_mean_distance"):  # what the card says is the last validation's
        assert card["metrics"][k] == pytest.approx(curves[f"val/{k}"][-1][1], rel=1e-6), k


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["learned-action", "gru", "nearest-neighbor"])
def test_policy_baselines_train(kind, world, tmp_path):
    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(2)]
    hist, _ = train_policy(kind, "smoke", tmp_path / kind, resume=False, buildings=[world.building.seed],
                           iterations=6, episodes=eps)
    assert len(hist) == 6 and all(h == h for h in hist)  # finite
    card = json.loads((tmp_path / kind / "final.json").read_text())
    assert card["trainer"]["grad_clip"] == (1.0 if kind == "nearest-neighbor" else 0.0)


@pytest.mark.slow
def test_a_per_setting_policy_is_fine_tuned_from_the_all_from_path_one(world, tmp_path, capsys):
    """``policy-ours@40-from-env`` starts from the all-from-path weights (their hash on the
    card), on the fine-tuning schedule, with the aux loss against the path's real views."""
    from compare.cli import main
    from learned.checkpoint import read_card
    from learned.loops import policy_trainer
    from learned.pretrained import load_model, read_curves

    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(2)]
    b = [world.building.seed]
    train_policy("ours", "smoke", tmp_path / "base", buildings=b, iterations=4, episodes=eps)
    base = read_card(tmp_path / "base" / "final")
    ft = tmp_path / "ft"
    hist, _ = train("policy-ours@40-from-env", "smoke", ft, buildings=b, episodes=eps,
                    init=str(tmp_path / "base" / "final"))
    card = read_card(ft / "final")
    assert card["name"] == "policy-ours@40-from-env"
    assert card["seeds"]["reference_setting"] == "40-from-env"
    assert card["seeds"]["init_from"]["sha256"] == base["weights"]["sha256"]
    assert card["iterations"] == len(hist) == policy_trainer("ours", "smoke", finetune=True).iterations
    assert card["trainer"]["lr"] == POLICY_PRESETS["smoke"].finetune.lr
    assert card["training_config"]["model_name"] == "policy-ours@40-from-env"  # the card carries the config
    assert card["training_config"]["init"] == str(tmp_path / "base" / "final")

    assert "train/aux" in read_curves(ft)  # the synthesizer is tied to the real views of the path
    model, _ = load_model(ft / "final", name="policy-ours")  # a per-setting policy is a policy-ours
    # the fine-tuned weights moved away from the initial ones
    init, _ = load_model(tmp_path / "base" / "final")
    pairs = zip(model.state_dict().values(), init.state_dict().values(), strict=True)
    assert any(not torch.equal(p, q) for p, q in pairs)
    # another architecture is refused in one line, before anything is written
    train_policy("gru", "smoke", tmp_path / "gru", buildings=b, iterations=2, episodes=eps)
    assert main(["train", "policy-ours", "--preset", "smoke", "--init", str(tmp_path / "gru" / "final"),
                 "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert "policy-gru" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()


def test_presets_exist_and_bad_names_refused(tmp_path):
    for model, presets in PRESETS.items():
        assert {"smoke", "cpu", "gpu"} <= set(presets), model
    assert {"smoke", "cpu", "gpu"} <= set(POLICY_PRESETS)
    with pytest.raises(ValueError, match="preset"):
        train_mapper_planner("huge", tmp_path)
    with pytest.raises(ValueError, match="model"):
        train_policy("transformer", "smoke", tmp_path)


def test_compare_train_bad_input(tmp_path, capsys):
    from compare.cli import main

    assert main(["train", "mapper-dreamer", "--out", str(tmp_path / "x")]) == 2
    assert "mapper-dreamer" in capsys.readouterr().err
    assert main(["train", "mapper-planner", "--preset", "huge", "--out", str(tmp_path / "x")]) == 2
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "f").write_text("x")
    assert main(["train", "mapper-planner", "--preset", "smoke", "--out", str(tmp_path / "busy")]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["train", "mapper-planner", "--augment", "perturb", "--out", str(tmp_path / "y")]) == 2
    assert "--augment" in capsys.readouterr().err and not (tmp_path / "y").exists()
    assert main(["train", "policy-gru", "--pointer-loss", "1", "--out", str(tmp_path / "z")]) == 2
    assert "--pointer-loss" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--pointer-loss", "-1", "--out", str(tmp_path / "z")]) == 2
    assert "-1" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-gru", "--pointer-update", "before", "--out", str(tmp_path / "z")]) == 2
    assert "--pointer-update" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--pointer-update", "before", "--out", str(tmp_path / "z")]) == 2
    assert "--pointer-update" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--attention", "uniform", "--pointer-update", "before",
                 "--out", str(tmp_path / "z")]) == 2
    assert "uniform attention" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-gru", "--attention-sharpness", "2", "--out", str(tmp_path / "z")]) == 2
    assert "--attention-sharpness" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--attention-sharpness", "0", "--out", str(tmp_path / "z")]) == 2
    assert "[0.05, 100]" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--turn-weight", "-2", "--out", str(tmp_path / "z")]) == 2
    assert "--turn-weight -2" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--turn-weight", "2", "--out", str(tmp_path / "z")]) == 2
    assert "--turn-weight" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--match-loss", "-1", "--out", str(tmp_path / "z")]) == 2
    assert "--match-loss -1" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-gru", "--match-loss", "1", "--out", str(tmp_path / "z")]) == 2
    assert "match_loss = 1.0 needs ours" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--match-loss", "1", "--out", str(tmp_path / "z")]) == 2
    assert "--match-loss" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "synthesizer-localization", "--stay-at-goal", "--out", str(tmp_path / "z")]) == 2
    assert "--stay-at-goal" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "synthesizer-localization", "--encoder-norm", "group",
                 "--out", str(tmp_path / "z")]) == 2
    assert "--encoder-norm" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-gru", "--encoder-norm", "batch", "--out", str(tmp_path / "z")]) == 2
    assert "--encoder-norm" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--free-space-loss", "1", "--out", str(tmp_path / "z")]) == 2
    assert "--free-space-loss" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--free-space-loss", "-2", "--out", str(tmp_path / "z")]) == 2
    assert "-2" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--planner-transition", "free-space-gated",
                 "--out", str(tmp_path / "z")]) == 2
    assert "--planner-transition" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-gru", "--planner-reward", "cost", "--out", str(tmp_path / "z")]) == 2
    assert "--planner-reward" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-gru", "--vi-iterations", "80", "--out", str(tmp_path / "z")]) == 2
    assert "--vi-iterations" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--vi-iterations", "0", "--out", str(tmp_path / "z")]) == 2
    assert "--vi-iterations" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--image-res", "128", "--out", str(tmp_path / "z")]) == 2
    assert "--image-res" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--image-res", "100", "--out", str(tmp_path / "z")]) == 2
    assert "100" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-free-space", "--image-res", "16", "--out", str(tmp_path / "z")]) == 2
    assert "--image-res" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--fuse-blocks", "4", "--out", str(tmp_path / "z")]) == 2
    assert "--fuse-blocks" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--fuse-blocks", "65", "--out", str(tmp_path / "z")]) == 2
    assert "65" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--ego-projection", "ground", "--out", str(tmp_path / "z")]) == 2
    assert "--ego-projection" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--init", "checkpoints/policy-ours",
                 "--out", str(tmp_path / "z")]) == 2
    assert "--init" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-free-space", "--train-images", "path", "--out", str(tmp_path / "z")]) == 2
    assert "--train-images" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--init", str(tmp_path / "nothing"),
                 "--out", str(tmp_path / "z")]) == 2
    assert "nothing" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours@40-from-env", "--references", "5-from-path",
                 "--out", str(tmp_path / "z")]) == 2
    assert "40-from-env" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--lr", "0", "--out", str(tmp_path / "z")]) == 2
    assert "--lr 0" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--lr", "1e-4", "--out", str(tmp_path / "z")]) == 2
    assert "--lr" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--ramp", "0", "--out", str(tmp_path / "z")]) == 2
    assert "--ramp 0" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-planner", "--ramp", "5", "--out", str(tmp_path / "z")]) == 2
    assert "--ramp" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "policy-ours", "--val-episodes", "0", "--out", str(tmp_path / "z")]) == 2
    assert "--val-episodes 0" in capsys.readouterr().err and not (tmp_path / "z").exists()
    assert main(["train", "mapper-free-space", "--val-episodes", "200", "--out", str(tmp_path / "z")]) == 2
    assert "--val-episodes" in capsys.readouterr().err and not (tmp_path / "z").exists()


@pytest.mark.slow
def test_policy_validates_on_the_episodes_asked_for(world, tmp_path, monkeypatch):
    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(3)]
    kw = dict(buildings=[world.building.seed], episodes=eps)
    train_policy("nearest-neighbor", "smoke", tmp_path / "v", resume=False, iterations=2, val_episodes=3,
                 **kw)
    card = json.loads((tmp_path / "v" / "final.json").read_text())
    assert card["seeds"]["val_episodes"] == 3 and "val_success" in card["metrics"]
    # validation rolls out a chunk at a time; each episode has its own noise, so chunks change nothing
    monkeypatch.setattr("learned.loops_policy.VAL_CHUNK", 2)
    train_policy("nearest-neighbor", "smoke", tmp_path / "c", resume=False, iterations=2, val_episodes=3,
                 **kw)
    chunked = json.loads((tmp_path / "c" / "final.json").read_text())["metrics"]
    assert chunked == card["metrics"]
    monkeypatch.undo()
    # a run validated on other episodes is another recipe: resuming it with the default is refused
    with pytest.raises(CheckpointError, match="val_episodes"):
        train_policy("nearest-neighbor", "smoke", tmp_path / "v", resume=True, iterations=3, **kw)
    with pytest.raises(ValueError, match="val_episodes = 0"):
        train_policy("nearest-neighbor", "smoke", tmp_path / "v0", val_episodes=0, **kw)
    train_policy("nearest-neighbor", "smoke", tmp_path / "d", resume=False, iterations=1, **kw)
    assert "val_episodes" not in json.loads((tmp_path / "d" / "final.json").read_text())["seeds"]


@pytest.mark.slow
def test_policy_trains_with_the_pointer_loss(world, tmp_path):
    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(2)]
    hist, _ = train_policy("ours", "smoke", tmp_path / "ptr", resume=False, buildings=[world.building.seed],
                           iterations=3, episodes=eps, pointer_loss=1.0, lr=7e-4, ramp=1)
    assert len(hist) == 3 and all(h == h for h in hist)
    card = json.loads((tmp_path / "ptr" / "final.json").read_text())
    assert card["config"]["policy"]["pointer_loss_weight"] == 1.0
    assert card["trainer"]["lr"] == 7e-4 != POLICY_PRESETS["smoke"].trainer.lr
    assert card["seeds"]["ramp"] == 1  # the expert-mixing ramp is part of the recipe
    with pytest.raises(ValueError, match="ramp"):
        train_policy("ours", "smoke", tmp_path / "r0", buildings=[world.building.seed], episodes=eps, ramp=0)
    with pytest.raises(ValueError, match="pointer"):
        train_policy("gru", "smoke", tmp_path / "gru", buildings=[world.building.seed], episodes=eps,
                     pointer_loss=1.0)
    # the pointer's update order changes no weight: a run in the other order starts from these
    hist, _ = train_policy("ours", "smoke", tmp_path / "before", resume=False,
                           buildings=[world.building.seed], iterations=2, episodes=eps, pointer_loss=1.0,
                           pointer_update="before", init=str(tmp_path / "ptr" / "final"))
    assert len(hist) == 2 and all(h == h for h in hist)
    card = json.loads((tmp_path / "before" / "final.json").read_text())
    assert card["config"]["policy"]["pointer_update"] == "before" and card["seeds"]["init_from"]["sha256"]
    model, _ = load_model(tmp_path / "before" / "final")
    assert model.policy.pointer_after_step
    with pytest.raises(ValueError, match="pointer_update"):
        train_policy("gru", "smoke", tmp_path / "gru2", buildings=[world.building.seed], episodes=eps,
                     pointer_update="before")
    # nor do the kernel's sharpness and the turn weight: a sharper fine-tune of the same weights
    hist, _ = train_policy("ours", "smoke", tmp_path / "sharp", resume=False,
                           buildings=[world.building.seed], iterations=2, episodes=eps,
                           attention_sharpness=2.0, turn_weight=4.0, stay_at_goal=True,
                           pointer_match="window", match_loss=1.0, init=str(tmp_path / "ptr" / "final"))
    assert len(hist) == 2 and all(h == h for h in hist)
    card = json.loads((tmp_path / "sharp" / "final.json").read_text())
    assert card["config"]["policy"]["attention_sharpness"] == 2.0
    assert card["config"]["policy"]["turn_loss_weight"] == 4.0 and card["config"]["policy"]["stay_at_goal"]
    assert card["config"]["policy"]["match_loss_weight"] == 1.0
    match = read_curves(tmp_path / "sharp")["train/match"]  # logged, finite, positive (a cross-entropy)
    assert match and all(0.0 < v < 1e3 for _, v in match)
    model, _ = load_model(tmp_path / "sharp" / "final")
    assert model.policy.cfg.attention_sharpness == 2.0
    with pytest.raises(ValueError, match="attention_sharpness"):
        train_policy("gru", "smoke", tmp_path / "gru3", buildings=[world.building.seed], episodes=eps,
                     attention_sharpness=2.0)


@pytest.mark.slow
def test_a_mapper_trains_with_the_normalized_encoder(world, tmp_path):
    hist, _ = train_mapper_planner("smoke", tmp_path / "mp", resume=False, buildings=[world.building.seed],
                                   iterations=4, encoder_norm="group")
    assert len(hist) == 4 and all(h == h for h in hist)
    card = json.loads((tmp_path / "mp" / "final.json").read_text())
    assert card["config"]["mapper"]["encoder"]["norm"] == "group"
    # no free_space_loss given: the preset's, the shipped recipe (on every preset)
    assert {p.free_space_loss for p in PRESETS["mapper-planner"].values()} == {4.0}
    assert card["config"]["free_space_loss_weight"] == 4.0


@pytest.mark.slow
def test_the_free_space_loss_trains_the_planner_mappers_head(world, tmp_path):
    from learned.pretrained import load_model

    heads = {}
    for w in (0.0, 1.0):
        train_mapper_planner("smoke", tmp_path / f"w{w}", resume=False, buildings=[world.building.seed],
                             iterations=3, free_space_loss=w)
        card = json.loads((tmp_path / f"w{w}" / "final.json").read_text())
        assert card["config"]["free_space_loss_weight"] == w
        assert ("val_node_free_ap" in card["metrics"]) == (w > 0)
        model, _ = load_model(tmp_path / f"w{w}" / "final", name="mapper-planner")
        heads[w] = torch.cat([p.detach().flatten() for p in model.mapper.free_head.parameters()])
    # same seed, same initial weights: only the weighted run moves the head
    torch.manual_seed(PRESETS["mapper-planner"]["smoke"].trainer.seed)
    init = MapPlanModel(replace(model.cfg, free_space_loss_weight=0.0))
    init_head = torch.cat([p.detach().flatten() for p in init.mapper.free_head.parameters()])
    assert torch.equal(heads[0.0], init_head)  # the paper's loss never reaches the head
    assert not torch.equal(heads[1.0], init_head)


@pytest.mark.slow
def test_a_free_space_gated_planner_trains_ships_and_plans(world, tmp_path):
    from learned.pretrained import load_model
    from learned.probe import probe_plans

    train_mapper_planner("smoke", tmp_path / "g", resume=False, buildings=[world.building.seed],
                         iterations=3, transition="free-space-gated")
    card = json.loads((tmp_path / "g" / "final.json").read_text())
    assert card["config"]["planner"]["transition"] == "free-space-gated"
    model, _ = load_model(tmp_path / "g" / "final", name="mapper-planner")
    assert model.planner.cfg.gated
    # the planning loss reaches the head through the gate, even without the free-space loss
    images = torch.rand(1, 2, 3, model.mapper.cfg.encoder.resolution, model.mapper.cfg.encoder.resolution)
    poses = torch.zeros(1, 2, 3)
    m = model.planner.cfg.map_size
    goal = torch.zeros(1, 1, m, m)
    goal[0, 0, m // 2, m // 2 + 3] = 1.0
    logits, _ = model.forward_with_free_space(images, poses, goal)
    logits.sum().backward()
    assert model.mapper.free_head[0].weight.grad.abs().sum() > 0
    out = probe_plans(tmp_path / "g" / "final", episodes=1, split="seeds:200000-200000")
    assert set(out["variants"]) >= {"as_trained", "walls_known", "nodes_known"}


def test_map_plan_config_checks_the_free_space_weight():
    with pytest.raises(ValueError, match="free_space_loss_weight"):
        MapPlanConfig(free_space_loss_weight=-1.0)
    with pytest.raises(ValueError, match="free_space_head"):
        MapPlanConfig(mapper=MapperConfig(free_space_head=False), free_space_loss_weight=1.0)
    with pytest.raises(ValueError, match="free_space_head"):
        MapPlanConfig(mapper=MapperConfig(free_space_head=False),
                      planner=PlannerConfig(transition="free-space-gated"))


@pytest.mark.slow
def test_synthesizer_localization_loop_overfits_one_area(world, tmp_path):
    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "localization", 0, EpisodeConfig())]
    # 200 iterations: after 150 the loss was at 50.1% of its start on the machine of 2026-12-20
    # (2.345 -> 1.174, still falling; 0.93 after 200), where the same bytes passed before
    hist, _ = train("synthesizer-localization", "smoke", tmp_path / "loc", resume=False,
                                             buildings=[world.building.seed], iterations=200, episodes=eps)
    first, last = smoke_losses(hist, k=20)
    assert last < 0.5 * first, (first, last)
    card = json.loads((tmp_path / "loc" / "final.json").read_text())
    assert card["metrics"]["val_localization_ap"] > 0.9  # overfit on the one area it validates on


@pytest.mark.slow
def test_policy_ablations_recorded_on_the_card(world, tmp_path):
    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", 0, EpisodeConfig())]
    _, trainer = train_policy("ours", "smoke", tmp_path / "abl", resume=False,
                              buildings=[world.building.seed], iterations=3, episodes=eps,
                              attention="uniform", aux_loss=False, encoder_kind="resnet")
    assert all(p.is_contiguous() for p in trainer.model.parameters())  # NHWC hangs oneDNN's ResNet skip
    card = json.loads((tmp_path / "abl" / "final.json").read_text())
    c = card["config"]
    assert c["policy"]["attention"] == "uniform" and c["policy"]["aux_loss_weight"] == 0.0
    assert c["encoder"]["kind"] == "resnet"
    assert c["obs_augment"] == "none"


@pytest.mark.slow
def test_policy_trains_on_perturbed_observations_reproducibly(world, tmp_path):
    from learned.checkpoint import read_card

    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(2)]
    kw = dict(resume=False, buildings=[world.building.seed], episodes=eps, iterations=3)
    runs = {}
    for name, aug in (("a", "perturb"), ("b", "perturb"), ("clean", "none"), ("half", "perturb-half")):
        runs[name], _ = train_policy("learned-action", "smoke", tmp_path / name, obs_augment=aug, **kw)
    sha = {n: read_card(tmp_path / n / "final")["weights"]["sha256"] for n in runs}
    assert read_card(tmp_path / "a" / "final")["config"]["obs_augment"] == "perturb"
    assert runs["a"] == runs["b"] and sha["a"] == sha["b"]  # same seed, same bytes
    assert runs["a"][0] != runs["clean"][0] and sha["a"] != sha["clean"]  # it does change the inputs
    assert read_card(tmp_path / "half" / "final")["config"]["obs_augment"] == "perturb-half"
    assert len({sha["a"], sha["clean"], sha["half"]}) == 3
    with pytest.raises(Exception, match="augment = .blur. is not allowed"):
        train_policy("learned-action", "smoke", tmp_path / "c", obs_augment="blur", **kw)


def test_the_nearest_neighbor_trains_with_clipped_gradients_on_every_preset():
    from learned.pretrained import preset_trainer

    for name in POLICY_PRESETS:
        assert preset_trainer("policy-nearest-neighbor", name)["grad_clip"] == 1.0
        assert preset_trainer("policy-ours", name)["grad_clip"] == 0.0
    assert preset_trainer("policy-nearest-neighbor", "cpu", 7)["iterations"] == 7


def test_policy_trainer_applies_the_kind_and_preset_overrides():
    """The nearest neighbor trains as long as ours (clipped on every preset), learned action
    execution as long as ours' base and longest fine-tune together; the other kinds keep the
    preset's schedule; fine-tuning and an explicit count still win."""
    from learned.loops import POLICY_PRESETS, policy_trainer

    nn = policy_trainer("nearest-neighbor", "cpu")
    assert (nn.iterations, nn.grad_clip) == (6000, 1.0)
    assert nn.lr_step == POLICY_PRESETS["cpu"].trainer.lr_step
    for preset in ("gpu", "smoke"):
        want = POLICY_PRESETS[preset].trainer.iterations
        assert policy_trainer("nearest-neighbor", preset).iterations == want
    for kind in ("ours", "gru"):
        tc = policy_trainer(kind, "cpu")
        assert (tc.iterations, tc.grad_clip) == (6000, POLICY_PRESETS["cpu"].trainer.grad_clip)
    assert policy_trainer("learned-action", "cpu").iterations == 6000 + 1500
    assert policy_trainer("nearest-neighbor", "cpu", 300).iterations == 300
    ft = POLICY_PRESETS["cpu"].finetune.iterations
    assert policy_trainer("nearest-neighbor", "cpu", finetune=True).iterations == ft



@pytest.mark.slow
def test_compare_train_vi_iterations_sets_the_trained_planners_k(world, tmp_path):
    """``compare train mapper-planner --vi-iterations K`` trains (and ships) a planner with K steps."""
    from compare.cli import main
    from learned.pretrained import load_model

    train_mapper_planner("smoke", tmp_path / "k", resume=False, buildings=[world.building.seed],
                         iterations=2, vi_iterations=7)
    card = json.loads((tmp_path / "k" / "final.json").read_text())
    assert card["config"]["planner"]["iterations"] == 7
    model, _ = load_model(tmp_path / "k" / "final", name="mapper-planner")
    assert model.planner.cfg.iterations == 7
    # the CLI passes it on: a smoke run of the preset's K differs only there
    assert main(["train", "mapper-planner", "--preset", "smoke", "--iterations", "1",
                 "--vi-iterations", "9", "--out", str(tmp_path / "cli")]) == 0
    card = json.loads((tmp_path / "cli" / "final.json").read_text())
    assert card["config"]["planner"]["iterations"] == 9


@pytest.mark.slow
def test_compare_train_fuse_blocks_trains_and_ships_a_refined_mapper(world, tmp_path):
    """``--fuse-blocks N`` adds N residual blocks on the fused map; they train (their zero
    convolutions move) and the card rebuilds them."""
    from compare.cli import main
    from learned.pretrained import load_model

    train_mapper_planner("smoke", tmp_path / "fb", resume=False, buildings=[world.building.seed],
                         iterations=2, fuse_blocks=2)
    card = json.loads((tmp_path / "fb" / "final.json").read_text())
    assert card["config"]["mapper"]["fuse_blocks"] == 2
    model, _ = load_model(tmp_path / "fb" / "final", name="mapper-planner")
    assert len(model.mapper.refine) == 2
    assert all(blk.conv2.weight.abs().sum() > 0 for blk in model.mapper.refine)
    assert main(["train", "mapper-free-space", "--preset", "smoke", "--iterations", "1",
                 "--fuse-blocks", "1", "--out", str(tmp_path / "cli")]) == 0
    card = json.loads((tmp_path / "cli" / "final.json").read_text())
    assert card["config"]["fuse_blocks"] == 1  # the free-space model's config is its MapperConfig


@pytest.mark.slow
def test_compare_train_ego_projection_ground_trains_and_ships_it(world, tmp_path):
    """``--ego-projection ground`` adds the floor-projection path to the mapper; its zero
    convolution trains, and the card rebuilds it (mapper-planner and the free-space mapper).
    The mapper-planner presets have it (the shipped recipe); ``none`` trains the paper's."""
    from compare.cli import main
    from learned.pretrained import load_model

    train_mapper_planner("smoke", tmp_path / "gp", resume=False, buildings=[world.building.seed],
                         iterations=2)
    assert {p.ego_projection for p in PRESETS["mapper-planner"].values()} == {"ground"}
    card = json.loads((tmp_path / "gp" / "final.json").read_text())
    assert card["config"]["mapper"]["ego_projection"] == "ground"
    model, _ = load_model(tmp_path / "gp" / "final", name="mapper-planner")
    assert model.mapper.ground is not None and model.mapper.ground[-1].weight.abs().sum() > 0
    train_mapper_planner("smoke", tmp_path / "paper", resume=False, buildings=[world.building.seed],
                         iterations=1, ego_projection="none")
    model, _ = load_model(tmp_path / "paper" / "final", name="mapper-planner")
    assert model.cfg.mapper.ego_projection == "none" and model.mapper.ground is None
    assert main(["train", "mapper-free-space", "--preset", "smoke", "--iterations", "1",
                 "--ego-projection", "ground", "--out", str(tmp_path / "cli")]) == 0
    card = json.loads((tmp_path / "cli" / "final.json").read_text())
    assert card["config"]["ego_projection"] == "ground"
    model, _ = load_model(tmp_path / "cli" / "final", name="mapper-free-space")
    assert model.mapper.ground is not None


@pytest.mark.slow
def test_compare_train_images_path_records_its_layout_on_the_card(world, tmp_path):
    """``--train-images path`` trains on items laid out as full-system episodes; the card
    records it, and the loaded model plans like any other."""
    from compare.cli import main
    from learned.pretrained import load_model

    assert main(["train", "mapper-planner", "--preset", "smoke", "--iterations", "2",
                 "--train-images", "path", "--out", str(tmp_path / "p")]) == 0
    card = json.loads((tmp_path / "p" / "final.json").read_text())
    assert card["config"]["train_images"] == "path"
    model, _ = load_model(tmp_path / "p" / "final", name="mapper-planner")
    assert model.cfg.train_images == "path"
    shipped, _ = load_model("checkpoints/mapper-planner", name="mapper-planner")
    assert shipped.cfg.train_images == "window"  # a card without the field: the paper's layout


@pytest.mark.slow
def test_compare_train_image_res_sets_the_mappers_input_resolution(world, tmp_path):
    """``--image-res R`` trains a mapper on R x R images; its plans and maps then come from
    R x R renders (``compare run`` and the probe read the resolution off the card)."""
    from compare.cli import main
    from learned.pretrained import load_model
    from learned.probe import plan_success
    from sim.episodes import episode_set

    for model in ("mapper-planner", "mapper-free-space"):
        assert main(["train", model, "--preset", "smoke", "--iterations", "1", "--image-res", "64",
                     "--out", str(tmp_path / model)]) == 0
        card = json.loads((tmp_path / model / "final.json").read_text())
        assert card["config"].get("mapper", card["config"])["encoder"]["resolution"] == 64, model
    mp, _ = load_model(tmp_path / "mapper-planner" / "final", name="mapper-planner")
    assert mp.mapper.cfg.encoder.resolution == 64  # the smoke preset's is 32
    eps = list(episode_set(f"seeds:{world.building.seed}-{world.building.seed}", "full-system", 2,
                           num_buildings=1, progress=False).episodes)
    r = plan_success(mp, eps)
    assert (r["success"] * 2) % 1 == 0 and (r["collisions"] * 2) % 1 == 0, r  # means over 2 episodes


def test_a_per_setting_recipe_sets_its_schedule_unless_told():
    """``PerSetting.lr / ramp / iterations / options`` reach the per-setting config (and the
    trainer config that ``make checkpoints`` compares a run with); explicit overrides win."""
    import learned.loops as L
    from learned.pretrained import preset_trainer

    r = L.PerSetting("ours", "all-from-path", "perturb", lr=1e-5, ramp=1, iterations=(("cpu", 500),),
                     options=(("pointer_match", "window"), ("attention_sharpness", 2.0)))
    got = r.config("policy-ours@x", "cpu")
    assert (got.lr, got.ramp, got.iterations, got.augment) == (1e-5, 1, 500, "perturb")
    assert (got.pointer_match, got.attention_sharpness) == ("window", 2.0)
    assert got.base == "policy-ours" and got.finetunes and got.model_name == "policy-ours@x"
    assert got.run_trainer.lr == 1e-5 and got.run_trainer.iterations == 500
    smoke = r.config("policy-ours@x", "smoke").run_trainer
    assert smoke.iterations == POLICY_PRESETS["smoke"].finetune.iterations
    cfg = L.configure("policy-ours@all-from-path", "cpu", iterations=7, lr=3e-4, ramp=5)
    assert (cfg.lr, cfg.ramp, cfg.iterations, cfg.run_ramp) == (3e-4, 5, 7, 5)
    tc = preset_trainer("policy-ours@all-from-path", "cpu")
    assert tc["lr"] == 1e-4 and tc["iterations"] == 1000
    assert preset_trainer("policy-ours@40-from-env", "cpu")["lr"] == 3e-4  # the schedule's


def test_localization_validation_image_counts():
    from learned.loops import LOCALIZATION_PRESETS, localization_val_counts

    assert localization_val_counts(LOCALIZATION_PRESETS["cpu"].n_images) == (5, 10, 20, 40, 80)
    assert localization_val_counts((5, 10)) == (5, 10)
    assert localization_val_counts((4, 4)) == (4,)
    assert localization_val_counts((5, 30)) == (5, 10, 20, 30)


@pytest.mark.parametrize("setting", ["all-from-path", "5-from-path"])
def test_the_training_signature_encodes_the_path_images_once(setting, world):
    """With the path's own images as references, psi runs once on them for both the synthesizer
    and the auxiliary loss, with the values and gradients of encoding them twice; with other
    references (the path's views rendered as well) psi runs on each set once."""
    from learned.data import PathFollowBatcher
    from learned.encoder import EncoderConfig
    from learned.loops import PolicyModel, PolicyModelConfig, training_signature
    from learned.policy import PolicyConfig, signature_from_batch
    from learned.synthesizer import SynthesizerConfig, contrastive_aux_loss, encode_images

    torch.manual_seed(0)
    enc = EncoderConfig(resolution=32, norm="group")
    cfg = PolicyModelConfig(kind="ours", encoder=enc,
                            policy=PolicyConfig(feature_dim=enc.feature_dim, aux_loss="contrastive"),
                            synthesizer=SynthesizerConfig(feature_dim=enc.feature_dim, input_norm=True))
    model = PolicyModel(cfg)
    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(3)]
    path_images = setting != "all-from-path"
    batch = PathFollowBatcher(eps, [world], batch_size=3, reference_setting=setting, image_res=32,
                              path_images=path_images)(np.random.default_rng(0))
    calls = []
    hook = model.encoder.register_forward_pre_hook(lambda _m, args: calls.append(len(args[0])))
    sig, f_real = training_signature(model, batch, uses_features=True, aux=True, path_images=path_images)
    hook.remove()
    k = batch["ref_images"].shape[1]
    assert calls == ([3 * batch["path_images"].shape[1], 3 * k] if path_images else [3 * k])
    assert f_real.shape == sig.features.shape

    def grads(sig, f_real):
        model.zero_grad()
        (contrastive_aux_loss(sig.features, f_real, sig.mask) + sig.features.square().mean()).backward()
        return [p.grad.clone() for p in model.encoder.parameters()]

    shared = grads(sig, f_real)
    # the reference: psi twice, once inside signature_from_batch and once for the aux loss
    sig2, _ = signature_from_batch(batch, uses_features=True, encoder=model.encoder,
                                   synthesizer=model.synthesizer)
    key = "path_images" if path_images else "ref_images"
    real2 = encode_images(model.encoder, torch.as_tensor(batch[key]).movedim(-1, -3).float() / 255.0)
    real2 = real2[:, : sig2.features.shape[1]]
    assert torch.allclose(sig.features, sig2.features) and torch.allclose(f_real, real2)
    twice = grads(sig2, real2)
    assert all(torch.allclose(a, b, rtol=1e-4, atol=1e-7) for a, b in zip(shared, twice, strict=True))
    assert any(a.abs().sum() > 0 for a in shared)


@pytest.mark.slow
def test_the_rollout_and_the_loss_share_one_signature_with_the_bytes_of_two(world, tmp_path, monkeypatch):
    """The DAgger rollout's reset builds the training signature once, with gradients, for the
    loss too (``SharedSignaturePolicy``): psi runs once on an iteration's references, and the
    run ends on the same weights, byte for byte, as one that encodes them again for the loss
    (all from path, and a fine-tune whose aux loss reads the path's views)."""
    from learned.checkpoint import read_card
    from learned.loops_policy import SharedSignaturePolicy
    from learned.policy import BatchedPolicy

    ref = BuildingRef("test", 0, world.building.seed)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(2)]
    b = [world.building.seed]

    def run(tag):
        train_policy("ours", "smoke", tmp_path / tag / "base", buildings=b, iterations=4, episodes=eps)
        train("policy-ours@40-from-env", "smoke", tmp_path / tag / "ft", buildings=b, episodes=eps,
              iterations=3, init=str(tmp_path / tag / "base" / "final"))
        return [read_card(tmp_path / tag / r / "final")["weights"]["sha256"] for r in ("base", "ft")]

    import learned.loops_policy as LP
    import learned.policy as P

    calls = []
    for mod in (LP, P):  # every psi of a batch of image sets goes through encode_images
        monkeypatch.setattr(mod, "encode_images", lambda enc, x, *a, _f=mod.encode_images, **k:
                            calls.append(1) or _f(enc, x, *a, **k))
    shared = run("shared")
    n_shared = len(calls)
    monkeypatch.setattr(SharedSignaturePolicy, "reset", BatchedPolicy.reset)  # the rollout encodes again
    calls.clear()
    twice = run("twice")
    assert shared == twice
    assert len(calls) - n_shared == 4 + 3  # one psi of the references fewer per iteration
