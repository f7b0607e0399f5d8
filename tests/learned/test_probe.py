"""`compare probe`: the signature-use probes of a policy checkpoint."""

from __future__ import annotations

import json

import pytest

from compare.cli import main


@pytest.mark.slow
def test_probe_reports_feature_spread_synthesis_and_signature_use(use_smoke_checkpoints, capsys):
    from learned.probe import probe_policy

    ck = use_smoke_checkpoints
    doc = probe_policy(ck / "policy-ours", episodes=4, split="seeds:200000-200000")
    assert doc["episodes"] == 4
    # distinct views give distinct features, and so do their syntheses
    assert doc["feature_std"] > 0 and doc["real_var"] > 0 and doc["synth_var"] > 0
    assert -1.0 <= doc["synth_cos"] <= 1.0 and -1.0 <= doc["synth_cos_other"] <= 1.0
    assert doc["logit_change_refs_reversed"] > 0  # ours reads its reference images
    for p in ("rollout_p0.0", "rollout_p0.2"):
        ro = doc[p]
        assert (ro["success"] * 4) % 1 == pytest.approx(0.0, abs=1e-9), ro  # a share of 4 episodes
        bins = ro["action_optimal_by_pointer_error"]
        steps = sum(b["steps"] for b in bins.values())
        assert steps > 0 and ro["pointer_error"] >= 0.0
        # the bins split the on-path steps: with none off the path, they average to the whole
        binned = sum(b["steps"] * b["action_optimal"] for b in bins.values() if b["steps"]) / steps
        assert ro["off_path"] > 0 or ro["action_optimal"] == pytest.approx(binned), (ro, bins)
        assert 0.0 <= ro["pointer_increment"]["p10"] <= ro["pointer_increment"]["p90"] <= 1.0
    for p in ("rollout_p0.0_oracle_pointer", "rollout_p0.2_oracle_pointer"):
        ro = doc[p]  # the pointer is set to the true state's entry on every step on the plan
        assert ro["pointer_error"] == pytest.approx(0.0, abs=1e-6), ro
    gru = probe_policy(ck / "policy-gru", episodes=4, split="seeds:200000-200000")
    assert "pointer_error" not in gru["rollout_p0.2"]  # no pointer to lose
    assert "rollout_p0.2_oracle_pointer" not in gru
    la = probe_policy(ck / "policy-learned-action", episodes=4, split="seeds:200000-200000")
    assert "synth_cos" not in la  # no features in an actions-only signature
    assert la["logit_change_refs_reversed"] == 0.0  # ... so its images cannot matter
    assert main(["probe", str(ck / "policy-ours"), "--episodes", "4", "--split", "seeds:200000-200000"]) == 0
    assert json.loads(capsys.readouterr().out)["iterations"] == doc["iterations"]


@pytest.mark.slow
def test_probe_asks_a_mapper_whether_it_uses_its_images(use_smoke_checkpoints, capsys):
    from learned.probe import probe_mapper

    ck = use_smoke_checkpoints
    for name, metric in (("mapper-planner", "greedy_optimal"), ("mapper-free-space", "free_space_ap")):
        doc = probe_mapper(ck / name, batches=1, batch_size=2, split="seeds:200000-200000", buildings=1)
        assert doc["model"] == name and doc["metric"] == metric
        for k in ("real", "gray", "shuffled"):
            assert 0.0 <= doc[k] <= 1.0, (name, k, doc[k])
        assert doc["image_gain"] == pytest.approx(doc["real"] - doc["gray"])
    with pytest.raises(ValueError, match="not a mapper"):
        probe_mapper(ck / "policy-ours", batches=1, split="seeds:200000-200000", buildings=1)
    assert main(["probe", str(ck / "mapper-free-space"), "--episodes", "8",
                 "--split", "seeds:200000-200000"]) == 0
    assert json.loads(capsys.readouterr().out)["model"] == "mapper-free-space"


@pytest.mark.slow
def test_probe_executes_a_planners_plans_with_and_without_blocked_forwards(use_smoke_checkpoints, capsys):
    from learned.probe import probe_plans

    ck = use_smoke_checkpoints
    doc = probe_plans(ck / "mapper-planner", episodes=2, split="seeds:200000-200000",
                      free_space=ck / "mapper-free-space", thresholds=(0.3, 0.6))
    assert doc["episodes"] == 2
    # the smoke mapper-planner is trained with the free-space loss (as every preset): its own head too
    assert set(doc["variants"]) == {"as_trained", "walls_known", "nodes_known", "free_space_mapper@0.3",
                                    "free_space_mapper@0.6", "own_head@0.3", "own_head@0.6"}
    for v in doc["variants"].values():  # shares of 2 episodes, collisions a mean count over them
        assert (v["success"] * 2) % 1 == 0 and (v["reached_goal_imagined"] * 2) % 1 == 0, v
        assert (v["collisions"] * 2) % 1 == 0 and v["collisions"] >= 0.0, v
    # with the true walls the read-off stops at its first blocked forward: one collision at most
    assert doc["variants"]["walls_known"]["collisions"] <= 1.0
    # the training loop's validation metric is the probe's as-trained row on the same episodes
    from learned.pretrained import load_model
    from learned.probe import plan_success
    from sim.episodes import episode_set

    eps = episode_set("seeds:200000-200000", "full-system", 2, progress=False).episodes
    ps = plan_success(load_model(ck / "mapper-planner")[0], eps)
    assert ps == {k: doc["variants"]["as_trained"][k] for k in ("success", "collisions")}
    assert set(doc["node_ap"]) == {"free_space_mapper", "own_head"}
    assert all(0.0 <= v <= 1.0 for v in doc["node_ap"].values())
    with pytest.raises(ValueError, match="not a mapper-planner"):
        probe_plans(ck / "mapper-free-space", episodes=2, split="seeds:200000-200000")
    with pytest.raises(ValueError, match="not mapper-free-space"):
        probe_plans(ck / "mapper-planner", episodes=2, split="seeds:200000-200000",
                    free_space=ck / "policy-ours")
    assert main(["probe", str(ck / "mapper-planner"), "--free-space", str(ck / "mapper-free-space")]) == 2
    assert "--plans" in capsys.readouterr().err
    assert main(["probe", str(ck / "mapper-planner"), "--plans", "--thresholds", "0.5,2"]) == 2
    assert "--thresholds" in capsys.readouterr().err
    assert main(["probe", str(ck / "mapper-planner"), "--plans", "--episodes", "2",
                 "--split", "seeds:200000-200000"]) == 0
    assert json.loads(capsys.readouterr().out)["variants"]["as_trained"] == doc["variants"]["as_trained"]
    # value iteration's K at planning time: the card's by default, any other on request
    k = doc["vi_iterations"]
    assert doc["planner_reward"] == "free"
    same = probe_plans(ck / "mapper-planner", episodes=2, split="seeds:200000-200000",
                       free_space=ck / "mapper-free-space", thresholds=(0.3, 0.6), vi_iterations=k)
    assert same["variants"] == doc["variants"]
    assert main(["probe", str(ck / "mapper-planner"), "--plans", "--episodes", "2", "--split",
                 "seeds:200000-200000", "--vi-iterations", str(2 * k)]) == 0
    assert json.loads(capsys.readouterr().out)["vi_iterations"] == 2 * k
    assert main(["probe", str(ck / "mapper-planner"), "--plans", "--vi-iterations", "0"]) == 2
    assert "--vi-iterations" in capsys.readouterr().err
    assert main(["probe", str(ck / "mapper-planner"), "--vi-iterations", "80"]) == 2
    assert "needs --plans" in capsys.readouterr().err


@pytest.mark.slow
def test_probe_sensitivity_measures_feature_change_against_a_move(use_smoke_checkpoints, capsys):
    from learned.probe import SENSITIVITY_ROWS, probe_sensitivity

    ck = use_smoke_checkpoints
    doc = probe_sensitivity(ck / "policy-ours", episodes=3, split="seeds:200000-200000")
    rows = doc["relative_change"]
    assert tuple(rows) == SENSITIVITY_ROWS and doc["model"] == "policy-ours"
    assert rows["identity"] == {"median": 0.0, "mean": 0.0, "p90": 0.0, "views": 3}
    for name, r in rows.items():
        assert r["views"] >= 1 and 0.0 <= r["median"] <= r["p90"] and r["mean"] >= 0.0, (name, r)
    assert rows["other_view"]["median"] > 0.0 and rows["perturb"]["median"] > 0.0
    assert probe_sensitivity(ck / "policy-ours", episodes=3, split="seeds:200000-200000") == doc  # same seed
    mp = probe_sensitivity(ck / "mapper-planner", episodes=2, split="seeds:200000-200000")
    assert mp["model"] == "mapper-planner" and mp["relative_change"]["identity"]["median"] == 0.0
    assert main(["probe", str(ck / "policy-ours"), "--sensitivity", "--episodes", "2",
                 "--split", "seeds:200000-200000"]) == 0
    assert json.loads(capsys.readouterr().out)["relative_change"]["identity"]["views"] == 2
    assert main(["probe", str(ck / "mapper-planner"), "--sensitivity", "--plans"]) == 2
    err = capsys.readouterr().err
    assert "--sensitivity" in err and len(err.strip().splitlines()) == 1


def test_probe_refuses_what_is_not_a_policy(tmp_path, capsys):
    assert main(["probe", str(tmp_path / "nothing")]) == 2
    assert "missing" in capsys.readouterr().err


def test_oracle_pointer_sets_the_pointer_to_the_true_entry_on_the_plan_only():
    import numpy as np
    import torch

    from learned.policy import BatchedPolicy, PathSignaturePolicy, PolicyConfig
    from learned.probe import OraclePointerPolicy

    cfg = PolicyConfig(feature_dim=8, hidden=16, value_dim=16, signature="actions")
    torch.manual_seed(0)
    model = PathSignaturePolicy(cfg)
    enc = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.LazyLinear(8))
    refs = {"plan_actions": np.array([[3, 3, 1, 3], [3, 2, 3, -1]]), "plan_len": np.array([4, 3]),
            "plan_states": np.array([[[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 0, 1], [2, 1, 1]],
                                     [[5, 5, 0], [6, 5, 0], [6, 5, 3], [6, 4, 3], [-1, -1, -1]]]),
            "start_pose": np.zeros((2, 3), np.float32), "goal_pose": np.zeros((2, 3), np.float32),
            "ref_images": np.zeros((2, 1, 4, 4, 3), np.uint8), "ref_poses": np.zeros((2, 1, 3), np.float32),
            "ref_mask": np.ones((2, 1), bool), "ref_states": np.zeros((2, 1, 3), np.int64)}
    pol = OraclePointerPolicy(BatchedPolicy(model, None, enc), refs["plan_states"])
    pol.reset(refs)
    obs = np.zeros((2, 4, 4, 3), np.uint8)
    pol.observe_states(np.array([[2, 0, 1], [9, 9, 0]]))  # entry 4 of the first plan; off the second
    pol(obs, 0)
    assert pol.eta[-1][0] == 4.0 and pol.eta[-1][1] == 1.0  # off the plan: the policy's own (eta_1 = 1)
    assert pol.overridden == 1
    own = float(pol.policy._state.eta[1])
    pol.observe_states(np.array([[2, 1, 1], [9, 9, 0]]))
    pol(obs, 1)
    assert pol.eta[-1][0] == 5.0 and pol.eta[-1][1] == pytest.approx(own)
    matched = PolicyConfig(feature_dim=8, hidden=16, value_dim=16, pointer_match="window")
    with pytest.raises(ValueError, match="oracle pointer"):  # the matched pointer would override it
        OraclePointerPolicy(BatchedPolicy(PathSignaturePolicy(matched), None, enc), refs["plan_states"])
    with pytest.raises(ValueError, match="oracle pointer"):
        before = PolicyConfig(feature_dim=8, hidden=16, value_dim=16, signature="actions",
                              pointer_update="before")
        OraclePointerPolicy(BatchedPolicy(PathSignaturePolicy(before), None, enc), refs["plan_states"])
