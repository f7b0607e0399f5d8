"""compare bench train: the schedule replay and a short bench on the smoke preset."""

import json
import os
import subprocess
import sys

import pytest

from compare.bench_train import project_schedule


def test_project_schedule_replays_the_dependency_scheduler():
    order, after = ("a", "b", "c"), {"c": "a"}
    minutes = {"a": 10.0, "b": 3.0, "c": 5.0}
    span, rows = project_schedule(order, after, minutes, jobs=2)
    assert span == 15.0 and rows == [("a", 0.0, 10.0), ("b", 0.0, 3.0), ("c", 10.0, 15.0)]
    assert project_schedule(order, after, minutes, jobs=1)[0] == 18.0
    assert project_schedule(order, {}, minutes, jobs=3)[0] == 10.0  # a base not waited on
    assert project_schedule(("c",), after, minutes, jobs=1)[0] == 5.0  # a base not in the run
    with pytest.raises(ValueError, match="wait on each other"):
        project_schedule(("a", "b"), {"a": "b", "b": "a"}, minutes, jobs=2)
    with pytest.raises(ValueError, match="no minutes for d"):
        project_schedule(("a", "d"), {}, minutes, jobs=2)
    with pytest.raises(ValueError, match="jobs 0"):
        project_schedule(order, after, minutes, jobs=0)


@pytest.mark.slow
def test_bench_train_times_the_smoke_runs_and_projects(tmp_path, capsys):
    from compare.cli import main

    out = tmp_path / "train.json"
    models = "mapper-free-space,policy-learned-action"
    assert main(["bench", "train", "--preset", "smoke", "--iterations", "6", "--models", models,
                 "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["models"]) == set(models.split(","))
    for m, r in res["models"].items():
        assert r["s_per_iteration"] > 0 and r["eval_s"] > 0 and r["startup_s"] >= 0, m
        assert r["evaluations"] >= 1 and r["iterations"] > 6  # the smoke preset's full run, projected
        assert r["projected_minutes"] * 60 >= r["iterations"] * r["s_per_iteration"]
    span = max(x["end_min"] for x in res["schedule"])
    assert res["projected_makespan_hours"] == pytest.approx(span / 60)
    total = sum(r["projected_minutes"] for r in res["models"].values())
    assert res["projected_sum_hours"] == pytest.approx(total / 60)
    assert res["within_budget"] is None and res["config"]["jobs"] == 2 and "git_commit" in json.dumps(res)
    assert "makespan with 2 job(s)" in capsys.readouterr().out
    assert res["config"]["threads_per_job"] == [1]
    assert {r["torch_threads"] for r in res["models"].values()} == {1}
    # --jobs 1 trains as compare checkpoints --jobs 1 does: one process, torch's default threads
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    default = int(subprocess.run([sys.executable, "-c", "import torch; print(torch.get_num_threads())"],
                                 env=env, capture_output=True, text=True, check=True).stdout)
    one = tmp_path / "one.json"
    assert main(["bench", "train", "--preset", "smoke", "--iterations", "6", "--jobs", "1",
                 "--models", "mapper-free-space", "--out", str(one)]) == 0
    r1 = json.loads(one.read_text())
    assert r1["config"]["threads_per_job"] == [default]
    assert r1["models"]["mapper-free-space"]["torch_threads"] == default
    assert r1["projected_makespan_hours"] == pytest.approx(r1["projected_sum_hours"])
    assert main(["bench", "train", "--models", "policy-foo", "--out", str(tmp_path / "bad.json")]) == 2
    assert "unknown model 'policy-foo'" in capsys.readouterr().err and not (tmp_path / "bad.json").exists()
