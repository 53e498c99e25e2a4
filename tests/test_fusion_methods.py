"""The fusion scripts (aux_torque, moe and its variants, ours), unit checks of what can be wrong quietly:
the weights, the exact vision-only prediction without contact, the CFG formula, the remedy's loss, the
auxiliary loss's torque slice, the variants' architectures, the fusion diagnostics. Every script's
end-to-end run is in test_methods.py."""
import pytest
import torch
import torch.nn as nn

import aux_torque
import common
from conftest import CONTACT_THRESHOLD, TINY, act, fake_obs
import moe
import ours
import plots


def moe_policy(variant="moe"):
    return moe.Policy(common.Normalizer(), **TINY, variant=variant, **(dict(contact_threshold=CONTACT_THRESHOLD) if variant == "moe_gated" else {}))


def quiet_and_loud(batch=2):
    """Observations below the 2.5 Nm contact threshold (phi = 0) and above it (phi = 1)."""
    quiet = fake_obs(batch, torque_scale=0.0)
    quiet["torque"] += 0.5 * torch.rand(quiet["torque"].shape)
    return quiet, dict(quiet, torque=quiet["torque"] + 10.0)


def test_moe_weights_are_the_routers_softmax_and_follow_the_torque():
    """(w_vision, w_torque) is the softmax of the router on [cond_vision ; cond_torque], in that order, and is
    what is shown; it moves with the torque reading, for the gated ablation only across the contact threshold."""
    for variant in ("moe", "moe_raw_torque", "moe_gated"):
        policy = moe_policy(variant).eval()
        quiet, loud = quiet_and_loud(batch=3)
        with torch.no_grad():
            cond, shown = policy.encode(quiet)
            weights = policy.router(torch.cat([cond["vision"], cond["torque"]], dim=-1)).softmax(dim=-1)
            _, softer = policy.encode(dict(quiet, torque=quiet["torque"] * 0.5))  # still out of contact
            _, louder = policy.encode(loud)
        assert torch.equal(cond["weights"], weights), variant
        assert torch.equal(shown["w_vision"], weights[:, 0]) and torch.equal(shown["w_torque"], weights[:, 1]), variant
        assert not torch.allclose(louder["w_torque"], shown["w_torque"]), variant
        assert torch.equal(softer["w_torque"], shown["w_torque"]) == (variant == "moe_gated"), variant


def test_moe_blends_the_two_experts():
    policy = moe_policy().eval()
    x, t = torch.randn(2, 16, 7), torch.tensor([10, 70])
    with torch.no_grad():
        cond, _ = policy.encode(fake_obs())
        eps_vision = policy.noise_pred_net_vision(x, t, cond["vision"])
        eps_torque = policy.noise_pred_net_torque(x, t, cond["torque"])
        w = cond["weights"][:, :, None, None]
        # eps = w_vision * eps_vision + w_torque * eps_torque
        assert torch.allclose(policy.predict_noise(x, t, cond), w[:, 0] * eps_vision + w[:, 1] * eps_torque)


def test_moe_variants_architecture():
    def linears(module):
        return [m for m in module.modules() if isinstance(m, nn.Linear)]
    plain, raw, gated = moe_policy(), moe_policy("moe_raw_torque"), moe_policy("moe_gated")
    assert any(isinstance(m, common.TorqueEncoder) for m in plain.modules())
    assert not any(isinstance(m, common.TorqueEncoder) for m in raw.modules())
    assert not any("torque_encoder" in name for name, _ in raw.named_parameters())
    assert len(linears(plain.router)) == 2 and len(linears(gated.router)) == 3
    assert linears(gated.router)[-1].out_features == 2 and not hasattr(plain, "f_star")
    with pytest.raises(SystemExit):
        moe.parse_args(["--raw-torque", "--gated"])


def test_ours_is_exactly_vision_without_contact_and_cfg_in_contact():
    policy = ours.Policy(common.Normalizer(), **TINY, contact_threshold=CONTACT_THRESHOLD).eval()
    quiet, loud = quiet_and_loud()
    x, t = torch.randn(2, 16, 7), torch.tensor([5, 50])
    with torch.no_grad():
        cond, shown = policy.encode(quiet)
        assert torch.equal(shown["phi"], torch.zeros(2)) and torch.equal(shown["w_torque"], torch.zeros(2))
        assert torch.equal(policy.predict_noise(x, t, cond), policy.noise_pred_net_vision(x, t, cond["vision"]))
        cond, shown = policy.encode(loud)
        assert torch.equal(shown["phi"], torch.ones(2)) and (shown["w_torque"] > 0).all()
        eps_vision = policy.noise_pred_net_vision(x, t, cond["vision"])
        eps_torque = policy.noise_pred_net_torque(x, t, cond["torque"])
        w = shown["w_torque"][:, None, None]
        # eps = eps_vision + w_torque * (eps_torque - eps_vision)
        assert torch.allclose(policy.predict_noise(x, t, cond), eps_vision + w * (eps_torque - eps_vision), atol=1e-6)
        assert not torch.allclose(eps_vision, eps_torque)  # the check can see the torque expert
    # without contact the torque values below the threshold change nothing, down to the bit
    assert torch.equal(act(policy, quiet), act(policy, dict(quiet, torque=quiet["torque"] * 0.5)))
    assert not torch.equal(act(policy, quiet), act(policy, loud))


def test_ours_runs_its_torque_expert_only_where_some_window_is_in_contact():
    """In free space ours is its vision expert exactly, so sampling skips the torque U-Net there; a batch with
    one window in contact runs it, and the skipped chunk is the one the full blend gives, to the bit."""
    policy = ours.Policy(common.Normalizer(), **TINY, contact_threshold=CONTACT_THRESHOLD).eval()
    quiet, loud = quiet_and_loud()
    calls = []
    policy.noise_pred_net_torque.register_forward_hook(lambda *_: calls.append(1))
    x, t = torch.randn(2, 16, 7), torch.tensor([5, 50])
    with torch.no_grad():
        cond, _ = policy.encode(quiet)
        skipped = policy.predict_noise(x, t, cond)
        assert calls == []
        blended, _, _ = policy.predict_noise(x, t, cond, experts=True)  # the formula, both experts run
        assert len(calls) == 1 and torch.equal(skipped, blended)
        mixed = {k: torch.cat([quiet[k][:1], loud[k][1:]]) for k in quiet}  # one free window, one in contact
        cond, shown = policy.encode(mixed)
        assert torch.equal(shown["phi"], torch.tensor([0.0, 1.0]))
        assert torch.equal(policy.predict_noise(x, t, cond), policy.predict_noise(x, t, cond, experts=True)[0])
        assert len(calls) == 3


def test_ours_f_star_gets_no_gradient_when_phi_holds_over_the_window():
    policy = ours.Policy(common.Normalizer(), **TINY, contact_threshold=CONTACT_THRESHOLD)
    quiet, loud = quiet_and_loud(batch=4)
    for obs in (quiet, loud):
        policy.zero_grad()
        policy.compute_loss(dict(common.fake_batch(4), torque=obs["torque"])).backward()
        assert torch.equal(policy.f_star.grad, torch.zeros(64))
    entering = quiet["torque"].clone()
    entering[:, 1] += 10.0  # free at the earlier step, in contact at the current one
    policy.zero_grad()
    policy.compute_loss(dict(common.fake_batch(4), torque=entering)).backward()
    assert policy.f_star.grad.abs().sum() > 0


def test_ours_expert_loss_off_is_the_papers_loss_bit_for_bit():
    policy = ours.Policy(common.Normalizer(), **TINY, contact_threshold=CONTACT_THRESHOLD)
    batch = dict(common.fake_batch(4), torque=quiet_and_loud(batch=4)[1]["torque"])
    torch.manual_seed(3)
    loss = policy.compute_loss(batch, 2)
    torch.manual_seed(3)  # the paper's loss, written out: ||eps_vision + w_torque (eps_torque - eps_vision) - noise||^2
    cond, _ = policy.encode(batch)
    noisy, noise, t, cond = common.add_noise_draws(policy.noise_scheduler, policy.normalizer.normalize("action", batch["action"]), cond, 2)
    eps_vision = policy.noise_pred_net_vision(noisy, t, cond["vision"])
    eps_torque = policy.noise_pred_net_torque(noisy, t, cond["torque"])
    w_torque = cond["w_torque"][:, None, None]
    assert (w_torque > 0).all()  # every window in contact: the blend is not the vision expert alone
    assert torch.equal(loss, nn.functional.mse_loss(eps_vision + w_torque * (eps_torque - eps_vision), noise))
    torch.manual_seed(3)
    policy.expert_loss = True
    assert policy.compute_loss(batch, 2) > loss  # the experts' own losses add to it


@pytest.mark.parametrize("expert_loss", [False, True])
def test_ours_expert_loss_trains_the_torque_expert_at_w_torque_zero(expert_loss):
    policy = ours.Policy(common.Normalizer(), **TINY, contact_threshold=CONTACT_THRESHOLD, expert_loss=expert_loss)
    nn.init.zeros_(policy.scale_predictor[-1].weight)
    nn.init.constant_(policy.scale_predictor[-1].bias, -1e4)  # softplus(-1e4) = 0: w_torque = 0 exactly
    quiet, loud = quiet_and_loud(batch=4)
    for obs, in_contact in ((loud, True), (quiet, False)):
        batch = dict(common.fake_batch(4), torque=obs["torque"])
        assert torch.equal(policy.encode(batch)[1]["w_torque"], torch.zeros(4))
        policy.zero_grad()
        policy.compute_loss(batch).backward()
        grad = sum(p.grad.abs().sum() for p in policy.noise_pred_net_torque.parameters())
        # the paper's loss reaches the torque expert only through w_torque; the remedy's on phi = 1 windows
        assert (grad > 0) == (expert_loss and in_contact)
        assert sum(p.grad.abs().sum() for p in policy.noise_pred_net_vision.parameters()) > 0


def test_aux_torque_loss_weights_the_torque_slice():
    batch = common.fake_batch(4)
    other = dict(batch, future_torque=batch["future_torque"] + 3.0)

    def loss(alpha, b):
        policy = aux_torque.Policy(common.Normalizer(), **TINY, alpha=alpha)
        # a channel-wise noise model, so the action slice's loss cannot see the torque channels
        policy.predict_noise = lambda noisy_sample, t, global_cond: noisy_sample
        torch.manual_seed(0)
        return policy.compute_loss(b).item()
    assert loss(0.0, batch) == loss(0.0, other)
    assert loss(0.1, batch) != loss(0.1, other)
    # L = L_action + alpha * L_torque, linear in alpha
    assert abs((loss(0.1, batch) - loss(0.0, batch)) - 0.1 * (loss(1.0, batch) - loss(0.0, batch))) < 1e-5


def test_aux_torque_diffuses_actions_and_torques_but_acts_with_actions():
    policy = aux_torque.Policy(common.Normalizer(), **TINY, alpha=0.1)
    assert policy.noise_pred_net.final_conv[-1].out_channels == 7 + 7
    torch.manual_seed(0)
    assert torch.isfinite(policy.compute_loss(common.fake_batch(4)))
    actions, shown = policy.eval().predict_action(fake_obs(), inference_steps=2)
    assert actions.shape == (2, 8, 7) and shown == {}


def test_fusion_stats_reads_the_experts_on_contact_windows(tmp_path):
    """fusion_stats: with w_torque forced to 0 the blend is the vision expert exactly; its w_torque is
    the mean over the phi = 1 windows only; it leaves training's random stream alone; plot_fusion draws."""
    torch.manual_seed(0)
    policy = ours.Policy(common.Normalizer(), **TINY, contact_threshold=CONTACT_THRESHOLD)
    quiet, loud = quiet_and_loud(2)
    batch = {k: torch.cat([quiet[k], loud[k]]) for k in quiet}
    batch["action"] = torch.rand(4, 16, 7) * 2 - 1
    state = torch.get_rng_state()
    stats = plots.fusion_stats(policy, batch, CONTACT_THRESHOLD)
    assert torch.equal(state, torch.get_rng_state())
    assert stats["phi_windows"] == 0.5
    _, shown = policy.encode(batch)
    assert stats["w_torque"] == pytest.approx(shown["w_torque"][2:].mean().item())
    assert stats["w_torque_all"] == pytest.approx(shown["w_torque"].mean().item()) and stats["w_torque"] > 0
    assert stats["mse_blend"] != stats["mse_vision"]
    with torch.no_grad():
        policy.scale_predictor[-1].bias.fill_(-1e4)  # softplus(-1e4) = 0: no torque in the blend
    stats = plots.fusion_stats(policy, batch, CONTACT_THRESHOLD)
    assert stats["w_torque"] == 0.0 and stats["mse_blend"] == stats["mse_vision"]
    plots.plot_fusion([dict(step=s, **stats) for s in (10, 20)], tmp_path / "f.png", "title")
    assert (tmp_path / "f.png").stat().st_size > 1000
