"""Probe: how far past its stop the late hand (sim_tasks.LATE_FRACTION, LATE_STEPS) turns the lid and the
plug, and whether the demonstrations still succeed.

Runs each twisting task's expert on 60 demonstration seeds and prints, per number of late steps (0: the hand
followed the expert), the episodes, their outcomes and how far past the stop the mechanism turned at most.

    python results/probes/late_hand.py
"""
import collections
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import numpy as np  # noqa: E402

import sim_audit  # noqa: E402
import sim_tasks  # noqa: E402


def main(episodes=60):
    for task in ("lid", "connector"):
        env = sim_tasks.make_env(task, 16)  # the expert never looks at the cameras
        expert = sim_tasks.make_expert(env)
        by_late = collections.defaultdict(list)
        for i in range(episodes):
            steps, info = sim_audit.run_episode(env, expert, sim_tasks.demo_seed(0, i))
            by_late[expert.late].append((info["outcome"], max(s["past_stop"] for s in steps)))
        env.close()
        print(f"{task}: {episodes} demonstration seeds")
        for late, runs in sorted(by_late.items()):
            past = np.degrees([p for _, p in runs])
            outcomes = dict(collections.Counter(o for o, _ in runs))
            print(f"  {late} steps late: {len(runs):2d} episodes {outcomes}, past the stop at most {past.max():.1f} deg "
                  f"(mean {past.mean():.1f})")


if __name__ == "__main__":
    main()
