"""Probe: where is the bottle when a bottle episode ends? Evaluate a checkpoint on the same 50 episodes as
--eval-only (--seed) and, for each way an episode ended, count whether the bottle stood over the right plate,
over the wrong one or neither, how high its base was above the plates' top (on a plate: under 1 cm; carried:
about 10 cm), and for those on a plate whether the hand still closed on it or touched it. It tells a policy
that never lowers the bottle from one that sets it down and does not let go. `--details` adds a line per failed
episode with the success test's terms at its last step: the gripper command, whether the hand touches the bottle,
the bottle's speed and tilt, the hand's height above the bottle's top (the test wants 3 cm), and the bottle's mass.

    python results/probes/bottle_ends.py vision_only runs/bottle/vision_only-state-seed0/ckpt.pt
    python results/probes/bottle_ends.py gating runs/bottle/gating-state-seed0/ckpt.pt --seed 1 --details
"""
import argparse
import collections
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import numpy as np  # noqa: E402
import torch  # noqa: E402

import benchmark  # noqa: E402
import common  # noqa: E402
import sim_tasks  # noqa: E402


def where(env):
    """The bottle now: (over which plate, its base's height above the plates' top, the hand holds it)."""
    pos, _ = env.bottle_state()
    gaps = {plate: np.linalg.norm(pos[:2] - env.data.body(plate).xpos[:2]) for plate in ("red_plate", "blue_plate")}
    near = min(gaps, key=gaps.get)
    if gaps[near] >= sim_tasks.PLATE_R:  # as the success test reads "on a plate"
        over = "neither plate"
    elif near == env.right_plate():
        over = "the right plate"
    else:
        over = "the wrong plate"
    holding = env.gripper_cmd > 0 or env.touching_object()  # the hand closed, or still on the bottle
    return over, pos[2] - sim_tasks.BOTTLE_H / 2 - sim_tasks.PLATE_TOP, holding


def success_terms(env):
    """The success test's terms now (BottleTask._outcome): a one-line summary."""
    pos, upright = env.bottle_state()
    speed = env.bottle_speed()
    clear = env.tcp_pos()[2] - pos[2] - sim_tasks.BOTTLE_H / 2
    return (f"gripper {env.gripper_cmd:+.1f}, touching {env.touching_object()!s:5s}, speed {speed:.3f} m/s, tilt "
            f"{np.degrees(np.arccos(np.clip(upright, -1, 1))):4.1f} deg, hand {1000 * clear:5.1f} mm above the top, "
            f"{'full' if env.hidden > 0.3 else 'empty'}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("method", choices=list(benchmark.RUNS))
    p.add_argument("ckpt")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="the evaluation's seed, as the scripts' --seed")
    p.add_argument("--details", action="store_true", help="a line per failed episode: the success test's terms")
    args = p.parse_args()
    torch.set_num_threads(1)
    module, policy, state = benchmark.load_policy(args.ckpt, dict(method=args.method, task="bottle"))
    ends = []  # where(env) at each episode's last step
    make_env = sim_tasks.make_env

    def make_noting_env(*a, **k):
        env = make_env(*a, **k)
        step = env.step

        def step_and_note(action):
            out = step(action)
            if out[2] or out[3]:  # terminated or truncated: the episode ends here
                ends.append((where(env), success_terms(env)))
            return out
        env.step = step_and_note
        return env
    sim_tasks.make_env = make_noting_env
    common.seed_everything(args.seed)  # as the scripts seed the sampler before they evaluate
    actor = benchmark.eval_actor(module, policy)
    evaluation = sim_tasks.evaluate(actor, "bottle", args.episodes, args.seed, state["config"]["obs_horizon"], progress=False)
    print(f"{args.method} {args.ckpt}: {evaluation['outcomes']}")
    assert len(ends) == len(evaluation["per_episode"]), "one end per episode"
    table = collections.defaultdict(list)
    for i, (episode, (end, terms)) in enumerate(zip(evaluation["per_episode"], ends)):
        outcome = episode["outcome"] + (f" ({episode['reflex_cause']})" if episode["reflex_cause"] else "")
        table[(outcome, end[0])].append(end[1:])
        if args.details and episode["outcome"] != "success":
            print(f"episode {i:2d} {outcome:26s} over {end[0]:16s} {terms}")
    for (outcome, over), rows in sorted(table.items()):
        low = [holding for height, holding in rows if height < 0.01]  # standing on (or sunk into) a plate
        high = [height for height, _ in rows if height >= 0.01]
        print(f"{outcome:28s} over {over:16s} {len(rows):3d}:  under 1 cm {len(low):3d} (the hand holding it "
              f"{sum(low):3d}), higher {len(high):3d}" + (f" (median {100 * np.median(high):.1f} cm)" if high else ""))


if __name__ == "__main__":
    main()
