"""Evaluation executors (compare.executors): the local pool and Ray (a local cluster that
the test starts, 2 worker processes) give the in-process rows and summary.json; a worker
killed mid-shard is retried and nothing is lost or doubled; --resume works across
executors."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from compare.cli import main
from compare.executors import (
    EXECUTORS,
    ExecutorError,
    InProcess,
    LocalPool,
    check_executor,
    make_executor,
    node_checkpoints,
    ray_available,
)
from compare.run import TIMING_COLUMNS, RunConfig, RunError, run

TEST0 = "seeds:200000-200000"
KILL_ENV = "NAVCOMPARE_TEST_KILL_MARKER"
KILLER = "tests.compare.test_executors:killer"


def killer():
    """Open loop; but the first call anywhere (``$NAVCOMPARE_TEST_KILL_MARKER`` names a file
    that does not exist yet) kills its process, halfway through the episode's methods."""
    from sim.executors import OpenLoopExecutor

    marker = os.environ.get(KILL_ENV)
    if marker:
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass
        else:
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            os._exit(1)
    return OpenLoopExecutor()


def _rows(path: Path) -> pd.DataFrame:
    df = pd.read_parquet(path / "episodes.parquet")
    return df.drop(columns=[c for c in df.columns if c in TIMING_COLUMNS])


def _summary(path: Path) -> dict:
    s = json.loads((path / "summary.json").read_text())
    s["methods"] = {m: {k: v for k, v in d.items() if not k.startswith("wall")}
                    for m, d in s["methods"].items()}
    return s


def _once_each(path: Path, methods, episodes: int) -> None:
    lines = (path / "episodes.jsonl").read_text().splitlines()
    keys = [(r["method"], r["episode_id"]) for r in map(json.loads, lines)]
    assert len(keys) == len(set(keys)) == len(methods) * episodes  # nothing lost, nothing doubled


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ----------------------------------------------------------------------------- interface
def test_executor_choices_and_bad_input(tmp_path, world, monkeypatch, capsys):
    assert EXECUTORS == ("inprocess", "local", "ray")
    with pytest.raises(ValueError, match="threads"):
        check_executor("threads")
    cfg = RunConfig(setting="10-from-path", methods=("initial",), episodes=1, split=TEST0)
    assert isinstance(make_executor("local", cfg, None, workers=1), InProcess)  # --workers 1: here
    assert isinstance(make_executor("local", cfg, None, workers=2), LocalPool)
    with pytest.raises(ValueError, match="--address"):
        make_executor("local", cfg, None, workers=2, address="auto")
    argv = ["run", "--setting", "10-from-path", "--out", str(tmp_path / "o")]
    assert main([*argv, "--executor", "threads"]) == 2
    assert main([*argv, "--address", "auto"]) == 2
    import compare.executors as X

    monkeypatch.setattr(X, "ray_available", lambda: False)  # as without the [ray] extra
    capsys.readouterr()
    assert main([*argv, "--executor", "ray"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "pip install -e '.[ray]'" in err
    assert not (tmp_path / "o").exists()
    with pytest.raises(RunError, match="unknown executor"):
        run(cfg, tmp_path / "r", progress=False, executor="threads")
    with pytest.raises(RunError, match="--address"):
        run(cfg, tmp_path / "r", progress=False, executor="local", address="auto")
    assert not (tmp_path / "r").exists()  # refused before anything was written


@pytest.mark.slow
def test_local_pool_retries_a_killed_worker_and_matches_in_process(tmp_path, world, monkeypatch,
                                                                   use_smoke_checkpoints):
    """Two pool workers give the in-process rows, the learned policy and the classical
    pipeline included (one episode at a time), though a worker dies mid-shard once."""
    methods = ("open-loop", KILLER, "ours", "classical", "oracle")
    cfg = RunConfig(setting="10-from-path", methods=methods, episodes=3, split=TEST0, batched=False)
    run(cfg, tmp_path / "inproc", progress=False, executor="inprocess")
    marker = tmp_path / "killed"
    monkeypatch.setenv(KILL_ENV, str(marker))
    run(cfg, tmp_path / "pool", progress=False, workers=2, executor="local")
    assert marker.exists()  # a worker did die mid-shard
    _once_each(tmp_path / "pool", methods, 3)
    pd.testing.assert_frame_equal(_rows(tmp_path / "inproc"), _rows(tmp_path / "pool"))
    assert _summary(tmp_path / "inproc") == _summary(tmp_path / "pool")
    # with no retry left, a dead worker stops the run and names the episode
    monkeypatch.setenv(KILL_ENV, str(tmp_path / "killed-again"))
    e = _episodes(cfg)[0]
    with pytest.raises(ExecutorError, match=f"episode {e.episode_id}: its worker died 1 times"):
        list(LocalPool(cfg, None, 1, retries=0).map([(e, list(methods))]))


def _episodes(cfg):
    from sim.episodes import episode_set

    return episode_set(cfg.split, cfg.task, cfg.episodes, world_config=cfg.world, progress=False).episodes


# ----------------------------------------------------------------------------- Ray
@pytest.fixture(scope="module")
def ray_cluster(tmp_path_factory):
    """A Ray cluster on this machine (``ray start --head``, 2 CPUs, loopback only), with the
    kill marker in its environment; yields ``(address, marker)``."""
    if not ray_available() and not os.environ.get("CI"):  # CI installs the extra: there it must run
        pytest.skip("the [ray] extra is missing (`make test` installs it)")
    root = tmp_path_factory.mktemp("ray")
    port = _free_port()
    marker = root / "killed"
    # Ray >= 2.61 requires token authentication on every cluster: a fresh token for this one,
    # in the cluster's environment and in this process's (clients and subprocesses read it)
    import secrets

    auth = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(16)}
    saved = {k: os.environ.get(k) for k in auth}
    os.environ.update(auth)
    env = {**os.environ, KILL_ENV: str(marker), "RAY_USAGE_STATS_ENABLED": "0"}
    log = open(root / "ray-start.log", "w")
    ray_bin = Path(sys.executable).with_name("ray")
    proc = subprocess.Popen([str(ray_bin), "start", "--head", "--port", str(port), "--node-ip-address",
                             "127.0.0.1", "--num-cpus", "2", "--include-dashboard", "false",
                             "--disable-usage-stats", "--object-store-memory", str(200 * 1024**2), "--block"],
                            env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while "Ray runtime started" not in (root / "ray-start.log").read_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("ray start failed: " + (root / "ray-start.log").read_text()[-2000:])
            time.sleep(0.5)
        yield f"127.0.0.1:{port}", marker
    finally:
        proc.terminate()  # --block: the head takes its processes down with it
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one cluster: both on one worker (make test: --dist loadgroup)
def test_ray_matches_in_process_and_retries_a_killed_worker(tmp_path, world, ray_cluster, smoke_checkpoints):
    """open-loop, the learned policy (its checkpoint goes through Ray's object store) and
    the classical pipeline, one-episode-at-a-time; a Ray worker dies mid-shard once."""
    address, marker = ray_cluster
    methods = ("open-loop", "ours", KILLER, "classical")
    cfg = RunConfig(setting="10-from-path", methods=methods, episodes=2, split=TEST0, batched=False,
                    checkpoints=str(smoke_checkpoints))
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)  # as in a Ray worker (OMP_NUM_THREADS=1): the same float reductions
    try:
        run(cfg, tmp_path / "inproc", progress=False, executor="inprocess")
    finally:
        torch.set_num_threads(n)
    run(cfg, tmp_path / "ray", progress=False, workers=2, executor="ray", address=address)
    assert marker.exists()  # a Ray worker did die mid-shard
    _once_each(tmp_path / "ray", methods, 2)
    pd.testing.assert_frame_equal(_rows(tmp_path / "inproc"), _rows(tmp_path / "ray"))
    assert _summary(tmp_path / "inproc") == _summary(tmp_path / "ray")


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one cluster: both on one worker (make test: --dist loadgroup)
def test_compare_run_on_ray_gives_the_in_process_summary_and_resumes_across_executors(
        tmp_path, world, ray_cluster):
    address, _ = ray_cluster
    argv = ["run", "--setting", "10-from-path", "--methods", "open-loop,oracle", "--episodes", "3",
            "--split", TEST0]
    assert main([*argv, "--executor", "inprocess", "--out", str(tmp_path / "inproc")]) == 0
    assert main([*argv, "--executor", "ray", "--address", address, "--workers", "2",
                 "--out", str(tmp_path / "ray")]) == 0
    assert _summary(tmp_path / "inproc") == _summary(tmp_path / "ray")
    pd.testing.assert_frame_equal(_rows(tmp_path / "inproc"), _rows(tmp_path / "ray"))
    # interrupted in process after 2 rows (the third cut mid-write), resumed on Ray
    part = tmp_path / "part"
    shutil.copytree(tmp_path / "inproc", part)
    lines = (part / "episodes.jsonl").read_text().splitlines()
    (part / "episodes.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:15])
    (part / "summary.json").unlink()
    assert main([*argv, "--executor", "ray", "--address", address, "--workers", "2", "--resume",
                 "--out", str(part)]) == 0
    _once_each(part, ("open-loop", "oracle"), 3)
    assert _summary(part) == _summary(tmp_path / "inproc")


def test_node_checkpoints_are_one_shared_copy_per_set_of_contents(tmp_path, monkeypatch):
    """Ray actors used to write the run's checkpoints into a new temporary folder each, and
    never removed it: a copy of the weights per actor and run. Now the same contents give the
    same folder (written once), other contents another one, and a changed file is rewritten."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    files = {"policy-ours.pt": b"w" * 1000, "policy-ours.json": b'{"name": "policy-ours"}'}
    a = node_checkpoints(files)
    b = node_checkpoints(dict(reversed(list(files.items()))))
    assert a == b and a.parent == tmp_path and sorted(p.name for p in tmp_path.iterdir()) == [a.name]
    assert {p.name: p.read_bytes() for p in a.iterdir()} == files
    c = node_checkpoints({**files, "policy-ours.pt": b"v" * 1000})
    assert c != a and (c / "policy-ours.pt").read_bytes() == b"v" * 1000
    (a / "policy-ours.pt").write_bytes(b"torn")  # a file that does not match is written again
    assert node_checkpoints(files) == a and (a / "policy-ours.pt").read_bytes() == b"w" * 1000
