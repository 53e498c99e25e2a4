"""Probe: how a policy's own grasp of the lid's handle shapes its twist. Two readings, on the evaluation's episodes:

- its own episodes (the default): per episode, how far the hand's tool centre sits from the handle (horizontally,
  the median of its first 8 steps working the lid) against how the episode ended; and on the twisting steps (the
  last action twists, does not lift), the torque before the stop and at or after it: the share of steps where
  max_j |tau_j| passes the experts' FEEL_STOP, and which joint carries the largest. METHOD `expert` runs the
  scripted expert (no checkpoint): the demonstrations' grasp and torque.
- `--handover`: the scripted expert approaches and grasps, and the policy takes over at the expert's first twist
  step, so the twist, the stop and the lift are the policy's from the demonstrations' grasp (from version 5 on, half
  of them slipped off the handle's centre, sim_tasks.SLIP_FRACTION; version 4's were all centred). `--phi-off` and
  `--mean-torque` switch gating's torque off as `torque_off.py` does.
- `expert --expert-offset MM`: the scripted expert grasps MM off the handle's centre along its bar (towards one end,
  then the other, episode by episode; no slipped grasps on top): whether its stop by feel survives an off-centre
  grip. `--max-stop`: the expert feels the stop on max_j |tau_j|, simulator version 4's rule, instead of the wrist's
  |tau_7| (version 5's, sim_tasks.WRIST). `--chunked`: the expert decides the stop only at 8-step chunk starts, as the
  audit's chunk-deciding expert.

    python results/probes/grasp.py expert --episodes 20 [--expert-offset 8] [--max-stop] [--chunked]
    python results/probes/grasp.py gating runs/lid/gating-seed0/ckpt.pt
    python results/probes/grasp.py gating runs/lid/gating-seed0/ckpt.pt --handover [--phi-off | --mean-torque] [--seed 1]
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
import sim_audit  # noqa: E402
import sim_tasks  # noqa: E402
from torque_off import switch_off  # noqa: E402  (this folder: the script's own)

OFFSET_BINS = (0, 3, 6, 10, np.inf)  # mm
# the lid's visible state: the hand's pose (9 numbers), the handle's position (3), its heading on the table
# (cos, sin: the bar's direction), the handle from the hand (3)
HEADING, FROM_HAND = slice(12, 14), slice(14, 17)
BEFORE_STOP = -0.02  # rad: a twisting step counts as before the stop a degree or more short of it


def policy_actor(args):
    """The checkpoint's actor (DDIM 10, as --eval-only), its observation window and its executed chunk's lengths."""
    module, policy, state = benchmark.load_policy(args.ckpt, dict(method=args.method, task="lid"))
    if args.phi_off or args.mean_torque:
        switch_off(policy, args.mean_torque)
    act = benchmark.eval_actor(module, policy)
    return act, state["config"]["obs_horizon"], state["config"]["action_horizon"]


def run_episode(env, seed, act, horizon, chunk, handover, make_expert=sim_tasks.make_expert):
    """One episode: its steps (dicts: the hand's offset from the handle in mm, horizontally and along and across the
    handle's bar; loaded; past_stop; twisting; |tau_j| now) and how it ended."""
    obs, info = env.reset(seed=seed)
    expert = make_expert(env) if act is None or handover else None
    window, queue, last, steps = [obs] * horizon, [], None, []
    while True:
        if expert is not None:
            action = expert(obs)
            if act is not None and expert.acting == "twist":  # the expert's first twist: the policy takes over
                expert = None
        if expert is None:
            if not queue:
                queue = list(act(window)[0][:chunk])
            action = queue.pop(0)
        offset = 1000 * obs["object_state"][FROM_HAND]  # mm: robomimic's gripper-to-object
        heading = obs["object_state"][HEADING] / np.linalg.norm(obs["object_state"][HEADING])
        steps.append(dict(offset=np.hypot(offset[0], offset[1]), along=abs(offset[:2] @ heading),
                          across=abs(offset[0] * heading[1] - offset[1] * heading[0]), loaded=info["loaded"],
                          past_stop=info["past_stop"], tau=np.abs(obs["torque"][-1]),
                          # the action that led here turned the hand about z (index 5) and moved it under 4 mm up or down
                          twisting=last is not None and last[5] > 0.02 and abs(last[2]) < 0.004))
        last = np.asarray(action)
        obs, _, terminated, truncated, info = env.step(action)
        window = window[1:] + [obs]
        if terminated or truncated:
            return steps, info["reflex_cause"] or info["outcome"]


def shift_grasp(env, metres):
    """The expert's grasp goal moved `metres` along the handle's bar, towards the tab on even episodes, away on odd;
    the demonstrations' slipped grasps (sim_tasks.SLIP_FRACTION) switched off."""
    centre = env.grasp_pose
    env.slip_axis = lambda: np.zeros(3)

    def grasp_pose():
        pos, rot = centre()
        bar = env.data.body("lid").xmat.reshape(3, 3)[:, 0]  # the bar's direction (the lid's x axis)
        bar = np.r_[bar[:2], 0.0] / np.linalg.norm(bar[:2])
        return pos + (1 if env.episode % 2 == 0 else -1) * metres * bar, rot
    env.grasp_pose = grasp_pose


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("method", help="a method's name, or `expert` (no checkpoint)")
    p.add_argument("ckpt", nargs="?")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="the evaluation's seed, as the scripts' --seed")
    p.add_argument("--handover", action="store_true", help="the expert approaches and grasps, the policy twists on")
    p.add_argument("--phi-off", action="store_true", help="gating: phi held at 0")
    p.add_argument("--mean-torque", action="store_true", help="gating: the torque encoder reads the data's mean")
    p.add_argument("--expert-offset", type=float, default=0.0, help="expert: grasp this many mm along the bar off centre")
    p.add_argument("--max-stop", action="store_true", help="expert: feel the stop on max_j |tau_j| (version 4)")
    p.add_argument("--chunked", action="store_true", help="expert: decide the stop at 8-step chunk starts only")
    args = p.parse_args()
    if (args.method == "expert") != (args.ckpt is None):
        p.error("a checkpoint for a method, none for the expert")
    if args.handover and args.method == "expert":
        p.error("--handover hands the expert's grasp to a policy")
    if (args.phi_off or args.mean_torque) and args.method != "gating":
        p.error("--phi-off and --mean-torque are gating's")
    if (args.expert_offset or args.max_stop or args.chunked) and args.method != "expert":
        p.error("--expert-offset, --max-stop and --chunked change the expert")

    def make_expert(env):
        expert = sim_audit.ChunkedTwistExpert(env, "torque") if args.chunked else sim_tasks.make_expert(env)
        if args.max_stop:  # version 4's stop: felt on the largest joint torque
            expert.felt = lambda torque: np.abs(torque).max(axis=-1)
        return expert
    torch.set_num_threads(1)
    act, horizon, chunk = policy_actor(args) if args.ckpt else (None, 1, None)
    common.seed_everything(args.seed)  # as the scripts seed the sampler before they evaluate
    env = sim_tasks.make_env("lid")
    if args.expert_offset:
        shift_grasp(env, args.expert_offset / 1000)
    episodes = [run_episode(env, sim_tasks.eval_seed(args.seed, i), act, horizon, chunk, args.handover,
                            make_expert)
                for i in range(args.episodes)]
    env.close()
    ends = [end for _, end in episodes]
    flags = [f"grasping {args.expert_offset:g} mm off"] * bool(args.expert_offset) + [
        name for name in ("max_stop", "chunked", "handover", "phi_off", "mean_torque") if getattr(args, name)]
    print(f"{args.method} {args.ckpt or ''}{''.join(' ' + f.replace('_', '-') for f in flags)}: "
          f"success {ends.count('success')}/{len(ends)}; "
          + ", ".join(f"{e} {ends.count(e)}" for e in sorted(set(ends)) if e != "success"))
    # the grasp: an episode's first 8 steps working the lid, their median offset (none: it never worked the lid)
    grasps = [[s for s in steps if s["loaded"]][:8] for steps, _ in episodes]
    grasp = [np.median([s["offset"] for s in g]) if g else np.nan for g in grasps]
    print("  the hand's offset from the handle as it starts to work the lid (first 8 loaded steps, median), how those"
          " episodes ended, and their twisting steps before the stop with max_j |tau_j| above FEEL_STOP:")
    for lo, hi in zip(OFFSET_BINS[:-1], OFFSET_BINS[1:]):
        inside = [i for i, g in enumerate(grasp) if lo <= g < hi]
        endings = [ends[i] for i in inside]
        peaks = [s["tau"].max() for i in inside for s in episodes[i][0]
                 if s["loaded"] and s["twisting"] and s["past_stop"] < BEFORE_STOP]
        print(f"    {lo}-{hi} mm: {len(inside)} episodes, {endings.count('success')} successes"
              + "".join(f", {e} {endings.count(e)}" for e in sorted(set(endings)) if e != "success")
              + (f"; above FEEL_STOP in {np.mean(np.array(peaks) > sim_tasks.FEEL_STOP):.0%} of {len(peaks)} steps" if peaks else ""))
    print(f"    never worked the lid: {int(np.isnan(grasp).sum())}")
    split = np.array([np.median([(s["along"], s["across"]) for s in g], axis=0) for g in grasps if g])
    if len(split):
        print(f"  the offset along the handle's bar, median / 90th percentile over the episodes: {np.median(split[:, 0]):.1f} / "
              f"{np.quantile(split[:, 0], 0.9):.1f} mm; across it {np.median(split[:, 1]):.1f} / {np.quantile(split[:, 1], 0.9):.1f} mm")
    # the torque on the twisting steps, before the stop and at or after it
    for name, where in (("before the stop", lambda past: past < BEFORE_STOP), ("at or after it", lambda past: past >= 0)):
        tau = np.array([s["tau"] for steps, _ in episodes for s in steps
                        if s["loaded"] and s["twisting"] and where(s["past_stop"])]).reshape(-1, 7)
        if len(tau) == 0:
            print(f"  twisting {name}: no steps")
            continue
        peak = tau.max(axis=1)
        print(f"  twisting {name}: {len(peak)} steps, max_j |tau_j| median {np.median(peak):.1f} Nm, 90th percentile "
              f"{np.quantile(peak, 0.9):.1f}, above FEEL_STOP ({sim_tasks.FEEL_STOP} Nm) {np.mean(peak > sim_tasks.FEEL_STOP):.1%}; "
              f"the largest on joints 1-7: {np.bincount(tau.argmax(axis=1), minlength=7).tolist()}")


if __name__ == "__main__":
    main()
