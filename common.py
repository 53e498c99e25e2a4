"""The shared model and training core of every method script: the sizes they share, the observation
encoders, the noise model (a 1-D conditional U-Net), the DDPM / DDIM schedulers, EMA, the normaliser,
the windowed demonstration dataset, the training loop and checkpoints.

Each method file (vision_only.py, concat.py, gating.py, aux_torque.py, moe.py, ours.py) builds its
Policy from these parts and trains it with `train`, so that `diff vision_only.py ours.py` shows the
fusion and nothing else. Nothing here needs MuJoCo, OpenCV or h5py: the simulator is sim_tasks.py,
the drawing plots.py, your own robot's HDF5 data robot_data.py.
"""
import contextlib
import copy
import json
import math
import os
import random
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


# ======================================================================================
# Sizes every method shares: the observation, the action and each encoder's feature
# ======================================================================================
ACTION_DIM = 7  # one action: position delta (3), rotation delta (3), gripper (1)
TORQUE_HISTORY_SHAPE = (10, 7)  # one step's torque observation: the last 10 readings of the 7 joints, time-major
IMAGE_FEATURE_DIM = 64  # ImageEncoder's output, per camera
JOINT_FEATURE_DIM = 64  # JointEncoder's output
TORQUE_FEATURE_DIM = 64  # TorqueEncoder's output
# what a policy sees of the scene (--obs): both cameras (the paper's), or what they show as numbers, the poses of
# the objects (robomimic's low-dim `object`); either way SceneEncoder gives the same SCENE_FEATURE_DIM features
SCENE_KEYS = dict(image=("agentview_image", "wrist_image"), state=("object_state",))
SCENE_FEATURE_DIM = 2 * IMAGE_FEATURE_DIM


# ======================================================================================
# Observation encoders
# - ImageEncoder: ResNet-18 with GroupNorm, spatial softmax (32 keypoints), Linear to 64
# - TorqueEncoder: MLP over the z-scored (10, 7) external-torque history
# - JointEncoder: MLP over the joint positions
# - StateEncoder: MLP over the z-scored visible state, in the two cameras' feature slot
# - PlainConvEncoder: four conv + max-pool stages and a linear layer, ManiSkill's 64x64 baseline's kind
# - SceneEncoder: the two image encoders, or with obs="state" the StateEncoder
# ======================================================================================

def group_norm(channels):
    # BatchNorm statistics drift between the EMA weights and the live ones, so the
    # diffusion-policy recipe swaps every BatchNorm for GroupNorm with 16 channels a group.
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a skip connection (He et al. 2016)."""

    def __init__(self, in_channels, out_channels, stride=1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.norm1 = group_norm(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.norm2 = group_norm(out_channels)
        self.shortcut = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride, bias=False), group_norm(out_channels))

    def forward(self, x):
        out = F.relu(self.norm1(self.conv1(x)))
        out = self.norm2(self.conv2(out))
        return F.relu(out + self.shortcut(x))


class SpatialSoftmax(nn.Module):
    """Each keypoint channel becomes a distribution over pixels; its expected (x, y) in [-1, 1]."""

    def __init__(self, in_channels, num_keypoints=32):
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, 1)

    def forward(self, feature_map):  # (B, C, h, w)
        logits = self.keypoints(feature_map)  # (B, K, h, w)
        B, K, h, w = logits.shape
        attention = logits.reshape(B, K, h * w).softmax(dim=-1)  # (B, K, h*w)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h, device=logits.device),
                                torch.linspace(-1, 1, w, device=logits.device), indexing="ij")
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # (h*w, 2)
        expected_xy = attention @ grid  # (B, K, 2)
        return expected_xy.reshape(B, K * 2)


class ImageEncoder(nn.Module):
    """ResNet-18 trained from scratch: (B, 3, H, W) in [0, 1] -> (B, out_dim).

    width=64 is the paper's ResNet-18 but for its stem. The ImageNet stem (7x7 stride 2 +
    max-pool, total stride 32: 224 -> 7x7) would shrink our 64x64 sim images to 2x2, so the
    stem is one 3x3 stride-2 conv without max-pool (total stride 16: 64 -> 4x4, 84 -> 6x6),
    which keeps a grid for the keypoints at a quarter of the cost of a stride-1 stem.
    """

    def __init__(self, width=16, out_dim=IMAGE_FEATURE_DIM, num_keypoints=32):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(3, width, 3, 2, 1, bias=False), group_norm(width), nn.ReLU())
        channels = [width, 2 * width, 4 * width, 8 * width]
        stages, in_channels = [], width
        for i, c in enumerate(channels):
            stages += [BasicBlock(in_channels, c, stride=1 if i == 0 else 2), BasicBlock(c, c)]
            in_channels = c
        self.stages = nn.Sequential(*stages)
        self.spatial_softmax = SpatialSoftmax(channels[-1], num_keypoints)
        self.proj = nn.Linear(2 * num_keypoints, out_dim)

    def forward(self, image):  # (B, 3, H, W)
        feature_map = self.stages(self.stem(image))  # (B, 8*width, H/16, W/16)
        return self.proj(self.spatial_softmax(feature_map))  # (B, out_dim)


class PlainConvEncoder(nn.Module):
    """A plain convolutional encoder for 64x64 images, (B, 3, H, W) in [0, 1] -> (B, out_dim): four 3x3 conv +
    ReLU + 2x2 max-pool stages (64 -> 4x4), flattened into a linear layer, the kind of ManiSkill's diffusion-policy
    baseline on 64x64 images; much cheaper than the ResNet-18 (--image-encoder conv)."""

    def __init__(self, width=16, out_dim=IMAGE_FEATURE_DIM, image_size=64):
        super().__init__()
        layers, in_channels = [], 3
        for c in (width, 2 * width, 4 * width, 8 * width):
            layers += [nn.Conv2d(in_channels, c, 3, 1, 1), nn.ReLU(), nn.MaxPool2d(2)]
            in_channels = c
        self.convs = nn.Sequential(*layers)
        self.proj = nn.Linear(in_channels * (image_size // 16) ** 2, out_dim)

    def forward(self, image):  # (B, 3, H, W)
        return self.proj(self.convs(image).flatten(1))  # (B, out_dim)


class TorqueEncoder(nn.Module):
    """(..., 10, 7) or (..., 70) z-scored torque history, time-major -> (..., 64)."""

    def __init__(self, history=TORQUE_HISTORY_SHAPE[0], num_joints=TORQUE_HISTORY_SHAPE[1], hidden_dim=128,
                 out_dim=TORQUE_FEATURE_DIM):
        super().__init__()
        self.in_dim = history * num_joints
        self.net = nn.Sequential(
            nn.Linear(self.in_dim, hidden_dim), nn.LayerNorm(hidden_dim), nn.ReLU(),
            nn.Linear(hidden_dim, out_dim), nn.LayerNorm(out_dim), nn.ReLU())

    def forward(self, torque):
        if torque.shape[-1] != self.in_dim:
            torque = torque.flatten(start_dim=-2)  # time-major: the last 7 numbers are the current step
        return self.net(torque)


class JointEncoder(nn.Module):
    """(..., in_dim) z-scored joint positions -> (..., out_dim)."""

    def __init__(self, in_dim=8, out_dim=JOINT_FEATURE_DIM, hidden_dim=64):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, out_dim))

    def forward(self, joint_pos):
        return self.net(joint_pos)


class StateEncoder(nn.Module):
    """(..., in_dim) z-scored visible state (the objects' poses) -> (..., out_dim)."""

    def __init__(self, in_dim, out_dim=SCENE_FEATURE_DIM, hidden_dim=256):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, hidden_dim), nn.ReLU(),
                                 nn.Linear(hidden_dim, out_dim))

    def forward(self, state):
        return self.net(state)


IMAGE_ENCODERS = dict(resnet18=ImageEncoder, conv=PlainConvEncoder)  # --image-encoder: the paper's, the cheap one


class SceneEncoder(nn.Module):
    """What the policy sees of the scene, raw obs (B, obs_horizon, ...) -> (B * obs_horizon, SCENE_FEATURE_DIM):
    obs="image", one ImageEncoder per camera, concatenated; obs="state", a StateEncoder of the visible state
    (state_dim numbers a step, the normaliser's). The method files put it where the cameras' features go."""

    def __init__(self, obs="image", image_width=8, state_dim=0, image_encoder="resnet18"):
        super().__init__()
        if obs not in SCENE_KEYS:
            raise ValueError(f"obs must be one of {list(SCENE_KEYS)}, got {obs!r}")
        if image_encoder not in IMAGE_ENCODERS:
            raise ValueError(f"image_encoder must be one of {list(IMAGE_ENCODERS)}, got {image_encoder!r}")
        self.obs = obs
        if obs == "image":
            encoder = IMAGE_ENCODERS[image_encoder]
            self.image_encoders = nn.ModuleDict({k: encoder(width=image_width) for k in SCENE_KEYS["image"]})
        elif state_dim < 1:
            raise ValueError("obs='state' needs a normaliser fitted to data with an object_state (state_dim >= 1)")
        else:
            self.state_encoder = StateEncoder(state_dim)

    def forward(self, obs, normalizer):
        if self.obs == "state":
            return self.state_encoder(normalizer.normalize("object_state", obs["object_state"]).flatten(0, 1))
        return torch.cat([self.image_encoders[k](normalizer.normalize(k, obs[k]).flatten(0, 1)) for k in SCENE_KEYS["image"]],
                         dim=-1)


# ======================================================================================
# Noise prediction network: the 1-D temporal U-Net of Diffusion Policy (Chi et al.)
# - Conv1dBlock, ConditionalResidualBlock1D (FiLM), SinusoidalPosEmb, ConditionalUnet1D
# ======================================================================================

class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dim = dim

    def forward(self, x):  # (B,)
        half_dim = self.dim // 2
        freqs = torch.exp(torch.arange(half_dim, device=x.device) * -(math.log(10000) / (half_dim - 1)))
        emb = x.float()[:, None] * freqs[None, :]
        return torch.cat([emb.sin(), emb.cos()], dim=-1)  # (B, dim)


class Conv1dBlock(nn.Module):
    def __init__(self, in_channels, out_channels, kernel_size, n_groups=8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels), nn.Mish())

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, in_channels, out_channels, cond_dim, kernel_size=3, n_groups=8):
        super().__init__()
        self.blocks = nn.ModuleList([Conv1dBlock(in_channels, out_channels, kernel_size, n_groups),
                                     Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)])
        self.out_channels = out_channels
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual_conv = (nn.Conv1d(in_channels, out_channels, 1)
                              if in_channels != out_channels else nn.Identity())

    def forward(self, x, cond):  # x (B, C_in, T), cond (B, cond_dim)
        out = self.blocks[0](x)  # (B, C_out, T)
        embed = self.cond_encoder(cond).reshape(-1, 2, self.out_channels, 1)
        # FiLM (Perez et al. 2018): out = scale(cond) * out + bias(cond)
        out = embed[:, 0] * out + embed[:, 1]
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """noise_pred_net: (B, T, input_dim) noisy actions, diffusion step, global_cond -> (B, T, input_dim).

    The paper uses down_dims=(256, 512, 1024); the CPU-sized default is a quarter of that.
    """

    def __init__(self, input_dim, global_cond_dim, diffusion_step_embed_dim=256,
                 down_dims=(64, 128, 256), kernel_size=5, n_groups=8):
        super().__init__()
        all_dims = [input_dim] + list(down_dims)
        dsed = diffusion_step_embed_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(), nn.Linear(dsed * 4, dsed))
        cond_dim = dsed + global_cond_dim
        block = lambda c_in, c_out: ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups)

        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        self.down_modules = nn.ModuleList()
        for i, (dim_in, dim_out) in enumerate(in_out):
            is_last = i == len(in_out) - 1
            self.down_modules.append(nn.ModuleList([
                block(dim_in, dim_out), block(dim_out, dim_out),
                nn.Conv1d(dim_out, dim_out, 3, 2, 1) if not is_last else nn.Identity()]))  # halves T
        self.mid_modules = nn.ModuleList([block(all_dims[-1], all_dims[-1]), block(all_dims[-1], all_dims[-1])])
        self.up_modules = nn.ModuleList()
        for dim_in, dim_out in reversed(in_out[1:]):
            self.up_modules.append(nn.ModuleList([
                block(dim_out * 2, dim_in), block(dim_in, dim_in),
                nn.ConvTranspose1d(dim_in, dim_in, 4, 2, 1)]))  # doubles T
        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups), nn.Conv1d(down_dims[0], input_dim, 1))

    def forward(self, sample, timestep, global_cond):
        x = sample.moveaxis(-1, -2)  # (B, input_dim, T): convolve over time
        timestep = torch.as_tensor(timestep, device=sample.device).reshape(-1).expand(sample.shape[0])
        cond = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)  # (B, cond_dim)
        skips = []
        for resnet, resnet2, downsample in self.down_modules:
            x = resnet2(resnet(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for mid in self.mid_modules:
            x = mid(x, cond)
        for resnet, resnet2, upsample in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(resnet2(resnet(x, cond), cond))
        return self.final_conv(x).moveaxis(-1, -2)  # (B, T, input_dim)


# ======================================================================================
# Noise schedulers, numerically equal to diffusers' DDPMScheduler / DDIMScheduler
# - DDPM (Ho et al. 2020) is what the paper samples with: 100 steps
# - DDIM (Song et al. 2021, eta=0) samples the same trained model in e.g. 10 steps
# ======================================================================================

def squaredcos_cap_v2_betas(num_train_timesteps, max_beta=0.999):
    # Nichol & Dhariwal 2021: alpha_bar(t) = cos((t + 0.008) / 1.008 * pi / 2)^2,
    # beta_i = min(1 - alpha_bar((i + 1) / T) / alpha_bar(i / T), max_beta)
    alpha_bar = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    T = num_train_timesteps
    return torch.tensor([min(1 - alpha_bar((i + 1) / T) / alpha_bar(i / T), max_beta) for i in range(T)],
                        dtype=torch.float32)


@dataclass
class SchedulerOutput:
    prev_sample: torch.Tensor
    pred_original_sample: torch.Tensor


class DDPMScheduler:
    def __init__(self, num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True,
                 prediction_type="epsilon", variance_type="fixed_small"):
        if (beta_schedule, prediction_type, variance_type) != ("squaredcos_cap_v2", "epsilon", "fixed_small"):
            raise NotImplementedError("only the paper's squaredcos_cap_v2 / epsilon / fixed_small is implemented")
        self.num_train_timesteps = num_train_timesteps
        self.clip_sample = clip_sample
        self.betas = squaredcos_cap_v2_betas(num_train_timesteps)
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(self.alphas, dim=0)  # abar_t = prod_{s <= t} alpha_s
        self.set_timesteps(num_train_timesteps)

    def add_noise(self, original_samples, noise, timesteps):
        # Ho et al. eq. (4): x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps
        alpha_bar = self.alphas_cumprod.to(original_samples.device)[timesteps.to(original_samples.device)]
        alpha_bar = alpha_bar.reshape(-1, *[1] * (original_samples.ndim - 1))  # (B, 1, 1)
        return alpha_bar.sqrt() * original_samples + (1 - alpha_bar).sqrt() * noise

    def set_timesteps(self, num_inference_steps, device=None):
        # diffusers' "leading" spacing: every (T // n)-th step, counting down to 0
        self.num_inference_steps = num_inference_steps
        step_ratio = self.num_train_timesteps // num_inference_steps
        timesteps = (np.arange(0, num_inference_steps) * step_ratio).round()[::-1].copy().astype(np.int64)
        self.timesteps = torch.from_numpy(timesteps).to(device)

    def _alpha_bars(self, t):
        prev_t = t - self.num_train_timesteps // self.num_inference_steps
        alpha_bar_prev = self.alphas_cumprod[prev_t] if prev_t >= 0 else torch.tensor(1.0)
        return self.alphas_cumprod[t], alpha_bar_prev

    def _pred_original_sample(self, model_output, t, sample):
        alpha_bar = self.alphas_cumprod[t]
        # Ho et al. eq. (15): x_0 = (x_t - sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_bar_t)
        pred_x0 = (sample - (1 - alpha_bar) ** 0.5 * model_output) / alpha_bar ** 0.5
        return pred_x0.clamp(-1, 1) if self.clip_sample else pred_x0  # actions live in [-1, 1]

    def step(self, model_output, timestep, sample, generator=None):
        t = int(timestep)
        alpha_bar, alpha_bar_prev = self._alpha_bars(t)
        # with strided timesteps one step spans the skipped ones: beta_t = 1 - abar_t / abar_prev
        beta = 1 - alpha_bar / alpha_bar_prev
        pred_x0 = self._pred_original_sample(model_output, t, sample)
        # Ho et al. eq. (7): mu = sqrt(abar_prev) beta_t / (1 - abar_t) x_0 + sqrt(alpha_t) (1 - abar_prev) / (1 - abar_t) x_t
        prev_sample = (alpha_bar_prev ** 0.5 * beta / (1 - alpha_bar) * pred_x0
                       + (1 - beta) ** 0.5 * (1 - alpha_bar_prev) / (1 - alpha_bar) * sample)
        if t > 0:
            # Ho et al. eq. (7), "fixed_small": sigma_t^2 = beta_tilde_t = (1 - abar_prev) / (1 - abar_t) beta_t
            variance = torch.clamp((1 - alpha_bar_prev) / (1 - alpha_bar) * beta, min=1e-20)
            noise = torch.randn(model_output.shape, generator=generator, dtype=model_output.dtype,
                                device=generator.device if generator is not None else model_output.device)
            prev_sample = prev_sample + variance ** 0.5 * noise.to(model_output.device)
        return SchedulerOutput(prev_sample, pred_x0)


class DDIMScheduler(DDPMScheduler):
    """Deterministic DDIM (eta=0, set_alpha_to_one=True, steps_offset=0) on the same noise model."""

    def step(self, model_output, timestep, sample, generator=None):
        t = int(timestep)
        _, alpha_bar_prev = self._alpha_bars(t)
        pred_x0 = self._pred_original_sample(model_output, t, sample)
        # Song et al. eq. (12) with sigma_t = 0: x_prev = sqrt(alpha_bar_prev) x_0 + sqrt(1 - alpha_bar_prev) eps
        prev_sample = alpha_bar_prev ** 0.5 * pred_x0 + (1 - alpha_bar_prev) ** 0.5 * model_output
        return SchedulerOutput(prev_sample, pred_x0)


# ======================================================================================
# EMA of the weights (diffusion_policy's EMAModel); the EMA copy is the one evaluated
# ======================================================================================

class EMAModel:
    def __init__(self, model, power=0.75, max_value=0.9999, min_value=0.0, inv_gamma=1.0, update_after_step=0):
        self.averaged_model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.max_value, self.min_value = power, max_value, min_value
        self.inv_gamma, self.update_after_step = inv_gamma, update_after_step
        self.optimization_step = 0

    def get_decay(self, optimization_step):
        # decay = 1 - (1 + step / inv_gamma)^-power: starts at 0 (plain copy) and warms up to max_value
        step = max(0, optimization_step - self.update_after_step - 1)
        if step <= 0:  # the first update is a plain copy even when min_value > 0
            return 0.0
        value = 1 - (1 + step / self.inv_gamma) ** -self.power
        return max(self.min_value, min(value, self.max_value))

    @torch.no_grad()
    def step(self, model):
        decay = self.get_decay(self.optimization_step)
        for param, ema_param in zip(model.parameters(), self.averaged_model.parameters()):
            if param.requires_grad and param.is_floating_point():
                ema_param.mul_(decay).add_(param.detach(), alpha=1 - decay)
            else:
                ema_param.copy_(param)
        # buffers (e.g. the Normalizer's statistics) are not learned: copy them verbatim
        for buffer, ema_buffer in zip(model.buffers(), self.averaged_model.buffers()):
            ema_buffer.copy_(buffer)
        self.optimization_step += 1


# ======================================================================================
# Normalizer: statistics are buffers, so they travel inside the policy's state_dict
# - action: min-max to [-1, 1] per dim; joint_pos, torque and object_state (--obs state): z-score per channel
# - images: uint8 / 255, nothing stored
# ======================================================================================

class Normalizer(nn.Module):
    RANGE_EPS = 1e-4  # diffusion_policy's range_eps: a dim that barely moves maps to 0
    STD_MIN = 1e-2  # a joint that never feels torque must not blow sensor noise up to unit scale

    def __init__(self, action_dim=ACTION_DIM, joint_dim=8, torque_dim=TORQUE_HISTORY_SHAPE[1], state_dim=0):
        super().__init__()
        # x_norm = x * scale + offset, one (scale, offset) per channel; state_dim 0: no visible state (images)
        for key, dim in [("action", action_dim), ("joint_pos", joint_dim), ("torque", torque_dim), ("object_state", state_dim)]:
            self.register_buffer(f"{key}_scale", torch.ones(dim))
            self.register_buffer(f"{key}_offset", torch.zeros(dim))

    @property
    def state_dim(self):
        return self.object_state_scale.numel()

    @classmethod
    def from_state_dict(cls, state_dict, prefix="normalizer."):
        """An unfitted normaliser of the sizes a saved policy's (its statistics follow with load_state_dict)."""
        dim = lambda key: state_dict[f"{prefix}{key}_scale"].numel() if f"{prefix}{key}_scale" in state_dict else 0  # noqa: E731
        return cls(dim("action"), dim("joint_pos"), dim("torque"), dim("object_state"))

    @classmethod
    def from_data(cls, arrays):
        """arrays: the dataset's raw numpy arrays (`SequenceDataset.arrays`)."""
        scaled = [k for k in ("action", "joint_pos", "torque", "object_state") if k in arrays]
        normalizer = cls(*(arrays[k].shape[-1] if k in arrays else 0 for k in ("action", "joint_pos", "torque", "object_state")))
        # the torque statistics are per joint, pooled over all 10 history frames
        data = {k: torch.as_tensor(arrays[k], dtype=torch.float64).reshape(-1, arrays[k].shape[-1]) for k in scaled}
        lo, hi = data["action"].min(0).values, data["action"].max(0).values
        flat = (hi - lo) < cls.RANGE_EPS
        # x_norm = 2 (x - min) / (max - min) - 1; a flat dim gets range 2, so x_norm = x - min = 0
        scale = 2 / torch.where(flat, torch.full_like(lo, 2.0), hi - lo)
        offset = torch.where(flat, -lo, -1 - scale * lo)
        normalizer.action_scale.copy_(scale)
        normalizer.action_offset.copy_(offset)
        for key in scaled[1:]:
            # x_norm = (x - mean) / max(std, STD_MIN)
            mean, std = data[key].mean(0), data[key].std(0).clamp(min=cls.STD_MIN)
            getattr(normalizer, f"{key}_scale").copy_(1 / std)
            getattr(normalizer, f"{key}_offset").copy_(-mean / std)
        return normalizer

    def normalize(self, key, x):  # x (..., dim)
        if key.endswith("_image"):
            return x.float() / 255.0
        return x * getattr(self, f"{key}_scale") + getattr(self, f"{key}_offset")

    def unnormalize(self, key, x):
        if key.endswith("_image"):
            return x * 255.0
        return (x - getattr(self, f"{key}_offset")) / getattr(self, f"{key}_scale")


# ======================================================================================
# Demonstration dataset: windows of obs_horizon observations and pred_horizon actions
# ======================================================================================

def create_sample_indices(episode_ends, sequence_length, pad_before=0, pad_after=0):
    """diffusion_policy's window index: rows (buffer_start, buffer_end, sample_start, sample_end)."""
    indices, start_idx = [], 0
    for end_idx in episode_ends:
        episode_length = end_idx - start_idx
        for idx in range(-pad_before, episode_length - sequence_length + pad_after + 1):
            buffer_start = max(idx, 0) + start_idx
            buffer_end = min(idx + sequence_length, episode_length) + start_idx
            sample_start = buffer_start - (idx + start_idx)
            sample_end = sequence_length - ((idx + sequence_length + start_idx) - buffer_end)
            indices.append([buffer_start, buffer_end, sample_start, sample_end])
        start_idx = end_idx
    return np.array(indices, dtype=np.int64).reshape(-1, 4)


def dataset_keys(obs="image"):
    """The arrays a policy trains on: the scene as --obs sees it, the joint positions, the torques, the actions."""
    return SCENE_KEYS[obs] + ("joint_pos", "torque", "action")


class SequenceDataset(torch.utils.data.Dataset):
    """Raw (un-normalised) training windows from a sim_tasks.make_dataset npz file (or, through
    from_arrays, from load_robomimic_hdf5's arrays); obs says how the scene is seen (SCENE_KEYS).

    Raw values on purpose: the policy normalises inside itself, and the contact flag phi is a
    threshold on raw torques in Nm.
    """

    def __init__(self, path, obs_horizon=2, pred_horizon=16, action_horizon=8, demos=None, obs="image"):
        with np.load(path, allow_pickle=False) as npz:
            self.meta = json.loads(str(npz["meta"]))
            episode_ends = npz["episode_ends"].astype(np.int64)
            if demos is not None:
                if not 1 <= demos <= len(episode_ends):
                    raise ValueError(f"demos={demos}, but {path} holds {len(episode_ends)} episodes")
                episode_ends = episode_ends[:demos]
            end = int(episode_ends[-1])
            missing = [k for k in dataset_keys(obs) if k not in npz.files]
            if missing:
                raise ValueError(f"{path} holds no {', '.join(missing)}: it was made before they were recorded; "
                                 "delete it and it is made anew")
            self.arrays = {k: npz[k][:end] for k in dataset_keys(obs)}  # everything in memory, once
        self.obs = obs
        self._make_windows(episode_ends, obs_horizon, pred_horizon, action_horizon)

    @classmethod
    def from_arrays(cls, arrays, episode_ends, meta, obs_horizon=2, pred_horizon=16, action_horizon=8, obs="image"):
        """The same windows over arrays already in memory (dataset_keys(obs), each (T, ...)), e.g. load_robomimic_hdf5's."""
        dataset = cls.__new__(cls)
        dataset.meta, dataset.arrays, dataset.obs = meta, {k: arrays[k] for k in dataset_keys(obs)}, obs
        dataset._make_windows(np.asarray(episode_ends, dtype=np.int64), obs_horizon, pred_horizon, action_horizon)
        return dataset

    def _make_windows(self, episode_ends, obs_horizon, pred_horizon, action_horizon):
        self.episode_ends = episode_ends
        self.obs_horizon, self.pred_horizon = obs_horizon, pred_horizon
        # pad so the first window starts with frame 0 as its last observation and the last
        # window still holds action_horizon real actions; padding repeats the edge frame
        self.indices = create_sample_indices(episode_ends, pred_horizon,
                                             pad_before=obs_horizon - 1, pad_after=action_horizon - 1)
        buffer_start, buffer_end, sample_start = (self.indices[:, [k]] for k in range(3))
        # identical to diffusion_policy's sample_sequence: slots before sample_start repeat the
        # first real frame, slots past the episode's end (sample_end on) repeat the last one
        self.frames = buffer_start + np.clip(np.arange(pred_horizon) - sample_start, 0, buffer_end - buffer_start - 1)  # (N, pred_horizon)

    def __len__(self):
        return len(self.indices)

    def __getitem__(self, i):
        frames = self.frames[i]
        obs_frames = frames[:self.obs_horizon]
        a = self.arrays
        # images (obs_horizon, 3, H, W) uint8, channels first for the convolutions; or the state (obs_horizon, D)
        scene = {k: torch.from_numpy(a[k][obs_frames]).permute(0, 3, 1, 2) if self.obs == "image"
                 else torch.from_numpy(a[k][obs_frames]).float() for k in SCENE_KEYS[self.obs]}
        return {
            **scene,
            "joint_pos": torch.from_numpy(a["joint_pos"][obs_frames]).float(),  # (obs_horizon, 8)
            "torque": torch.from_numpy(a["torque"][obs_frames]).float(),  # (obs_horizon, 10, 7)
            "action": torch.from_numpy(a["action"][frames]).float(),  # (pred_horizon, 7)
            "future_torque": torch.from_numpy(a["torque"][frames, -1]).float(),  # (pred_horizon, 7)
        }


FAKE_STATE_DIM = 5  # fake_batch's visible state: any size serves (the tasks' are 17 and 22)


def fake_batch(batch=2, seed=0, torque_scale=1.0, obs_horizon=2, pred_horizon=16, image_size=64):
    """Random raw inputs of SequenceDataset's shapes, for speed measurements and tests: both cameras and a
    visible state of FAKE_STATE_DIM numbers, so that either --obs finds what it reads."""
    g = torch.Generator().manual_seed(seed)
    images = {k: torch.randint(0, 255, (batch, obs_horizon, 3, image_size, image_size), generator=g, dtype=torch.uint8)
                for k in ("agentview_image", "wrist_image")}
    images["object_state"] = torch.randn(batch, obs_horizon, FAKE_STATE_DIM, generator=torch.Generator().manual_seed(seed + 1))
    return dict(images, joint_pos=torch.randn(batch, obs_horizon, 8, generator=g),
                torque=torque_scale * torch.randn(batch, obs_horizon, *TORQUE_HISTORY_SHAPE, generator=g),
                action=torch.rand(batch, pred_horizon, ACTION_DIM, generator=g) * 2 - 1,  # normalised actions lie in [-1, 1]
                future_torque=torch.randn(batch, pred_horizon, TORQUE_HISTORY_SHAPE[1], generator=g))


# ======================================================================================
# The training recipe's throughput and augmentation, the same for every method
# - WindowBatches: SequenceDataset's windows gathered from whole-dataset tensors, no per-item numpy
# - random_shift: DrQ's random shift of each training image (off unless --augment)
# - add_noise_draws: one encoding of each window for several (noise, timestep) draws
# - bf16_autocast: the training forward pass in bf16 where the hardware computes it natively
# ======================================================================================

# each observation's U-Net widths and training steps, where a script's flags do not say (results/notes.md has the
# learning curves): the cameras' CPU-sized recipe, 4000 steps, Table I's budget. Its curves, measured since, rise
# well past it: gating on the lid 85/100 at 12000 of a 16000-step schedule, on the connector 90/100 at 16000 (38% after
# a 4000-step schedule), 110-122 min of training on a 2-core EPYC; the default stays Table I's until the benchmark is
# rerun. The visible state's U-Net half as wide (8.8 against 4.1 steps/s at batch 64, 2 threads) and 32000 steps,
# 80-110 min on one core: on the lid gating reached 106/150 at 16000 steps and 131/150 at 32000 (the curve still
# rising at 16000)
# bf16: None trains under bf16 autocast where it is native (use_bf16). The state mode trains in fp32 on every CPU: under
# bf16 ours's state step ran at 0.85-0.90x fp32's steps/s on an AMX Xeon (results/notes.md), and so one state recipe
# trains in the same precision on a CPU with bf16 and one without
RECIPES = dict(image=dict(steps=4000, down_dims=[64, 128, 256], bf16=None),
               state=dict(steps=32000, down_dims=[32, 64, 128], bf16=False))
AUGMENT = False  # the paper's recipe has no image augmentation; --augment turns the random shift on
SHIFT_PAD = 4  # pixels of random shift, DrQ's pad at 84x84 (diffusion_policy crops 76 of 84)
NOISE_DRAWS = 1  # (noise, timestep) draws per encoded window, the recipe's one
# 0 keeps torch's one thread a core. On 2 cores that another process also uses, 2 threads wait on each
# other at every operation's barrier and a step can take 10x as long as with 1
# (results/notes.md, "Training throughput: the recipe flags")
THREADS = 0


def random_shift(images, pad=SHIFT_PAD):
    """DrQ's RandomShift (Yarats et al. 2021): (..., C, H, W) images, each padded by `pad` pixels with
    its edge repeated and cropped back at its own random offset -> the same shape and dtype."""
    flat = images.reshape(-1, *images.shape[-3:])  # (n, C, H, W)
    n, C, H, W = flat.shape
    dy, dx = torch.randint(-pad, pad + 1, (2, n, 1), device=images.device)
    # replicate-pad then crop at offset pad + d: output pixel i reads input pixel clamp(i + d, 0, size - 1)
    rows = (torch.arange(H, device=images.device) + dy).clamp(0, H - 1)  # (n, H)
    cols = (torch.arange(W, device=images.device) + dx).clamp(0, W - 1)  # (n, W)
    flat = flat.gather(2, rows[:, None, :, None].expand(n, C, H, W))
    shifted = flat.gather(3, cols[:, None, None, :].expand(n, C, H, W)).reshape(images.shape)
    # in the input's memory layout (WindowBatches': channels last), which the convolutions then run in
    return torch.empty_like(images).copy_(shifted)


class WindowBatches:
    """What DataLoader(dataset, batch_size, shuffle=True, drop_last=len(dataset) > batch_size) yields,
    the same windows in the same order from the same seed, gathered by one index per key from tensors
    of the whole dataset instead of batch_size numpy __getitem__ calls and a collate per step."""

    def __init__(self, dataset, batch_size, augment=AUGMENT):
        a, self.obs_horizon = dataset.arrays, dataset.obs_horizon
        self.frames = torch.from_numpy(dataset.frames)  # (N, pred_horizon)
        self.images = [k for k in SCENE_KEYS["image"] if k in a]  # none with obs="state"
        self.tensors = {k: torch.from_numpy(a[k]) for k in self.images}  # (frames, H, W, 3) uint8
        self.tensors.update({k: torch.from_numpy(a[k]).float() for k in a if k not in self.images})
        self.batch_size, self.augment = batch_size, augment
        self.drop_last = len(self.frames) > batch_size

    def __len__(self):
        n = len(self.frames)
        return n // self.batch_size if self.drop_last else -(-n // self.batch_size)

    def __iter__(self):
        order = self.epoch_order()
        for i in range(len(self)):
            yield self.batch_of(order, i)

    def epoch_order(self):
        """One epoch's order of the windows, drawn from the global RNG."""
        # DataLoader's iterator draws its workers' base seed, then RandomSampler the seed of its permutation:
        # the same two draws keep the global RNG, and so every later noise draw, where the DataLoader left it
        torch.empty((), dtype=torch.int64).random_()
        seed = int(torch.empty((), dtype=torch.int64).random_().item())
        return torch.randperm(len(self.frames), generator=torch.Generator().manual_seed(seed))

    def batch_of(self, order, i):
        """The i-th batch of an epoch's order."""
        return self.batch(order[i * self.batch_size:(i + 1) * self.batch_size])

    def batch(self, windows):
        frames = self.frames[windows]  # (B, pred_horizon)
        obs_frames = frames[:, :self.obs_horizon]
        t = self.tensors
        # images channels first as a view of channels-last memory, the layout DataLoader's collate gives and
        # the convolutions then run in: (B, obs_horizon, 3, H, W)
        batch = {k: t[k][obs_frames].permute(0, 1, 4, 2, 3) for k in self.images}
        batch.update({k: t[k][obs_frames] for k in t if k not in self.images and k != "action"})  # the state, joints, torques
        if self.augment:
            batch.update({k: random_shift(batch[k]) for k in self.images})
        return dict(batch, action=t["action"][frames], future_torque=t["torque"][frames, -1])


def repeat_windows(x, k):
    """Each window k times in a row: (B, ...) -> (B * k, ...), a dict of them (two U-Nets' conditioning) alike."""
    if isinstance(x, dict):
        return {key: repeat_windows(value, k) for key, value in x.items()}
    return x.repeat_interleave(k, dim=0)


def add_noise_draws(noise_scheduler, sample, global_cond, noise_draws=NOISE_DRAWS):
    """The forward diffusion of each window noise_draws times, its conditioning encoded once: sample
    (B, T, D) and global_cond (B, ...) or a dict -> noisy sample, noise, t, global_cond, each (B * noise_draws, ...).
    The mean loss over B * K draws equals that of a batch holding each window K times."""
    sample, global_cond = repeat_windows(sample, noise_draws), repeat_windows(global_cond, noise_draws)
    noise = torch.randn_like(sample)
    t = torch.randint(0, noise_scheduler.num_train_timesteps, (sample.shape[0],), device=sample.device)
    return noise_scheduler.add_noise(sample, noise, t), noise, t, global_cond


def bf16_supported(device):
    """Native bf16 arithmetic: AVX512-BF16 or AMX on a CPU (elsewhere bf16 is emulated, and slower), or a GPU's."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return device.type == "cpu" and (torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


def use_bf16(device, bf16=None):
    """Whether training runs under bf16 autocast: as asked (True, False), or where bf16 is native (None)."""
    return bf16_supported(device) if bf16 is None else bf16


def bf16_autocast(device, bf16=None):
    """The training forward pass under bf16 autocast where use_bf16 says. Autocast keeps the weights, and so
    their gradients, the optimiser and the EMA, in fp32, and mse_loss runs in fp32, so the loss is reduced in fp32."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=use_bf16(device, bf16))


# ======================================================================================
# The training loop every method shares; `on_log` is where a method watches its own fusion
# ======================================================================================

TRAIN_STATE = "train_state.pt"  # in the run directory: what --resume continues from
# the flags besides the Policy's config that decide a training run's numbers: a resumed run must share them
RECIPE_FLAGS = ("seed", "steps", "batch_size", "lr", "demos", "noise_draws", "augment", "bf16")


def train(policy, dataset, args, device, save=None, on_log=None, resume=None):
    """AdamW + cosine schedule + EMA for args.steps steps over the dataset's windows -> (the EMA copy,
    train_info). save(step, model, name=None, info=None) keeps the EMA weights every args.save_every steps
    (ckpt-step<N>.pt) and, beside them, the whole training state (TRAIN_STATE: weights, EMA, optimiser,
    schedule, every RNG, the epoch's order and the step); resume, that state as resume_state loads it,
    continues the run from there to the weights an uninterrupted run reaches. on_log(step, policy, batch)
    -> {name: {stat: number}}, called at every log step, records a method's diagnostics (ours.py and
    moe.py: is the torque expert switched off?): each name's records, with their step, go into train_info[name]."""
    loader = WindowBatches(dataset, args.batch_size, augment=args.augment)
    optimizer = make_optimizer(policy.parameters(), lr=args.lr)
    lr_scheduler = make_lr_scheduler(optimizer, num_training_steps=args.steps)
    ema = EMAModel(policy)
    losses, start, step, logged = [], time.time(), 0, {}
    order, first, seconds_before = None, 0, 0.0  # the epoch under way and its next batch; earlier sessions' time
    if resume:
        losses, step, logged, order, first, seconds_before = restore_training(
            resume, args, policy, ema, optimizer, lr_scheduler, device)
    first_step = step
    while step < args.steps:
        order = loader.epoch_order() if order is None else order
        for i in range(first, len(loader)):
            batch = {k: v.to(device) for k, v in loader.batch_of(order, i).items()}
            with bf16_autocast(device, args.bf16):
                loss = policy.compute_loss(batch, args.noise_draws)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            lr_scheduler.step()
            ema.step(policy)
            losses.append(loss.item())
            step += 1
            if step % args.log_every == 0 or step == args.steps:
                rate = (step - first_step) / (time.time() - start)
                print(f"step {step}/{args.steps}  loss {np.mean(losses[-100:]):.4f}  {rate:.2f} steps/s  "
                      f"~{(args.steps - step) / rate / 60:.1f} min left", flush=True)
                for name, stats in (on_log(step, policy, batch) if on_log else {}).items():
                    logged.setdefault(name, []).append(dict(step=step, **stats))
            if save and args.save_every and step % args.save_every == 0:
                save(step, ema.averaged_model)
                last = i + 1 == len(loader)  # the epoch is over: the next one draws its own order
                state = dict(recipe={k: getattr(args, k) for k in RECIPE_FLAGS}, step=step, losses=losses, logged=logged,
                             order=None if last else order, next_batch=0 if last else i + 1,
                             seconds=seconds_before + time.time() - start, ema=ema.averaged_model.state_dict(),
                             ema_step=ema.optimization_step, optimizer=optimizer.state_dict(),
                             lr_scheduler=lr_scheduler.state_dict(), rng=rng_states(device))
                save(step, policy, TRAIN_STATE, dict(steps=step, resume=state))
            if step == args.steps:
                break
        order, first = None, 0
    return ema.averaged_model, dict(steps=step, final_loss=float(np.mean(losses[-100:])),
                                    train_seconds=seconds_before + time.time() - start, **logged)


def rng_states(device):
    """Every random stream training draws from, in a form torch.load(weights_only=True) reads back."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return dict(torch=torch.get_rng_state(), cuda=torch.cuda.get_rng_state_all() if device.type == "cuda" else [],
                numpy=[kind, keys.tolist(), pos, has_gauss, cached], python=random.getstate())


def resume_state(path, expected):
    """The training state a run left at path (train's TRAIN_STATE), refused unless it was made by the same
    method, task and config (load_checkpoint); None, with a note, where there is none yet."""
    if not os.path.isfile(path):
        print(f"--resume: no training state at {path} yet; starting at step 0", flush=True)
        return None
    return load_checkpoint(path, expected)


def restore_training(state, args, policy, ema, optimizer, lr_scheduler, device):
    """Put a saved training state back into train's objects and RNGs -> train's loop variables."""
    saved = state["train_info"]["resume"]
    differ = {k: (v, getattr(args, k)) for k, v in saved["recipe"].items() if v != getattr(args, k)}
    if differ:
        raise ValueError("--resume: the saved run was made with other settings: " + "; ".join(
            f"--{k.replace('_', '-')} {old} there, {new} here" for k, (old, new) in differ.items()))
    policy.load_state_dict(state["model"])
    ema.averaged_model.load_state_dict(saved["ema"])
    ema.optimization_step = saved["ema_step"]
    optimizer.load_state_dict(saved["optimizer"])
    lr_scheduler.load_state_dict(saved["lr_scheduler"])
    rng = saved["rng"]
    torch.set_rng_state(rng["torch"])
    if device.type == "cuda" and rng["cuda"]:
        torch.cuda.set_rng_state_all(rng["cuda"])
    np.random.set_state((rng["numpy"][0], np.array(rng["numpy"][1], dtype=np.uint32), *rng["numpy"][2:]))
    random.setstate(tuple(tuple(x) if isinstance(x, list) else x for x in rng["python"]))
    print(f"--resume: continuing at step {saved['step']}/{args.steps}", flush=True)
    return (saved["losses"], saved["step"], saved["logged"], saved["order"], saved["next_batch"], saved["seconds"])


# ======================================================================================
# Scaffolding the reader may skip: optimiser, seeding, device, atomic writes, checkpoints
# ======================================================================================

# The recipe's AdamW has lr 1e-4; on this CPU's 4000-step budget 3e-4 gives what 1e-4 gives in 8000 steps
# (results/notes.md, "Simulator version 1: how the defaults were chosen"), so 3e-4 is the default here.
# `--lr 1e-4` is the recipe's.
def make_optimizer(params, lr=3e-4, weight_decay=1e-6):
    params = list(params)
    # fused: one kernel updates every tensor, where torch's default on a CPU loops over them in Python; the same
    # AdamW, within float rounding (results/notes.md, "Training throughput": a state-mode step 1.13x as fast)
    # (a run resumed from a state saved with the loop keeps it: load_state_dict restores the saved settings)
    fused = all(p.device.type in ("cpu", "cuda") for p in params) or None  # elsewhere: torch's own default
    return torch.optim.AdamW(params, lr=lr, betas=(0.95, 0.999), weight_decay=weight_decay, fused=fused)


def make_lr_scheduler(optimizer, num_training_steps, num_warmup_steps=500):
    # a tiny smoke-test run would otherwise never leave warm-up, so warm-up is capped at 10%
    num_warmup_steps = min(num_warmup_steps, num_training_steps // 10)

    # diffusers' get_cosine_schedule_with_warmup: linear ramp, then half a cosine down to 0
    def lr_lambda(step):
        if step < num_warmup_steps:
            return step / max(1, num_warmup_steps)
        progress = (step - num_warmup_steps) / max(1, num_training_steps - num_warmup_steps)
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * progress)))
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lr_lambda)


def seed_everything(seed):
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)  # seeds every CUDA device too


def resolve_device(name=None):
    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device {name!r} was requested but torch.cuda.is_available() is False "
                           f"(torch {torch.__version__}); use --device cpu or auto")
    return device


@contextlib.contextmanager
def atomic_write(path, suffix=".tmp"):
    """`with atomic_write(path) as tmp:` write the file at tmp; once the block ends without an error
    tmp is renamed to path, so an interrupted write leaves the tmp file behind, never half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + suffix)
    yield str(tmp)
    os.replace(tmp, path)


def save_checkpoint(path, state):
    """state: a dict with at least `method`, `task` and `config` (what Policy needs to be rebuilt)."""
    with atomic_write(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path, expected, map_location="cpu"):
    """Load a checkpoint and refuse it unless its method, task and config equal `expected`'s."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:
        raise ValueError(f"{path} is not a readable checkpoint: {err}") from err
    if not isinstance(state, dict) or not {"method", "task", "config"} <= state.keys():
        raise ValueError(f"{path} is not a checkpoint of this repository (needs method, task and config)")
    if any(state[k] != expected[k] for k in ("method", "task") if k in expected):
        raise ValueError(f"checkpoint {path} was made for method={state['method']}, task={state['task']}; "
                         f"this run is method={expected.get('method')}, task={expected.get('task')}")
    if "config" in expected:
        # through JSON so that a list from argparse equals the tuple of a config literal
        saved, wanted = (json.loads(json.dumps(c, default=str)) for c in (state["config"], expected["config"]))
        diffs = [f"{k}={saved.get(k, '<missing>')} in the checkpoint but {wanted.get(k, '<missing>')} here"
                 for k in sorted(saved.keys() | wanted.keys())
                 if saved.get(k, "<missing>") != wanted.get(k, "<missing>")]
        if diffs:
            raise ValueError(f"checkpoint {path} has a different config: " + "; ".join(diffs))
    return state


def package_versions():
    """The versions that decide a run's numbers, recorded in every results.json: a later MuJoCo can change every
    episode, a later torch every sampled action (requirements.txt pins those the committed results were made with)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        mujoco = version("mujoco")  # read from the installed package's metadata: nothing is imported
    except PackageNotFoundError:
        mujoco = None
    return dict(torch=torch.__version__, numpy=np.__version__, mujoco=mujoco)


def write_json(path, obj):
    with atomic_write(path) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=1))
