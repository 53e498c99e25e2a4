"""Fast checks of common.py against closed-form values (whole file runs in seconds on a CPU)."""
import copy
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn as nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import common  # noqa: E402


def alpha_bar_closed_form(t, T=100):
    # alpha_bar at diffusers' index t is the product of (1 - beta_i) for i <= t: f((t + 1) / T) / f(0)
    f = lambda s: math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2
    return f((t + 1) / T) / f(0)


# ----------------------------------------------------------------------------- schedulers

def test_alphas_cumprod_matches_cosine_formula():
    scheduler = common.DDPMScheduler()
    assert scheduler.betas.dtype == torch.float32 and scheduler.alphas_cumprod.shape == (100,)
    for t in [0, 1, 10, 50, 90, 98]:
        assert scheduler.alphas_cumprod[t].item() == pytest.approx(alpha_bar_closed_form(t), rel=1e-4)
    # the last beta would be 1 (alpha_bar(1) = 0); it is capped at max_beta = 0.999
    assert scheduler.betas[-1].item() == pytest.approx(0.999)
    assert torch.allclose(scheduler.alphas, 1 - scheduler.betas)


def test_add_noise_is_closed_form():
    scheduler = common.DDPMScheduler()
    x0, eps = torch.randn(3, 16, 7), torch.randn(3, 16, 7)
    t = torch.tensor([0, 42, 99])
    x_t = scheduler.add_noise(x0, eps, t)
    for b in range(3):
        abar = alpha_bar_closed_form(t[b].item()) if t[b] < 99 else scheduler.alphas_cumprod[99].item()
        expected = math.sqrt(abar) * x0[b] + math.sqrt(1 - abar) * eps[b]
        assert torch.allclose(x_t[b], expected, atol=1e-4)


def test_set_timesteps_leading_spacing():
    for scheduler in (common.DDPMScheduler(), common.DDIMScheduler()):
        assert scheduler.timesteps.tolist() == list(range(99, -1, -1))
        scheduler.set_timesteps(10)
        assert scheduler.timesteps.tolist() == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]
        assert scheduler.timesteps.dtype == torch.int64


def test_ddpm_step_equals_posterior_mean_plus_fixed_small_noise():
    scheduler = common.DDPMScheduler()
    torch.manual_seed(0)
    x0, eps = torch.rand(2, 16, 7) - 0.5, torch.randn(2, 16, 7)
    t = 50
    x_t = scheduler.add_noise(x0, eps, torch.tensor([t, t]))
    out = scheduler.step(eps, t, x_t, generator=torch.Generator().manual_seed(123))
    beta, alpha = scheduler.betas[t].double(), scheduler.alphas[t].double()
    abar, abar_prev = scheduler.alphas_cumprod[t].double(), scheduler.alphas_cumprod[t - 1].double()
    mean = (abar_prev.sqrt() * beta / (1 - abar)) * x0 + (alpha.sqrt() * (1 - abar_prev) / (1 - abar)) * x_t
    variance = (1 - abar_prev) / (1 - abar) * beta
    noise = torch.randn(2, 16, 7, generator=torch.Generator().manual_seed(123))
    assert torch.allclose(out.pred_original_sample, x0, atol=1e-5)
    assert torch.allclose(out.prev_sample, (mean + variance.sqrt() * noise).float(), atol=1e-5)
    # at t = 0 no noise is added and the step returns the predicted x0 itself
    x_1 = scheduler.add_noise(x0, eps, torch.tensor([0, 0]))
    assert torch.allclose(scheduler.step(eps, 0, x_1).prev_sample, x0, atol=1e-5)


def test_predicted_x0_is_clipped():
    scheduler = common.DDPMScheduler()
    out = scheduler.step(torch.zeros(1, 4, 2), 0, torch.full((1, 4, 2), 5.0))
    assert out.pred_original_sample.max().item() == 1.0


def test_ddim_step_closed_form():
    scheduler = common.DDIMScheduler()
    scheduler.set_timesteps(10)
    x0, eps = torch.rand(2, 16, 7) - 0.5, torch.randn(2, 16, 7)
    x_t = scheduler.add_noise(x0, eps, torch.tensor([50, 50]))
    out = scheduler.step(eps, 50, x_t)
    abar_prev = alpha_bar_closed_form(40)  # strided: 50 -> 40
    assert torch.allclose(out.prev_sample, math.sqrt(abar_prev) * x0 + math.sqrt(1 - abar_prev) * eps, atol=1e-5)


@pytest.mark.parametrize("scheduler_cls, num_steps", [(common.DDPMScheduler, 100), (common.DDIMScheduler, 10)])
def test_sampling_with_perfect_noise_predictor_recovers_x0(scheduler_cls, num_steps):
    scheduler = scheduler_cls()
    scheduler.set_timesteps(num_steps)
    generator = torch.Generator().manual_seed(0)
    x0 = torch.rand(4, 16, 7, generator=generator) * 1.8 - 0.9
    sample = torch.randn(4, 16, 7, generator=generator)
    for t in scheduler.timesteps:
        abar = scheduler.alphas_cumprod[t]
        # the noise that would turn x0 into the current sample: eps = (x_t - sqrt(abar) x0) / sqrt(1 - abar)
        eps_hat = (sample - abar.sqrt() * x0) / (1 - abar).sqrt()
        sample = scheduler.step(eps_hat, t, sample, generator=generator).prev_sample
    assert torch.allclose(sample, x0, atol=1e-5)


# Reference values printed once by diffusers 0.43.0 (torch 2.13.0, CPU) from a one-off script that ran:
#   ddpm = diffusers.DDPMScheduler(variance_type="fixed_small", **DIFFUSERS_KWARGS)
#   ddim = diffusers.DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **DIFFUSERS_KWARGS)
#   ddpm.alphas_cumprod[t]; ddpm.add_noise(X0, EPS, torch.tensor([10, 80])).flatten();
#   ddpm.set_timesteps(100); ddpm.step(MODEL_OUTPUT, t, SAMPLE, generator=torch.Generator().manual_seed(1))
#   .prev_sample.flatten(); ddim.set_timesteps(10); ddim.step(MODEL_OUTPUT, t, SAMPLE).prev_sample.flatten()
# printed with repr and rounded here to 9 significant digits (float32 needs 9). diffusers is not a dependency,
# so these keep the comparison in CI; test_matches_diffusers_live repeats it where diffusers is installed.
DIFFUSERS_KWARGS = dict(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True, prediction_type="epsilon")
X0, EPS = torch.linspace(-0.9, 0.9, 8).reshape(2, 2, 2), torch.linspace(1.0, -0.5, 8).reshape(2, 2, 2)
SAMPLE, MODEL_OUTPUT = torch.linspace(-1.5, 1.5, 8).reshape(1, 4, 2), torch.linspace(0.8, -0.6, 8).reshape(1, 4, 2)
DIFFUSERS_ALPHAS_CUMPROD = {0: 0.999368727, 1: 0.998252511, 10: 0.966716647, 50: 0.47826457, 90: 0.0195443742,
                            98: 0.000242857204, 99: 2.42854071e-07}
DIFFUSERS_ADD_NOISE = [-0.702458441, -0.488724828, -0.274991155, -0.0612575412,
                       0.174156919, 0.0442307442, -0.0856954008, -0.215621591]
DIFFUSERS_DDPM_STEP = {  # t -> prev_sample, DDPM at 100 steps: t = 99 draws the seeded noise, t = 50 too
    99: [0.597950518, 0.217316851, 0.0257467702, 0.598588347,
         -0.429282248, -0.130134836, -1.47238088, 0.444437385],
    50: [-1.35886598, -1.01870394, -0.645446301, -0.117929809,
         0.138690874, 0.627173185, 0.799005151, 1.54133582]}
DIFFUSERS_DDIM_STEP = {  # t -> prev_sample, DDIM at 10 steps (90 -> 80 and 50 -> 40)
    90: [0.473385721, 0.28208974, 0.0907937288, -0.100502267,
         0.291798234, 0.100502238, -0.0907937586, -0.28208974],
    50: [-0.310344636, -0.43158561, -0.552826583, -0.291323006,
         0.246430635, 0.674067557, 0.552826583, 0.43158561]}


def test_matches_stored_diffusers_values():
    """Our schedulers reproduce what diffusers computed for the same inputs: alpha_bar, one add_noise,
    two DDPM steps (with seeded noise) and two DDIM steps."""
    ddpm = common.DDPMScheduler()
    for t, expected in DIFFUSERS_ALPHAS_CUMPROD.items():
        assert ddpm.alphas_cumprod[t].item() == pytest.approx(expected, rel=1e-6), t
    noisy = ddpm.add_noise(X0, EPS, torch.tensor([10, 80])).flatten()
    assert torch.allclose(noisy, torch.tensor(DIFFUSERS_ADD_NOISE), atol=1e-6)
    ddpm.set_timesteps(100)
    for t, expected in DIFFUSERS_DDPM_STEP.items():
        out = ddpm.step(MODEL_OUTPUT, t, SAMPLE, generator=torch.Generator().manual_seed(1)).prev_sample.flatten()
        assert torch.allclose(out, torch.tensor(expected), atol=1e-6), t
    ddim = common.DDIMScheduler()
    ddim.set_timesteps(10)
    for t, expected in DIFFUSERS_DDIM_STEP.items():
        assert torch.allclose(ddim.step(MODEL_OUTPUT, t, SAMPLE).prev_sample.flatten(), torch.tensor(expected), atol=1e-6), t


def test_matches_diffusers_live():
    """The same comparison against diffusers itself, on random inputs and more steps (only where it is installed)."""
    diffusers = pytest.importorskip("diffusers")
    ours, theirs = common.DDPMScheduler(), diffusers.DDPMScheduler(variance_type="fixed_small", **DIFFUSERS_KWARGS)
    assert torch.allclose(ours.alphas_cumprod, theirs.alphas_cumprod)
    sample, eps = torch.randn(2, 16, 7), torch.randn(2, 16, 7)
    for n in (100, 10):
        ours.set_timesteps(n)
        theirs.set_timesteps(n)
        assert ours.timesteps.tolist() == theirs.timesteps.tolist()
        for t in ours.timesteps[:3].tolist() + [0]:
            a = ours.step(eps, t, sample, generator=torch.Generator().manual_seed(1)).prev_sample
            b = theirs.step(eps, t, sample, generator=torch.Generator().manual_seed(1)).prev_sample
            assert torch.allclose(a, b, atol=1e-5)
    ours, theirs = common.DDIMScheduler(), diffusers.DDIMScheduler(set_alpha_to_one=True, steps_offset=0, **DIFFUSERS_KWARGS)
    ours.set_timesteps(10)
    theirs.set_timesteps(10)
    for t in ours.timesteps.tolist():
        assert torch.allclose(ours.step(eps, t, sample).prev_sample, theirs.step(eps, t, sample).prev_sample, atol=1e-5)


# ----------------------------------------------------------------------------- normaliser

def fake_arrays(n=200, seed=0):
    rng = np.random.default_rng(seed)
    action = rng.uniform(-3, 5, size=(n, 7)).astype(np.float32)
    action[:, 6] = 1.0  # gripper never changes in this fake data
    return {"action": action,
            "joint_pos": rng.normal(1.0, 0.3, size=(n, 8)).astype(np.float32),
            "torque": (rng.normal(0, 2, size=(n, 10, 7)) + np.arange(7)).astype(np.float32)}


def test_normalizer_ranges_and_round_trip():
    arrays = fake_arrays()
    normalizer = common.Normalizer.from_data(arrays)
    action = torch.from_numpy(arrays["action"])
    action_n = normalizer.normalize("action", action)
    assert action_n.min().item() >= -1 - 1e-6 and action_n.max().item() <= 1 + 1e-6
    assert torch.allclose(action_n[:, :6].min(0).values, torch.full((6,), -1.0), atol=1e-5)
    assert torch.allclose(action_n[:, :6].max(0).values, torch.full((6,), 1.0), atol=1e-5)
    assert torch.all(action_n[:, 6] == 0)  # the constant dim is guarded, not divided by ~0
    torque_n = normalizer.normalize("torque", torch.from_numpy(arrays["torque"]))  # (N, 10, 7)
    assert torch.allclose(torque_n.reshape(-1, 7).mean(0), torch.zeros(7), atol=1e-4)
    assert torch.allclose(torque_n.reshape(-1, 7).std(0), torch.ones(7), atol=1e-3)
    for key in ("action", "joint_pos", "torque"):
        x = torch.from_numpy(arrays[key])
        assert torch.allclose(normalizer.unnormalize(key, normalizer.normalize(key, x)), x, atol=1e-5)
    image = torch.randint(0, 256, (2, 3, 4, 4), dtype=torch.uint8)
    assert torch.allclose(normalizer.normalize("wrist_image", image), image.float() / 255)


def test_normalizer_state_dict_loads_into_fresh_one():
    arrays = fake_arrays()
    fitted = common.Normalizer.from_data(arrays)
    fresh = common.Normalizer()
    x = torch.from_numpy(arrays["torque"][:5])
    assert not torch.allclose(fresh.normalize("torque", x), fitted.normalize("torque", x))
    fresh.load_state_dict(fitted.state_dict())
    for key in ("action", "joint_pos", "torque"):
        x = torch.from_numpy(arrays[key][:5])
        assert torch.equal(fresh.normalize(key, x), fitted.normalize(key, x))


def test_a_saved_policys_normaliser_is_rebuilt_at_its_sizes():
    """--eval-only builds the normaliser from the checkpoint's buffers: a visible state of any size comes back."""
    arrays = dict(action=np.random.rand(50, 7), joint_pos=np.random.rand(50, 8), torque=np.random.rand(50, 10, 7),
                  object_state=np.random.rand(50, 10) * 3)
    fitted = common.Normalizer.from_data(arrays)
    assert fitted.state_dim == 10 and common.Normalizer.from_data({k: v for k, v in arrays.items() if k != "object_state"}).state_dim == 0
    state = {f"normalizer.{k}": v for k, v in fitted.state_dict().items()}
    rebuilt = common.Normalizer.from_state_dict(state)
    rebuilt.load_state_dict(fitted.state_dict())
    x = torch.rand(4, 10)
    assert rebuilt.state_dim == 10 and torch.equal(rebuilt.normalize("object_state", x), fitted.normalize("object_state", x))
    z = fitted.normalize("object_state", torch.as_tensor(arrays["object_state"], dtype=torch.float32))
    assert z.mean(0).abs().max() < 1e-4 and (z.std(0) - 1).abs().max() < 1e-4  # z-scored per dimension


def test_near_constant_std_is_clamped():
    arrays = fake_arrays()
    arrays["torque"][..., 3] = 0.5 + 1e-5 * np.random.default_rng(1).normal(size=arrays["torque"].shape[:2])
    normalizer = common.Normalizer.from_data(arrays)
    assert normalizer.torque_scale[3].item() == pytest.approx(1 / common.Normalizer.STD_MIN)


# ----------------------------------------------------------------------------- dataset

EPISODE_LENGTHS = (10, 12)


@pytest.fixture
def npz_path(tmp_path):
    n = sum(EPISODE_LENGTHS)
    frame = np.arange(n, dtype=np.float32)
    images = (np.arange(n, dtype=np.uint8)[:, None, None, None] * np.ones((1, 8, 8, 3), dtype=np.uint8))
    history = np.arange(10, dtype=np.float32)  # torque[i, h, j] = 100 i + h, so [:, -1] = 100 i + 9
    meta = {"task": "lid", "seed": 0, "image_size": 8, "sim_version": "test", "episodes": 2}
    path = tmp_path / "demo.npz"
    np.savez(path, agentview_image=images, wrist_image=images + 1,
             joint_pos=np.repeat(frame[:, None], 8, 1), action=np.repeat(frame[:, None], 7, 1),
             torque=np.broadcast_to(100 * frame[:, None, None] + history[None, :, None], (n, 10, 7)).astype(np.float32),
             contact=frame % 2 == 0, episode_ends=np.cumsum(EPISODE_LENGTHS).astype(np.int64),
             hidden=np.zeros(2, np.float32), episode_seed=np.arange(2, dtype=np.int64), meta=np.array(json.dumps(meta)))
    return path


def test_dataset_windows_and_padding(npz_path):
    dataset = common.SequenceDataset(npz_path)
    # one window per start in [-(obs_horizon - 1), L - pred_horizon + action_horizon - 1]: L - 7 of them
    assert len(dataset) == (10 - 7) + (12 - 7)
    assert dataset.meta["task"] == "lid" and dataset.arrays["action"].shape == (22, 7)

    first = dataset[0]
    assert first["agentview_image"].shape == (2, 3, 8, 8) and first["agentview_image"].dtype == torch.uint8
    assert first["joint_pos"][:, 0].tolist() == [0, 0]  # frame 0 repeated before the episode starts
    assert first["agentview_image"][:, 0, 0, 0].tolist() == [0, 0]
    assert first["action"][:, 0].tolist() == [0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 9, 9, 9]
    assert first["torque"].shape == (2, 10, 7)

    last_of_episode_0 = dataset[2]
    assert last_of_episode_0["joint_pos"][:, 0].tolist() == [1, 2]
    assert last_of_episode_0["action"][:, 0].tolist() == list(range(1, 10)) + [9] * 7  # last action repeated
    assert dataset[7]["action"][:, 0].tolist() == list(range(13, 22)) + [21] * 7

    for i in range(len(dataset)):
        item = dataset[i]
        frames = item["action"][:, 0]
        episode = 0 if frames[-1] < 10 else 1
        assert torch.all((frames >= 10 * episode) & (frames < 10 + 12 * episode))  # never crosses episodes
        assert torch.equal(item["future_torque"], 100 * item["action"][:, :1].expand(16, 7) + 9)
        assert torch.equal(item["torque"][:, -1, 0], 100 * item["joint_pos"][:, 0] + 9)
        assert torch.equal(item["wrist_image"], item["agentview_image"] + 1)


@pytest.mark.parametrize("batch_size", [3, 50])  # 50 > the 8 windows: DataLoader then keeps the last, short batch
def test_window_batches_are_the_dataloaders_windows_in_its_order(npz_path, batch_size):
    dataset = common.SequenceDataset(npz_path)

    def two_epochs(loader):  # from one seed; then a draw that shows where the global RNG was left
        torch.manual_seed(0)
        return [list(loader), list(loader)], len(loader), torch.rand(3)
    old_epochs, old_len, old_rng = two_epochs(torch.utils.data.DataLoader(
        dataset, batch_size=batch_size, shuffle=True, drop_last=len(dataset) > batch_size))
    new_epochs, new_len, new_rng = two_epochs(common.WindowBatches(dataset, batch_size))
    assert new_len == old_len and torch.equal(new_rng, old_rng)  # the noise drawn next is the same too
    first_actions = [torch.cat([b["action"][:, 0, 0] for b in epoch]) for epoch in new_epochs]
    assert not torch.equal(*first_actions)  # each epoch is shuffled anew
    for old, new in zip(old_epochs, new_epochs):
        assert len(new) == len(old) == old_len
        for a, b in zip(old, new):
            assert a.keys() == b.keys()
            for k in a:  # the same values, dtype and memory layout (images: channels-last memory)
                assert torch.equal(a[k], b[k]) and a[k].dtype == b[k].dtype and a[k].stride() == b[k].stride(), k


def test_dataset_demos_keeps_first_episodes(npz_path):
    dataset = common.SequenceDataset(npz_path, demos=1)
    assert len(dataset) == 3 and dataset.arrays["action"].shape == (10, 7)
    assert max(dataset[i]["action"].max().item() for i in range(3)) == 9
    with pytest.raises(ValueError, match="2 episodes"):
        common.SequenceDataset(npz_path, demos=3)


# ----------------------------------------------------------------------------- checkpoints

def test_checkpoint_refuses_other_method_and_config(tmp_path):
    path = tmp_path / "run" / "ckpt.pt"
    config = {"down_dims": (64, 128, 256), "obs_horizon": 2}
    common.save_checkpoint(path, {"method": "concat", "task": "lid", "config": config, "step": 7,
                                  "model": nn.Linear(2, 2).state_dict()})
    assert not (tmp_path / "run" / "ckpt.pt.tmp").exists()
    with pytest.raises(ValueError, match="method=concat.*method=gating"):
        common.load_checkpoint(path, {"method": "gating", "task": "lid", "config": config})
    with pytest.raises(ValueError, match="down_dims"):
        common.load_checkpoint(path, {"method": "concat", "task": "lid",
                                      "config": {"down_dims": (256, 512, 1024), "obs_horizon": 2}})
    state = common.load_checkpoint(path, {"method": "concat", "task": "lid",
                                          "config": {"down_dims": [64, 128, 256], "obs_horizon": 2}})
    assert state["step"] == 7 and state["model"]["weight"].shape == (2, 2)
    with pytest.raises(FileNotFoundError):
        common.load_checkpoint(tmp_path / "missing.pt", {})
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        common.load_checkpoint(tmp_path / "junk.pt", {})


# ----------------------------------------------------------------------------- networks, EMA, optimiser

def test_encoder_and_unet_shapes():
    torch.manual_seed(0)
    encoder = common.ImageEncoder()
    assert encoder(torch.rand(2, 3, 64, 64)).shape == (2, 64)
    assert encoder(torch.rand(1, 3, 84, 84)).shape == (1, 64)
    assert encoder.stages(encoder.stem(torch.rand(1, 3, 64, 64))).shape == (1, 128, 4, 4)
    # width=64 is torchvision's ResNet-18 trunk (11,176,512 weights without fc) but for its 7x7 stem conv and norm
    paper = common.ImageEncoder(width=64)
    assert sum(p.numel() for p in paper.stages.parameters()) == 11_176_512 - 3 * 64 * 7 * 7 - 2 * 64
    plain = common.PlainConvEncoder(width=8)  # --image-encoder conv: 64 -> 4x4 after four pools
    assert plain(torch.rand(2, 3, 64, 64)).shape == (2, 64) and plain.convs(torch.rand(1, 3, 64, 64)).shape == (1, 64, 4, 4)
    scene = common.SceneEncoder("image", 8, image_encoder="conv")
    assert all(isinstance(e, common.PlainConvEncoder) for e in scene.image_encoders.values())
    with pytest.raises(ValueError, match="image_encoder must be one of"):
        common.SceneEncoder("image", 8, image_encoder="vit")
    torque_encoder = common.TorqueEncoder()
    history = torch.randn(3, 10, 7)
    assert torque_encoder(history).shape == (3, 64)
    assert torch.equal(torque_encoder(history), torque_encoder(history.reshape(3, 70)))
    assert common.JointEncoder()(torch.randn(3, 8)).shape == (3, 64)
    unet = common.ConditionalUnet1D(input_dim=7, global_cond_dim=32)
    sample, cond = torch.randn(2, 16, 7), torch.randn(2, 32)
    out = unet(sample, torch.tensor([3, 70]), cond)
    assert out.shape == sample.shape
    assert torch.allclose(unet(sample, 5, cond), unet(sample, torch.tensor([5, 5]), cond))


def test_ema_decay_and_averaging():
    model = nn.Sequential(nn.Linear(1, 1, bias=False), nn.GroupNorm(1, 1))
    model.register_buffer("stat", torch.zeros(1))
    ema = common.EMAModel(model)
    for step in [0, 1]:
        assert ema.get_decay(step) == 0.0
    for step in [2, 10, 1000]:
        assert ema.get_decay(step) == pytest.approx(1 - (1 + (step - 1)) ** -0.75)
    assert ema.get_decay(10 ** 9) == 0.9999

    with torch.no_grad():
        model[0].weight.fill_(1.0)
        model.stat.fill_(5.0)
    ema.step(model)  # decay 0: a plain copy
    assert ema.averaged_model[0].weight.item() == 1.0 and ema.averaged_model.stat.item() == 5.0
    ema.step(model)  # decay 0 again
    with torch.no_grad():
        model[0].weight.fill_(3.0)
    ema.step(model)  # decay = 1 - 2^-0.75
    d = 1 - 2 ** -0.75
    assert ema.averaged_model[0].weight.item() == pytest.approx(d * 1.0 + (1 - d) * 3.0)


def test_lr_schedule_warmup_and_cosine():
    param = nn.Parameter(torch.zeros(1))
    optimizer = common.make_optimizer([param])
    assert optimizer.defaults["betas"] == (0.95, 0.999) and optimizer.defaults["weight_decay"] == 1e-6
    lambdas = common.make_lr_scheduler(optimizer, num_training_steps=10000).lr_lambdas[0]
    assert [lambdas(s) for s in (0, 250, 500)] == [0.0, 0.5, 1.0]
    assert lambdas(500 + 9500 // 2) == pytest.approx(0.5) and lambdas(10000) == pytest.approx(0.0)
    tiny = common.make_lr_scheduler(common.make_optimizer([param]), num_training_steps=3)
    assert tiny.get_last_lr()[0] == pytest.approx(3e-4)  # warm-up capped: the first step already learns


def test_fused_adamw_takes_the_plain_loops_steps():
    """make_optimizer's fused AdamW (one kernel for every tensor) moves the weights as torch's per-tensor loop
    does, to float rounding, over steps with the lr schedule; and it is fused on a CPU."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(8, 16), nn.Mish(), nn.Linear(16, 4))
    twin = copy.deepcopy(net)
    fused = common.make_optimizer(net.parameters())
    assert fused.defaults["fused"]
    loop = torch.optim.AdamW(twin.parameters(), lr=3e-4, betas=(0.95, 0.999), weight_decay=1e-6, foreach=False)
    schedules = [common.make_lr_scheduler(o, num_training_steps=50) for o in (fused, loop)]
    start = [p.detach().clone() for p in net.parameters()]
    for step in range(50):
        x = torch.randn(32, 8)
        for model, optimizer, schedule in zip((net, twin), (fused, loop), schedules):
            optimizer.zero_grad()
            model(x).square().mean().backward()
            optimizer.step()
            schedule.step()
    for a, b, s in zip(net.parameters(), twin.parameters(), start):
        moved = (b - s).abs().max().item()
        assert moved > 1e-4  # the weights did move
        assert (a - b).abs().max().item() <= 1e-3 * moved  # float rounding is a few ulps, far below this


def test_resolve_device_and_seed(monkeypatch):
    """auto (and None) picks CUDA exactly when torch sees a GPU, a named device is kept either way, and asking
    for CUDA without one is refused; seed_everything makes numpy's and torch's draws repeat."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert common.resolve_device("auto") == common.resolve_device(None) == torch.device("cuda")
    assert common.resolve_device("cpu") == torch.device("cpu") and common.resolve_device("cuda:1") == torch.device("cuda:1")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert common.resolve_device("auto") == common.resolve_device(None) == torch.device("cpu")
    with pytest.raises(RuntimeError, match="cuda"):
        common.resolve_device("cuda")
    common.seed_everything(3)
    a = (np.random.rand(), torch.rand(1).item())
    common.seed_everything(3)
    assert (np.random.rand(), torch.rand(1).item()) == a
