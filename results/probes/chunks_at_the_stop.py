"""Probe: what a policy does chunk by chunk once its twist reaches the stop. For each episode it prints, at
every chunk start from a few degrees before the stop on, how far past the stop the lid is, the largest
joint torque, phi, and the twist (rad) of each of the 8 actions the chunk will execute; with --lift, also the chunk's
summed commanded upward motion (m), which shows where a policy lifts before the stop (--before 180: every chunk start).

    python results/probes/chunks_at_the_stop.py gating runs/lid/gating-state-seed0/ckpt.pt --episodes 0 1 2 3
"""
import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import numpy as np  # noqa: E402
import torch  # noqa: E402

import benchmark  # noqa: E402
import common  # noqa: E402
import sim_tasks  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("method")
    p.add_argument("ckpt")
    p.add_argument("--task", default="lid", choices=["lid", "connector"])
    p.add_argument("--episodes", type=int, nargs="+", default=[0, 1, 2, 3], help="evaluation episodes (indices)")
    p.add_argument("--before", type=float, default=float(np.degrees(0.3)),
                   help="print from this many degrees before the stop on (default: 0.3 rad, about 17)")
    p.add_argument("--lift", action="store_true", help="also print the chunk's summed upward motion (action z, m)")
    args = p.parse_args()
    torch.set_num_threads(1)
    module, policy, state = benchmark.load_policy(args.ckpt, dict(method=args.method, task=args.task))
    config = state["config"]
    act = benchmark.eval_actor(module, policy)
    common.seed_everything(0)
    env = sim_tasks.make_env(args.task)
    for i in args.episodes:
        obs, info = env.reset(seed=sim_tasks.eval_seed(0, i))
        window, done, t = [obs] * config["obs_horizon"], False, 0
        print(f"episode {i}: the stop at {np.degrees(info['hidden']):.0f} deg")
        while not done:
            actions, shown = act(window)
            if info["reached_stop"] or info["past_stop"] > -np.radians(args.before):
                twist = " ".join(f"{a:+.3f}" for a in actions[:8, 5])
                lift = f", lift {actions[:8, 2].sum():+.3f}" if args.lift else ""
                print(f"  step {t:3d}: {np.degrees(info['past_stop']):+6.1f} deg past the stop, max |tau| "
                      f"{np.abs(obs['torque'][-1]).max():4.1f} Nm, phi {shown.get('phi', '-')}, twist {twist}{lift}")
            for action in actions[:8]:
                obs, _, terminated, truncated, info = env.step(action)
                window, t = window[1:] + [obs], t + 1
                if terminated or truncated:
                    done = True
                    break
        print(f"  -> {info['outcome']}")
    env.close()


if __name__ == "__main__":
    main()
