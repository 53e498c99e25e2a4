"""Probe: which part of the visible state (--obs state) tells the bottle's mass while the hand holds it still?

The audit's column (g) reads the bottle's mass from the visible state alone at 100% (the joints: 57.5%).
This probe runs the bottle expert on 20 demonstration seeds and, on the steps where it weighs the bottle,
scores sim_audit's held-out logistic reader on each group of the state's numbers (and on their last step's
motion), then prints each group's mean for the full and the empty bottle.

    python results/probes/state_bottle_mass.py
"""
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import numpy as np  # noqa: E402

import sim_audit  # noqa: E402
import sim_tasks  # noqa: E402

GROUPS = dict(hand_position=slice(0, 3), hand_orientation=slice(3, 9), bottle_position=slice(9, 12), bottle_axis=slice(12, 15),
              plates=slice(15, 19), bottle_from_hand=slice(19, 22))  # ArmEnv.object_state's layout on the bottle


def main(episodes=20):
    env = sim_tasks.make_env("bottle", 16)
    runs = [sim_audit.run_episode(env, sim_tasks.make_expert(env), sim_tasks.demo_seed(0, i)) for i in range(episodes)]
    steps = [s for run, _ in runs for s in run]
    episode = np.concatenate([np.full(len(run), i) for i, (run, _) in enumerate(runs)])
    weighing = np.array([s["acting"] == "weigh" for s in steps])
    full = np.array([s["hidden"] > 0.3 for s in steps])
    state, motion = np.array([s["object_state"] for s in steps]), np.array([s["state_motion"] for s in steps])
    print(f"{'group':18s} {'reads the mass (state)':>22s} {'(motion)':>9s}   mean while weighing: full / empty")
    for name, group in GROUPS.items():
        read = [sim_audit.blind_reader_accuracy(x[weighing][:, group], full[weighing], episode[weighing]) for x in (state, motion)]
        held = state[weighing][:, group]
        print(f"{name:18s} {read[0]:22.1%} {read[1]:9.1%}   {held[full[weighing]].mean(0).round(4)} / {held[~full[weighing]].mean(0).round(4)}")


if __name__ == "__main__":
    main()
