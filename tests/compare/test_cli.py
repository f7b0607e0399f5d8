"""The command line: bad input exits 2 with one line; ``compare scenes`` writes what it promises."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from compare.cli import main


@pytest.mark.parametrize("argv,needle", [
    (["scenes", "--split", "tset", "--out", "X"], "tset"),
    (["scenes", "--split", "test", "--count", "0", "--out", "X"], "--count"),
    (["scenes", "--out", "X", "--texture-richness", "1.5"], "texture_richness"),
    (["scenes", "--split", "seeds:9-3", "--out", "X"], "seeds:9-3"),
    (["episodes", "--task", "flying"], "flying"),
    (["episodes", "--p-fail", "1.5"], "--p-fail"),
    (["episodes", "--split", "seeds:1-0"], "seeds:1-0"),
    (["bench", "gpu"], "gpu"),
    (["frobnicate"], "frobnicate"),
])
def test_bad_input_exits_2_with_one_line(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("compare: error:") and needle in err
    assert not (tmp_path / "X").exists()  # nothing half-written


def test_a_bad_cache_budget_stops_any_command_before_it_writes(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("NAVCOMPARE_CACHE_LRU_GB", "-3")
    assert main(["run", "--setting", "40-from-env", "--episodes", "1", "--out", "X"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "NAVCOMPARE_CACHE_LRU_GB='-3'" in err
    assert not (tmp_path / "X").exists()


def test_console_script_exit_status(tmp_path):
    r = subprocess.run([sys.executable, "-m", "compare.cli", "scenes", "--split", "nope", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1


@pytest.mark.slow
def test_scenes_writes_files(world, tmp_path, capsys):
    out = tmp_path / "scenes"
    s = world.building.seed
    assert main(["scenes", "--split", f"seeds:{s}-{s}", "--count", "1", "--out", str(out)]) == 0
    d = out / world.building.building_id
    assert (d / "topdown.png").stat().st_size > 10_000
    assert (d / "views.png").stat().st_size > 10_000
    assert (d / "overview.png").stat().st_size > 10_000
    s = json.loads((d / "stats.json").read_text())
    for k in ("building_id", "seed", "split", "area_m2", "rooms", "doors", "lattice_states",
              "free_fraction", "mean_sift_keypoints_224", "mesh_sha256"):
        assert k in s, k
    assert s["mesh_sha256"] == world.building.mesh_sha256()
    assert s["lattice_states"] == world.lattice.num_valid_states
    assert 0 < s["free_fraction"] < 1
    assert s["config"]["building"]["texture_richness"] == 1.0
    assert s["versions"]["open3d"].startswith("0.20")
    assert [p.name for p in out.iterdir()] == [world.building.building_id]  # no temp folders


@pytest.mark.slow
def test_episodes_with_sanity(world, tmp_path, capsys):
    out = tmp_path / "eps.json.gz"
    s = world.building.seed
    assert main(["episodes", "--split", f"seeds:{s}-{s}", "--buildings", "1", "--count", "30", "--sanity",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "30 path-following episodes over 1 buildings" in text
    assert "open-loop" in text and "expert" in text
    from sim.episodes import EpisodeSet

    es = EpisodeSet.from_bytes(out.read_bytes())
    assert len(es) == 30 and es.versions["generator"] == world.building.generator_version
    assert all(e.building_seed == world.building.seed for e in es.episodes)
