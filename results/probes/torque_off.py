"""Probe: does a torque-reading policy decide by the torque? Evaluate a checkpoint with its contact flag phi
held at 0 in every step (gating.py: the learned f_star in place of the torque feature; ours.py: w_torque = 0),
on the same 50 episodes as --eval-only (--seed), and print how the episodes ended. With --mean-torque phi keeps its
real value and the torque encoder reads a blank: z-score 0, each joint's mean over the training data (free
space and contact pooled), constant over the history; ours's w_torque is then computed from that blank too.
With --w-torque X (ours) phi and the torque keep their values and w_torque is held at X where phi = 1: 1 runs
the torque expert alone in contact.

    python results/probes/torque_off.py gating runs/lid/gating-state-seed0/ckpt.pt [--task lid] [--episodes 50]
    python results/probes/torque_off.py ours runs/lid/ours-state-seed0/ckpt.pt --mean-torque
    python results/probes/torque_off.py ours-expert-loss runs/lid/ours-expert-loss-state-seed0/ckpt.pt --w-torque 1
"""
import argparse
import os
import statistics
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import torch  # noqa: E402

import benchmark  # noqa: E402
import common  # noqa: E402
import sim_tasks  # noqa: E402


def switch_off(policy, mean_torque=False):
    """Phi held at 0 in every step, or (mean_torque) phi kept and the torque encoder reading a blank."""
    if mean_torque:  # phi reads the raw torque in encode; the encoder its z-score, here 0: the data's mean
        normalize = policy.normalizer.normalize
        policy.normalizer.normalize = lambda key, x: torch.zeros_like(x) if key == "torque" else normalize(key, x)
    else:
        policy.contact_threshold = float("inf")  # phi = 1[max_j |tau_j| > threshold] is 0 everywhere


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("method", choices=["gating", "ours", "ours-expert-loss"])
    p.add_argument("ckpt")
    p.add_argument("--task", default="lid", choices=list(sim_tasks.TASKS))
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="the evaluation's seed, as the scripts' --seed")
    p.add_argument("--mean-torque", action="store_true", help="keep phi; the torque encoder reads the data's mean torque")
    p.add_argument("--w-torque", type=float, default=None, help="ours: keep phi and the torque; w_torque = X where phi = 1")
    args = p.parse_args()
    if args.w_torque is not None and (args.mean_torque or args.method == "gating"):
        p.error("--w-torque is ours's, and alone")
    torch.set_num_threads(1)
    module, policy, state = benchmark.load_policy(args.ckpt, dict(method=args.method, task=args.task))
    config = state["config"]
    if args.w_torque is not None:  # w_torque = phi * X in place of phi * softplus(w_scale)
        encode = policy.encode

        def encode_held(obs):
            cond, shown = encode(obs)
            cond["w_torque"] = cond["phi"] * args.w_torque
            return cond, dict(shown, w_torque=cond["w_torque"])
        policy.encode = encode_held
    else:
        switch_off(policy, args.mean_torque)
    common.seed_everything(args.seed)  # as the scripts seed the sampler before they evaluate
    actor = benchmark.eval_actor(module, policy)
    evaluation = sim_tasks.evaluate(actor, args.task, args.episodes, args.seed, config["obs_horizon"], progress=False)
    probe = ("the mean torque read, phi kept" if args.mean_torque else
             f"w_torque held at {args.w_torque} in contact" if args.w_torque is not None else "torque switched off")
    print(f"{args.method} {args.ckpt}, {probe}: {evaluation['outcomes']}")
    shown = [s for e in evaluation["per_episode"] for s in zip(e["shown"]["phi"], e["shown"].get("w_torque", []))]
    if shown and any(phi for phi, _ in shown):  # ours: how far the blank moved w_torque where phi = 1
        print(f"median w_torque over the phi = 1 steps: {statistics.median(w for phi, w in shown if phi):.4f}")


if __name__ == "__main__":
    main()
