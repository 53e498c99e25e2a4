"""Probe: do auxiliary goals' actions follow the future torques it samples beside them?

aux_torque.py diffuses [actions ; future torques] as one sample, so the U-Net may read the actions
off the torque channels. This probe samples 48 random training windows of a task (DDIM 10, noise
seed 0) from the benchmark's seed-0 checkpoint four ways and prints the mean squared error of the
8 executed actions against the demonstration's, in the normalised units ([-1, 1]):
  sampled           the method as it acts: the torque channels are its own guesses
  inpaint-true      at every step the torque channels are replaced by the demonstration's future
                    torques, noised to that step's level: x_t = sqrt(abar_t) tau + sqrt(1 - abar_t) eps
  inpaint-shuffled  the same with another window's future torques
  inpaint-zero      the same with torques of zero (the z-scored mean)
and, as the reference, concat.py's checkpoint (the same conditioning, actions only).

    python results/probes/aux_torque_inpaint.py --task lid   # after: python benchmark.py --tasks lid --seeds 0
"""
import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import aux_torque  # noqa: E402
import concat  # noqa: E402
from common import ACTION_DIM, DDIMScheduler, Normalizer, SequenceDataset, load_checkpoint  # noqa: E402


def load(module, task, seed):
    path = os.path.join("runs", task, f"{module.METHOD}-seed{seed}", "ckpt.pt")
    state = load_checkpoint(path, dict(method=module.METHOD, task=task))
    keys = ("image_width", "down_dims", "alpha") if module is aux_torque else ("image_width", "down_dims")
    policy = module.Policy(Normalizer(), **{k: state["config"][k] for k in keys})
    policy.load_state_dict(state["model"])
    return policy.eval()


@torch.no_grad()
def sample_actions(policy, batch, dim, torque_channels=None, inference_steps=10):
    """DDIM 10 as in predict_action, over samples of `dim` channels; torque_channels
    (B, pred_horizon, 7) z-scored, to inpaint after the actions, or None to sample them."""
    torch.manual_seed(0)
    global_cond, _ = policy.encode(batch)
    scheduler = DDIMScheduler()
    scheduler.set_timesteps(inference_steps)
    x = torch.randn(batch["joint_pos"].shape[0], aux_torque.PRED_HORIZON, dim)
    for t in scheduler.timesteps:
        if torque_channels is not None:
            abar = scheduler.alphas_cumprod[t]
            x[..., ACTION_DIM:] = abar.sqrt() * torque_channels + (1 - abar).sqrt() * torch.randn_like(torque_channels)
        x = scheduler.step(policy.predict_noise(x, t, global_cond), t, x).prev_sample
    return x


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="lid", choices=["lid", "bottle", "connector"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--windows", type=int, default=48)
    args = p.parse_args()
    torch.set_num_threads(1)
    dataset = SequenceDataset(os.path.join("data", f"{args.task}.npz"))
    picked = np.random.default_rng(0).choice(len(dataset), args.windows, replace=False)
    batch = {k: torch.stack([dataset[int(i)][k] for i in picked]) for k in dataset[0]}
    policy = load(aux_torque, args.task, args.seed)
    norm = policy.normalizer
    start = aux_torque.OBS_HORIZON - 1
    executed = slice(start, start + aux_torque.ACTION_HORIZON)
    target = norm.normalize("action", batch["action"][:, executed])
    true_torque = norm.normalize("torque", batch["future_torque"])
    shuffled = true_torque[torch.randperm(len(picked), generator=torch.Generator().manual_seed(0))]
    print(f"{args.task}, {args.windows} training windows: action MSE (all 7 / vertical), torque-channel MSE (z units)")
    for name, channels in [("sampled", None), ("inpaint-true", true_torque), ("inpaint-shuffled", shuffled),
                           ("inpaint-zero", torch.zeros_like(true_torque))]:
        x = sample_actions(policy, batch, aux_torque.SAMPLE_DIM, channels)
        err = (x[:, executed, :ACTION_DIM] - target) ** 2
        torque_err = ((x[..., ACTION_DIM:] - true_torque) ** 2).mean()
        print(f"  aux_torque {name:17s} {err.mean():.4f} / {err[..., 2].mean():.4f}   {torque_err:.3f}")
    reference = load(concat, args.task, args.seed)
    err = (sample_actions(reference, batch, ACTION_DIM)[:, executed] - target) ** 2
    print(f"  concat     {'sampled':17s} {err.mean():.4f} / {err[..., 2].mean():.4f}")


if __name__ == "__main__":
    main()
