"""Torque gating: the torque feature is used only in contact, a learned f_star stands in otherwise.

The paper's "Torque Gating" baseline (Table I, after FoAR): the contact flag phi = 1 when
max_j |tau_j| of the current step exceeds --contact-threshold (raw Nm, the task's by default), and the
torque feature becomes f_torque-gated = phi * f_torque + (1 - phi) * f_star. phi comes from the
dataset's raw torques in training and from the live reading when acting; it is drawn on the video.

Every method file runs the same way (the README's "Train and evaluate one method"): `--task lid` makes
the demonstrations, trains, evaluates 50 episodes and records a video; `--demos 2 --steps 3
--eval-episodes 1` is a smoke test; `--eval-only --ckpt PATH` evaluates a checkpoint; `--dataset
my_robot.hdf5` trains on your own robot data instead (robot_data.py).
"""
import argparse
import os
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from common import (ACTION_DIM, AUGMENT, JOINT_FEATURE_DIM, NOISE_DRAWS, RECIPES, SCENE_FEATURE_DIM, SCENE_KEYS,
                    THREADS, TRAIN_STATE, ConditionalUnet1D, DDIMScheduler, DDPMScheduler, JointEncoder, Normalizer,
                    SceneEncoder, SequenceDataset, add_noise_draws, load_checkpoint, package_versions, resolve_device,
                    resume_state, save_checkpoint, seed_everything, train, write_json)
from robot_data import add_dataset_args, train_on_dataset  # --dataset: your own robot data
from common import TORQUE_FEATURE_DIM, TorqueEncoder
from robot_data import task_default

METHOD = "gating"


# ==============================================================================================
# Arguments
# ==============================================================================================
def parse_args(argv=None):
    import sim_tasks  # the simulated tasks: their names and defaults (needs MuJoCo)
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="lid", choices=list(sim_tasks.TASKS), help="which simulated task")
    p.add_argument("--seed", type=int, default=0, help="seed of training and of the evaluation episodes")
    p.add_argument("--obs", default="image", choices=list(SCENE_KEYS),
                   help="how the scene is seen: both cameras, or the objects' poses as numbers (robomimic's low-dim)")
    p.add_argument("--steps", type=int, default=None, help="training steps (gradient updates; default: --obs's, common.RECIPES)")
    p.add_argument("--batch-size", type=int, default=64, help="windows per training step")
    p.add_argument("--lr", type=float, default=3e-4, help="AdamW learning rate (the recipe's is 1e-4; see the README)")
    p.add_argument("--demos", type=int, default=None, help="demonstrations to train on (default: the paper's count)")
    p.add_argument("--eval-episodes", type=int, default=50, help="evaluation episodes")
    p.add_argument("--inference-steps", type=int, default=10, help="denoising steps when acting")
    p.add_argument("--sampler", default="ddim", choices=["ddim", "ddpm"], help="ddpm with 100 steps is the paper's")
    p.add_argument("--image-encoder", default="resnet18", choices=["resnet18", "conv"],
                   help="each camera's encoder: the paper's ResNet-18, or a plain 4-layer conv net (far cheaper)")
    p.add_argument("--image-width", type=int, default=8, help="the image encoder's base width (ResNet-18: 64 is the paper's)")
    p.add_argument("--down-dims", type=int, nargs=3, default=None,
                   help="U-Net widths (default: --obs's, common.RECIPES; 256 512 1024 is the paper's)")
    p.add_argument("--device", default="auto", help="cpu, cuda or auto")
    p.add_argument("--out", default=None, help="run directory (default: runs/<task>/<method>[-state]-seed<seed>)")
    p.add_argument("--eval-only", action="store_true", help="skip training; evaluate --ckpt")
    p.add_argument("--ckpt", default=None, help="checkpoint to evaluate with --eval-only")
    p.add_argument("--no-video", action="store_true", help="do not record the first evaluation episode")
    p.add_argument("--save-every", type=int, default=0,
                   help="also keep the EMA weights every N steps (ckpt-step<N>.pt) and the training state --resume continues from")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last saved training state")
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None,
                   help="train under bf16 autocast (default: --obs's, common.RECIPES: image where bf16 is native, state never); weights, EMA, loss stay fp32")
    p.add_argument("--noise-draws", type=int, default=NOISE_DRAWS, metavar="K",
                   help="(noise, timestep) draws per window, its observation encoded once: batch-size x K samples a step")
    p.add_argument("--augment", action=argparse.BooleanOptionalAction, default=AUGMENT,
                   help="random shift of the training images (DrQ, diffusion_policy); the paper's recipe has none (default: %(default)s, for now)")
    p.add_argument("--threads", type=int, default=THREADS, help="CPU threads (0: torch's, one a core); 1 is faster on a CPU others use")
    p.add_argument("--log-every", type=int, default=100, help="print the training progress every N steps")
    p.add_argument("--contact-threshold", type=float, default=None, help="phi's threshold in Nm (default: the task's; --dataset needs it)")
    add_dataset_args(p)
    args = p.parse_args(argv)
    for name, value in RECIPES[args.obs].items():  # the observation's own U-Net widths and budget, unless given
        if getattr(args, name) is None:
            setattr(args, name, value)
    if args.contact_threshold is None:
        args.contact_threshold = task_default(p, args, "--contact-threshold", sim_tasks.TASKS[args.task]["contact_threshold"])
    if args.eval_only and not args.ckpt:
        p.error("--eval-only needs --ckpt PATH")
    for name in ("steps", "batch_size", "eval_episodes", "inference_steps", "noise_draws", "log_every"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    return args


OBS_HORIZON, PRED_HORIZON, ACTION_HORIZON = 2, 16, 8
IMAGE_KEYS = ("agentview_image", "wrist_image")


# ==============================================================================================
# The policy: what this method conditions the U-Net on  <-- the fusion strategy lives here
# ==============================================================================================
class Policy(nn.Module):
    def __init__(self, normalizer, *, obs="image", image_encoder="resnet18", image_width, down_dims, contact_threshold):
        super().__init__()
        self.normalizer = normalizer
        # what the policy sees of the scene: both cameras, or with obs="state" the objects' poses (common.SceneEncoder)
        self.scene_encoder = SceneEncoder(obs, image_width, normalizer.state_dim, image_encoder)
        self.joint_encoder = JointEncoder()
        self.torque_encoder = TorqueEncoder()
        self.f_star = nn.Parameter(torch.zeros(TORQUE_FEATURE_DIM))  # the learned free-space torque feature
        self.contact_threshold = contact_threshold  # Nm
        obs_dim = SCENE_FEATURE_DIM + JOINT_FEATURE_DIM + TORQUE_FEATURE_DIM  # scene, joint positions, gated torque
        self.noise_pred_net = ConditionalUnet1D(ACTION_DIM, OBS_HORIZON * obs_dim, down_dims=down_dims)
        self.noise_scheduler = DDPMScheduler()

    def encode(self, obs):
        """obs: raw tensors (B, obs_horizon, ...) -> global_cond, what predict_noise reads (shapes at the return), and shown."""
        B = obs["joint_pos"].shape[0]
        features = [self.scene_encoder(obs, self.normalizer)]  # (B * obs_horizon, SCENE_FEATURE_DIM)
        features.append(self.joint_encoder(self.normalizer.normalize("joint_pos", obs["joint_pos"]).flatten(0, 1)))
        # phi = 1[max_j |tau_j| > threshold] on the current (last) frame of each step's raw history
        phi = (obs["torque"][:, :, -1].abs().amax(dim=-1) > self.contact_threshold).float()  # (B, obs_horizon)
        f_torque = self.torque_encoder(self.normalizer.normalize("torque", obs["torque"]).flatten(0, 1))
        # f_torque-gated = phi * f_torque + (1 - phi) * f_star
        phi_flat = phi.reshape(-1, 1)
        features.append(phi_flat * f_torque + (1 - phi_flat) * self.f_star)
        return torch.cat(features, dim=-1).reshape(B, -1), {"phi": phi[:, -1]}

    def predict_noise(self, noisy_actions, t, global_cond):
        return self.noise_pred_net(noisy_actions, t, global_cond)

    # ---- scaffolding shared by every method ---------------------------------------------------
    def compute_loss(self, batch, noise_draws=1):
        global_cond, _ = self.encode(batch)
        actions = self.normalizer.normalize("action", batch["action"])  # (B, pred_horizon, 7)
        # forward diffusion, noise_draws (eps, t) per encoded window: x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps
        noisy_actions, noise, t, global_cond = add_noise_draws(self.noise_scheduler, actions, global_cond, noise_draws)
        return F.mse_loss(self.predict_noise(noisy_actions, t, global_cond), noise)

    @torch.no_grad()
    def predict_action(self, obs, inference_steps=10, sampler="ddim"):
        """-> the action_horizon actions to execute (B, 8, 7) in raw units, and the shown values."""
        global_cond, shown = self.encode(obs)
        scheduler = DDIMScheduler() if sampler == "ddim" else self.noise_scheduler
        scheduler.set_timesteps(inference_steps)
        x = torch.randn(obs["joint_pos"].shape[0], PRED_HORIZON, ACTION_DIM, device=obs["joint_pos"].device)
        for t in scheduler.timesteps:
            x = scheduler.step(self.predict_noise(x, t, global_cond), t, x).prev_sample
        actions = self.normalizer.unnormalize("action", x)
        start = OBS_HORIZON - 1  # the first action belongs to the last observed step
        return actions[:, start:start + ACTION_HORIZON], shown


# ==============================================================================================
# Evaluation: the policy acts in sim_tasks.evaluate
# ==============================================================================================
def make_actor(policy, args, device):
    def act(window):  # a list of obs_horizon raw observations, oldest first
        obs = {k: torch.as_tensor(np.stack([o[k] for o in window]))[None].to(device) for k in window[0]}
        for k in IMAGE_KEYS:
            obs[k] = obs[k].permute(0, 1, 4, 2, 3)  # (1, obs_horizon, 3, H, W)
        actions, shown = policy.predict_action(obs, args.inference_steps, args.sampler)
        return actions[0].cpu().numpy(), {k: float(v) for k, v in shown.items()}
    return act


def main(argv=None):
    args = parse_args(argv)
    import sim_tasks  # the simulator (MuJoCo): the tasks, their demonstrations and the evaluation
    seed_everything(args.seed)
    torch.set_num_threads(args.threads or torch.get_num_threads())
    device = resolve_device(args.device)
    # Policy's keyword arguments, in the checkpoint's config too: --eval-only rebuilds the same policy
    policy_config = dict(obs=args.obs, image_encoder=args.image_encoder, image_width=args.image_width, down_dims=list(args.down_dims), contact_threshold=args.contact_threshold)
    on_log = None  # what train records at each log step beyond the loss (ours.py and moe.py: their fusion)
    if args.dataset:  # recorded robot data: trained on and scored by its validation loss, no simulator
        return train_on_dataset(METHOD, Policy, policy_config, args, device, (OBS_HORIZON, PRED_HORIZON, ACTION_HORIZON), on_log)
    # a state-observing run is named apart: its numbers never pool with the cameras'
    run_dir = args.out or os.path.join("runs", args.task, f"{METHOD}{'-state' * (args.obs == 'state')}-seed{args.seed}")
    os.makedirs(run_dir, exist_ok=True)
    config = dict(policy_config, obs_horizon=OBS_HORIZON, pred_horizon=PRED_HORIZON, action_horizon=ACTION_HORIZON)
    start = time.time()
    if args.eval_only:
        state = load_checkpoint(args.ckpt, dict(method=METHOD, task=args.task, config=config))
        policy = Policy(Normalizer.from_state_dict(state["model"]), **policy_config).to(device)
        policy.load_state_dict(state["model"])
        train_info = state["train_info"]
    else:
        dataset = SequenceDataset(sim_tasks.ensure_dataset(args.task, args.demos), OBS_HORIZON, PRED_HORIZON,
                                  ACTION_HORIZON, demos=args.demos, obs=args.obs)
        print(f"{METHOD} on {args.task}: {len(dataset.episode_ends)} demos, {len(dataset)} windows, device {device}")
        policy = Policy(Normalizer.from_data(dataset.arrays), **policy_config).to(device)

        def save(step, model, name=None, info=None):
            save_checkpoint(os.path.join(run_dir, name or f"ckpt-step{step}.pt"), dict(
                method=METHOD, task=args.task, config=config, model=model.state_dict(), train_info=info or dict(steps=step)))
        resume = resume_state(os.path.join(run_dir, TRAIN_STATE), dict(method=METHOD, task=args.task, config=config)) if args.resume else None
        policy, train_info = train(policy, dataset, args, device, save, on_log, resume)
        save(train_info["steps"], policy, "ckpt.pt", train_info)  # --eval-only keeps the timings
    policy.eval()
    seed_everything(args.seed)  # the sampler's noise as in --eval-only: one checkpoint, one evaluation
    video = None if args.no_video else os.path.join(run_dir, "eval.mp4")
    evaluation = sim_tasks.evaluate(make_actor(policy, args, device), args.task, args.eval_episodes, args.seed,
                                    OBS_HORIZON, video=video)
    results = dict(method=METHOD, task=args.task, seed=args.seed, success_rate=evaluation["success_rate"],
                   ci95=evaluation["ci95"], episodes=args.eval_episodes, training=train_info, versions=package_versions(),
                   wall_seconds=time.time() - start, config=dict(config, **{k: v for k, v in vars(args).items()}),
                   evaluation=evaluation)
    write_json(os.path.join(run_dir, "results.json"), results)
    lo, hi = evaluation["ci95"]
    print(f"{METHOD} {args.task} seed {args.seed}: success {100 * evaluation['success_rate']:.0f}% "
          f"(95% CI {100 * lo:.0f}-{100 * hi:.0f}%) over {args.eval_episodes} episodes; {evaluation['outcomes']}")
    return results


if __name__ == "__main__":
    main()
