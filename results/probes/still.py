"""Probe: what tells a policy that the twist has reached its stop, when it reads no torque? Evaluate a checkpoint
with the motion between its observed steps taken out of its inputs: the older steps of the observation window
(obs_horizon 2: the step before) are given the newest step's joint positions (the 7 joints and the opening;
`--still joints`), its two camera images (`--still images`), or both (`--still both`). The policy still sees where
the arm and the handle are, not whether they moved in the last step. At the stop the wrist stalls against the lid
while the commands twist on, which both the joints and the wrist camera show. The same 50 episodes as --eval-only
(--seed), at one thread; it prints how far they got and how they ended.

The change is out of the training's distribution everywhere (in free space too), so read it by where the failures
move: more episodes twisting past the stop or lifting early, with the grasps kept, say the policy read the stop from
that input's motion.

    python results/probes/still.py vision_only runs/lid/vision_only-16k-v6/ckpt.pt --still joints [--seed 1]
    python results/probes/still.py gating runs/connector/gating-16k-v4/ckpt.pt --task connector --still both

(On the connector the wrist stalls in the same way against the plug's sleeve at its stop.)
"""
import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import torch  # noqa: E402

import benchmark  # noqa: E402
import common  # noqa: E402
import sim_tasks  # noqa: E402

STILL = dict(joints=("joint_pos",), images=common.SCENE_KEYS["image"], both=("joint_pos",) + common.SCENE_KEYS["image"])


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("method", help="a method's name, as benchmark.load_policy reads it")
    p.add_argument("ckpt")
    p.add_argument("--still", required=True, choices=list(STILL), help="the input whose older steps repeat the newest")
    p.add_argument("--task", default="lid", choices=list(sim_tasks.TASKS))
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="the evaluation's seed, as the scripts' --seed")
    args = p.parse_args()
    torch.set_num_threads(1)
    module, policy, state = benchmark.load_policy(args.ckpt, dict(method=args.method, task=args.task))
    actor = benchmark.eval_actor(module, policy)
    keys = STILL[args.still]

    def still_actor(window):  # a list of raw observations, oldest first; the newest's keys copied into the older
        newest = window[-1]
        return actor([dict(obs, **{k: newest[k] for k in keys}) for obs in window[:-1]] + [newest])

    common.seed_everything(args.seed)  # as the scripts seed the sampler before they evaluate
    evaluation = sim_tasks.evaluate(still_actor, args.task, args.episodes, args.seed, state["config"]["obs_horizon"],
                                    progress=False)
    episodes, stages = evaluation["per_episode"], sim_tasks.FUNNEL[args.task]
    reached, ended = benchmark.funnel_counts(episodes, stages)  # reached: stages[1:], "touched" to "success"
    print(f"{args.method} {args.ckpt}, {args.still} held still: success {reached[-1]}/{len(episodes)}; "
          f"reached {dict(zip(stages[1:-1], reached[:-1]))}; ended {ended}")


if __name__ == "__main__":
    main()
