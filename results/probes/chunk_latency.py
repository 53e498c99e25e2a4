"""Probe: where does ours's action chunk in contact go, and would TorchScript shorten it? Times ours.py's
predict_action loop (DDIM 10 steps, both U-Nets, w_torque > 0) on an untrained policy at the task's defaults,
the current torque reading at twice the contact threshold (phi = 1), as `benchmark.py --speed` does, in one of
three ways:
  plain   ours.Policy.predict_noise, as the method file runs it (eager PyTorch)
  traced  each U-Net traced once with torch.jit.trace, then called in turn (the same arithmetic, no Python per op)
  forked  both traced, the torque U-Net run on torch's inter-op pool (torch.jit.fork) beside the vision U-Net
  inference  plain, under torch.inference_mode() in place of the method file's torch.no_grad() (no autograd bookkeeping)
One variant a process: a forked run leaves the inter-op pool's threads spinning, which slows whatever runs next
in the same process (alternating the three in one process made 'plain' four times slower than benchmark's).

    python results/probes/chunk_latency.py --mode plain --threads 2 [--obs state] [--repeats 21]
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import torch  # noqa: E402

import common  # noqa: E402
import ours  # noqa: E402
import sim_tasks  # noqa: E402


class BothForked(torch.nn.Module):
    """eps = eps_vision + w_torque (eps_torque - eps_vision), the torque U-Net forked (parallel in TorchScript only)."""
    def __init__(self, vision, torque):
        super().__init__()
        self.vision, self.torque = vision, torque

    def forward(self, x, t, cond_vision, cond_torque, w):
        future = torch.jit.fork(self.torque, x, t, cond_torque)
        eps_vision = self.vision(x, t, cond_vision)
        eps_torque = torch.jit.wait(future)
        return eps_vision + w * (eps_torque - eps_vision)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--obs", choices=("state", "image"), default="state")
    p.add_argument("--task", choices=tuple(sim_tasks.TASKS), default="lid")
    p.add_argument("--mode", choices=("plain", "traced", "forked", "inference"), default="plain")
    p.add_argument("--threads", type=int, default=2, help="intra-op threads")
    p.add_argument("--repeats", type=int, default=21, help="chunks timed (the first is a warm-up)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    with tempfile.TemporaryDirectory() as tmp:  # two demonstrations: the normaliser and the state's size
        data = common.SequenceDataset(sim_tasks.make_dataset(a.task, 2, path=os.path.join(tmp, "d.npz"), progress=False), obs=a.obs)
    args = ours.parse_args(["--task", a.task, "--obs", a.obs])
    torch.manual_seed(0)
    policy = ours.Policy(common.Normalizer.from_data(data.arrays), obs=a.obs, image_encoder=args.image_encoder,
                         image_width=args.image_width, down_dims=list(args.down_dims),
                         contact_threshold=args.contact_threshold).eval()
    obs = {k: v[:1] for k, v in common.fake_batch(1, torque_scale=3.0).items() if k not in ("action", "future_torque")}
    obs["torque"][:, :, -1, 0] = 2 * args.contact_threshold  # in contact: phi = 1, both U-Nets run
    if a.obs == "state":
        obs["object_state"] = torch.as_tensor(data.arrays["object_state"][None, :ours.OBS_HORIZON])
    with torch.no_grad():
        cond, _ = policy.encode(obs)
        x0, t0 = torch.randn(1, ours.PRED_HORIZON, common.ACTION_DIM), torch.tensor(500)
        vision = torch.jit.trace(policy.noise_pred_net_vision, (x0, t0, cond["vision"]))
        torque = torch.jit.trace(policy.noise_pred_net_torque, (x0, t0, cond["torque"]))
        both = torch.jit.script(BothForked(vision, torque))

    def noise(x, t, cond):
        w = cond["w_torque"][:, None, None]
        if a.mode in ("plain", "inference"):
            return policy.predict_noise(x, t, cond)
        if a.mode == "forked":
            return both(x, t, cond["vision"], cond["torque"], w)
        eps_vision, eps_torque = vision(x, t, cond["vision"]), torque(x, t, cond["torque"])
        return eps_vision + w * (eps_torque - eps_vision)

    def chunk(seed=None):  # ours.Policy.predict_action's loop, with noise() in place of predict_noise
        with torch.inference_mode() if a.mode == "inference" else torch.no_grad():
            cond, _ = policy.encode(obs)
            scheduler = common.DDIMScheduler()
            scheduler.set_timesteps(args.inference_steps)
            if seed is not None:
                torch.manual_seed(seed)
            x = torch.randn(1, ours.PRED_HORIZON, common.ACTION_DIM)
            for t in scheduler.timesteps:
                x = scheduler.step(noise(x, t, cond), t, x).prev_sample
            return x

    times = []
    for _ in range(a.repeats):
        start = time.perf_counter()
        chunk()
        times.append(time.perf_counter() - start)
    mode, a.mode = a.mode, "plain"
    reference = chunk(seed=1)
    a.mode = mode
    differs = float((chunk(seed=1) - reference).abs().max())
    print(f"ours, {a.task}, {a.obs} mode, {a.mode}, {a.threads} intra-op threads: chunk in contact "
          f"{1000 * statistics.median(times[1:]):.1f} ms (median of {a.repeats - 1}); w_torque {float(cond['w_torque']):.3f}; "
          f"max |chunk - plain chunk| {differs:.1e}")


if __name__ == "__main__":
    main()
