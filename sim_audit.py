"""The world's audit (`python sim_tasks.py --audit`): each task must be solvable from torque by a
policy that acts in 8-step chunks, and not without it. Method-agnostic: scripted policies and signal
statistics only.

What this module defines, top to bottom:
- the chunked experts: each task's own expert (sim_tasks.py) for the approach and the grasp, with the
  hidden part decided only at chunk starts; `ChunkedTwistExpert` (the lid, the connector) and
  `ChunkedBottleExpert`, each also holding what the audit reads of its task (the cue, the steps where
  the expert decides by it, the blind rules to try, the blind policy's target), and `ChunkedSetDown`, the
  bottle's set down with a camera's error on the plate's height and the landing felt at chunk starts;
- `run_episode` and the two accuracies, `balanced_accuracy` and `blind_reader_accuracy`;
- `audit_task`, one task's row, and `AUDIT_TARGETS`, `audit_table`, `audit_misses`.
"""
import numpy as np

from sim_tasks import (FEEL_STOP, TASK_CLASSES, TASKS, BottleExpert, TwistExpert, demo_seed, eval_seed, make_env,
                       make_expert)

CHUNK = 8  # the learned policies execute action_horizon = 8 actions per decision


# --------------------------------------------------------------------------------------------
# The chunked experts
# --------------------------------------------------------------------------------------------
class Chunked:
    """The expert for the approach and the grasp; the hidden part decided only at chunk starts.

    rule "torque": from the torque history observed at a chunk start (the last CHUNK samples); the
    blind rules are each task's (below). Mixed in before a task's expert class."""
    late_hand = False  # deciding at chunk starts is late enough: no late hand on top

    def __init__(self, env, rule):
        super().__init__(env)
        self.rule = rule


class ChunkedTwistExpert(Chunked, TwistExpert):
    """The lid's and the connector's. Blind: ("twist", n) twists n steps."""
    # the cue (d) is the stop reached, while the hand twists and pauses; the expert decides while it twists
    HELD, DECIDING, BLIND_TARGET = ("twist", "pause"), ("twist",), "blind_policy"

    @staticmethod
    def cue(step):
        """Before the stop (False) against at or after it (True)."""
        return step["past_stop"] > 0

    def stop_twist(self, obs):
        if self.rule != "torque":
            return self.count >= self.rule[1]
        if self.env.steps % CHUNK == 0 and self.count > 0:  # the samples of this twist so far
            self.stopped = bool(self.felt(obs["torque"][-min(self.count, CHUNK):]).max() > FEEL_STOP)
        return self.count > 0 and self.stopped

    @classmethod
    def blind_rules(cls, env, evals):
        # a twist that never stops shows, per episode, which counts n would unlatch (the stop reached
        # within n twists) before the reflex (at twist T); the three best counts by that upper bound
        # on their success are then run as they are
        windows = []
        for s in evals:
            run, end = run_episode(env, cls(env, ("twist", 10**6)), s)
            stops = [r["reached_stop"] for r in run if r["acting"] == "twist"] + [end["reached_stop"]]
            windows.append((stops.index(True) if True in stops else 10**6, len(stops) - 1))
        bound = {n: np.mean([first <= n < last for first, last in windows]) for n in range(CHUNK, env.cfg["horizon"])}
        return [("twist", n) for n in sorted(bound, key=lambda n: -bound[n])[:3]]


class ChunkedBottleExpert(Chunked, BottleExpert):
    """The bottle's. Blind: ("plate", heavy) always carries it to one plate."""
    # the cue (d) is the bottle's mass, while the hand holds it still to weigh it, and decides
    HELD = DECIDING = ("weigh",)
    BLIND_TARGET = "blind_policy_bottle"

    @staticmethod
    def cue(step):
        """Empty (False) against full (True)."""
        return step["hidden"] > 0.3

    def weigh(self, obs):
        done, heavy = super().weigh(obs)
        if self.rule != "torque":
            return done, self.rule[1]
        return done and self.env.steps % CHUNK == 0, heavy

    @staticmethod
    def blind_rules(env, evals):
        return [("plate", heavy) for heavy in (False, True)]


class ChunkedSetDown(ChunkedBottleExpert):
    """The bottle's chunked expert setting the bottle down as a policy with a camera and chunks could: it sees
    the gap under the bottle `bias` m too large (> 0: the plate further away than it is) and lowers by the
    expert's own law on that, and with `feel` it lets go from the next step on where, at a chunk start, the
    torque has moved by more than SET_DOWN_FELT Nm on any joint from its reading as the lowering began (the
    held bottle's own: 0.3-1.0 Nm empty, 2.2-2.9 full). Without feel, a bias of 4 mm or more never lets go."""
    SET_DOWN_FELT = TASKS["bottle"]["contact_threshold"]  # Nm: the bottle's contact threshold, as a change

    def __init__(self, env, bias=0.0, feel=True):
        super().__init__(env, "torque")
        self.bias, self.feel = bias, feel

    def lower(self, obs, gap):
        if self.count == 1:  # the lowering's first step (count is 1 on a phase's first step)
            self.held_torque = obs["torque"][-1].copy()
        elif self.feel and self.env.steps % CHUNK == 0:
            if np.abs(obs["torque"][-1] - self.held_torque).max() > self.SET_DOWN_FELT:
                return self._still(1), True
        return super().lower(obs, gap + self.bias)


# the audit's variant of each task's own expert
CHUNKED = {TwistExpert: ChunkedTwistExpert, BottleExpert: ChunkedBottleExpert}


def chunked_expert(task):
    """The chunked variant of the task's expert class."""
    return CHUNKED[TASK_CLASSES[task].EXPERT]


# --------------------------------------------------------------------------------------------
# Episodes and accuracies
# --------------------------------------------------------------------------------------------
def run_episode(env, expert, seed):
    """One episode with the observation and info of every step (no images kept): (steps, info).
    `joint_motion` and `state_motion` are the change of the joint positions and of the visible state since
    the step before, as a policy's two-frame observation window holds them."""
    obs, info = env.reset(seed=seed)
    steps, before = [], obs
    while True:
        action = expert(obs)
        steps.append(dict(torque=obs["torque"], joint_pos=obs["joint_pos"], joint_motion=obs["joint_pos"] - before["joint_pos"],
                          object_state=obs["object_state"], state_motion=obs["object_state"] - before["object_state"],
                          acting=expert.acting, **info))
        before = obs
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return steps, info


def balanced_accuracy(values, labels):
    """The best balanced accuracy of one threshold `values > t` for the boolean `labels`."""
    values, labels = np.asarray(values), np.asarray(labels, dtype=bool)
    best = (0.5, 0.0)
    for t in np.unique(values):
        predicted = values > t
        accuracy = (predicted[labels].mean() + (~predicted[~labels]).mean()) / 2
        best = max(best, (float(accuracy), float(t)))
    return best


def blind_reader_accuracy(features, labels, episode, iters=500, lr=0.5):
    """The balanced accuracy of a logistic reader of `features`, trained on the even episodes and
    scored on the odd ones (held out), both classes weighted equally. 0.5 where a class is missing."""
    features, labels = np.asarray(features, dtype=np.float64), np.asarray(labels, dtype=bool)
    train, test = episode % 2 == 0, episode % 2 == 1
    if any(len(np.unique(labels[part])) < 2 for part in (train, test)):
        return 0.5
    mean, std = features[train].mean(0), features[train].std(0) + 1e-9
    x = np.c_[(features - mean) / std, np.ones(len(features))]
    y = labels.astype(np.float64)
    weight = np.where(labels, 0.5 / labels[train].mean(), 0.5 / (~labels[train]).mean())
    w = np.zeros(x.shape[1])
    for _ in range(iters):  # gradient descent on the class-weighted logistic loss
        p = 1 / (1 + np.exp(-x[train] @ w))
        w -= lr * x[train].T @ (weight[train] * (p - y[train])) / train.sum()
    predicted = x[test] @ w > 0
    return float((predicted[labels[test]].mean() + (~predicted[~labels[test]]).mean()) / 2)


# --------------------------------------------------------------------------------------------
# One task's row, the targets, the table
# --------------------------------------------------------------------------------------------
def audit_task(task, episodes=20, seed=0):
    """The audit's row for one task (see `python sim_tasks.py --audit`). Its columns:
    (a) the expert's success; (b) the expert for the approach and the grasp, with the twist's end or
    the plate decided only at 8-step chunk starts from the observed torque, as a learned policy acts;
    (c) the same policy deciding blind, by the best fixed twist count or always one plate; (d) the
    best balanced accuracy of one threshold on the torque the expert feels (lid, connector: before the stop against
    at or after it, in the demonstrations; bottle: empty against full while held); (e) phi at the
    task's contact threshold: its rate on the steps that work the mechanism or hold the full bottle,
    and in free space; (f) a blind reader of proprioception: the balanced accuracy of a logistic
    regression on the observed joint positions and their last step's motion (no torque, no image)
    for (d)'s labels on the steps where the expert decides (while it twists; while it weighs),
    trained on the even demonstrations and scored on the odd ones. It has no target: what the
    encoders show is physical (the wrist stalls at the stop, the arm sags under the full bottle), and
    a real robot's encoders show it too. Below 50% means no reading that carries to new episodes;
    a policy trained on 100 demonstrations may read more than this linear reader of half the episodes.
    (g) the same reader of the visible state (`--obs state`: the objects' poses) and its motion: what a
    camera could tell, also physical (a lid that stops turning is seen to stop), no target either."""
    env = make_env(task, 16)  # the scripted policies never look at the cameras
    chunked = chunked_expert(task)  # deciding at chunk starts; it also knows the task's cue and blind rules
    row = dict(task=task, episodes=episodes)
    # (a) the expert, on demonstration seeds: its steps also give (d), (e) and (f)
    runs = [run_episode(env, make_expert(env), demo_seed(seed, i)) for i in range(episodes)]
    row["expert"] = sum(info["success"] for _, info in runs) / episodes
    steps = [s for run, _ in runs for s in run]
    tau = np.array([s["torque"][-1] for s in steps])
    # (d) the cue: before the stop against at or after it (twist and pause); the bottle: empty or full, held still;
    # on the torque the expert feels (the lid, the connector: the wrist's |tau_7|; the bottle: max_j |tau_j|)
    cue = np.array([chunked.cue(s) for s in steps])
    held = np.array([s["acting"] in chunked.HELD for s in steps])
    row["cue_accuracy"], row["cue_threshold"] = balanced_accuracy(chunked.felt(tau)[held], cue[held])
    # (e) phi = 1[max_j |tau_j| > threshold] on the steps that work the mechanism, and in free space
    phi = np.abs(tau).max(axis=1) > TASKS[task]["contact_threshold"]
    loaded, free = (np.array([s[k] for s in steps]) for k in ("loaded", "free"))
    row["phi_loaded"], row["phi_free"] = float(phi[loaded].mean()), float(phi[free].mean())
    # (f) the cue read blind, from the joint positions and their motion (odd episodes held out), on the
    # steps where the expert decides: while it twists (lid, connector), while it weighs (bottle)
    deciding = np.array([s["acting"] in chunked.DECIDING for s in steps])
    episode = np.concatenate([np.full(len(run), i) for i, (run, _) in enumerate(runs)])
    joints = np.array([np.r_[s["joint_pos"], s["joint_motion"]] for s in steps])
    row["proprio_accuracy"] = blind_reader_accuracy(joints[deciding], cue[deciding], episode[deciding])
    # (g) the same from the visible state and its motion
    scene = np.array([np.r_[s["object_state"], s["state_motion"]] for s in steps])
    row["state_accuracy"] = blind_reader_accuracy(scene[deciding], cue[deciding], episode[deciding])
    # (b) deciding from the torque at chunk starts; (c) deciding blind, the best fixed rule
    evals = [eval_seed(seed, i) for i in range(episodes)]
    rate = lambda rule: sum(run_episode(env, chunked(env, rule), s)[1]["success"] for s in evals) / episodes  # noqa: E731
    row["torque_policy"] = rate("torque")
    blind = {rule: rate(rule) for rule in chunked.blind_rules(env, evals)}
    row["blind_rule"], row["blind_policy"] = max(blind.items(), key=lambda kv: kv[1])
    env.close()
    return row


AUDIT_TARGETS = dict(expert=0.95, torque_policy=0.95, blind_policy=0.60, blind_policy_bottle=0.55, cue_accuracy=0.97,
                     phi_loaded=0.80, phi_free=0.05)


def audit_table(rows):
    """The audit's rows as one markdown table, with the targets in its header."""
    t = AUDIT_TARGETS
    lines = ["| task | (a) expert | (b) torque at chunk starts | (c) blind, best fixed rule | (d) cue: one threshold "
             "| (e) phi on working steps / in free space | (f) the cue read blind from the joints "
             "| (g) ... from the visible state |",
             f"| target | >= {t['expert']:.0%} | >= {t['torque_policy']:.0%} | <= {t['blind_policy']:.0%} (bottle "
             f"<= {t['blind_policy_bottle']:.0%}) | >= {t['cue_accuracy']:.0%} | >= {t['phi_loaded']:.0%} / <= {t['phi_free']:.0%} "
             f"| none (physical) | none (physical) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rule = (f"twist {r['blind_rule'][1]} steps" if r["blind_rule"][0] == "twist"
                else f"always the {'blue' if r['blind_rule'][1] else 'red'} plate")
        lines.append(f"| {r['task']} | {r['expert']:.0%} | {r['torque_policy']:.0%} | {r['blind_policy']:.0%} ({rule}) "
                     f"| {r['cue_accuracy']:.1%} at {r['cue_threshold']:.2f} Nm | {r['phi_loaded']:.0%} / {r['phi_free']:.1%} "
                     f"at {TASKS[r['task']]['contact_threshold']} Nm | {r['proprio_accuracy']:.1%} | {r['state_accuracy']:.1%} |")
    return "\n".join(lines)


def audit_misses(row):
    """The targets a row misses, as readable strings (empty when it meets them all)."""
    t, misses = AUDIT_TARGETS, []
    blind_target = t[chunked_expert(row["task"]).BLIND_TARGET]
    for key, ok in (("expert", row["expert"] >= t["expert"]), ("torque_policy", row["torque_policy"] >= t["torque_policy"]),
                    ("blind_policy", row["blind_policy"] <= blind_target), ("cue_accuracy", row["cue_accuracy"] >= t["cue_accuracy"]),
                    ("phi_loaded", row["phi_loaded"] >= t["phi_loaded"]), ("phi_free", row["phi_free"] <= t["phi_free"])):
        if not ok:
            misses.append(f"{row['task']} {key} {row[key]:.3f}")
    return misses
