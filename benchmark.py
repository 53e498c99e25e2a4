"""Benchmarks of the method scripts.

    python benchmark.py --speed            # training steps/s and action-chunk latency per method
"""
import argparse
import importlib
import statistics
import time

import torch

import common
import sim_tasks

METHODS = ["vision_only", "concat", "gating"]


def fake_batch(batch_size, pred_horizon=16, obs_horizon=2, image_size=64):
    """Random inputs of the dataset's shapes (speed does not depend on their values)."""
    return {"agentview_image": torch.randint(0, 255, (batch_size, obs_horizon, 3, image_size, image_size), dtype=torch.uint8),
            "wrist_image": torch.randint(0, 255, (batch_size, obs_horizon, 3, image_size, image_size), dtype=torch.uint8),
            "joint_pos": torch.randn(batch_size, obs_horizon, 8), "torque": 3 * torch.randn(batch_size, obs_horizon, 10, 7),
            "action": torch.randn(batch_size, pred_horizon, 7).clamp(-1, 1),
            "future_torque": torch.randn(batch_size, pred_horizon, 7)}


def speed(methods, task, device, repeats, train_steps):
    print(f"{'method':14s} {'train steps/s':>14s} {'chunk latency (ms)':>19s}   (medians, on {device})")
    rows = {}
    for name in methods:
        module = importlib.import_module(name)
        args = module.parse_args(["--task", task, "--device", str(device)])
        torch.manual_seed(0)
        policy = module.Policy(common.Normalizer(), args).to(device)
        optimizer = common.make_optimizer(policy.parameters())
        batch = {k: v.to(device) for k, v in fake_batch(args.batch_size).items()}
        step_times = []
        for i in range(train_steps + 1):
            start = time.perf_counter()
            loss = policy.compute_loss(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if device.type == "cuda":
                torch.cuda.synchronize()
            if i:  # the first step warms up
                step_times.append(time.perf_counter() - start)
        policy.eval()
        obs = {k: v[:1] for k, v in fake_batch(1).items() if k not in ("action", "future_torque")}
        obs = {k: v.to(device) for k, v in obs.items()}
        latencies = []
        for i in range(repeats + 1):
            start = time.perf_counter()
            policy.predict_action(obs, args.inference_steps, args.sampler)
            if device.type == "cuda":
                torch.cuda.synchronize()
            if i:
                latencies.append(time.perf_counter() - start)
        rows[name] = (1 / statistics.median(step_times), 1000 * statistics.median(latencies))
        print(f"{name:14s} {rows[name][0]:14.2f} {rows[name][1]:19.1f}   (batch {args.batch_size}, "
              f"{args.sampler} {args.inference_steps} steps)", flush=True)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--speed", action="store_true", help="measure training and acting speed")
    p.add_argument("--methods", nargs="+", default=METHODS, help="which method scripts")
    p.add_argument("--task", default="lid", choices=list(sim_tasks.TASKS))
    p.add_argument("--device", default="auto", help="cpu, cuda or auto")
    p.add_argument("--repeats", type=int, default=7, help="timed action-chunk predictions per method")
    p.add_argument("--train-steps", type=int, default=5, help="timed training steps per method")
    args = p.parse_args(argv)
    if not args.speed:
        p.error("say what to run: --speed")
    speed(args.methods, args.task, common.resolve_device(args.device), args.repeats, args.train_steps)


if __name__ == "__main__":
    main()
