"""The training recipe's mechanisms (common.py): bf16 autocast, several noise draws per encoded window,
the random-shift augmentation. WindowBatches' windows are checked beside SequenceDataset's in test_common."""
import importlib

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import common
from conftest import CONTACT_THRESHOLD, TINY, assert_close, fake_obs, tiny_args

CPU = torch.device("cpu")
# Policy's keyword arguments beyond the network sizes, per method
EXTRA = dict(vision_only={}, concat={}, gating=dict(contact_threshold=CONTACT_THRESHOLD), aux_torque=dict(alpha=0.1),
             moe=dict(variant="moe"), ours=dict(contact_threshold=CONTACT_THRESHOLD, expert_loss=True))


def tiny_policy(method, seed=0):
    torch.manual_seed(seed)
    return importlib.import_module(method).Policy(common.Normalizer(), **TINY, **EXTRA[method])


def seeded_loss(policy, batch, noise_draws=1, bf16=False, seed=5):
    torch.manual_seed(seed)
    with common.bf16_autocast(CPU, bf16):
        return policy.compute_loss(batch, noise_draws)


# ----------------------------------------------------------------------------- augmentation

def test_random_shift_is_a_replicate_pad_and_a_crop_per_image():
    images = common.fake_batch(3)["agentview_image"]  # (3, 2, 3, 64, 64) uint8
    torch.manual_seed(0)
    shifted = common.random_shift(images, pad=4)
    assert shifted.shape == images.shape and shifted.dtype == torch.uint8
    torch.manual_seed(0)
    dy, dx = torch.randint(-4, 5, (2, 6))  # the same draws: one offset per image
    padded = F.pad(images.reshape(6, 3, 64, 64).float(), (4, 4, 4, 4), mode="replicate")
    crops = [padded[i, :, 4 + dy[i]:4 + dy[i] + 64, 4 + dx[i]:4 + dx[i] + 64] for i in range(6)]
    assert torch.equal(shifted, torch.stack(crops).to(torch.uint8).reshape(images.shape))
    assert len({(y, x) for y, x in zip(dy.tolist(), dx.tolist())}) > 1  # the offsets differ between images
    assert torch.equal(common.random_shift(images, pad=0), images)


def test_augmentation_is_on_in_training_batches_only(lid_data):
    import vision_only
    dataset = common.SequenceDataset(lid_data, demos=1)
    batches = {}
    for augment in (False, True):
        torch.manual_seed(0)
        batches[augment] = next(iter(common.WindowBatches(dataset, 8, augment=augment)))
        assert batches[augment]["agentview_image"].shape == (8, 2, 3, 64, 64)
        assert batches[augment]["agentview_image"].dtype == torch.uint8
    assert torch.equal(batches[False]["action"], batches[True]["action"])  # the same windows ...
    assert not torch.equal(batches[False]["agentview_image"], batches[True]["agentview_image"])  # ... shifted
    # train() hands --augment to its batches: two steps from one seed differ only by the shift
    final = {}
    for augment in (False, True):
        torch.manual_seed(0)
        policy = vision_only.Policy(common.Normalizer.from_data(dataset.arrays), **TINY)
        _, info = common.train(policy, dataset, tiny_args(vision_only, steps=2, batch_size=8, augment=augment), CPU)
        final[augment] = info["final_loss"]
    assert final[False] != final[True]


@pytest.mark.parametrize("method", list(EXTRA))
def test_acting_is_the_same_with_augment_on_and_off(method):
    module = importlib.import_module(method)
    policy = tiny_policy(method).eval()
    obs = fake_obs(batch=1, torque_scale=3.0)
    # the window make_actor receives: obs_horizon raw observations, images (H, W, 3)
    window = [{k: (v[0, i].permute(1, 2, 0) if k.endswith("_image") else v[0, i]).numpy() for k, v in obs.items()}
              for i in range(2)]
    actions = {}
    for augment in (False, True):
        args = tiny_args(module, inference_steps=3, augment=augment)
        torch.manual_seed(0)
        actions[augment], _ = module.make_actor(policy, args, CPU)(window)
    assert np.array_equal(actions[False], actions[True])
    # the check can see a change of the images
    shifted = [dict(o, agentview_image=np.roll(o["agentview_image"], 4, axis=1)) for o in window]
    torch.manual_seed(0)
    assert not np.array_equal(module.make_actor(policy, args, CPU)(shifted)[0], actions[True])


# ----------------------------------------------------------------------------- bf16

@pytest.mark.skipif(not common.bf16_supported(CPU), reason="this CPU has neither AVX512-BF16 nor AMX: bf16 would be emulated")
@pytest.mark.parametrize("method", list(EXTRA))
def test_bf16_loss_equals_fp32_within_a_bf16_rounding(method):
    policy = tiny_policy(method)
    batch = common.fake_batch(8, seed=1, torque_scale=3.0)
    fp32, bf16 = seeded_loss(policy, batch, 2), seeded_loss(policy, batch, 2, bf16=True)
    # |L_bf16 - L_fp32| <= 5e-3 L_fp32, about bf16's unit roundoff 2^-8 = 3.9e-3; measured: below 5e-4
    assert abs(bf16.item() - fp32.item()) <= 5e-3 * fp32.item(), (fp32.item(), bf16.item())
    assert bf16.item() != fp32.item()  # bf16 did run
    bf16.backward()  # the loss is reduced, and the master weights and their gradients stay, in fp32
    assert bf16.dtype == torch.float32
    assert all(p.dtype == torch.float32 and (p.grad is None or p.grad.dtype == torch.float32) for p in policy.parameters())


def matmul_dtype(context):
    with context:
        return (torch.ones(2, 2) @ torch.ones(2, 2)).dtype


def test_bf16_is_on_by_default_exactly_where_it_is_native(monkeypatch):
    import vision_only
    assert vision_only.parse_args([]).bf16 is None and vision_only.parse_args(["--no-bf16"]).bf16 is False
    for avx512_bf16, amx in ((False, False), (True, False), (False, True)):
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
        native = avx512_bf16 or amx
        assert common.bf16_supported(CPU) is native
        assert matmul_dtype(common.bf16_autocast(CPU)) == (torch.bfloat16 if native else torch.float32)
        assert matmul_dtype(common.bf16_autocast(CPU, False)) == torch.float32
        assert matmul_dtype(common.bf16_autocast(CPU, True)) == torch.bfloat16


# ----------------------------------------------------------------------------- noise draws

def test_noise_draws_are_independent_per_window():
    sample = torch.zeros(3, 16, 7)
    cond = dict(vision=torch.arange(3.0)[:, None], w_torque=torch.arange(3.0))
    torch.manual_seed(0)
    noisy, noise, t, repeated = common.add_noise_draws(common.DDPMScheduler(), sample, cond, 4)
    assert noisy.shape == noise.shape == (12, 16, 7) and t.shape == (12,)
    assert repeated["vision"][:, 0].tolist() == repeated["w_torque"].tolist() == [0.0] * 4 + [1.0] * 4 + [2.0] * 4
    draws = noise.reshape(3, 4, -1)  # window 0's four draws are different noise
    assert not torch.equal(draws[0, 0], draws[0, 1]) and len(set(t[:4].tolist())) > 1


@pytest.mark.parametrize("method", ["vision_only", "aux_torque", "moe", "ours"])
def test_one_encoding_for_k_noise_draws_has_the_gradient_of_k_repeated_windows(method):
    """One U-Net and two, a plain and a dict conditioning, and aux_torque's [actions ; future torques]."""
    policy = tiny_policy(method)
    batch = common.fake_batch(3, seed=2, torque_scale=3.0)
    repeated = {k: v.repeat_interleave(4, dim=0) for k, v in batch.items()}  # each window 4 times in a row
    grads = []
    for b, k in ((batch, 4), (repeated, 1)):
        policy.zero_grad()
        loss = seeded_loss(policy, b, k)  # the same seed: the same 12 (noise, t) draws
        loss.backward()
        grads.append(torch.cat([p.grad.flatten() for p in policy.parameters() if p.grad is not None]))
    assert grads[0].shape == grads[1].shape and grads[0].abs().sum() > 0
    # the same sums in another order: equal within float32's rounding of the gradients' scale, on any CPU
    assert_close(grads[0], grads[1], rel=1e-5)
    assert not torch.allclose(seeded_loss(policy, batch, 4), seeded_loss(policy, batch, 1))


# ----------------------------------------------------------------------------- resuming

@pytest.mark.parametrize("method", ["ours"])  # two U-Nets, a dict conditioning, an on_log record: the most to restore
def test_a_resumed_run_ends_with_the_weights_of_an_uninterrupted_one(method, lid_data, tmp_path):
    """Killed after step 6 of 10 (4 batches an epoch, the state kept at steps 4 and 8): --resume continues
    from step 4, across an epoch's end, to the same weights, EMA, losses and log, bit for bit."""
    module = importlib.import_module(method)
    dataset = common.SequenceDataset(lid_data)
    args = tiny_args(module, steps=10, batch_size=32, save_every=4, log_every=1)
    assert len(common.WindowBatches(dataset, 32)) == 4

    def run(folder, stop_at=None, resume=None):
        common.seed_everything(0)
        policy = tiny_policy(method)
        policy.normalizer = common.Normalizer.from_data(dataset.arrays)

        def save(step, model, name=None, info=None):
            common.save_checkpoint(folder / (name or f"ckpt-step{step}.pt"), dict(
                method=method, task="lid", config={}, model=model.state_dict(), train_info=info or dict(steps=step)))

        def on_log(step, policy, batch):
            if step == stop_at:
                raise KeyboardInterrupt  # the session ends
            return dict(seen=dict(loss_scale=float(batch["action"].abs().mean())))
        if resume:
            resume = common.resume_state(str(folder / common.TRAIN_STATE), dict(method=method, task="lid", config={}))
        return common.train(policy, dataset, args, CPU, save, on_log, resume)

    whole, info = run(tmp_path / "whole")
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "cut", stop_at=6)
    assert common.load_checkpoint(tmp_path / "cut" / common.TRAIN_STATE, {})["train_info"]["steps"] == 4
    resumed, resumed_info = run(tmp_path / "cut", resume=True)
    assert resumed_info["steps"] == 10 and resumed_info["final_loss"] == info["final_loss"]
    assert resumed_info["seen"] == info["seen"] and len(info["seen"]) == 10
    for (name, a), (_, b) in zip(whole.state_dict().items(), resumed.state_dict().items()):
        assert torch.equal(a, b), name
    # a state saved under another recipe is refused: its numbers would not be this run's
    state = common.load_checkpoint(tmp_path / "cut" / common.TRAIN_STATE, {})
    state["train_info"]["resume"]["recipe"]["lr"] = 1e-3
    policy = tiny_policy(method)
    optimizer = common.make_optimizer(policy.parameters())
    with pytest.raises(ValueError, match="--lr 0.001 there, 0.0003 here"):
        common.restore_training(state, args, policy, common.EMAModel(policy), optimizer, common.make_lr_scheduler(optimizer, 10), CPU)
