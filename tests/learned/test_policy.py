"""Feature synthesizer, path-signature policy, baselines and the learned executor."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learned.baselines import NearestNeighborPolicy, OpenLoopExecutor, VanillaGRUPolicy
from learned.encoder import Encoder, EncoderConfig, to_tensor
from learned.policy import (
    BatchedPolicy,
    LearnedExecutor,
    PathSignaturePolicy,
    PolicyConfig,
    Signature,
    attention_readout,
    attention_weights,
    imitation_loss,
    match_loss,
    match_pointer,
    plan_signature_inputs,
    pointer_loss,
    pointer_targets,
    policy_loss,
    rollout_poses,
    signature_from_batch,
    signature_from_plan,
    stay_at_goal_targets,
    turn_step_weights,
)
from learned.synthesizer import (
    FeatureSynthesizer,
    LocalizationHead,
    SynthesizerConfig,
    encode_images,
    mix_features,
    relative_pose_features,
    to_frame,
)
from sim.config import ConfigError
from tests.seeds import WORLD_SEED

D = 16  # small feature size keeps the tests fast


def _cfg(**kw) -> PolicyConfig:
    return PolicyConfig(**{"feature_dim": D, "hidden": 32, "value_dim": 24, **kw})


def _sig(b: int, j: int, gen: torch.Generator, features: bool = True, d: int = D) -> Signature:
    return Signature(torch.randint(0, 4, (b, j), generator=gen),
                     torch.randn(b, j, 3, generator=gen),
                     torch.randn(b, j, d, generator=gen) if features else None)


# ----------------------------------------------------------------------------- configs

@pytest.mark.parametrize("cls,field,value", [
    (SynthesizerConfig, "weighting", "max"), (SynthesizerConfig, "hidden", 0),
    (SynthesizerConfig, "pose_scale_m", -1.0), (PolicyConfig, "attention", "hard"),
    (PolicyConfig, "signature", "images"), (PolicyConfig, "aux_loss_weight", -0.1),
    (PolicyConfig, "normalize_attention", 1), (PolicyConfig, "pointer_loss_weight", -1.0),
    (PolicyConfig, "pointer_update", "sideways")])
def test_bad_configs(cls, field, value):
    with pytest.raises(ConfigError, match=field):
        cls(**{field: value})


def test_nearest_neighbor_needs_features():
    with pytest.raises(ConfigError):
        NearestNeighborPolicy(_cfg(signature="actions"))


# ----------------------------------------------------------------------------- synthesizer

def test_relative_pose_features_geometry():
    img = torch.tensor([[[1.0, 2.0, np.pi / 2]]])  # facing +y
    tgt = torch.tensor([[[1.0, 3.0, np.pi]]])  # 1 m ahead of it, facing -x
    f = relative_pose_features(img, tgt, 1.0)[0, 0, 0]
    assert torch.allclose(f[:2], torch.tensor([1.0, 0.0]), atol=1e-6)  # ahead, not to the side
    assert torch.allclose(f[2:4], torch.tensor([0.0, 1.0]), atol=1e-6)  # dyaw = +90 deg
    assert torch.allclose(f[4:6], torch.tensor([0.0, 1.0]), atol=1e-6)  # image on target's left
    assert f[6] == pytest.approx(1.0)
    p = to_frame(torch.tensor([3.0, 2.0, 0.0]), torch.tensor([1.0, 2.0, np.pi]))
    assert torch.allclose(p, torch.tensor([-2.0, 0.0, -np.pi]), atol=1e-6) or \
        torch.allclose(p, torch.tensor([-2.0, 0.0, np.pi]), atol=1e-6)


@pytest.mark.parametrize("weighting", ["softmax", "positive"])
@pytest.mark.parametrize("b,n,j", [(1, 1, 1), (2, 3, 4), (5, 7, 9)])
def test_synthesizer_shapes_and_weights_sum_to_one(b, n, j, weighting):
    g = torch.Generator().manual_seed(0)
    syn = FeatureSynthesizer(SynthesizerConfig(feature_dim=D, hidden=32, weighting=weighting))
    f_hat, w = syn(torch.randn(b, n, D, generator=g), torch.randn(b, n, 3, generator=g),
                   torch.randn(b, j, 3, generator=g))
    assert f_hat.shape == (b, j, D) and w.shape == (b, j, n)
    assert (w >= 0).all()
    assert torch.allclose(w.sum(-1), torch.ones(b, j), atol=1e-5)


def test_synthesizer_permutation_invariant_and_masked():
    g = torch.Generator().manual_seed(1)
    syn = FeatureSynthesizer(SynthesizerConfig(feature_dim=D, hidden=32))
    feats, ip, pp = torch.randn(2, 6, D, generator=g), torch.randn(2, 6, 3, generator=g), \
        torch.randn(2, 5, 3, generator=g)
    f1, w1 = syn(feats, ip, pp)
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    f2, w2 = syn(feats[:, perm], ip[:, perm], pp)
    assert torch.allclose(f1, f2, atol=1e-5)
    assert torch.allclose(w1[..., perm], w2, atol=1e-6)
    # the weights do depend on the poses (not a plain mean)
    assert w1.std() > 1e-4
    # padding images with a mask is the same as not having them
    pad_f = torch.cat([feats, torch.randn(2, 3, D, generator=g)], 1)
    pad_p = torch.cat([ip, torch.randn(2, 3, 3, generator=g)], 1)
    mask = torch.zeros(2, 9, dtype=torch.bool)
    mask[:, :6] = True
    f3, w3 = syn(pad_f, pad_p, pp, image_mask=mask)
    assert torch.allclose(f1, f3, atol=1e-5) and (w3[..., 6:] == 0).all()


def test_encode_images_once_per_image_and_localization_head():
    enc = Encoder(EncoderConfig(feature_dim=D))
    calls = []
    enc.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    ims = torch.rand(2, 3, 3, 64, 64)
    f = encode_images(enc, ims)
    assert f.shape == (2, 3, D) and sum(calls) == 6
    assert torch.allclose(f[1, 2], enc(ims[1, 2][None])[0], atol=1e-5)
    head = LocalizationHead(D, 32)
    assert head(torch.randn(4, 7, D), torch.randn(4, 7, D)).shape == (4, 7)
    with pytest.raises(ValueError):
        head(torch.randn(3, D), torch.randn(3, D + 1))
    inter = LocalizationHead(D, 32, inputs="interaction")
    a = torch.randn(4, 7, D)
    assert inter(a, a.clone()).shape == (4, 7) and inter.mlp[0].in_features == 4 * D
    # the features are layer-normalized first: their scale does not change the logit
    assert torch.allclose(inter(a, a.flip(1)), inter(3.0 * a, 3.0 * a.flip(1)), atol=1e-4)
    with pytest.raises(ValueError, match="inputs"):
        LocalizationHead(D, 32, inputs="sum")


def test_mix_features_endpoints():
    a, b = torch.zeros(3, 5, 2), torch.ones(3, 5, 2)
    assert torch.equal(mix_features(a, b, 0.0), a) and torch.equal(mix_features(a, b, 1.0), b)
    m = mix_features(a, b, 0.5, torch.Generator().manual_seed(0))
    assert 0 < m.mean() < 1 and (m[..., 0] == m[..., 1]).all()  # whole features swapped


# ----------------------------------------------------------------------------- attention

def test_attention_readout_gradcheck():
    g = torch.Generator().manual_seed(2)
    values = torch.randn(3, 6, 4, generator=g, dtype=torch.float64, requires_grad=True)
    eta = torch.tensor([1.3, 2.7, 5.45], dtype=torch.float64, requires_grad=True)  # off the kinks
    assert torch.autograd.gradcheck(lambda v, e: attention_readout(v, e), (values, eta))
    mask = torch.tensor([[1] * 6, [1] * 4 + [0] * 2, [1] * 5 + [0]], dtype=torch.bool)
    assert torch.autograd.gradcheck(lambda v, e: attention_readout(v, e, mask), (values, eta))
    assert torch.autograd.gradcheck(lambda v, e: attention_readout(v, e, normalize=False),
                                    (values, eta))


def test_attention_weights_values():
    w = attention_weights(torch.tensor([1.0, 3.0]), 5)
    assert torch.allclose(w.sum(-1), torch.ones(2))
    assert w[0].argmax() == 0 and w[1].argmax() == 2
    raw = attention_weights(torch.tensor([2.0]), 3, normalize=False)
    assert torch.allclose(raw, torch.exp(-torch.tensor([[1.0, 0.0, 1.0]])))
    # masked entries get nothing
    m = attention_weights(torch.tensor([5.0]), 5, torch.tensor([[1, 1, 1, 0, 0]], dtype=torch.bool))
    assert (m[0, 3:] == 0).all() and m[0].argmax() == 2


def test_a_sharper_kernel_weights_the_pointers_own_entry_more():
    eta = torch.tensor([3.0])
    raw = attention_weights(eta, 5, normalize=False, sharpness=2.0)
    assert torch.allclose(raw, torch.exp(-2.0 * torch.tensor([[2.0, 1.0, 0.0, 1.0, 2.0]])))
    w1, w2 = attention_weights(eta, 5), attention_weights(eta, 5, sharpness=2.0)
    assert float(w1[0, 2]) < 0.5 < float(w2[0, 2])  # the paper's kernel: under half on the own entry
    g = torch.Generator().manual_seed(5)
    sig, obs = _sig(2, 6, g), torch.randn(2, 4, D, generator=g)
    pol = PathSignaturePolicy(_cfg())
    sharp = PathSignaturePolicy(_cfg(attention_sharpness=2.0))
    sharp.load_state_dict(pol.state_dict())  # no weight depends on the sharpness
    _, e1, a1 = pol(sig, obs, return_attention=True)
    _, e2, a2 = sharp(sig, obs, return_attention=True)
    assert torch.allclose(a1[:, 0], attention_weights(e1[:, 0], 6))
    assert torch.allclose(a2[:, 0], attention_weights(e2[:, 0], 6, sharpness=2.0))
    with pytest.raises(ConfigError, match="attention_sharpness"):
        _cfg(attention_sharpness=0.0)


def test_turn_step_weights_upweight_the_steps_that_need_a_turn():
    opt = torch.tensor([[[0, 0, 0, 1], [0, 1, 0, 0], [0, 1, 0, 1], [0, 0, 0, 0], [0, 0, 1, 0]]],
                       dtype=torch.bool)
    w = turn_step_weights(opt, 3.0)
    assert w.tolist() == [[1.0, 3.0, 1.0, 1.0, 3.0]]  # forward optimal or nothing optimal: weight 1
    opt, w = opt[:, [0, 1, 2, 4]], w[:, [0, 1, 2, 4]]  # a step with nothing optimal has no loss
    logits = torch.randn(1, 4, 4, generator=torch.Generator().manual_seed(0))
    plain = imitation_loss(logits, opt)
    same = imitation_loss(logits, opt, turn_step_weights(opt, 1.0))
    assert torch.allclose(plain, same)
    assert not torch.allclose(imitation_loss(logits, opt, w), plain)
    with pytest.raises(ValueError, match="optimal"):
        turn_step_weights(opt[0], 2.0)


def test_stay_at_goal_makes_stay_the_only_target_at_the_goal():
    opt = torch.tensor([[[0, 0, 0, 1], [1, 1, 1, 0], [1, 1, 1, 1]]], dtype=torch.bool)
    dist = np.array([[1, 0, 0, 0]])  # T + 1 distances: before each step and the final one
    out = stay_at_goal_targets(opt, dist)
    assert out.tolist() == [[[False, False, False, True], [True, False, False, False],
                             [True, False, False, False]]]
    assert torch.equal(stay_at_goal_targets(opt, np.array([[1, 2, 3, 0]])), opt)  # never at the goal
    with pytest.raises(ValueError, match="distance"):
        stay_at_goal_targets(opt, dist[:, :2])
    with pytest.raises(ConfigError, match="stay_at_goal"):
        _cfg(stay_at_goal=1)


def test_match_pointer_picks_the_most_similar_entry_in_its_window():
    feats = torch.nn.functional.normalize(torch.eye(6)[None].repeat(2, 1, 1), dim=-1)  # entry j: axis j - 1
    obs = torch.stack([torch.eye(6)[4], torch.eye(6)[0]])  # looks like entry 5 / entry 1
    eta = torch.tensor([3.6, 5.2])
    out = match_pointer(eta, obs, feats, behind=1, ahead=2)  # windows 2..5 and 4..7
    assert out.tolist() == [5.0, 4.0]  # the second's best match (entry 1) is out of its window
    assert match_pointer(eta, obs, feats, behind=4, ahead=2).tolist() == [5.0, 1.0]
    mask = torch.tensor([[1, 1, 1, 1, 0, 0], [1, 1, 1, 0, 0, 0]], dtype=torch.bool)
    out = match_pointer(eta, obs, feats, mask, behind=1, ahead=2)
    assert out[0] in (2.0, 3.0, 4.0) and out[1] == eta[1]  # masked entries never; no valid entry: eta
    with pytest.raises(ValueError, match="obs_feat"):
        match_pointer(eta, obs[0], feats)


def test_match_loss_scores_the_own_entry_against_the_others():
    feats = torch.eye(5)[None].repeat(2, 1, 1) * 3.0  # entry j: axis j - 1 (any length)
    target = torch.tensor([[1.0, 2.0, 4.0], [5.0, 5.0, 1.0]])
    on = torch.tensor([[True, True, False], [True, True, True]])
    obs = torch.stack([torch.eye(5)[target[b].long() - 1] for b in range(2)])  # each step: its entry
    good = match_loss(obs, feats, target, on, temperature=0.1)
    bad = match_loss(obs.roll(1, dims=-1), feats, target, on, temperature=0.1)  # like the next entry
    assert good < 1e-3 < 5.0 < bad  # cosines 1 vs 0 over 0.1: log(1 + 4 e^-10) and about 10
    assert torch.isclose(good, torch.log1p(4 * torch.exp(torch.tensor(-10.0))), atol=1e-6)
    # off-path steps and steps whose entry is padding do not count; padded entries are no rivals
    assert torch.isclose(match_loss(obs, feats, target, torch.zeros_like(on)), torch.tensor(0.0))
    mask = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0]], dtype=torch.bool)
    partial = match_loss(obs, feats, target, on, mask, temperature=0.1)  # episode 2 keeps its step 3 only
    e10 = torch.exp(torch.tensor(-10.0))
    expect = (2 * torch.log1p(4 * e10) + torch.log1p(2 * e10)) / 3
    assert torch.isclose(partial, expect, atol=1e-6)
    # gradients reach both sides
    o, f = obs.clone().requires_grad_(), feats.clone().requires_grad_()
    match_loss(o.roll(1, dims=-1), f, target, on).backward()
    assert o.grad.abs().sum() > 0 and f.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="target"):
        match_loss(obs, feats, target[:, :2], on)
    with pytest.raises(ConfigError, match="match_loss_weight"):
        _cfg(match_loss_weight=1.0, signature="actions")


def test_the_matched_pointer_is_what_the_policy_reads_and_needs_features():
    g = torch.Generator().manual_seed(7)
    sig, obs = _sig(2, 8, g), torch.randn(2, 5, D, generator=g)
    pol = PathSignaturePolicy(_cfg())
    matched = PathSignaturePolicy(_cfg(pointer_match="window"))
    matched.load_state_dict(pol.state_dict())  # no weight depends on it
    _, etas, att = matched(sig, obs, return_attention=True)
    feats = torch.nn.functional.normalize(sig.features, dim=-1)
    assert etas[:, 0].tolist() == match_pointer(torch.ones(2), obs[:, 0], feats).tolist()
    assert torch.allclose(att[:, 0], attention_weights(etas[:, 0], 8))
    assert (etas == etas.round()).all()  # always an entry
    with pytest.raises(ConfigError, match="pointer_match"):
        _cfg(pointer_match="window", signature="actions")
    with pytest.raises(ConfigError, match="pointer_match"):
        _cfg(pointer_match="window", pointer_update="before")
    with pytest.raises(ValueError, match="features"):
        matched.init_state(_sig(2, 8, g, features=False))


def test_uniform_attention_does_not_depend_on_eta():
    etas = [torch.tensor([1.0, 1.0]), torch.tensor([4.5, 9.0])]
    ws = [attention_weights(e, 6, uniform=True) for e in etas]
    assert torch.equal(ws[0], ws[1]) and torch.allclose(ws[0], torch.full((2, 6), 1 / 6))
    assert not torch.equal(*[attention_weights(e, 6) for e in etas])
    # inside the policy: the recorded weights are uniform at every step
    g = torch.Generator().manual_seed(3)
    pol = PathSignaturePolicy(_cfg(attention="uniform"))
    _, etas_t, att = pol(_sig(2, 6, g), torch.randn(2, 5, D, generator=g), return_attention=True)
    assert torch.allclose(att, torch.full_like(att, 1 / 6)) and (etas_t[:, -1] > 1).all()
    _, _, att_p = PathSignaturePolicy(_cfg())(_sig(2, 6, g), torch.randn(2, 5, D, generator=g),
                                              return_attention=True)
    assert not torch.allclose(att_p[:, 0], att_p[:, -1])


# ----------------------------------------------------------------------------- policy

@pytest.mark.parametrize("model", ["ours", "actions", "gru", "nn"])
@pytest.mark.parametrize("b,j,t", [(1, 1, 3), (2, 4, 1), (5, 9, 6)])
def test_policy_shapes(model, b, j, t):
    g = torch.Generator().manual_seed(b * 10 + j)
    cls = {"ours": PathSignaturePolicy, "actions": PathSignaturePolicy,
           "gru": VanillaGRUPolicy, "nn": NearestNeighborPolicy}[model]
    pol = cls(_cfg(signature="actions" if model == "actions" else "features+actions"))
    sig = _sig(b, j, g, features=model != "actions")
    logits, etas = pol(sig, torch.randn(b, t, D, generator=g))
    assert logits.shape == (b, t, 4) and etas.shape == (b, t)
    assert torch.isfinite(logits).all()
    lg, st = pol.step(torch.randn(b, D, generator=g), pol.init_state(sig))
    assert lg.shape == (b, 4) and st.eta.shape == (b,)


def test_policy_takes_images_through_its_encoder():
    enc = Encoder(EncoderConfig(feature_dim=D))
    pol = PathSignaturePolicy(_cfg(), encoder=enc)
    g = torch.Generator().manual_seed(4)
    ims = torch.rand(2, 3, 3, 64, 64, generator=g)
    sig = _sig(2, 5, g)
    a, _ = pol(sig, ims)
    b, _ = pol(sig, encode_images(enc, ims))
    assert torch.allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError):
        PathSignaturePolicy(_cfg())(sig, ims)  # no encoder


def test_eta_starts_at_one_and_increases():
    g = torch.Generator().manual_seed(5)
    pol = PathSignaturePolicy(_cfg())
    _, etas = pol(_sig(5, 8, g), torch.randn(5, 12, D, generator=g) * 3)
    assert torch.equal(etas[:, 0], torch.ones(5))
    inc = etas[:, 1:] - etas[:, :-1]
    assert (inc > 0).all() and (inc < 1).all()


def test_pointer_update_before_moves_on_the_observation_it_has_seen():
    """In the paper's order the pointer of step t is fixed by observations 0..t-1; with
    pointer_update="before" step t moves it after seeing o_t, and acts on the moved pointer."""
    g = torch.Generator().manual_seed(11)
    sig, obs = _sig(3, 9, g), torch.randn(3, 7, D, generator=g)
    changed = obs.clone()
    changed[:, 3] = torch.randn(3, D, generator=g)
    torch.manual_seed(0)
    after = PathSignaturePolicy(_cfg())
    torch.manual_seed(0)
    before = PathSignaturePolicy(_cfg(pointer_update="before"))
    assert before.pointer_after_step and not after.pointer_after_step
    before.load_state_dict(after.state_dict())  # the same weights: the order is no parameter
    ea, ea2 = after(sig, obs)[1], after(sig, changed)[1]
    assert torch.equal(ea[:, :4], ea2[:, :4]) and not torch.allclose(ea[:, 4], ea2[:, 4])
    lb, eb, att = before(sig, obs, return_attention=True)
    eb2 = before(sig, changed)[1]
    assert torch.equal(eb[:, :3], eb2[:, :3]) and not torch.allclose(eb[:, 3], eb2[:, 3])
    assert ((eb[:, 0] > 0) & (eb[:, 0] < 1)).all()  # from 0 towards entry 1
    inc = eb[:, 1:] - eb[:, :-1]
    assert (inc > 0).all() and (inc < 1).all()
    for t in range(obs.shape[1]):  # each action read the signature at the moved pointer
        assert torch.allclose(att[:, t], attention_weights(eb[:, t], sig.length))
    assert not torch.allclose(lb, after(sig, obs)[0])
    # BatchedPolicy records the pointer each action read, as forward returns it
    enc = Encoder(EncoderConfig(feature_dim=D))
    ims = torch.randint(0, 256, (3, 7, 64, 64, 3), generator=g, dtype=torch.uint8).numpy()
    _, e_forward = before(sig, encode_images(enc, to_tensor(ims)))
    bp = BatchedPolicy(before, encoder=enc)
    bp._state = before.init_state(sig)
    for t in range(ims.shape[1]):
        bp(ims[:, t], t)
    assert np.allclose(np.stack(bp.eta, 1), e_forward.detach().numpy(), atol=1e-5)


def test_actions_only_signature_ignores_images():
    g = torch.Generator().manual_seed(6)
    obs = torch.randn(2, 5, D, generator=g)
    s1 = _sig(2, 6, g)
    s2 = Signature(s1.actions, s1.poses, torch.randn(2, 6, D, generator=g))
    for sig_type, same in (("actions", True), ("features+actions", False)):
        torch.manual_seed(0)
        pol = PathSignaturePolicy(_cfg(signature=sig_type))
        a, ea = pol(s1, obs)
        b, eb = pol(s2, obs)
        assert torch.equal(a, b) == same and torch.equal(ea, eb) == same
    # ... but it does follow the actions
    pol = PathSignaturePolicy(_cfg(signature="actions"))
    s3 = Signature((s1.actions + 1) % 4, s1.poses)
    assert not torch.allclose(pol(s1, obs)[0], pol(s3, obs)[0])


def test_signature_mask_equals_shorter_signature():
    g = torch.Generator().manual_seed(7)
    obs = torch.randn(1, 4, D, generator=g)
    short = _sig(1, 4, g)
    pad = Signature(torch.cat([short.actions, torch.tensor([[3, 1]])], 1),
                    torch.cat([short.poses, torch.randn(1, 2, 3, generator=g)], 1),
                    torch.cat([short.features, torch.randn(1, 2, D, generator=g)], 1),
                    torch.tensor([[True] * 4 + [False] * 2]))
    for cls in (PathSignaturePolicy, VanillaGRUPolicy, NearestNeighborPolicy):
        pol = cls(_cfg())
        assert torch.allclose(pol(short, obs)[0], pol(pad, obs)[0], atol=1e-5), cls.__name__


def test_nearest_neighbor_picks_action_of_matching_view():
    # The weights come from the global generator: seed it, or the test's outcome depends on what
    # ran before it in the same worker (an unlucky draw made two of the six views nearly collinear
    # for the untrained encoder, and the expected matched step fell between them: CI, 1b202b9).
    torch.manual_seed(0)
    enc = Encoder(EncoderConfig(feature_dim=D))
    g = torch.Generator().manual_seed(8)
    views = torch.rand(1, 6, 3, 64, 64, generator=g)
    feats = encode_images(enc, views).detach()
    actions = torch.tensor([[3, 3, 1, 3, 2, 0]])
    sig = Signature(actions, torch.zeros(1, 6, 3), feats)
    pol = NearestNeighborPolicy(_cfg())
    for k in range(6):
        logits, etas = pol(sig, encode_images(enc, views[:, [k, k]]))  # observe view k twice
        assert int(logits[0, 0].argmax()) == int(actions[0, k]), k
        assert float(etas[0, 1].detach()) == pytest.approx(k + 1, abs=0.5)


def test_losses():
    logits = torch.tensor([[[0.0, 0.0, 0.0, 10.0], [10.0, 0.0, 0.0, 0.0]]])
    assert imitation_loss(logits, torch.tensor([[3, 0]])) < 1e-3
    assert imitation_loss(logits, torch.tensor([[0, 3]])) > 5
    multi = torch.tensor([[[1, 0, 0, 1], [0, 1, 1, 0]]], dtype=torch.bool)
    assert imitation_loss(logits, multi, torch.tensor([[True, False]])) < 1e-3
    cfg = _cfg(aux_loss_weight=2.0)
    tot, parts = policy_loss(cfg, logits, torch.tensor([[3, 0]]), f_hat=torch.ones(1, 2, D),
                             f_real=torch.zeros(1, 2, D))
    assert parts["aux"] == pytest.approx(1.0) and float(tot) == pytest.approx(parts["imitation"] + 2.0)


def test_pointer_targets_follow_the_plan_and_mask_off_path_states():
    plan = np.array([[[0, 0, 0], [0, 0, 1], [1, 0, 1], [2, 0, 1]]])  # J = 4 entries
    plan = np.concatenate([plan, -np.ones((1, 1, 3), np.int64)], 1)  # padding row
    states = np.array([[[0, 0, 0], [0, 0, 1], [0, 0, 1], [5, 5, 0], [2, 0, 1]]])
    target, mask = pointer_targets(states, plan)
    assert mask.tolist() == [[True, True, True, False, True]]
    assert target[mask].tolist() == [1.0, 2.0, 2.0, 4.0]  # a failed forward stays at entry 2
    with pytest.raises(ValueError, match="plan_states"):
        pointer_targets(states[0], plan)


def test_pointer_loss_teaches_the_pointer_to_wait_after_a_failed_forward():
    """Trained on the pointer loss alone, the pointer learns to stay when the observation
    repeats (a forward that failed) and to advance otherwise."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(3)
    sig = Signature(torch.full((2, 8), 3), torch.randn(2, 8, 3, generator=g),
                    torch.randn(2, 8, D, generator=g))
    views = torch.randn(2, 8, D, generator=g)
    stays = torch.tensor([[0, 1, 0, 0, 1, 0, 0], [0, 0, 0, 1, 0, 0, 0]], dtype=torch.bool)  # step t failed
    idx = torch.cat([torch.zeros(2, 1, dtype=torch.long), (~stays).long().cumsum(1)], 1)  # entry - 1
    obs = views.gather(1, idx[..., None].expand(-1, -1, D))  # the view of the entry the robot is at
    target, mask = idx.float() + 1, torch.ones_like(idx, dtype=torch.bool)
    pol = PathSignaturePolicy(_cfg(pointer_loss_weight=1.0))
    opt = torch.optim.Adam(pol.parameters(), lr=1e-2)
    first = None
    for _ in range(150):
        _, etas = pol(sig, obs)
        loss = pointer_loss(etas, target, mask)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    _, etas = pol(sig, obs)
    assert pointer_loss(etas, target, mask).item() < first / 10
    assert (etas - target).abs().max() < 0.35
    assert pointer_loss(etas, target, torch.zeros_like(mask)).item() == 0.0


def test_policy_overfits_a_fixed_sequence():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(9)
    target = torch.tensor([[3, 3, 1, 3, 3, 3, 2, 3, 3, 0], [1, 3, 3, 2, 3, 0, 0, 0, 0, 0]])
    sig = Signature(target, torch.randn(2, 10, 3, generator=g), torch.randn(2, 10, D, generator=g))
    obs = torch.randn(2, 10, D, generator=g)
    pol = PathSignaturePolicy(_cfg())
    opt = torch.optim.Adam(pol.parameters(), lr=3e-3)
    first = None
    for _ in range(120):
        logits, _ = pol(sig, obs)
        loss = imitation_loss(logits, target)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    logits, _ = pol(sig, obs)
    final = imitation_loss(logits, target).item()
    assert final < first / 10, (first, final)
    assert torch.equal(logits.argmax(-1), target)


# ----------------------------------------------------------------------------- executor

@pytest.fixture(scope="module")
def episode_env(world):
    from sim.env import NavEnv
    from sim.episodes import EpisodeConfig, make_episode
    from sim.splits import BuildingRef
    from sim.world import episode_plan, registered_images

    ref = BuildingRef("seeds", 0, WORLD_SEED)
    e = make_episode(world.lattice, ref, "path-following", 0, EpisodeConfig())
    env = NavEnv([e], world_loader=lambda seed: world, p_fail=0.2)
    return e, env, episode_plan(world, e), registered_images(world, e.references["5-from-path"], (64,))


def _modules(sig_type="features+actions", cls=PathSignaturePolicy):
    torch.manual_seed(0)
    enc = Encoder(EncoderConfig(feature_dim=D))
    syn = FeatureSynthesizer(SynthesizerConfig(feature_dim=D, hidden=32))
    return cls(_cfg(signature=sig_type)), syn, enc


def test_plan_signature_inputs_start_frame(episode_env):
    _, _, plan, images = episode_env
    d = plan_signature_inputs(plan, images)
    assert d["actions"].shape == (len(plan) + 1,) and d["actions"][-1] == 0
    assert np.allclose(d["poses"][0], 0) and d["poses"].shape == (len(plan) + 1, 3)
    # distances are preserved by the change of frame
    assert np.allclose(np.linalg.norm(d["poses"][:, :2], axis=1),
                       np.linalg.norm(plan.poses[:, :2] - plan.poses[0, :2], axis=1))
    assert d["image_poses"].shape == (5, 3) and d["images"].shape == (5, 64, 64, 3)


@pytest.mark.parametrize("kind", ["ours", "actions", "gru", "nn"])
def test_learned_executor_passes_contract(episode_env, kind):
    from sim.executors import check_executor

    _, env, plan, images = episode_env
    cls = {"gru": VanillaGRUPolicy, "nn": NearestNeighborPolicy}.get(kind, PathSignaturePolicy)
    model, syn, enc = _modules("actions" if kind == "actions" else "features+actions", cls)
    ex = LearnedExecutor(model, syn if kind != "actions" else None, enc)
    acts = check_executor(ex, env, plan, images, episode=0)
    assert len(acts) == 20 and all(a in (0, 1, 2, 3) for a in acts)
    assert len(ex.trace) == 20
    if kind in ("ours", "actions"):
        etas = [s["eta"] for s in ex.trace]
        assert etas[0] == 1.0 and all(b > a for a, b in zip(etas, etas[1:], strict=False))
    if kind != "actions":
        assert ex.weights.shape == (len(plan) + 1, 5)


def test_learned_executor_actions_only_ignores_registered_images(episode_env):
    from sim.types import RegisteredImages

    _, env, plan, images = episode_env
    other = RegisteredImages(images.poses, images.states, {64: 255 - images.rgb[64]}, images.camera)
    runs = []
    for ims in (images, other):
        model, _, enc = _modules("actions")
        ex = LearnedExecutor(model, None, enc)
        obs, _ = env.reset(seed=0, options={"episode": 0})
        ex.reset(plan, ims)
        runs.append([ex.act(obs) for _ in range(3)])
    assert runs[0] == runs[1]


def test_learned_executor_failed_plan_stays(episode_env):
    from sim.types import Plan

    _, env, _, images = episode_env
    model, syn, enc = _modules()
    ex = LearnedExecutor(model, syn, enc)
    ex.reset(Plan.failure("no path"), images)
    obs, _ = env.reset(seed=0, options={"episode": 0})
    assert ex.act(obs) == 0
    with pytest.raises(ConfigError):
        LearnedExecutor(model, None, enc)  # features policy without a synthesizer


def test_batched_signature_matches_per_plan_and_drives_rollouts(world):
    """PathFollowBatcher-style reference arrays (episode frame = world translated to the
    start; plans padded with -1) give the same signatures and actions as the per-plan path."""
    from sim.episodes import EpisodeConfig, make_episode
    from sim.splits import BuildingRef
    from sim.world import episode_plan, registered_images

    ref = BuildingRef("seeds", 0, WORLD_SEED)
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in (1, 2)]
    plans = [episode_plan(world, e) for e in eps]
    ims = [registered_images(world, e.references["5-from-path"][: 3 + 2 * i], (64,))
           for i, e in enumerate(eps)]
    lmax, k = max(len(p) for p in plans), 5
    refs = {"plan_actions": np.full((2, lmax), -1, np.int64), "plan_len": np.zeros(2, np.int64),
            "start_pose": np.zeros((2, 3), np.float32), "ref_images": np.zeros((2, k, 64, 64, 3), np.uint8),
            "ref_poses": np.zeros((2, k, 3), np.float32), "ref_mask": np.zeros((2, k), bool)}
    for b, (p, im) in enumerate(zip(plans, ims, strict=True)):
        shift = np.array([p.poses[0, 0], p.poses[0, 1], 0.0])
        refs["plan_actions"][b, : len(p)] = p.actions
        refs["plan_len"][b] = len(p)
        refs["start_pose"][b] = p.poses[0] - shift
        n = len(im)
        refs["ref_images"][b, :n] = im.rgb[64]
        refs["ref_poses"][b, :n] = im.poses - shift
        refs["ref_mask"][b, :n] = True
        # dead reckoning reproduces the plan's poses
        rp = rollout_poses(torch.as_tensor(p.poses[:1]), torch.as_tensor([p.actions]))[0].numpy()
        assert np.allclose(rp[:, :2], p.poses[:, :2], atol=1e-6)
        assert np.allclose(np.cos(rp[:, 2] - p.poses[:, 2]), 1.0, atol=1e-6)
    model, syn, enc = _modules()
    with torch.no_grad():
        sig, w = signature_from_batch(refs, uses_features=True, encoder=enc, synthesizer=syn)
    assert sig.features.shape == (2, lmax + 1, D) and w.shape == (2, lmax + 1, k)
    for b, (p, im) in enumerate(zip(plans, ims, strict=True)):
        one, _ = signature_from_plan(p, im, uses_features=True, encoder=enc, synthesizer=syn)
        j = len(p) + 1
        assert sig.mask[b].sum() == j
        assert torch.equal(sig.actions[b, :j], one.actions[0])
        assert torch.allclose(sig.poses[b, :j], one.poses[0], atol=1e-4)
        assert torch.allclose(sig.features[b, :j], one.features[0], atol=1e-4)
    pol = BatchedPolicy(model, syn, enc)
    pol.reset(refs)
    exs = [LearnedExecutor(model, syn, enc) for _ in plans]
    for ex, p, im in zip(exs, plans, ims, strict=True):
        ex.reset(p, im)
    for t in range(4):  # same observations to both: registered views as a stand-in
        obs = np.stack([im.rgb[64][t % len(im)] for im in ims])
        got = pol(obs, t)
        assert got.shape == (2,) and got.dtype == np.int64
        assert list(got) == [ex.act({"rgb_64": o}) for ex, o in zip(exs, obs, strict=True)]


def test_open_loop_reexported():
    from sim.executors import OpenLoopExecutor as Sim

    assert OpenLoopExecutor is Sim
    assert to_tensor(np.zeros((2, 64, 64, 3), np.uint8)).shape == (2, 3, 64, 64)


def test_standardized_aux_loss_scores_the_mean_predictor_one_whatever_the_scale():
    from learned.synthesizer import feature_aux_loss

    g = torch.Generator().manual_seed(0)
    real = 0.05 + 0.02 * torch.randn(4, 6, 16, generator=g)
    mean = real.reshape(-1, 16).mean(0).expand_as(real)
    assert feature_aux_loss(mean, real).item() < 1e-3  # plain MSE: the mean looks almost perfect
    assert feature_aux_loss(mean, real, standardized=True).item() == pytest.approx(1.0, abs=1e-4)
    assert feature_aux_loss(real, real, standardized=True).item() == 0.0
    noisy = real + 0.01 * torch.randn(real.shape, generator=g)
    a = feature_aux_loss(noisy, real, standardized=True)
    scaled = feature_aux_loss(10 * noisy, 10 * real, standardized=True)
    assert scaled.item() == pytest.approx(a.item(), rel=1e-4)
    mask = torch.ones(4, 6, dtype=torch.bool)
    mask[:, 3:] = False
    bad = torch.where(mask[..., None], noisy, torch.full_like(noisy, 1e3))
    assert feature_aux_loss(bad, real, mask, standardized=True).item() < 1.0


def test_synthesizer_input_norm_is_a_recorded_choice():
    from sim.config import ConfigError

    syn = FeatureSynthesizer(SynthesizerConfig(feature_dim=8, hidden=16, input_norm=True))
    assert any(isinstance(m, torch.nn.LayerNorm) for m in syn.modules())
    assert not any(isinstance(m, torch.nn.LayerNorm)
                   for m in FeatureSynthesizer(SynthesizerConfig(feature_dim=8, hidden=16)).modules())
    with pytest.raises(ConfigError, match="input_norm"):
        SynthesizerConfig(input_norm="yes")
    with pytest.raises(ConfigError, match="aux_loss"):
        PolicyConfig(aux_loss="l1")


def test_group_norm_encoder_is_image_dependent_from_the_start():
    """The plain shallow encoder starts nearly image-independent; the normalized one does not."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(16, 3, 64, 64, generator=g)
    x[8:] *= 0.3  # darker images
    torch.manual_seed(0)
    plain = Encoder(EncoderConfig(resolution=64))(x).detach()
    torch.manual_seed(0)
    normed = Encoder(EncoderConfig(resolution=64, norm="group"))(x).detach()
    spread = lambda f: (f.std(0).mean() / f.abs().mean()).item()  # noqa: E731
    assert spread(normed) > 10 * spread(plain)
    with pytest.raises(Exception, match="norm"):
        EncoderConfig(norm="batch")


def test_contrastive_aux_loss_rewards_telling_places_apart_not_collapse():
    import math

    from learned.synthesizer import contrastive_aux_loss

    g = torch.Generator().manual_seed(0)
    real = torch.randn(2, 5, 16, generator=g)
    good = contrastive_aux_loss(real + 0.05 * torch.randn(real.shape, generator=g), real)
    collapsed = contrastive_aux_loss(torch.ones_like(real), torch.ones_like(real))
    shuffled = contrastive_aux_loss(real.flip(1), real)
    assert good.item() < 0.01 < shuffled.item()
    assert collapsed.item() == pytest.approx(math.log(10), rel=1e-4)  # chance over the 10 entries
    mask = torch.ones(2, 5, dtype=torch.bool)
    mask[1, 2:] = False
    masked = contrastive_aux_loss(real, real, mask)
    assert masked.item() < contrastive_aux_loss(real.flip(1), real, mask).item()
    real.requires_grad_(True)
    contrastive_aux_loss(real * 2, real).backward()
    assert real.grad is not None and torch.isfinite(real.grad).all()


_RESNET_BACKWARD = """
import numpy as np, torch
from learned.encoder import Encoder, EncoderConfig, to_tensor
torch.set_num_threads({threads})
torch.manual_seed(0)
enc = Encoder(EncoderConfig(kind="resnet", resolution=32))
for batch in (8, 72, 80):
    imgs = np.random.default_rng(batch).integers(0, 256, (batch, 32, 32, 3), dtype=np.uint8)
    enc.zero_grad()
    enc(to_tensor(imgs)).sum().backward()
    assert all(torch.isfinite(p.grad).all() for p in enc.parameters())
print("done")
"""


@pytest.mark.parametrize("threads", [1, 2])
def test_resnet_encoder_backward_returns_on_channels_last_images(threads):
    """``to_tensor`` gives channels-last tensors; oneDNN's backward of the ResNet skip (1x1,
    stride 2, 3 input channels) on them hung or corrupted the heap on AVX2-only CPUs (the
    CI of 2026-12-16 stalled on this). Run in a child so a hang fails here, not the suite."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _RESNET_BACKWARD.format(threads=threads)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "done", proc.stderr[-2000:]


def test_synthesizer_weight_prior_draws_on_the_image_at_the_pose():
    """With the prior, an untrained synthesizer weights the image taken at the target pose
    (same place, same heading) above images far away or looking the other way; without it
    the weights start nearly even. The gain is a learned parameter, absent when off (so
    older checkpoints keep their state dict)."""
    from sim.config import ConfigError

    g = torch.Generator().manual_seed(0)
    feats = torch.randn(1, 4, D, generator=g)
    img_poses = torch.tensor([[[0.0, 0.0, 0.0], [0.0, 0.0, np.pi], [8.0, 0.0, 0.0], [0.0, 8.0, 0.0]]])
    target = torch.tensor([[[0.0, 0.0, 0.0]]])
    torch.manual_seed(0)
    plain = FeatureSynthesizer(SynthesizerConfig(feature_dim=D, hidden=32))
    torch.manual_seed(0)
    prior = FeatureSynthesizer(SynthesizerConfig(feature_dim=D, hidden=32, weight_prior=3.0))
    _, w0 = plain(feats, img_poses, target)
    _, w1 = prior(feats, img_poses, target)
    assert w0.max() < 0.5 and w1[0, 0].argmax() == 0 and w1[0, 0, 0] > 0.9
    assert "prior_gain" in dict(prior.named_parameters())
    assert set(prior.state_dict()) - set(plain.state_dict()) == {"prior_gain"}
    f, _ = prior(feats, img_poses, target)
    f.sum().backward()
    assert prior.prior_gain.grad is not None and prior.prior_gain.grad.abs() > 0
    with pytest.raises(ConfigError, match="weight_prior"):
        SynthesizerConfig(weight_prior=-1.0)
    # residual: the untrained synthesizer returns (about) the feature of that image
    res = FeatureSynthesizer(SynthesizerConfig(feature_dim=D, hidden=32, weight_prior=3.0, residual=True))
    f_res, w_res = res(feats, img_poses, target)
    assert torch.allclose(f_res[0, 0], (w_res[0, 0, :, None] * feats[0]).sum(0), atol=1e-5)
    assert (f_res[0, 0] - feats[0, 0]).norm() < 0.2 * feats[0, 0].norm()
    f_res.square().sum().backward()
    assert res.omega.weight.grad.abs().sum() > 0  # the zero-initialized output layer still learns
