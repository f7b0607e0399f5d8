"""Training data under realistic sensing: jittered render banks, live photometric noise, poses
registered where the cameras were (:meth:`learned.data.WorldData.sense`)."""

from __future__ import annotations

import numpy as np
import pytest

from learned.data import PathFollowBatcher, WorldPool
from learned.mapper_data import FreeSpaceBatcher
from sim.episodes import EpisodeConfig, make_episode
from sim.sensing import REALISTIC, SensingConfig, bank_jitter, frame_noise, photometric_batch
from sim.splits import BuildingRef
from sim.types import FORWARD
from sim.world import sensed_state_renders, state_renders
from tests.seeds import WORLD_SEED

RES = 16  # every state of the building is rendered once per bank: keep it small


@pytest.fixture(scope="module")
def pool(world, cache_dir):
    return WorldPool([world], image_res=RES, cache=cache_dir, sensing=REALISTIC, variants=2)


@pytest.fixture(scope="module")
def episodes(world):
    ref = BuildingRef("seeds", 0, WORLD_SEED)
    return [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(6)]


def test_banks_are_jittered_renders_registered_at_their_cameras(world, cache_dir):
    ideal = state_renders(world, RES, cache=cache_dir)
    (a, pa), (b, pb) = (sensed_state_renders(world, RES, REALISTIC, k, cache=cache_dir) for k in (0, 1))
    assert a.shape == b.shape == ideal.shape and a.dtype == np.uint8
    assert not np.array_equal(a, ideal) and not np.array_equal(a, b)
    truth = world.lattice.pose(world.lattice.valid_states())
    jit = bank_jitter(REALISTIC, world.building.seed, 0, len(truth))
    np.testing.assert_allclose(pa, truth + jit[:, [0, 1, 3]])
    assert np.abs(pa - truth)[:, :2].max() < 10 * REALISTIC.xy_sigma_m
    again, _ = sensed_state_renders(world, RES, REALISTIC, 0, cache=cache_dir)
    assert np.array_equal(again, a)  # cached, same bytes


def test_photometric_batch_has_the_frame_noise_statistics():
    cfg = SensingConfig(mode="realistic", gain_log_sigma=0.0, white_balance_sigma=0.0)
    flat = np.full((8, 32, 32, 3), 128, np.uint8)
    out = photometric_batch(flat, cfg, np.random.default_rng(0)).astype(np.float64) / 255.0
    i = 128 / 255.0
    assert out.std() == pytest.approx(np.sqrt(cfg.read_noise**2 + cfg.shot_noise**2 * i), rel=0.1)
    gains = photometric_batch(flat, REALISTIC, np.random.default_rng(1)).reshape(8, -1, 3).mean(axis=1)
    assert gains.std(axis=0).min() > 2.0  # one exposure and white balance per image
    assert frame_noise(REALISTIC, 0, 0, 0, 0) is not None


def test_sensed_views_never_repeat_and_are_registered_where_taken(pool, world):
    wd = pool[world.building.seed]
    rows = np.array([5, 5, 5, 9])
    im1, p1 = wd.sense_rows(rows, np.random.default_rng(0))
    im2, p2 = wd.sense_rows(rows, np.random.default_rng(0))
    assert np.array_equal(im1, im2) and np.array_equal(p1, p2)  # a function of the generator
    blobs = {x.tobytes() for x in im1}
    assert len(blobs) == 4  # the same state three times: three different views
    banks = wd.banks
    for r, p in zip(rows, p1, strict=True):
        assert any(np.allclose(p, poses[r]) for _, poses in banks)


def test_a_realistic_rollout_shows_a_failed_forward_as_a_new_frame(pool, episodes):
    pf = PathFollowBatcher(episodes, pool, policy=lambda o, t: np.full(len(o), FORWARD), beta=0.0,
                           batch_size=3, image_res=RES, p_fail=1.0, path_images=True)
    batch = pf(np.random.default_rng(2), 0)
    obs = batch["obs"]
    assert (batch["forward_failed"]).all()  # the robot never moves
    for b in range(obs.shape[0]):
        frames = {obs[b, t].tobytes() for t in range(obs.shape[1])}
        assert len(frames) == obs.shape[1]
        refs = {x.tobytes() for x in batch["ref_images"][b]}
        assert not frames & refs
    start = batch["states"][:, 0]
    shift = np.stack([pool[e.building_seed].lattice.pose(np.array(e.start)) for e in
                      (episodes[i] for i in batch["episode"])])[:, :2]
    ref_truth = np.stack([pool[episodes[i].building_seed].lattice.pose(batch["ref_states"][b])
                          for b, i in enumerate(batch["episode"])])
    err = np.abs(batch["ref_poses"][..., :2] + shift[:, None] - ref_truth[..., :2])
    assert 0 < err.max() < 10 * REALISTIC.xy_sigma_m  # jittered, not the lattice poses
    assert start.shape == (3, 3)


def test_the_mapper_batches_read_the_sensed_views(pool):
    b = FreeSpaceBatcher(pool, batch_size=1, image_res=RES)(np.random.default_rng(0), 0)
    ideal_pool = WorldPool(list(pool.seeds), image_res=RES, cache=pool.cache)
    c = FreeSpaceBatcher(ideal_pool, batch_size=1, image_res=RES)(np.random.default_rng(0), 0)
    assert b["images"].shape == c["images"].shape and not np.array_equal(b["images"], c["images"])
    assert np.array_equal(b["states"], c["states"])  # same draws of where, other views of it


@pytest.mark.slow
def test_a_realistic_training_run_says_so_and_ships_apart(world, cache_dir, tmp_path):
    """``train_shipped(sensing="realistic")`` trains on sensed views and records it on the card;
    a realistic card is not a finished ideal model (nor the reverse)."""
    import json

    from learned.checkpoint import read_card
    from learned.pretrained import is_finished, train_shipped
    from sim.cache import Cache

    out = train_shipped("smoke", tmp_path / "ck", workdir=tmp_path / "runs", buildings=[world.building.seed],
                        episodes=2, cache=Cache(cache_dir), iterations=2, models=("mapper-free-space",),
                        sensing="realistic")
    stem = out["mapper-free-space"]
    card = read_card(stem)
    assert card["seeds"]["sensing"] == "realistic" and card["training_config"]["sensing"] == "realistic"
    # a finished run on the preset: finished for its own sensing only
    path = stem.with_suffix(".json")
    c = json.loads(path.read_text())
    from learned.pretrained import preset_trainer

    c["trainer"], c["finished"] = preset_trainer("mapper-free-space", "smoke"), True
    path.write_text(json.dumps(c))
    assert is_finished(stem, "smoke", "realistic") and not is_finished(stem, "smoke", "ideal")
    c["seeds"].pop("sensing")
    path.write_text(json.dumps(c))
    assert is_finished(stem, "smoke", "ideal") and not is_finished(stem, "smoke", "realistic")


def test_commands_read_the_realistic_set_when_there_is_one(tmp_path, monkeypatch):
    from compare.commands.common import sensed_checkpoints

    monkeypatch.setenv("NAVCOMPARE_CHECKPOINTS", str(tmp_path))
    said = []
    assert sensed_checkpoints(None, "ideal", said.append) is None and not said
    assert sensed_checkpoints(None, "realistic", said.append) is None
    assert "no models trained on realistic views" in said[-1]
    (tmp_path / "realistic").mkdir()
    (tmp_path / "realistic" / "classical.json").write_text("{}")  # the classical side's card alone
    assert sensed_checkpoints(None, "realistic", said.append) is None
    assert "ideal-trained set runs, with the classical card tuned on realistic views" in said[-1]
    (tmp_path / "realistic" / "policy-ours.json").write_text("{}")
    (tmp_path / "realistic" / "policy-ours.pt").write_bytes(b"")
    assert sensed_checkpoints(None, "realistic", said.append) == tmp_path / "realistic"
    assert sensed_checkpoints(tmp_path / "mine", "realistic", said.append) == tmp_path / "mine"


def test_the_classical_card_under_realistic_sensing(tmp_path, monkeypatch):
    """The classical rows read the realistic card under realistic sensing when it exists (with
    the default directory), the ideal one otherwise; a given directory is taken as it is."""
    from compare.methods import classical_card_path

    monkeypatch.setenv("NAVCOMPARE_CHECKPOINTS", str(tmp_path))
    assert classical_card_path(None, True) == tmp_path / "classical.json"
    (tmp_path / "realistic").mkdir()
    (tmp_path / "realistic" / "classical.json").write_text("{}")
    assert classical_card_path(None, True) == tmp_path / "realistic" / "classical.json"
    assert classical_card_path(None, False) == tmp_path / "classical.json"
    assert classical_card_path(tmp_path / "mine", True) == tmp_path / "mine" / "classical.json"


def test_a_drift_rollout_without_noise_is_the_lattice_one_and_with_noise_drifts(world, cache_dir, episodes):
    """Training rollouts under ``drift``: with zero noise the same states, actions and views as on
    the lattice (views rendered live at the continuous poses); with the default noise the poses
    leave the lattice and the states are the valid states nearest them."""
    from learned.data import dagger_rollout
    from sim.sensing import DRIFT, ActuationConfig

    still = ActuationConfig(mode="drift", forward_sigma=0.0, lateral_sigma_m=0.0, heading_sigma_deg=0.0,
                            turn_sigma_deg=0.0)
    eps = episodes[:3]
    base = dagger_rollout(eps, None, np.random.default_rng(0),
                          WorldPool([world], image_res=RES, cache=cache_dir))
    zero = dagger_rollout(eps, None, np.random.default_rng(0),
                          WorldPool([world], image_res=RES, cache=cache_dir, actuation=still))
    for k in ("states", "actions", "forward_failed", "distance", "obs"):
        assert np.array_equal(base[k], zero[k]), k
    noisy = dagger_rollout(eps, None, np.random.default_rng(0),
                           WorldPool([world], image_res=RES, cache=cache_dir, actuation=DRIFT))
    lat = world.lattice
    off = np.hypot(*(noisy["poses"][..., :2] - lat.pose(noisy["states"])[..., :2]).transpose(2, 0, 1))
    assert off.max() > 0.01 and off.max() < lat.config.step_m  # off the lattice, snapped to the nearest node
    for b in range(len(eps)):
        for t in range(noisy["poses"].shape[1]):
            assert tuple(noisy["states"][b, t]) == lat.nearest_valid_state(noisy["poses"][b, t])


def test_sweeps_map_with_the_card_compare_run_uses(tmp_path, monkeypatch):
    """The mapping sweep's classical settings are the ones ``compare run`` loads: under realistic
    sensing the realistic card (here the shipped one), under ideal the ideal card or, with none,
    the code's defaults."""
    import dataclasses
    import shutil

    from classical.pipeline import ClassicalConfig
    from compare.methods import classical_config
    from compare.sweep.common import _classical_config
    from learned.catalog import REPO_ROOT

    monkeypatch.setenv("NAVCOMPARE_CHECKPOINTS", str(tmp_path))
    (tmp_path / "realistic").mkdir()
    shutil.copy(REPO_ROOT / "checkpoints" / "realistic" / "classical.json", tmp_path / "realistic")
    real = _classical_config("rgbd", "realistic")
    assert real.source == "rgbd" and real.tracker.still_test == "parallax"
    assert real == dataclasses.replace(classical_config(None, True), source="rgbd")
    assert _classical_config("sfm", "ideal") == ClassicalConfig()
