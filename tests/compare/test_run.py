"""`compare run`: files, paired noise, resume, bad input."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from compare.cli import main
from compare.run import RunConfig, RunError, run


def _cfg(**kw):
    base = dict(setting="10-from-path", methods=("initial", "oracle", "open-loop"), episodes=3)
    base.update(kw)
    return RunConfig(**base)


@pytest.mark.slow
def test_run_writes_files_and_is_deterministic(tmp_path, world):
    s1 = run(_cfg(), tmp_path / "a", progress=False)
    s2 = run(_cfg(), tmp_path / "b", progress=False)
    for name in ("episodes.parquet", "summary.json", "config.json"):
        assert (tmp_path / "a" / name).exists()
    assert _strip_wall(s1) == _strip_wall(s2)  # same seed, same numbers (wall time aside)
    df = pd.read_parquet(tmp_path / "a" / "episodes.parquet")
    assert len(df) == 9 and set(df["method"]) == {"initial", "oracle", "open-loop"}
    ol = df[df["method"] == "open-loop"].sort_values("episode_id")
    df2 = pd.read_parquet(tmp_path / "b" / "episodes.parquet")
    ol2 = df2[df2["method"] == "open-loop"].sort_values("episode_id")
    assert ol["final_distance"].tolist() == ol2["final_distance"].tolist()
    assert ol["forward_failures"].tolist() == ol2["forward_failures"].tolist()
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert {"setting", "task", "split", "episodes", "config", "versions", "methods"} <= set(s)
    assert s["methods"]["initial"]["success_rate"] == 0.0
    assert s["bootstrap"] == {"unit": "building", "resamples": 2000,
                              "buildings": int(df["building_seed"].nunique())}
    assert {"difference", "ci95", "significant"} <= set(s["methods"]["oracle"]["vs_reference"])
    assert s["methods"]["oracle"]["mean_distance"] <= s["methods"]["open-loop"]["mean_distance"]


def test_summary_records_the_building_bootstrap(tmp_path):
    from compare.run import _finish

    rows = [{"method": m, "episode_id": f"e{k:03d}", "building_seed": 200000 + k % 3, "final_distance": k % 5,
             "start_distance": 12, "actions_taken": 12, "collisions": 0, "wall_s": 0.1, "status": "ok"}
            for m in ("open-loop", "initial") for k in range(30)]
    cfg = _cfg(methods=("open-loop", "initial"))
    prov = {"versions": {}, "git_commit": "0" * 40}
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    s = _finish(rows, cfg, tmp_path / "a", prov)
    assert s["bootstrap"] == {"unit": "building", "resamples": 2000, "buildings": 3}
    # the same episodes in both rows: a difference of exactly 0 with a zero-width interval
    assert s["methods"]["initial"]["vs_reference"] == {"reference": "open-loop", "difference": 0.0,
                                                       "ci95": [0.0, 0.0], "significant": False}
    _finish(rows[::-1], cfg, tmp_path / "b", prov)  # rows in another order: same bytes
    assert (tmp_path / "a" / "summary.json").read_bytes() == (tmp_path / "b" / "summary.json").read_bytes()


def _strip_wall(summary):
    methods = summary["methods"].items()
    return {m: {k: v for k, v in d.items() if not k.startswith("wall")} for m, d in methods}


@pytest.mark.slow
def test_resume_after_a_crash_equals_uninterrupted(tmp_path, world):
    full = run(_cfg(), tmp_path / "full", progress=False)
    part = tmp_path / "part"
    run(_cfg(), part, progress=False)
    lines = (part / "episodes.jsonl").read_text().splitlines()
    (part / "episodes.jsonl").write_text("\n".join(lines[:4]) + "\n" + lines[4][:10])  # killed mid-write
    (part / "summary.json").unlink()
    with pytest.raises(RunError, match="--resume"):
        run(_cfg(), part, progress=False)
    resumed = run(_cfg(), part, resume=True, progress=False)
    assert _strip_wall(resumed) == _strip_wall(full)
    assert len((part / "episodes.jsonl").read_text().splitlines()) == 9  # nothing lost or doubled
    with pytest.raises(RunError, match="another run"):
        run(_cfg(episodes=2), part, resume=True, progress=False)


@pytest.mark.parametrize("argv,needle", [
    (["run", "--setting", "7-from-nowhere"], "7-from-nowhere"),
    (["run", "--setting", "40-from-env", "--methods", "teleport"], "teleport"),
    (["run", "--setting", "40-from-env", "--episodes", "0"], "--episodes"),
    (["run", "--setting", "40-from-env", "--split", "train"], "train"),
    (["run", "--setting", "40-from-env", "--p-fail", "2"], "--p-fail"),
])
def test_bad_run_input(argv, needle, tmp_path, capsys):
    out = tmp_path / "o"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and needle in err
    assert not out.exists()


@pytest.mark.slow
def test_open_loop_rows_do_not_depend_on_the_other_methods(tmp_path, world):
    """The noise draws are the episode's own: open loop alone equals open loop run beside
    other methods (and the oracle, which needs the true state)."""
    run(_cfg(methods=("open-loop",)), tmp_path / "alone", progress=False)
    run(_cfg(methods=("oracle", "open-loop", "initial")), tmp_path / "mixed", progress=False)
    cols = ["episode_id", "final_distance", "forward_failures", "collisions", "actions_taken", "trajectory"]
    a = pd.read_parquet(tmp_path / "alone" / "episodes.parquet")[cols]
    b = pd.read_parquet(tmp_path / "mixed" / "episodes.parquet")
    b = b[b["method"] == "open-loop"][cols].reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b)


def test_frame_identity_audit_reads_the_ideal_leak_and_is_open_loop_under_realistic(tmp_path, world):
    """The audit row ``frame-identity`` (dead reckoning corrected by byte-identical frames)
    catches every failed forward under ``ideal`` sensing, and under ``realistic`` acts exactly
    as open loop: no frame equals another one or a registered image."""
    from sim.sensing import REALISTIC

    split = "seeds:200000-200000"
    cols = ["episode_id", "final_distance", "actions_taken", "forward_failures"]
    out = {}
    for name, sensing in (("ideal", None), ("realistic", REALISTIC)):
        kw = {} if sensing is None else {"sensing": sensing}
        s = run(_cfg(setting="all-from-path", methods=("oracle", "open-loop", "frame-identity"), episodes=4,
                     split=split, p_fail=0.4, **kw), tmp_path / name, progress=False)
        df = pd.read_parquet(tmp_path / name / "episodes.parquet")
        out[name] = {m: df[df["method"] == m].sort_values("episode_id")[cols].reset_index(drop=True)
                     for m in ("oracle", "open-loop", "frame-identity")}
        assert s["sensing"]["mode"] == name
        doc = json.loads((tmp_path / name / "config.json").read_text())["config"]
        assert ("sensing" in doc) == (name == "realistic")  # ideal runs keep their config as before
    ideal, real = out["ideal"], out["realistic"]
    assert ideal["open-loop"]["forward_failures"].sum() > 0
    # the leak: it recovers from every failure as the oracle does
    assert (ideal["frame-identity"]["final_distance"] <= ideal["open-loop"]["final_distance"]).all()
    assert ideal["frame-identity"]["final_distance"].sum() < ideal["open-loop"]["final_distance"].sum()
    assert ideal["frame-identity"]["final_distance"].tolist() == ideal["oracle"]["final_distance"].tolist()
    # no leak: exactly open loop
    pd.testing.assert_frame_equal(real["frame-identity"], real["open-loop"])


def test_rows_that_read_no_images_render_none_and_keep_their_numbers(tmp_path, world, monkeypatch):
    """The oracle and open loop read no images: run alone they render no frame and no
    registered image, and give the same rows as beside a row that reads frames (realistic
    sensing and drift, where every frame's draw is keyed by seed and step)."""
    from sim.renderer import Renderer
    from sim.sensing import DRIFT, REALISTIC

    kw = dict(setting="all-from-path", episodes=3, split="seeds:200000-200000", p_fail=0.4,
              sensing=REALISTIC, actuation=DRIFT)
    run(_cfg(methods=("oracle", "open-loop", "frame-identity"), **kw), tmp_path / "mixed", progress=False)
    calls = []
    real_render = Renderer.render

    def counted(self, *a, **k):
        calls.append(1)
        return real_render(self, *a, **k)

    monkeypatch.setattr(Renderer, "render", counted)
    run(_cfg(methods=("oracle", "open-loop"), **kw), tmp_path / "blind", progress=False)
    assert calls == []
    cols = ["episode_id", "final_distance", "forward_failures", "collisions", "actions_taken", "trajectory"]
    a = pd.read_parquet(tmp_path / "blind" / "episodes.parquet")
    b = pd.read_parquet(tmp_path / "mixed" / "episodes.parquet")
    for m in ("oracle", "open-loop"):
        pd.testing.assert_frame_equal(a[a["method"] == m][cols].reset_index(drop=True),
                                      b[b["method"] == m][cols].reset_index(drop=True))
    assert a["forward_failures"].sum() > 0


SEEN_THREADS: list[int] = []


class _ThreadProbe:
    """A user executor (``tests.compare.test_run:_ThreadProbe``) that stays put and records
    torch's intra-op thread count at every step."""

    def reset(self, plan, images, *, seed=None):
        pass

    def act(self, observation):
        import torch

        SEEN_THREADS.append(torch.get_num_threads())
        return 0


def test_in_process_episodes_run_their_networks_on_one_torch_thread(tmp_path, world):
    """`--workers 1` runs an episode's executors as the pool's workers do, on one torch thread
    (beside other processes a second thread made a view's forward 100x slower), and gives the
    process its thread count back afterwards."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        SEEN_THREADS.clear()
        run(_cfg(methods=("tests.compare.test_run:_ThreadProbe",), episodes=2), tmp_path / "r",
            progress=False, workers=1, executor="inprocess")
        assert SEEN_THREADS and set(SEEN_THREADS) == {1}
        assert torch.get_num_threads() == 2
        # a batched row (here with no episodes to step) gives the count back as well
        from compare.worker import Worker

        w = Worker(_cfg(), None)
        seen = []
        w._batch = lambda m, eps: seen.append(torch.get_num_threads()) or []
        assert w.batch("ours", []) == [] and seen == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
