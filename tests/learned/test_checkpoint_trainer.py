"""Checkpoints (round trip, refusals) and the generic trainer (learning, exact resume, logs)."""

from __future__ import annotations

import json
import random
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from torch import nn

from learned.checkpoint import (
    CheckpointError,
    checkpoint_paths,
    load_checkpoint,
    plain_config,
    read_card,
    save_checkpoint,
)
from learned.encoder import Encoder, EncoderConfig
from learned.trainer import Trainer, TrainerConfig

TINY = EncoderConfig(resolution=32, channels=(4, 4, 8, 8, 8), feature_dim=16)


def _save(tmp_path, model, cfg=TINY, **kw):
    args = dict(name="encoder", config=cfg, iterations=7, seeds={"train": [1, 2], "val": [3]},
                metrics={"val_loss": 0.5}, wall_time_s=1.25, device="cpu")
    args.update(kw)
    return save_checkpoint(tmp_path / "enc", model, **args)


# ----------------------------------------------------------------------------- checkpoints
def test_checkpoint_round_trip_same_outputs(tmp_path):
    torch.manual_seed(0)
    a = Encoder(TINY)
    wpath, cpath = _save(tmp_path, a)
    assert wpath.name == "enc.pt" and cpath.name == "enc.json"
    card = json.loads(cpath.read_text())
    for k in ("name", "config", "iterations", "seeds", "metrics", "wall_time_s", "device",
              "git_commit", "versions", "weights"):
        assert k in card, k
    assert card["config"]["feature_dim"] == 16 and card["iterations"] == 7
    assert card["seeds"] == {"train": [1, 2], "val": [3]} and card["metrics"] == {"val_loss": 0.5}
    assert len(card["weights"]["sha256"]) == 64
    torch.manual_seed(1)
    b = Encoder(TINY)
    x = torch.rand(3, 3, 32, 32)
    assert not torch.equal(a(x), b(x))
    for source in (b, lambda: Encoder(TINY)):  # a model or a factory; any of the paths
        m, card2 = load_checkpoint(tmp_path / "enc.pt", source, TINY, name="encoder")
        assert torch.equal(m(x), a(x))
        assert card2["name"] == "encoder"
    m, _ = load_checkpoint(tmp_path / "enc", Encoder(TINY), TINY)
    assert torch.equal(m(x), a(x))


def test_checkpoint_refusals_name_the_problem(tmp_path):
    a = Encoder(TINY)
    wpath, cpath = _save(tmp_path, a)
    good = wpath.read_bytes()

    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(tmp_path / "nothing", Encoder(TINY), TINY)

    wpath.write_bytes(good[: len(good) // 2])  # truncated
    with pytest.raises(CheckpointError, match="truncated") as e:
        load_checkpoint(wpath, Encoder(TINY), TINY)
    assert "\n" not in str(e.value) and "enc.pt" in str(e.value)

    bad = bytearray(good)
    bad[len(bad) // 2] ^= 0xFF  # same size, different bytes
    wpath.write_bytes(bytes(bad))
    with pytest.raises(CheckpointError, match="sha256"):
        load_checkpoint(wpath, Encoder(TINY), TINY)

    # a corrupt file whose card was rewritten to match: the unpickler refuses it
    junk = b"not a torch file at all" * 10
    wpath.write_bytes(junk)
    card = json.loads(cpath.read_text())
    import hashlib
    card["weights"].update(bytes=len(junk), sha256=hashlib.sha256(junk).hexdigest())
    cpath.write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match="cannot be unpickled"):
        load_checkpoint(wpath, Encoder(TINY), TINY)

    wpath.write_bytes(good)
    _save(tmp_path, a)  # fresh, intact
    other = EncoderConfig(resolution=32, channels=(4, 4, 8, 8, 8), feature_dim=32)
    with pytest.raises(CheckpointError, match=r"feature_dim \(checkpoint 16 vs code 32\)") as e:
        load_checkpoint(wpath, Encoder(other), other)
    assert "\n" not in str(e.value)
    with pytest.raises(CheckpointError, match="'encoder', expected 'mapper'"):
        load_checkpoint(wpath, Encoder(TINY), TINY, name="mapper")
    with pytest.raises(CheckpointError, match="holds a learned.encoder.Encoder"):
        load_checkpoint(wpath, nn.Linear(2, 2), TINY)
    # same card config, different architecture: the state_dict check names the keys
    with pytest.raises(CheckpointError, match=r"shape mismatches.*fc.weight \(16, 8\) vs \(32, 8\)"):
        load_checkpoint(wpath, Encoder(other), TINY)


def test_card_is_written_atomically_and_last(tmp_path):
    a = Encoder(TINY)
    _save(tmp_path, a)
    _save(tmp_path, a, iterations=9)
    assert read_card(tmp_path / "enc")["iterations"] == 9
    assert not list(tmp_path.glob("*.tmp"))  # no temporary files left behind
    assert not checkpoint_paths(tmp_path / "enc")[2].exists()  # no optimizer: no training state


# ----------------------------------------------------------------------------- trainer
@dataclass(frozen=True)
class MLPConfig:
    hidden: int = 32
    dropout: float = 0.1


class MLP(nn.Module):
    def __init__(self, cfg: MLPConfig = MLPConfig()) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(8, cfg.hidden), nn.ReLU(), nn.Dropout(cfg.dropout),
                                 nn.Linear(cfg.hidden, 2))

    def forward(self, x):
        return self.net(x)


W_TRUE = np.random.default_rng(123).normal(size=(8, 2)).astype(np.float32)


def _batch(rng: np.random.Generator, it: int):
    x = rng.normal(size=(16, 8)).astype(np.float32)
    return {"x": x, "y": np.tanh(x @ W_TRUE)}


def _loss_fn(model):
    def f(batch):
        pred = model(batch["x"])
        jitter = 1.0 + 1e-3 * random.random()  # python RNG in the loop: must resume too
        loss = ((pred - batch["y"]) ** 2).mean() * jitter
        return loss, {"mse": loss.detach(), "iteration_scalar": 1.0}
    return f


def _trainer(tmp_path, sub, cfg, *, init_seed=0, batch_fn=_batch, eval_fn=None):
    torch.manual_seed(init_seed)
    model = MLP()
    return Trainer(model, _loss_fn(model), batch_fn, cfg, tmp_path / sub, eval_fn=eval_fn,
                   name="mlp", model_config=MLPConfig(), seeds={"train": [0], "val": [1]})


def test_trainer_lowers_loss_and_writes_logs_and_card(tmp_path):
    cfg = TrainerConfig(iterations=300, lr=1e-2, lr_step=200, lr_gamma=0.3, checkpoint_every=100,
                        log_every=20, eval_every=150, seed=3, device="cpu", progress=False)
    val = _batch(np.random.default_rng(99), 0)

    def eval_fn(model):
        x, y = torch.from_numpy(val["x"]), torch.from_numpy(val["y"])
        return {"val_mse": float(((model(x) - y) ** 2).mean())}

    tr = _trainer(tmp_path, "run", cfg, eval_fn=eval_fn)
    hist = tr.fit()
    assert len(hist) == 300
    first, last = np.mean(hist[:10]), np.mean(hist[-10:])
    assert last < first / 5, (first, last)
    assert tr.optimizer.param_groups[0]["lr"] == pytest.approx(1e-2 * 0.3)
    assert list((tmp_path / "run" / "tb").glob("events.out.tfevents.*"))
    card = read_card(tmp_path / "run" / "final")
    assert card["iterations"] == 300 and card["name"] == "mlp"
    assert card["metrics"]["val_mse"] < 0.1
    assert card["trainer"]["lr"] == 1e-2 and card["device"] == "cpu"
    assert card["seeds"] == {"train": [0], "val": [1], "trainer": 3}
    m, _ = load_checkpoint(tmp_path / "run" / "final", MLP(), MLPConfig(), name="mlp")
    m.eval()
    x = torch.from_numpy(val["x"])
    assert torch.equal(m(x), tr.model.eval()(x))
    # the run is complete: fit(resume=True) does not train again
    again = _trainer(tmp_path, "run", cfg, init_seed=5)
    assert again.fit() == hist


class Interrupt(Exception):
    pass


def test_interrupted_then_resumed_training_is_exact(tmp_path):
    cfg = TrainerConfig(iterations=30, lr=5e-3, lr_step=8, lr_gamma=0.5, checkpoint_every=10,
                        log_every=5, seed=11, device="cpu", progress=False)
    ref = _trainer(tmp_path, "ref", cfg)
    hist_ref = ref.fit()

    def crashing(rng, it):
        if it == 17:
            raise Interrupt
        return _batch(rng, it)

    crashed = _trainer(tmp_path, "run", cfg, batch_fn=crashing)
    with pytest.raises(Interrupt):
        crashed.fit()
    assert read_card(tmp_path / "run" / "last")["iterations"] == 10
    # a new process: fresh (differently initialised) model, RNGs disturbed
    torch.manual_seed(999)
    random.seed(999)
    resumed = _trainer(tmp_path, "run", cfg, init_seed=42)
    # stop early at 20 (a time budget), then finish
    part = resumed.fit(resume=True, until=20)
    assert len(part) == 20
    assert part[10] == hist_ref[10]  # the next loss after the resume is exactly the same
    hist = _trainer(tmp_path, "run", cfg, init_seed=7).fit(resume=True)
    assert hist == hist_ref
    a = read_card(tmp_path / "ref" / "final")
    b = read_card(tmp_path / "run" / "final")
    assert a["weights"]["sha256"] == b["weights"]["sha256"]  # identical final weights
    mr, _ = load_checkpoint(tmp_path / "ref" / "final", MLP(), MLPConfig())
    mb, _ = load_checkpoint(tmp_path / "run" / "final", MLP(), MLPConfig())
    for (k, v), (_, w) in zip(mr.state_dict().items(), mb.state_dict().items(), strict=True):
        assert torch.equal(v, w), k
    # and a run without the resume differs (the test can fail)
    fresh = _trainer(tmp_path, "fresh", TrainerConfig(**{**cfg.__dict__, "seed": 12}))
    assert fresh.fit() != hist_ref


def test_a_killed_run_keeps_the_curves_up_to_its_checkpoint(tmp_path):
    """What was logged up to a checkpoint is on disk when the checkpoint is, and the resumed
    run's log, read as TensorBoard reads a run, has every step once: the checkpoint's own
    validation point survives the resume's purge (it was hidden when the purge began at the
    checkpoint's step)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from learned.pretrained import read_curves

    cfg = TrainerConfig(iterations=12, lr=5e-3, lr_step=8, checkpoint_every=4, eval_every=4, log_every=2,
                        seed=3, device="cpu", progress=False)
    seen = {}

    def crashing(rng, it):
        if it == 4:  # the checkpoint at 4 is saved: what does the log on disk hold?
            seen.update(read_curves(tmp_path / "run"))
        if it == 6:
            raise Interrupt
        return _batch(rng, it)

    with pytest.raises(Interrupt):
        _trainer(tmp_path, "run", cfg, batch_fn=crashing, eval_fn=_scripted_eval([0.1])).fit()
    assert [s for s, _ in seen["val/val_score"]] == [4] and [s for s, _ in seen["train/loss"]] == [2, 4]
    _trainer(tmp_path, "run", cfg, eval_fn=_scripted_eval([0.2, 0.3])).fit(resume=True)
    acc = EventAccumulator(str(tmp_path / "run" / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    assert [e.step for e in acc.Scalars("train/loss")] == [2, 4, 6, 8, 10, 12]
    assert [e.step for e in acc.Scalars("val/val_score")] == [4, 8, 12]
    assert [v for _, v in read_curves(tmp_path / "run")["val/val_score"]] == pytest.approx([0.1, 0.2, 0.3])


def _scripted_eval(values):
    """An eval_fn that reports ``values`` in turn (then the last one again)."""
    calls = []

    def eval_fn(model):
        calls.append(1)
        return {"val_score": values[min(len(calls), len(values)) - 1], "val_other": 0.0}
    return eval_fn


def _selecting(tmp_path, sub, cfg, values, select=("val_score", "max"), **kw):
    torch.manual_seed(kw.pop("init_seed", 0))
    model = MLP()
    return Trainer(model, _loss_fn(model), kw.pop("batch_fn", _batch), cfg, tmp_path / sub,
                   eval_fn=_scripted_eval(values), name="mlp", model_config=MLPConfig(),
                   seeds={"train": [0], "val": [1]}, select=select)


SELECT_CFG = dict(iterations=20, lr=5e-3, lr_step=8, lr_gamma=0.5, checkpoint_every=4, eval_every=4,
                  log_every=2, seed=5, device="cpu", progress=False)


@pytest.mark.parametrize("mode, values, want_it", [
    ("max", [0.2, 0.7, 0.3, 0.7, 0.1], 8),   # evaluations at 4, 8, 12, 16 and the final one (20)
    ("min", [0.2, 0.7, 0.3, 0.1, 0.4], 16),
    ("max", [0.1, 0.2, 0.3, 0.4, 0.5], 20),  # the last is best: best == final
])
def test_trainer_keeps_the_best_validation_checkpoint(tmp_path, mode, values, want_it):
    cfg = TrainerConfig(**SELECT_CFG)
    tr = _selecting(tmp_path, "run", cfg, values, select=("val_score", mode))
    tr.fit()
    best = read_card(tmp_path / "run" / "best")
    assert best["iterations"] == want_it
    assert best["selected"] == {"metric": "val_score", "mode": mode,
                                "value": values[want_it // 4 - 1]}
    assert best["metrics"]["val_score"] == values[want_it // 4 - 1]
    assert read_card(tmp_path / "run" / "final")["iterations"] == 20
    # its weights are the model's at that iteration: the same as a run cut there
    cut = _selecting(tmp_path, f"cut{want_it}", TrainerConfig(**{**SELECT_CFG, "iterations": want_it}),
                     values)
    cut.fit()
    assert best["weights"]["sha256"] == read_card(tmp_path / f"cut{want_it}" / "final")["weights"]["sha256"]


def test_best_selection_resumes_exactly_and_refuses_unknown_metrics(tmp_path):
    values = [0.5, 0.9, 0.2, 0.3, 0.4]
    cfg = TrainerConfig(**SELECT_CFG)
    _selecting(tmp_path, "ref", cfg, values).fit()

    def crashing(rng, it):
        if it == 14:
            raise Interrupt
        return _batch(rng, it)

    # evaluations at 4, 8 and 12, then a crash after the checkpoint at 12
    with pytest.raises(Interrupt):
        _selecting(tmp_path, "run", cfg, values, batch_fn=crashing).fit()
    assert read_card(tmp_path / "run" / "best")["iterations"] == 8
    # the new process's evaluations go on from the fourth (16) on
    _selecting(tmp_path, "run", cfg, values[3:], init_seed=9).fit()
    ref, run = read_card(tmp_path / "ref" / "best"), read_card(tmp_path / "run" / "best")
    assert (run["iterations"], run["weights"]["sha256"]) == (ref["iterations"], ref["weights"]["sha256"])
    # a best from past the resume point is stale: the resumed run writes its own
    cut = _selecting(tmp_path, "stale", cfg, [0.1, 0.2, 0.3, 0.99, 0.99])
    cut.fit(until=16)  # best at 16 (0.99), last at 16
    last_json = tmp_path / "stale" / "last.json"
    card = json.loads(last_json.read_text())
    assert card["iterations"] == 16
    (tmp_path / "stale" / "last.json").unlink()
    (tmp_path / "stale" / "last.pt").unlink()
    for f in (tmp_path / "stale").glob("last.state*"):
        f.unlink()
    _selecting(tmp_path, "stale", cfg, [0.1, 0.2, 0.3, 0.4, 0.5]).fit()  # from scratch
    assert read_card(tmp_path / "stale" / "best")["selected"]["value"] == 0.5
    with pytest.raises(ValueError, match=r"select metric 'val_nope' is not among the validation "
                                         r"metrics \(val_other, val_score\)"):
        _selecting(tmp_path, "bad", cfg, values, select=("val_nope", "max")).fit()
    with pytest.raises(ValueError, match="select mode"):
        _selecting(tmp_path, "bad2", cfg, values, select=("val_score", "best"))


def test_ship_best_takes_the_selected_weights_and_the_runs_cost(tmp_path, monkeypatch):
    import learned.pretrained as pretrained
    from learned.pretrained import ship, ship_current

    # ship() verifies by rebuilding a known model from the card; this toy MLP is not one
    monkeypatch.setattr(pretrained, "load_model", lambda path: None)

    cfg = TrainerConfig(**SELECT_CFG)
    with pytest.raises(CheckpointError, match="has not finished"):
        t = _selecting(tmp_path, "runs/mlp", cfg, [0.2, 0.9, 0.3, 0.4, 0.5])
        t.fit(until=12)
        ship(tmp_path / "runs/mlp", "mlp", tmp_path / "ck", stem="best")
    _selecting(tmp_path, "runs/mlp", cfg, [0.4, 0.5]).fit()  # evaluations at 16 and 20
    run = tmp_path / "runs/mlp"
    final, best = read_card(run / "final"), read_card(run / "best")
    assert best["iterations"] == 8
    got = ship_current(tmp_path / "runs", ("mlp",), tmp_path / "ck", select="best")
    assert got["mlp"][1] is True
    card = json.loads((tmp_path / "ck" / "mlp.json").read_text())
    assert card["iterations"] == 8 and card["finished"] is True and card["training_state"] is None
    assert card["weights"]["sha256"] == best["weights"]["sha256"] != final["weights"]["sha256"]
    assert card["wall_time_s"] == final["wall_time_s"]
    assert card["selected"]["run_iterations"] == 20 and card["selected"]["value"] == 0.9
    with pytest.raises(ValueError, match="unknown selection 'worst'"):
        ship_current(tmp_path / "runs", ("mlp",), tmp_path / "ck", select="worst")


def test_resume_refuses_a_changed_model_config(tmp_path):
    cfg = TrainerConfig(iterations=6, checkpoint_every=3, seed=0, device="cpu", progress=False)
    tr = _trainer(tmp_path, "run", cfg)
    tr.fit(until=3)
    torch.manual_seed(0)
    model = MLP(MLPConfig(hidden=16))
    other = Trainer(model, _loss_fn(model), _batch, cfg, tmp_path / "run", name="mlp",
                    model_config=MLPConfig(hidden=16))
    with pytest.raises(CheckpointError, match=r"hidden \(checkpoint 32 vs code 16\)"):
        other.fit()


def test_extending_a_finished_run_continues_exactly(tmp_path):
    base = dict(lr=5e-3, lr_step=6, lr_gamma=0.5, checkpoint_every=4, seed=2, device="cpu",
                progress=False)
    direct = _trainer(tmp_path, "direct", TrainerConfig(iterations=16, **base)).fit()
    _trainer(tmp_path, "ext", TrainerConfig(iterations=10, **base)).fit()
    assert read_card(tmp_path / "ext" / "final")["iterations"] == 10
    longer = _trainer(tmp_path, "ext", TrainerConfig(iterations=16, **base), init_seed=3).fit()
    assert longer == direct


def test_a_card_from_before_a_new_config_field_still_matches():
    from learned.checkpoint import config_diff

    card = {"encoder": {"kind": "shallow", "resolution": 64}}
    code = {"encoder": {"kind": "shallow", "resolution": 64, "norm": "none"}}
    assert config_diff(card, code) == ["encoder.norm (missing in checkpoint, code has 'none')"]
    assert config_diff(card, code, new_fields_ok=True) == []
    # a value that differs, or a key the code does not know, is still a difference
    assert config_diff({"encoder": {"kind": "resnet"}}, code, new_fields_ok=True) == [
        "encoder.kind (checkpoint 'resnet' vs code 'shallow')"]
    assert config_diff({**card, "extra": 1}, card, new_fields_ok=True) == [
        "extra (checkpoint has 1, missing in code)"]


def test_a_run_from_before_a_new_field_resumes_only_at_its_default():
    from learned.checkpoint import config_defaults, config_diff
    from learned.loops import PolicyModelConfig

    code = PolicyModelConfig(kind="gru")
    card = plain_config(code)
    del card["obs_augment"]  # written before the field existed
    assert config_diff(card, code, defaults=config_defaults(code)) == []
    perturbed = PolicyModelConfig(kind="gru", obs_augment="perturb")
    assert config_diff(card, perturbed, defaults=config_defaults(perturbed)) == [
        "obs_augment (missing in checkpoint, code has 'perturb')"]
    assert config_defaults({"kind": "gru"}) is None


def test_a_large_training_state_is_written_in_parts_and_read_back_whole(tmp_path):
    from learned.checkpoint import (
        read_training_state,
        remove_training_state,
        state_part_path,
        write_training_state,
    )

    data = bytes(range(256)) * 40  # 10,240 bytes
    entry = write_training_state(tmp_path / "m", data, part_bytes=4000)
    assert [p["file"] for p in entry["parts"]] == ["m.state.pt", "m.state-2.pt", "m.state-3.pt"]
    assert [p["bytes"] for p in entry["parts"]] == [4000, 4000, 2240] and entry["bytes"] == len(data)
    assert read_training_state(tmp_path / "m", entry) == data
    # a smaller state leaves no stale part behind, and is one plain file again
    small = write_training_state(tmp_path / "m", data[:100], part_bytes=4000)
    assert "parts" not in small and sorted(p.name for p in tmp_path.iterdir()) == ["m.state.pt"]
    assert read_training_state(tmp_path / "m", small) == data[:100]
    # a corrupt or missing part is refused with one line naming it
    entry = write_training_state(tmp_path / "m", data, part_bytes=4000)
    p2 = state_part_path(tmp_path / "m", 2)
    p2.write_bytes(b"x" * 4000)
    with pytest.raises(CheckpointError, match=r"m\.state-2\.pt is corrupt"):
        read_training_state(tmp_path / "m", entry)
    p2.unlink()
    with pytest.raises(CheckpointError, match=r"m\.state-2\.pt is missing"):
        read_training_state(tmp_path / "m", entry)
    remove_training_state(tmp_path / "m")
    assert list(tmp_path.iterdir()) == []


def test_a_resume_from_a_state_in_parts_continues_exactly(tmp_path, monkeypatch):
    import learned.checkpoint as C

    base = dict(lr=5e-3, lr_step=6, lr_gamma=0.5, checkpoint_every=4, seed=2, device="cpu",
                progress=False)
    direct = _trainer(tmp_path, "direct", TrainerConfig(iterations=12, **base)).fit()
    monkeypatch.setattr(C, "STATE_PART_BYTES", 700)
    _trainer(tmp_path, "cut", TrainerConfig(iterations=8, **base)).fit()
    card = read_card(tmp_path / "cut" / "last")
    assert len(card["training_state"]["parts"]) >= 2
    resumed = _trainer(tmp_path, "cut", TrainerConfig(iterations=12, **base), init_seed=3).fit()
    assert resumed == direct
