"""Setting families (issue 45): reference settings of any count, the family policy's batches,
and which checkpoint a setting is served by (never one of the other family)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from learned.catalog import (
    base_candidate,
    fine_tune_candidate,
    policy_checkpoint,
    served_note,
    stale_selection,
    trained_references,
)
from learned.checkpoint import CARD_FORMAT, CheckpointError
from learned.data import (
    PathFollowBatcher,
    WorldPool,
    draw_family_count,
    family_eval_settings,
    family_setting,
)
from sim.episodes import (
    EpisodeConfig,
    make_episode,
    parse_setting,
    path_reference_states,
    setting_family,
    setting_reference_states,
)
from sim.splits import BuildingRef
from tests.seeds import WORLD_SEED

RES = 32


@pytest.fixture(scope="module")
def episodes(world):
    ref = BuildingRef("seeds", 0, WORLD_SEED)
    return [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(3)]


def _fake(ck, name: str, reference_setting: str = "all-from-path", counts=None) -> None:
    """A checkpoint's two files as the catalog sees them (the card's training references)."""
    ck.mkdir(parents=True, exist_ok=True)
    (ck / f"{name}.pt").write_bytes(name.encode())
    seeds = {"reference_setting": reference_setting, **({"reference_counts": counts} if counts else {})}
    card = {"format": CARD_FORMAT, "name": name, "weights": {"sha256": name}, "seeds": seeds}
    (ck / f"{name}.json").write_text(json.dumps(card))


# ----------------------------------------------------------------------------- settings
def test_settings_parse_into_their_family_and_count():
    assert parse_setting("5-from-path") == ("path", 5)
    assert parse_setting("all-from-path") == ("path", None)
    assert parse_setting("160-from-env") == ("env", 160)
    assert setting_family("40-from-env") == "env" and setting_family("10-from-path") == "path"
    for bad in ("all-from-env", "0-from-env", "5-from-sky", "env", "-3-from-path"):
        with pytest.raises(ValueError, match="k-from-path"):
            parse_setting(bad)


def test_any_path_count_is_a_stable_subset_of_the_plan(world, episodes):
    e = episodes[0]
    lat = world.lattice
    assert setting_reference_states(lat, e, "5-from-path") == tuple(e.references["5-from-path"])  # stored
    seven = setting_reference_states(lat, e, "7-from-path")
    assert seven == path_reference_states(e, 7) == path_reference_states(e, 7)
    assert len(set(seven)) == 7 and set(seven) <= set(e.plan_states)
    order = [e.plan_states.index(s) for s in seven]
    assert order == sorted(order)  # in path order
    assert setting_reference_states(lat, e, "500-from-path") == tuple(e.plan_states)  # k past the path: all


def test_family_counts_are_log_uniform_in_range_and_validated_on_the_sweep_counts():
    rng = np.random.default_rng(0)
    n = np.array([draw_family_count(rng, (5, 160)) for _ in range(4000)])
    assert n.min() == 5 and n.max() == 160
    # as many draws in 5-20 as in 40-160 (a factor 4 each); a uniform draw would put 4/155 below 10
    assert abs(np.mean(n <= 20) - np.mean(n >= 40)) < 0.04 and np.mean(n < 10) > 0.15
    assert family_eval_settings("env", (5, 160)) == tuple(f"{k}-from-env" for k in (5, 10, 20, 40, 80, 160))
    assert family_eval_settings("path", (5, 32)) == ("5-from-path", "10-from-path", "all-from-path")
    assert family_setting("path", None) == "all-from-path"
    with pytest.raises(ValueError):
        draw_family_count(rng, (10, 5))


def test_a_family_batch_draws_one_count_and_the_policy_reads_5_and_160_images_in_one_batch(
        world, cache_dir, episodes):
    from learned.encoder import EncoderConfig
    from learned.models import PolicyModel, PolicyModelConfig
    from learned.policy import BatchedPolicy, PolicyConfig, signature_from_batch
    from learned.synthesizer import SynthesizerConfig

    pool = WorldPool([world], image_res=RES, cache=cache_dir)
    pf = PathFollowBatcher(episodes, pool, batch_size=4, image_res=RES, reference_setting="env",
                           counts=(5, 160))
    with pytest.raises(ValueError, match="needs each episode's setting"):
        pf.references(episodes[:1])
    b = pf(np.random.default_rng(3))
    k = b["ref_mask"].sum(1)
    assert len(set(k)) == 1 and 5 <= k[0] <= 160  # one count per batch

    refs = pf.references(episodes[:2], settings=["5-from-env", "160-from-env"])
    assert refs["ref_images"].shape[1] == 160 and list(refs["ref_mask"].sum(1)) == [5, 160]
    torch.manual_seed(0)
    enc = EncoderConfig(resolution=RES, feature_dim=32)
    model = PolicyModel(PolicyModelConfig(kind="ours", encoder=enc, policy=PolicyConfig(feature_dim=32),
                                          synthesizer=SynthesizerConfig(feature_dim=32)))
    model.eval()
    alone = pf.references(episodes[:1], settings=["5-from-env"])
    with torch.no_grad():
        both, _ = signature_from_batch(refs, uses_features=True, encoder=model.encoder,
                                       synthesizer=model.synthesizer)
        one, _ = signature_from_batch(alone, uses_features=True, encoder=model.encoder,
                                      synthesizer=model.synthesizer)
    j = int(one.mask[0].sum())
    assert torch.isfinite(both.features).all()
    assert torch.allclose(both.features[0, :j], one.features[0, :j], atol=1e-5)  # padding is masked out
    pair, single = BatchedPolicy(model.policy, model.synthesizer, model.encoder), \
        BatchedPolicy(model.policy, model.synthesizer, model.encoder)
    pair.reset(refs), single.reset(alone)
    obs = np.stack([pool[e.building_seed].images(np.array([e.start]))[0] for e in episodes[:2]])
    for t in range(3):
        assert pair(obs, t)[0] == single(obs[:1], t)[0]


# ----------------------------------------------------------------------------- serving
def test_an_env_setting_without_its_model_falls_back_within_its_family(tmp_path):
    ck = tmp_path / "ck"
    _fake(ck, "policy-ours")
    _fake(ck, "policy-ours@40-from-env", "40-from-env")
    assert policy_checkpoint("ours", "20-from-env", ck).name == "policy-ours@40-from-env"
    assert policy_checkpoint("ours", "160-from-env", ck, "base").name == "policy-ours@40-from-env"
    assert policy_checkpoint("ours", "5-from-path", ck).name == "policy-ours"
    assert policy_checkpoint("ours", "all-from-path", ck).name == "policy-ours"
    _fake(ck, "policy-ours@10-from-env", "10-from-env")
    assert policy_checkpoint("ours", "20-from-env", ck).name == "policy-ours@40-from-env"  # a tie: the larger
    assert policy_checkpoint("ours", "12-from-env", ck).name == "policy-ours@10-from-env"
    # the family model, once there, serves every N without its own model and, by default, those too
    _fake(ck, "policy-ours@env", "env", [5, 160])
    for n in (5, 20, 40, 160):
        assert policy_checkpoint("ours", f"{n}-from-env", ck).name == "policy-ours@env"
    assert policy_checkpoint("ours", "40-from-env", ck, "fine-tune").name == "policy-ours@40-from-env"
    assert base_candidate("ours", "40-from-env", ck).name == "policy-ours@env"
    assert base_candidate("ours", "10-from-path", ck).name == "policy-ours"
    # no environment policy of a kind at all: its family model is what is missing, never policy-gru
    _fake(ck, "policy-gru")
    assert policy_checkpoint("gru", "40-from-env", ck).name == "policy-gru@env"
    assert not (ck / "policy-gru@env.pt").exists()
    # a path family model serves the path counts without their own
    _fake(ck, "policy-gru@path", "path", [5, 32])
    assert policy_checkpoint("gru", "7-from-path", ck).name == "policy-gru@path"
    assert policy_checkpoint("gru", "7-from-path", ck, "base").name == "policy-gru"
    # the image-free learned action executor: one model everywhere
    _fake(ck, "policy-learned-action")
    assert policy_checkpoint("learned-action", "20-from-env", ck).name == "policy-learned-action"
    with pytest.raises(CheckpointError, match="not k-from-path"):
        policy_checkpoint("ours", "all-from-env", ck)


def test_an_env_selection_weighs_the_family_model_and_a_stale_one_is_refused(tmp_path):
    ck = tmp_path / "ck"
    _fake(ck, "policy-ours")
    _fake(ck, "policy-ours@40-from-env", "40-from-env")
    # decided (as before the family models) against policy-ours: valid while no family model exists
    choice = {"serve": "fine-tune", "base": {"name": "policy-ours", "sha256": "policy-ours"},
              "fine_tune": {"name": "policy-ours@40-from-env", "sha256": "policy-ours@40-from-env"}}
    (ck / "selection.json").write_text(json.dumps({"choices": {"ours": {"40-from-env": choice}}}))
    assert policy_checkpoint("ours", "40-from-env", ck).name == "policy-ours@40-from-env"
    _fake(ck, "policy-ours@env", "env", [5, 160])
    with pytest.raises(CheckpointError, match="compare select"):
        policy_checkpoint("ours", "40-from-env", ck)
    choice["base"] = {"name": "policy-ours@env", "sha256": "policy-ours@env"}
    for serve, want in (("base", "policy-ours@env"), ("fine-tune", "policy-ours@40-from-env")):
        choice["serve"] = serve
        (ck / "selection.json").write_text(json.dumps({"choices": {"ours": {"40-from-env": choice}}}))
        assert policy_checkpoint("ours", "40-from-env", ck).name == want
    assert policy_checkpoint("ours", "80-from-env", ck).name == "policy-ours@env"


def test_a_count_without_its_own_model_weighs_the_family_model_against_the_nearest_count(tmp_path):
    ck = tmp_path / "ck"
    _fake(ck, "policy-ours")
    _fake(ck, "policy-ours@40-from-env", "40-from-env")
    _fake(ck, "policy-ours@env", "env", [5, 160])
    assert fine_tune_candidate("ours", "20-from-env", ck).name == "policy-ours@40-from-env"
    assert fine_tune_candidate("ours", "40-from-env", ck).name == "policy-ours@40-from-env"
    assert fine_tune_candidate("ours", "5-from-path", ck).name == "policy-ours@5-from-path"  # missing
    assert fine_tune_candidate("gru", "20-from-env", ck).name == "policy-gru@20-from-env"
    # without a choice the family model serves; --checkpoint-selection fine-tune the nearest count
    assert policy_checkpoint("ours", "20-from-env", ck).name == "policy-ours@env"
    assert policy_checkpoint("ours", "20-from-env", ck, "fine-tune").name == "policy-ours@40-from-env"
    assert policy_checkpoint("ours", "20-from-env", ck, "base").name == "policy-ours@env"
    choice = {"serve": "fine-tune", "base": {"name": "policy-ours@env", "sha256": "policy-ours@env"},
              "fine_tune": {"name": "policy-ours@40-from-env", "sha256": "policy-ours@40-from-env"}}
    (ck / "selection.json").write_text(json.dumps({"choices": {"ours": {"20-from-env": choice}}}))
    assert policy_checkpoint("ours", "20-from-env", ck).name == "policy-ours@40-from-env"
    assert policy_checkpoint("ours", "10-from-env", ck).name == "policy-ours@env"  # no choice there
    assert stale_selection(ck) == []
    # a per-count model nearer 20 arrives: the choice was made against another candidate
    _fake(ck, "policy-ours@20-from-env", "20-from-env")
    assert stale_selection(ck) == ["policy-ours@20-from-env"]
    with pytest.raises(CheckpointError, match="compare select"):
        policy_checkpoint("ours", "20-from-env", ck)


def test_a_model_trained_for_another_count_or_family_is_named_in_one_line(tmp_path):
    ck = tmp_path / "ck"
    _fake(ck, "policy-ours")
    _fake(ck, "policy-ours@40-from-env", "40-from-env")
    _fake(ck, "policy-ours@env", "env", [5, 160])
    assert trained_references(json.loads((ck / "policy-ours.json").read_text())) == ("path", None)
    assert trained_references(json.loads((ck / "policy-ours@env.json").read_text())) == ("env", (5, 160))
    assert served_note("ours", "40-from-env", ck / "policy-ours@40-from-env") is None
    assert served_note("ours", "all-from-path", ck / "policy-ours") is None
    assert served_note("ours", "80-from-env", ck / "policy-ours@env") is None
    note = served_note("ours", "20-from-env", ck / "policy-ours@40-from-env")
    assert note == "ours at 20-from-env runs policy-ours@40-from-env, trained on 40-from-env"
    assert "5-160 env images" in served_note("ours", "400-from-env", ck / "policy-ours@env")
    assert "other setting family" in served_note("ours", "40-from-env", ck / "policy-ours")
    assert served_note("learned-action", "40-from-env", ck / "policy-ours") is None
