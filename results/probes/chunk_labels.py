"""Probe: where a demonstration's own labels carry the hand when a policy runs them as a chunk, without looking.

A policy executes 8 actions of each sampled chunk open-loop. This runs the lid's scripted expert on the
demonstrations' episodes (data seed 0) and, for every step of the approach within a chunk of the close (the first
step that closes the hand), adds the labels' moves from that step to the close to the hand's command there: where
the labels alone would have put the hand's command at the close. Printed against the handle's centre along its bar
(the way a slipped grasp lands off it, sim_tasks.SLIP_FRACTION), for each demonstration its worst such step, split
into slipped and centred demonstrations; beside it, where the hand's own command was at the close, and for the
slipped how many of the worst chunks end on the far side of the centre from the slip. Seeds 0..N-1 are the
demonstrations' own while the expert fails none (data/lid.npz's meta: expert_failures).

    python results/probes/chunk_labels.py [--episodes 150]
"""
import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import numpy as np  # noqa: E402

import sim_tasks  # noqa: E402
from sim_audit import CHUNK  # noqa: E402  (the 8 actions a policy runs from each sampled chunk)


def demonstration(env, expert, seed):
    """-> (slip in m, the hand's command along the bar at the close, the worst chunk of labels' along the bar), from the
    handle's centre; None if the expert never closed."""
    obs, _ = env.reset(seed=seed)
    commands, labels = [], []
    while True:
        hand = expert(obs)
        if expert.acting == "close":
            centre, bar = env.grasp_pose()[0], env.slip_axis()
            ends = [(c + np.sum(labels[t:], axis=0) - centre) @ bar for t, c in enumerate(commands) if t >= len(commands) - CHUNK]
            return expert.slip, (env.target_pos - centre) @ bar, max(ends, key=abs)
        commands.append(env.target_pos.copy())
        labels.append(expert.label[:3])
        obs, _, terminated, truncated, _ = env.step(hand)
        if terminated or truncated:
            return None


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=150)
    args = parser.parse_args()
    env = sim_tasks.make_env("lid", 16)
    expert = sim_tasks.make_expert(env)
    rows = [demonstration(env, expert, sim_tasks.demo_seed(0, i)) for i in range(args.episodes)]
    rows = np.array([r for r in rows if r is not None]) * 1000
    print(f"simulator version {sim_tasks.SIM_VERSIONS['lid']}, {len(rows)} demonstrations (mm from the handle's centre, along its bar):")
    for name, m in (("slipped", rows[:, 0] != 0), ("centred", rows[:, 0] == 0)):
        if m.any():
            hand, worst = np.abs(rows[m, 1]), np.abs(rows[m, 2])
            far = (np.sign(rows[m, 2]) == -np.sign(rows[m, 0])).sum() if name == "slipped" else 0
            print(f"  {name} ({m.sum()}): the hand's command closed at median {np.median(hand):.1f}, max {hand.max():.1f};"
                  f" a chunk of its labels ends at median {np.median(worst):.1f}, 90th percentile"
                  f" {np.percentile(worst, 90):.1f}, max {worst.max():.1f}" + (f"; past the centre in {far}" if far else ""))


if __name__ == "__main__":
    main()
