"""Probe: where is the bottle when a bottle episode ends? Evaluate a checkpoint on the same 50 episodes as
--eval-only (--seed) and, for each way an episode ended, count whether the bottle stood over the right plate,
over the wrong one or neither, and how high it hung above the plate (on it: under 1 cm; at carrying height:
about 10 cm). It tells a policy that never lowers the bottle from one that sets it down and never lets go.

    python results/probes/bottle_ends.py vision_only runs/bottle/vision_only-state-seed0/ckpt.pt
    python results/probes/bottle_ends.py gating runs/bottle/gating-state-seed0/ckpt.pt --episodes 50
"""
import argparse
import collections
import os
import sys
import types

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import numpy as np  # noqa: E402
import torch  # noqa: E402

import benchmark  # noqa: E402
import common  # noqa: E402
import sim_tasks  # noqa: E402

PLATE_RADIUS = 0.075  # m: the success test's distance from a plate's centre


def where(env, hidden):
    """(over which plate, height of the bottle's base above the plates' top) for the bottle now."""
    pos, _ = env.bottle_state()
    gaps = {heavy: np.linalg.norm(pos[:2] - env.plate_xy(heavy)) for heavy in (False, True)}
    near = min(gaps, key=gaps.get)
    over = "neither plate" if gaps[near] >= PLATE_RADIUS else "the right plate" if near == (hidden > 0.3) else "the wrong plate"
    return over, pos[2] - sim_tasks.BOTTLE_H / 2 - sim_tasks.PLATE_TOP


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("method", choices=["vision_only", "concat", "gating", "aux_torque", "moe", "ours"])
    p.add_argument("ckpt")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="the evaluation's seed, as the scripts' --seed")
    args = p.parse_args()
    torch.set_num_threads(1)
    module, policy, state = benchmark.load_policy(args.ckpt, dict(method=args.method, task="bottle"))
    ends = []  # (over, height) of each episode, noted by the environment's last step
    make_env = sim_tasks.make_env

    def make_noting_env(*a, **k):
        env = make_env(*a, **k)
        step = env.step

        def step_and_note(action):
            out = step(action)
            if out[2] or out[3]:  # terminated or truncated: the episode ends here
                ends.append(where(env, env.hidden))
            return out
        env.step = step_and_note
        return env
    sim_tasks.make_env = make_noting_env
    common.seed_everything(args.seed)  # as the scripts seed the sampler before they evaluate
    actor = module.make_actor(policy, types.SimpleNamespace(inference_steps=10, sampler="ddim"), torch.device("cpu"))
    evaluation = sim_tasks.evaluate(actor, "bottle", args.episodes, args.seed, state["config"]["obs_horizon"], progress=False)
    print(f"{args.method} {args.ckpt}: {evaluation['outcomes']}")
    table = collections.defaultdict(list)
    for episode, (over, height) in zip(evaluation["per_episode"], ends):
        table[(episode["outcome"], over)].append(height)
    for (outcome, over), heights in sorted(table.items()):
        low = sum(h < 0.01 for h in heights)
        print(f"{outcome:12s} over {over:16s} {len(heights):3d}  on the plate (under 1 cm) {low:3d}, "
              f"higher {len(heights) - low:3d} (median {100 * np.median(heights):.1f} cm)")


if __name__ == "__main__":
    main()
