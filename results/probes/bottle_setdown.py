"""Probe: can a policy that acts in 8-step chunks set the bottle down without tripping the collision reflex when
it misjudges the plate's height? Method-agnostic: a scripted policy, no learned weights.

The policy is sim_audit.ChunkedSetDown: the audit's chunked bottle expert (it weighs the bottle from the torque
at chunk starts) that sees the gap under the bottle `bias` metres too large (> 0: the plate further away than it
is) and lowers by the expert's law on that; with feel on it also lets go where, at a chunk start, the torque has
moved by more than the bottle's contact threshold (1.5 Nm) from its reading as the lowering began. Each row: the
episodes' outcomes, and the largest max_j |tau_j| / reflex threshold_j each episode's observed torque reached
(median, max); the reflex itself trips on the 200 Hz estimate, which can pass the threshold between two observed
samples.

    python results/probes/bottle_setdown.py                     # 20 episodes a bias, feel off and on
    python results/probes/bottle_setdown.py --slow-zone 0.02 --slowest 0.002 --feel on   # version 9's lowering
    python results/probes/bottle_setdown.py --dataset data/bottle.npz   # the demonstrations' set-down torques

`--dataset` reads a bottle dataset instead: per bottle mass, around the first step labelled "let go" (the
gripper's command turning from closed to open after the carry; the late hand presses on from there), the
median and 90th percentile of max_j |tau_j| (each step's newest sample), the share of episodes over the
bottle's 1.5 Nm contact threshold, and the largest max_j |tau_j| / reflex threshold_j over steps -4 to +8 (its
median, 90th percentile and max over the episodes).
"""
import argparse
import collections
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import numpy as np  # noqa: E402

import sim_audit  # noqa: E402
import sim_tasks  # noqa: E402


def run(env, bias, feel, seeds):
    """-> (outcomes Counter, each episode's peak of max_j |tau_j| / reflex threshold_j)."""
    outcomes, peaks = collections.Counter(), []
    for s in seeds:
        steps, info = sim_audit.run_episode(env, sim_audit.ChunkedSetDown(env, bias, feel), s)
        outcomes[info["outcome"] if info["outcome"] != "reflex" else f"reflex: {info['reflex_cause']}"] += 1
        peaks.append(max(float((np.abs(st["torque"][-1]) / sim_tasks.REFLEX_THRESHOLD).max()) for st in steps))
    return outcomes, peaks


def dataset_stats(path, before=4, after=9):
    z = np.load(path)
    ends = z["episode_ends"]
    rel = np.arange(-before, after)
    print(f"{path}: steps from the first 'let go' label {rel.tolist()}")
    for mass in np.unique(z["hidden"]):
        peak, ratio = [], []
        for e in np.flatnonzero(z["hidden"] == mass):
            a, b = (ends[e - 1] if e else 0), ends[e]
            tau = np.abs(z["torque"][a:b, -1, :])  # (T, 7), each step's newest sample
            let_go = np.flatnonzero(z["action"][a:b, 6] > 0)[-1] + 1  # after the last closed step
            idx = let_go + rel
            ok, at = (idx >= 0) & (idx < b - a), np.clip(idx, 0, b - a - 1)  # steps outside the episode: NaN
            peak.append(np.where(ok, tau[at].max(axis=1), np.nan))
            ratio.append(np.nanmax(np.where(ok, (tau / sim_tasks.REFLEX_THRESHOLD)[at].max(axis=1), np.nan)))
        peak, row = np.array(peak), lambda values: " ".join(f"{v:5.2f}" for v in values)
        print(f"mass {mass:.2f} kg, {len(peak)} episodes")
        print("  median max_j |tau_j|  ", row(np.nanmedian(peak, axis=0)))
        print("  90th percentile       ", row(np.nanpercentile(peak, 90, axis=0)))
        threshold = sim_tasks.TASKS["bottle"]["contact_threshold"]
        print(f"  share over {threshold} Nm     ", row(np.nanmean(peak > threshold, axis=0)))
        print(f"  of the reflex threshold, the episode's largest: median {np.median(ratio):.2f}, "
              f"90th percentile {np.percentile(ratio, 90):.2f}, max {max(ratio):.2f}")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes (seed 0's) a row")
    p.add_argument("--biases", type=float, nargs="+", default=[-0.01, 0.0, 0.005, 0.01, 0.015, 0.02, 0.03], help="m")
    p.add_argument("--feel", choices=("both", "off", "on"), default="both")
    p.add_argument("--slow-zone", type=float, default=sim_tasks.SET_DOWN_SLOW, help="m: the lowering is 0.4 (gap - this) "
                   "a step (sim_tasks.SET_DOWN_SLOW; version 7, kept: 0.002; versions 8 and 9, tried: 0.02)")
    p.add_argument("--slowest", type=float, default=sim_tasks.LATE_LOWER, help="m a step: at least this "
                   "(sim_tasks.LATE_LOWER; version 7 and 9: 0.002; version 8: 0.001)")
    p.add_argument("--dataset", help="a bottle dataset (.npz): its set-down torques instead")
    args = p.parse_args()
    if args.dataset:
        return dataset_stats(args.dataset)
    sim_tasks.SET_DOWN_SLOW, sim_tasks.LATE_LOWER = args.slow_zone, args.slowest  # what BottleExpert.lower reads
    env = sim_tasks.make_env("bottle", 16)  # the policy never looks at the cameras
    seeds = [sim_tasks.eval_seed(0, i) for i in range(args.episodes)]
    print(f"lowering: SET_DOWN_SLOW {sim_tasks.SET_DOWN_SLOW} m, LATE_LOWER {sim_tasks.LATE_LOWER} m a step; "
          f"{args.episodes} episodes a row")
    for feel in {"both": (False, True), "off": (False,), "on": (True,)}[args.feel]:
        for bias in args.biases:
            outcomes, peaks = run(env, bias, feel, seeds)
            print(f"feel {'on ' if feel else 'off'} bias {bias * 1000:+5.1f} mm: {dict(sorted(outcomes.items()))}  "
                  f"peak median {np.median(peaks):.2f}, max {max(peaks):.2f}", flush=True)
    env.close()


if __name__ == "__main__":
    main()
