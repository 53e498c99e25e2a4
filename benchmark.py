"""The paper's controlled comparison in simulation, and speed measurements of the method scripts.

    python benchmark.py                     # every method at its defaults on every task (resumable)
    python benchmark.py --tasks lid --methods gating ours --seeds 0 1
    python benchmark.py --tasks lid connector --methods moe_gated   # the ablation beyond the bottle
    python benchmark.py --tasks lid --methods gating --steps 8000  # another budget: runs gating-steps8000
    python benchmark.py --lr 1e-4           # every cell at the recipe's learning rate: runs gating-lr1e-4, ...
    python benchmark.py --report            # results/README.md and the README's results section
    python benchmark.py --speed             # training steps/s and action-chunk latency per method

A run whose runs/<task>/<name>-seed<k>/results.json exists, made in the task's current simulator
version, is skipped (one of an older version is rerun); its small results file is
copied to results/<task>/<name>-seed<k>.json, which is what --report reads. With --steps, --lr, --demos
or --eval-episodes the name carries the override (gating-steps8000), so Table I keeps the defaults.
"""
import argparse
import importlib
import inspect
import itertools
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import torch

import common
import plots
import sim_tasks

# run name -> (script, extra flags, the paper's Table I name)
RUNS = {
    "vision_only": ("vision_only", [], "Vision-only"),
    "concat": ("concat", [], "Feature Concatenation"),
    "gating": ("gating", [], "Torque Gating"),
    "aux_torque": ("aux_torque", [], "Auxiliary Goals"),
    "moe": ("moe", [], "MoE"),
    "moe_raw_torque": ("moe", ["--raw-torque"], "MoE w/o torque encoding"),
    "ours": ("ours", [], "Ours"),
    "ours-expert-loss": ("ours", ["--expert-loss"], "Ours + each expert's own loss"),  # the collapse remedy, not the paper's
    "moe_gated": ("moe", ["--gated"], "Torque-Gated MoE"),
}
TABLE_I = ["vision_only", "concat", "gating", "aux_torque", "moe", "moe_raw_torque", "ours"]
TASK_ORDER = ["bottle", "connector", "lid"]  # the paper's column order
# the paper's real-robot results (Tables I-IV), successes / trials
# (Table I's MoE average is printed as 24.0% although its counts pool to 13/50 = 26%)
PAPER_I = {"vision_only": ("8/20", "0/10", "7/20", "30.0%"), "concat": ("3/20", "0/10", "12/20", "30.0%"),
           "gating": ("14/20", "5/10", "15/20", "68.0%"), "aux_torque": ("6/20", "1/10", "7/20", "28.0%"),
           "moe": ("5/20", "1/10", "7/20", "24.0%"), "moe_raw_torque": ("15/20", "1/10", "11/20", "54.0%"),
           "ours": ("16/20", "7/10", "18/20", "82.0%")}
PAPER_II = {"vision_only": ("8/10", "0/10"), "concat": ("1/10", "2/10"), "gating": ("7/10", "7/10"),
            "aux_torque": ("4/10", "2/10"), "moe": ("5/10", "0/10"), "moe_raw_torque": ("9/10", "6/10"), "ours": ("9/10", "7/10")}
PAPER_III = {"gating": ("20.0%", "110.7"), "ours": ("60.0%", "87.1")}
HERE = os.path.dirname(os.path.abspath(__file__))
TOUCHED = dict(lid="lid", bottle="bottle", connector="plug")  # what the arm handles in each task
README_START, README_END = "<!-- results:start -->", "<!-- results:end -->"


def planned_runs(tasks, names, seeds, ablation_everywhere=False):
    """(task, run name, seed) for every cell; the torque-gated MoE ablation is on the bottle only,
    as in the paper, unless it is asked for by name (--methods moe_gated)."""
    return [(t, n, s) for t in tasks for n in names for s in seeds
            if n != "moe_gated" or t == "bottle" or ablation_everywhere]


OVERRIDES = dict(steps="steps", lr="lr", demos="demos", eval_episodes="episodes")  # flag -> its short name in a run's name


def short_number(value):
    """8000 -> '8000', 0.0003 -> '3e-4': how a run's name spells an overridden value."""
    if isinstance(value, int):
        return str(value)
    mantissa, exponent = f"{value:e}".split("e")
    return f"{float(mantissa):g}e{int(exponent)}"


def base_run(name):
    """The run a variant's name starts from: ours-expert-loss-steps1500 -> ours-expert-loss, ours-expert-loss
    -> ours, gating-steps8000 -> gating (the longest run name of RUNS before a '-')."""
    return max((n for n in RUNS if name.startswith(n + "-")), key=len, default=name.split("-")[0])


def variant(name, args):
    """The run's name with the overridden settings in it (gating-steps8000, gating-lr1e-4; gating-state in the
    state observation, as the scripts name it), so that a run at another budget or of the other observation
    never takes the place of the default run in results/ and Table I."""
    name += "-state" * (getattr(args, "obs", None) == "state")
    return name + "".join(f"-{short}{short_number(getattr(args, flag))}" for flag, short in OVERRIDES.items()
                          if getattr(args, flag) is not None)


def finished(result, task):
    """Whether a run's results.json exists and was made in the task's current world version."""
    if not os.path.exists(result):
        return False
    with open(result) as f:
        return sim_version(json.load(f)) == sim_tasks.SIM_VERSIONS[task]


def run_one(task, name, seed, args):
    label = variant(name, args)
    run_dir = os.path.join("runs", task, f"{label}-seed{seed}")
    result = os.path.join(run_dir, "results.json")
    if not finished(result, task):
        script, flags, _ = RUNS[name]
        cmd = [sys.executable, os.path.join(HERE, f"{script}.py"), "--task", task, "--seed", str(seed), "--out", run_dir, "--device", args.device]
        if args.jobs > 1:  # runs at once share the cores: threads that outnumber them wait on each other (common.THREADS)
            cmd += ["--threads", str(max(1, (os.cpu_count() or 1) // args.jobs))]
        for flag in ("obs",) + tuple(OVERRIDES):
            if getattr(args, flag, None) is not None:
                cmd += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
        os.makedirs(run_dir, exist_ok=True)
        with open(os.path.join(run_dir, "log.txt"), "w") as log:
            done = subprocess.run(cmd + flags, stdout=log, stderr=subprocess.STDOUT)
        if done.returncode != 0:
            return f"FAILED (exit {done.returncode}, see {run_dir}/log.txt)"
    os.makedirs(os.path.join("results", task), exist_ok=True)
    shutil.copyfile(result, os.path.join("results", task, f"{label}-seed{seed}.json"))
    with open(result) as f:
        r = json.load(f)
    return f"success {100 * r['success_rate']:.0f}% over {r['episodes']} episodes"


def run_all(args):
    plan = planned_runs(args.tasks, args.methods or list(RUNS), args.seeds, ablation_everywhere=bool(args.methods))
    start, finished = time.time(), 0
    print(f"{len(plan)} runs planned", flush=True)

    def job(cell):
        nonlocal finished
        task, name, seed = cell
        t0 = time.time()
        outcome = run_one(task, name, seed, args)
        finished += 1
        print(f"[{finished}/{len(plan)}] {variant(name, args)} on {task} seed {seed}: {outcome} ({(time.time() - t0) / 60:.1f} min; "
              f"{len(plan) - finished} left, {(time.time() - start) / 60:.1f} min so far)", flush=True)
        return outcome

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        outcomes = list(pool.map(job, plan))
    failed = [c for c, o in zip(plan, outcomes) if o.startswith("FAILED")]
    if failed:
        sys.exit(f"{len(failed)} runs failed: {failed}")


# ----------------------------------------------------------------------------------------------
# The report: tables from results/<task>/<name>-seed<k>.json alone
# ----------------------------------------------------------------------------------------------
def load_results(results_dir="results"):
    """{(task, name): [result, ...]} sorted by seed; refuses a task whose runs mix simulator versions."""
    cells, versions = {}, {}
    if not os.path.isdir(results_dir):
        return cells
    for task in sorted(os.listdir(results_dir)):
        folder = os.path.join(results_dir, task)
        if task not in sim_tasks.TASKS or not os.path.isdir(folder):  # results/curves, results/probes: not runs
            continue
        for file in sorted(os.listdir(folder)):
            if file.endswith(".json"):
                with open(os.path.join(folder, file)) as f:
                    r = json.load(f)
                name = file.rsplit("-seed", 1)[0]
                cells.setdefault((task, name), []).append(r)
                versions.setdefault(task, {}).setdefault(sim_version(r), []).append(os.path.join(folder, file))
    for task, by_version in versions.items():
        if len(by_version) > 1:
            raise ValueError(f"{results_dir}/{task} mixes runs of simulator versions " + "; ".join(
                f"{v} ({len(files)} files, e.g. {files[0]})" for v, files in sorted(by_version.items()))
                + ": their numbers are not comparable; move the stale runs out (git keeps them) and rerun")
    return {k: sorted(v, key=lambda r: r["seed"]) for k, v in cells.items()}


def sim_version(result):
    return result["evaluation"].get("sim_version", "1")  # runs before version 2 did not record it


def versions_line(cells):
    """Each task's world version, from its runs (or the simulator's, for a task not yet run)."""
    ran = {task: sim_version(rs[0]) for (task, _), rs in cells.items()}
    return ", ".join(f"{task} {ran.get(task, sim_tasks.SIM_VERSIONS[task])}" for task in TASK_ORDER)


def packages_note(cells):
    """A sentence on the package versions the pooled runs were made with (results.json's `versions`, recorded
    since torch, numpy and MuJoCo were pinned; earlier runs have none): which cells pool runs of different
    versions, or the one set of versions every recording run shares. Empty while no run records them."""
    def label(result):
        versions = result.get("versions")
        return ", ".join(f"{k} {v}" for k, v in sorted(versions.items())) if versions else "not recorded"
    recorded = sorted({label(r) for rs in cells.values() for r in rs} - {"not recorded"})
    if not recorded:
        return ""
    mixed = []
    for (task, name), rs in sorted(cells.items()):
        seeds = {}
        for r in rs:
            seeds.setdefault(label(r), []).append(str(r["seed"]))
        if len(seeds) > 1:
            groups = sorted(seeds.items(), key=lambda kv: int(kv[1][0]))  # in the order of their first seed
            mixed.append(f"{task} {name} (" + "; ".join(f"seed{'s' * (len(s) > 1)} {', '.join(s)}: {v}" for v, s in groups) + ")")
    if mixed:
        return ("These cells pool runs made with different package versions, whose episodes may differ for that "
                "reason alone: " + "; ".join(mixed) + ".")
    return f"Package versions of the runs that record them: {'; '.join(recorded)}."


def episodes_of(results):
    return [e for r in results for e in r["evaluation"]["per_episode"]]


def rate_cell(wins, n):
    if n == 0:
        return "-"
    lo, hi = sim_tasks.wilson_interval(wins, n)
    return f"{wins}/{n} = {100 * wins / n:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def seeds_note(results):
    """' (1 seed)', or ' (3 seeds: 28-40%)' for a cell that pools 2+ seeds: how many it pools and the spread
    (lowest to highest) of their own success rates, so a pooled rate never hides seeds that disagree."""
    if len(results) < 2:
        return f" ({len(results)} seed)" if results else ""
    rates = [100 * wins / n for wins, n in (count([r]) for r in results) if n]
    return f" ({len(results)} seeds: {min(rates):.0f}-{max(rates):.0f}%)"


def count(results, keep=lambda e: True):
    eps = [e for e in episodes_of(results) if keep(e)]
    return sum(e["outcome"] == "success" for e in eps), len(eps)


def mean_shown(results, key, in_contact):
    values = [v for e in episodes_of(results) for v, c in zip(e["shown"].get(key, []), e["contact"]) if c == in_contact]
    if not values:
        return "-"
    mean = float(np.mean(values))
    return f"{mean:.3f}" if mean == 0 or abs(mean) >= 1e-3 else f"{mean:.1e}"  # tiny weights stay readable


def out_in(results, key):
    """A shown weight's mean "out / in" ground-truth contact, or "-" where the runs do not record it
    (ours records no w_vision: its vision weight is 1 - w_torque, not a router's output)."""
    out, inside = mean_shown(results, key, False), mean_shown(results, key, True)
    return "-" if out == inside == "-" else f"{out} / {inside}"


def paper_count(name, task):
    """(successes, trials) of Table I's method on the task on the paper's real robot."""
    wins, n = PAPER_I[name][TASK_ORDER.index(task)].split("/")
    return int(wins), int(n)


def clearly_ahead(wins_a, n_a, wins_b, n_b):
    """Whether a's success rate is above b's beyond the noise: the 95% interval of the difference (Newcombe's
    hybrid score interval, built from the two Wilson intervals) lies above zero."""
    p_a, p_b = wins_a / n_a, wins_b / n_b
    (lo_a, _), (_, hi_b) = sim_tasks.wilson_interval(wins_a, n_a), sim_tasks.wilson_interval(wins_b, n_b)
    # lower bound of p_a - p_b: (p_a - p_b) - sqrt((p_a - l_a)^2 + (u_b - p_b)^2)
    return p_a - p_b - math.hypot(p_a - lo_a, hi_b - p_b) > 0


def disagreements(cells, limit=5):
    """At most `limit` plain sentences where the paper's real robot puts one of Table I's methods, b, ahead
    of another, a, on a task beyond the noise of its trials, and this simulation does not: either a is ahead
    here beyond the noise ("a beats b"), or b does no better than a, within it ("b does no better than a").
    Reversals beyond the noise come first; within each kind the largest gap first, a pair's gap being how
    far apart the two orderings are, in points: how much a leads here plus how much it trailed there."""
    share = lambda wins, n: f"{wins}/{n} = {100 * wins / n:.0f}%"  # noqa: E731
    found = []  # (within the noise, -gap, sentence), in the order of TASK_ORDER and TABLE_I, so that equal gaps keep one order
    for task in TASK_ORDER:
        for a, b in itertools.permutations(TABLE_I, 2):  # b beat a on the robot; does a match or beat b here?
            (wa, na), (wb, nb) = count(cells.get((task, a), [])), count(cells.get((task, b), []))
            if not (na and nb):  # one of the two has not run on this task
                continue
            (pa, ma), (pb, mb) = paper_count(a, task), paper_count(b, task)
            sim_lead, paper_lead = wa / na - wb / nb, pb / mb - pa / ma
            if not (sim_lead >= 0 and clearly_ahead(pb, mb, pa, ma)):
                continue
            beyond_noise = clearly_ahead(wa, na, wb, nb)
            if beyond_noise:
                sentence = (f"On `{task}`, {RUNS[a][2]} ({share(wa, na)}) beats {RUNS[b][2]} ({share(wb, nb)}), "
                            f"unlike the paper ({share(pa, ma)} vs {share(pb, mb)} on the real robot).")
            else:
                sentence = (f"On `{task}`, {RUNS[b][2]} ({share(wb, nb)}) does no better than {RUNS[a][2]} "
                            f"({share(wa, na)}), unlike the paper ({share(pb, mb)} vs {share(pa, ma)} on the real robot).")
            found.append((not beyond_noise, -(sim_lead + paper_lead), sentence))
    return [sentence for *_, sentence in sorted(found, key=lambda f: f[:2])[:limit]]


def failures(cells):
    """One line per run: how its failed rollouts ended, and what they show of the object it handles."""
    lines = []
    for (task, name), results in sorted(cells.items()):
        failed = [e for e in episodes_of(results) if e["outcome"] != "success"]
        if not failed:
            continue
        outcomes = {}
        for e in failed:
            outcomes[e["outcome"]] = outcomes.get(e["outcome"], 0) + 1
        worst = max(outcomes, key=outcomes.get)
        line = f"`{name}` on `{task}`: {len(failed)} failure{'s' * (len(failed) > 1)}, most often `{worst}` ({outcomes[worst]})"
        known = [e for e in failed if e.get("reached_stop") is not None]  # runs before it was recorded lack it
        if known:
            early = sum(not e["reached_stop"] for e in known)
            line += f"; in {early} of the {len(known)} failures that record it, the {TOUCHED[task]} had not reached its stop"
        # the funnel's stage counts a touch on the episode's last step too, which the per-step contact misses
        untouched = sum(e["stage"] == "none" if "stage" in e else not any(e["contact"]) for e in failed)
        if untouched:
            line += f"; {untouched} never touched the {TOUCHED[task]}"
        wrong = [e for e in failed if e["outcome"] == "wrong_plate"]
        if wrong:
            line += f"; {len(wrong)} wrong plate{'s' * (len(wrong) > 1)}, {sum(e['hidden'] >= 0.3 for e in wrong)} with the full bottle"
        lines.append(line + ".")
    return lines


def report_markdown(cells):
    out = ["## Results in simulation", "",
           "Produced by `python benchmark.py --report` from `results/`; each cell pools its seeds' evaluation episodes "
           "(success / episodes = rate [95% Wilson interval]), and Table I gives the range of the seeds' own rates beside "
           "a cell of 2+ seeds. The paper's numbers are from the real FR3 robot. "
           f"Simulator versions: {versions_line(cells)}." + (" " + packages_note(cells) if packages_note(cells) else ""), ""]
    # Table I
    out += ["### Table I: success rate", "",
            "| method | " + " | ".join(TASK_ORDER) + " | average | paper (real robot): bottle, connector, lid, average |",
            "|---|" + "---|" * (len(TASK_ORDER) + 2)]
    for name in TABLE_I:
        row, total_w, total_n = [], 0, 0
        for task in TASK_ORDER:
            results = cells.get((task, name), [])
            wins, n = count(results)
            total_w, total_n = total_w + wins, total_n + n
            row.append(rate_cell(wins, n) + seeds_note(results))
        complete = all((t, name) in cells for t in TASK_ORDER)
        average = rate_cell(total_w, total_n) if complete else "(incomplete)"
        out.append(f"| {RUNS[name][2]} | " + " | ".join(row) + f" | {average} | {', '.join(PAPER_I[name])} |")
    if cells:  # the success figure (plot_success), which write_report draws beside this report
        out += ["", "Success per run and task, with 95% Wilson intervals (the torque-gated MoE and the runs away from "
                "the defaults too):", "", "![success](results/success.png)"]
    # Table II
    out += ["", "### Table II: bottle, empty versus full", "", "| method | empty (0.05 kg) | full (0.55 kg) | paper: empty, full |",
            "|---|---|---|---|"]
    for name in TABLE_I:
        results = cells.get(("bottle", name), [])
        empty, full = count(results, lambda e: e["hidden"] < 0.3), count(results, lambda e: e["hidden"] >= 0.3)
        out.append(f"| {RUNS[name][2]} | {rate_cell(*empty)} | {rate_cell(*full)} | {', '.join(PAPER_II[name])} |")
    # Table III
    out += ["", "### Table III: lid, first-attempt success and executed steps", "",
            "| method | success at the first grasp | mean executed steps | paper: first-attempt, steps |", "|---|---|---|---|"]
    for name in ("gating", "ours"):
        results = cells.get(("lid", name), [])
        first = count(results, lambda e: e["grasp_attempts"] <= 1)[0], len(episodes_of(results))
        steps = [e["steps"] for e in episodes_of(results)]
        mean_steps = f"{np.mean(steps):.1f}" if steps else "-"
        out.append(f"| {RUNS[name][2]} | {rate_cell(*first)} | {mean_steps} | {', '.join(PAPER_III[name])} |")
    # Table IV
    out += ["", "### Table IV: ablation on the bottle, and the weights in and out of contact", "",
            "| method | success | mean w_vision out / in contact | mean w_torque out / in contact | paper |", "|---|---|---|---|---|"]
    paper_iv = {"moe_gated": "12/20; 0.763 / 0.771, 0.237 / 0.229", "moe": "-", "ours": "16/20"}
    for name in ("moe_gated", "moe", "ours"):
        results = cells.get(("bottle", name), [])
        out.append(f"| {RUNS[name][2]} | {rate_cell(*count(results))} | {out_in(results, 'w_vision')} | "
                   f"{out_in(results, 'w_torque')} | {paper_iv[name]} |")
    weighted = [(t, n) for t in TASK_ORDER for n in ("moe", "moe_raw_torque", "moe_gated", "ours", "ours-expert-loss") if (t, n) in cells]
    if weighted:
        out += ["", "The same weights on every task that has them (mean out / in ground-truth contact), with each run's success:", "",
                "| task | method | success | w_vision | w_torque |", "|---|---|---|---|---|"]
        for task, name in weighted:
            out.append(f"| {task} | {RUNS[name][2]} | {rate_cell(*count(cells[task, name]))} | "
                       f"{out_in(cells[task, name], 'w_vision')} | {out_in(cells[task, name], 'w_torque')} |")
    out += funnel_markdown(cells)
    # runs away from the defaults (benchmark.py --steps N ...), each beside its method's default run
    variants = sorted((t, n) for t, n in cells if "-" in n)
    if variants:
        out += ["", "### Runs away from the defaults", "",
                "Runs with other settings, named by what was changed (`python benchmark.py --steps N`, `--lr X`, `--demos N` "
                "or `--eval-episodes N` makes them; other flags are run by hand), each beside its method's default run.", "",
                "| task | run | training steps | success | the method's default run |", "|---|---|---|---|---|"]
        steps = lambda results: "/".join(sorted({str(r["training"]["steps"]) for r in results}))  # noqa: E731
        for task, name in variants:
            default = cells.get((task, base_run(name)), [])
            base = f"{rate_cell(*count(default))} ({steps(default)} steps)" if default else "-"
            out.append(f"| {task} | {name} | {steps(cells[task, name])} | {rate_cell(*count(cells[task, name]))} | {base} |")
    # cost
    out += ["", "### Minutes per run on the machine that ran it", "", "| task | run | seed | train min | eval min |", "|---|---|---|---|---|"]
    for (task, name), results in sorted(cells.items()):
        for r in results:
            out.append(f"| {task} | {name} | {r['seed']} | {r['training'].get('train_seconds', 0) / 60:.1f} | "
                       f"{r['evaluation']['eval_seconds'] / 60:.1f} |")
    out += ["", "### Where this disagrees with the paper", "",
            "Pairs of methods where the paper's real robot puts one ahead beyond the noise of its trials and this "
            "simulation does not (five at most): first where the other is ahead here beyond the noise (the 95% "
            "interval of the difference above zero), then where the two differ only within it; the largest gaps first:", ""]
    out += [f"- {line}" for line in disagreements(cells)] or ["- None yet among the methods run."]
    out += ["", "### What the failed rollouts show", ""]
    out += [f"- {line}" for line in failures(cells)] or ["- No failed rollouts yet."]
    missing = [f"{t}/{n}" for t in TASK_ORDER for n in TABLE_I if (t, n) not in cells]
    if missing:
        out += ["", f"Not yet run: {', '.join(missing)}."]
    out += ["", "### Figures", "", "Fig. 4: the estimated external torque of one expert episode on the lid, ground-truth contact shaded.",
            "", "![Fig. 4](results/fig4_torque.png)", ""]
    rollouts = fig5_rollouts(cells)
    if rollouts:
        beside = (f" (left) and over one of `{rollouts[1][0]}` on the same task (right; from the same episode seed where it "
                  "has it)" if len(rollouts) > 1 else "")
        out += [f"Fig. 5: w_torque over one rollout of ours on `{rollouts[0][1]}`{beside}, the steps with phi = 1 shaded grey "
                "and the contact steps marked orange.", "", "![Fig. 5](results/fig5_w_torque.png)", ""]
    return "\n".join(out)


def funnel_counts(episodes, stages):
    """How many episodes reached at least each of stages[1:], and how the others ended: {end: count}, a
    reflex by what the hand was doing when it tripped."""
    reached = [stages.index(e["stage"]) for e in episodes]
    ends = {}
    for e in episodes:
        if e["outcome"] != "success":
            end = e["outcome"] + (f" ({e['reflex_cause']})" if e.get("reflex_cause") else "")
            ends[end] = ends.get(end, 0) + 1
    return [sum(r >= k for r in reached) for k in range(1, len(stages))], ends


def funnel_markdown(cells):
    """The episode funnel: per task and run, how many episodes reached each stage, and how the others
    ended (a reflex by what the hand was doing when it tripped)."""
    out = []
    for task in TASK_ORDER:
        names = [n for (t, n) in sorted(cells) if t == task and all("stage" in e for e in episodes_of(cells[t, n]))]
        if not names:
            continue
        stages = sim_tasks.FUNNEL[task]
        if not out:
            out += ["", "### The episode funnel: how far the episodes got", "",
                    "Episodes that reached at least each stage, and how the rest ended (`python sim_tasks.py --audit` "
                    "checks the world itself).", ""]
        out += [f"| {task} | episodes | " + " | ".join(stages[1:]) + " | how the failures ended |",
                "|---|---|" + "---|" * len(stages)]
        for name in names:
            episodes = episodes_of(cells[task, name])
            reached, ends = funnel_counts(episodes, stages)
            out.append(f"| {name} | {len(episodes)} | " + " | ".join(str(n) for n in reached)
                       + " | " + (", ".join(f"{k}: {v}" for k, v in sorted(ends.items(), key=lambda kv: -kv[1])) or "-") + " |")
        out.append("")
    return out[:-1] if out else out


def figure_runs(cells):
    """The runs the success figure draws, in Table I's order with the torque-gated MoE after it, and
    each run away from the defaults (gating-steps8000, ours-expert-loss) right after its method."""
    methods = TABLE_I + ["moe_gated"]
    def order(name):
        method = name.split("-")[0]  # the method's place in Table I; its variants follow it
        return (methods.index(method) if method in methods else len(methods), "-" in name, name)
    return sorted({n for _, n in cells}, key=order)


def plot_success(cells, path):
    """The success figure: one row of points per run, one point per task (colour), at the pooled success
    rate with its 95% Wilson interval as an error bar and the counts beside it; returns what it drew,
    [dict(run, task, wins, n, at=(x, y) of the point in pixels)]."""
    names = figure_runs(cells)
    labels = [RUNS[n][2] if n in RUNS and "-" not in n else n for n in names]  # variants go by their run name
    font, row_h, task_h = cv2.FONT_HERSHEY_SIMPLEX, 16 * len(TASK_ORDER) + 12, 16
    left = 20 + max(cv2.getTextSize(label, font, 0.45, 1)[0][0] for label in labels)
    width, height = left + 700, 80 + row_h * len(names)
    # y counts rows downwards (y_range runs from the last row at the bottom to 0 at the top)
    plot = plots.LinePlot(width, height, (left, 40, 180, 40), (0, 100), (len(names), 0))
    for k in range(0, len(names), 2):  # every other run's band shaded, so the points read as one run's
        plot.img[plot.py(k):plot.py(k + 1), plot.left:plot.right] = (245, 245, 245)
    for percent in range(0, 101, 20):
        cv2.line(plot.img, (plot.px(percent), plot.top), (plot.px(percent), plot.bottom), (215, 215, 215), 1)
        plot.text(f"{percent}%", (plot.px(percent) - 12, plot.bottom + 16))
    drawn = []
    for k, (name, label) in enumerate(zip(names, labels)):
        plot.text(label, (10, (plot.py(k) + plot.py(k + 1)) // 2 + 5), 0.45)
        for j, task in enumerate(TASK_ORDER):
            wins, n = count(cells.get((task, name), []))
            if n == 0:
                continue
            lo, hi = sim_tasks.wilson_interval(wins, n)
            y, colour = plot.py(k) + 12 + j * task_h, plots.JOINT_COLOURS[j]
            x_lo, x, x_hi = plot.px(100 * lo), plot.px(100 * wins / n), plot.px(100 * hi)
            cv2.line(plot.img, (x_lo, y), (x_hi, y), colour, 2)
            for end in (x_lo, x_hi):  # the error bar's caps
                cv2.line(plot.img, (end, y - 4), (end, y + 4), colour, 2)
            cv2.circle(plot.img, (x, y), 5, colour, -1, cv2.LINE_AA)
            plot.text(f"{wins}/{n}", (x_hi + 6, y + 4), 0.35, (90, 90, 90))
            drawn.append(dict(run=name, task=task, wins=wins, n=n, at=(x, y)))
    legend = plot.right + 60  # right of the counts that a bar reaching 100% writes past the box
    for j, task in enumerate(TASK_ORDER):  # the legend: a task's colour
        y = plot.top + 14 + 20 * j
        cv2.line(plot.img, (legend, y), (legend + 20, y), plots.JOINT_COLOURS[j], 3)
        plot.text(task, (legend + 26, y + 4), 0.45)
    for i, line in enumerate(("bars: 95% Wilson interval", "beside them: wins/n")):  # below the legend, clear of one row
        plot.text(line, (plot.right + 28, plot.bottom + 16 + 14 * i), 0.35)
    plot.frame()
    plot.text("Success in simulation per run and task (evaluation episodes pooled over seeds)", (10, 24), 0.5)
    plot.text("success rate", (plot.left + (plot.right - plot.left) // 2 - 40, height - 8), 0.45)
    plot.save(path)
    return drawn


MOE_RUNS = ["moe", "moe_gated", "moe_raw_torque"]  # Fig. 5's second panel: the first of these run on ours's task


def w_torque_rollout(results, seed=None):
    """(task, episode): the rollout Fig. 5 draws from these results, among the episodes that show w_torque:
    the one of episode seed `seed` when there is one, else the first success, else the first episode."""
    episodes = [(r["task"], e) for r in results for e in r["evaluation"]["per_episode"] if e["shown"].get("w_torque")]
    if not episodes:
        return None
    return (next(((t, e) for t, e in episodes if e["seed"] == seed), None)
            or next(((t, e) for t, e in episodes if e["outcome"] == "success"), episodes[0]))


def fig5_rollouts(cells):
    """[(run name, task, episode)] that Fig. 5 draws: one rollout of ours and, beside it, one of an MoE run on
    the same task, from the same episode seed when that run has it (the same scene at the start)."""
    ours = w_torque_rollout([r for (t, n), rs in sorted(cells.items()) if n == "ours" for r in rs])
    if ours is None:
        return []
    task, episode = ours
    for name in MOE_RUNS:
        moe = w_torque_rollout(cells.get((task, name), []), episode["seed"])
        if moe is not None:
            return [("ours", task, episode), (name, *moe)]
    return [("ours", task, episode)]


def plot_w_torque(rollouts, path):
    """Fig. 5: w_torque over each of fig5_rollouts' rollouts, in panels side by side (each on its own scale),
    with the steps where phi = 1 shaded grey and the ground-truth contact steps marked orange; returns their titles."""
    width, height = 800, 300  # one panel's
    canvas = np.full((height, width * len(rollouts), 3), 255, np.uint8)
    titles = []
    for k, (name, task, episode) in enumerate(rollouts):
        x0 = k * width  # the panel's left edge on the canvas
        w, contact = np.array(episode["shown"]["w_torque"]), episode["contact"]
        phi = episode["shown"].get("phi")  # moe's router has no phi; only its gated variant records one
        top = float(w.max()) * 1.1 if w.max() > 0 else 1.0
        steps = np.arange(len(w))
        plot = plots.LinePlot(canvas.shape[1], height, (x0 + 50, 50, canvas.shape[1] - x0 - width + 50, 50),
                               (0, max(len(w) - 1, 1)), (0.0, top), canvas=canvas)
        if phi is not None:
            plot.shade(steps, [p > 0.5 for p in phi], (225, 225, 225))
        plot.line(steps, w, plots.JOINT_COLOURS[0])
        for s, (v, c) in enumerate(zip(w, contact)):
            if c:
                cv2.circle(plot.img, (plot.px(s), plot.py(v)), 3, plots.JOINT_COLOURS[1], -1, cv2.LINE_AA)
        plot.frame()
        titles.append(f"{name} on {task}, episode seed {episode['seed']} ({episode['outcome']}): w_torque per step, "
                      f"max {w.max():.2g}")
        plot.text(titles[-1], (x0 + 50, 22), 0.5)
        plot.text(("grey: phi = 1   " if phi is not None else "") + "orange: contact", (x0 + 50, 42), 0.45)
        for v in (0.0, top / 1.1):
            plot.text(f"{v:.2g}", (x0 + 2, plot.py(v) + 4))
        plot.text(f"policy step (0-{len(w) - 1})", (x0 + width // 2 - 60, height - 15), 0.45)
    if rollouts:
        plot.save(path)
    return titles


def write_report(readme="README.md", results_dir="results"):
    """The full report to <results_dir>/README.md; Table I alone into the README's results section."""
    cells = load_results(results_dir)
    text = report_markdown(cells)
    os.makedirs(results_dir, exist_ok=True)
    with open(os.path.join(results_dir, "README.md"), "w") as f:
        f.write(text.replace("](results/", "]("))  # the figures sit beside results/README.md
    lines = text.splitlines()
    start = lines.index("### Table I: success rate")  # Table I's section: its table and the success figure
    table = lines[start + 2:next(k for k in range(start + 1, len(lines)) if lines[k].startswith("### ")) - 1]
    section = "\n".join([README_START, *table, "", "The full generated report, with Tables II-IV, the episode funnel and the "
                          "figures: [results/README.md](results/README.md).", README_END])
    body = open(readme).read() if os.path.exists(readme) else ""
    if README_START in body and README_END in body:
        body = body[:body.index(README_START)] + section + body[body.index(README_END) + len(README_END):]
    else:
        body = body.rstrip("\n") + "\n\n" + section + "\n"
    with open(readme, "w") as f:
        f.write(body)
    if cells:
        plot_success(cells, os.path.join(results_dir, "success.png"))
    plot_w_torque(fig5_rollouts(cells), os.path.join(results_dir, "fig5_w_torque.png"))
    env = sim_tasks.make_env("lid")  # Fig. 4 comes from a (deterministic) expert episode, its hand never late
    record, _ = sim_tasks.run_expert_episode(env, sim_tasks.make_expert(env, late_hand=False), sim_tasks.demo_seed(0, 0))
    plots.plot_torque(np.array([t[-1] for t in record["torque"]]), record["contact"], os.path.join(results_dir, "fig4_torque.png"),
                      "lid: estimated external joint torque of one expert episode", sim_tasks.POLICY_HZ)
    return text


# ----------------------------------------------------------------------------------------------
# Speed: training throughput at the old settings and at the scripts' defaults, measured in turns,
# and the latency of one action-chunk prediction
# ----------------------------------------------------------------------------------------------
def forever(loader):
    while True:
        yield from loader


def speed(names, task, device, repeats, train_steps, noise_draws=None, threads=None, obs_mode=None):
    """Each method's training step (batch, forward, backward, AdamW, EMA) at the old settings (fp32, one noise
    draw, DataLoader over SequenceDataset) and at the new ones (the script's defaults), alternating step by
    step so that a change in the machine's load slows both alike; a sample is one (window, noise draw)."""
    with tempfile.TemporaryDirectory() as tmp:  # two demonstrations: a batch's cost does not depend on the count
        dataset = common.SequenceDataset(sim_tasks.make_dataset(task, 2, path=os.path.join(tmp, f"{task}.npz"), progress=False),
                                         obs=obs_mode or "image")
    # every script's defaults are common's: the observation's bf16 (RECIPES), NOISE_DRAWS and AUGMENT
    bf16 = common.use_bf16(device, common.RECIPES[obs_mode or "image"]["bf16"])
    draws, augment = noise_draws or common.NOISE_DRAWS, common.AUGMENT
    old_threads = torch.get_num_threads()
    new_threads = threads or common.THREADS or old_threads
    print(f"training at old = fp32, 1 noise draw, DataLoader, {old_threads} threads; new = {'bf16' if bf16 else 'fp32'}, "
          f"{draws} noise draws, WindowBatches{', --augment' if augment else ''}, {new_threads} threads; medians on {device}, {task}")
    print(f"{'':16s} {'steps/s':>13s}  {'samples/s':>22s}  {'chunk latency (ms)':>23s}")
    print(f"{'method':16s} {'old':>6s} {'new':>6s}  {'old':>7s} {'new':>7s} {'new/old':>6s}  {'old':>7s} {'new':>7s} {'new/old':>6s}")
    rows = []
    for name in names:
        script, flags, _ = RUNS[name]
        module = importlib.import_module(script)
        args = module.parse_args(["--task", task, "--device", str(device)] + ["--obs", obs_mode] * bool(obs_mode) + flags)
        # Policy's keyword arguments are named as the script's flags (moe's variant is the run name)
        kwargs = {k: name if k == "variant" else getattr(args, k) for k in list(inspect.signature(module.Policy).parameters)[1:]}
        torch.manual_seed(0)
        policy = module.Policy(common.Normalizer.from_data(dataset.arrays), **kwargs).to(device)
        optimizer, ema = common.make_optimizer(policy.parameters()), common.EMAModel(policy)
        old_batches = torch.utils.data.DataLoader(dataset, batch_size=args.batch_size, shuffle=True, drop_last=True)
        settings = {"old": (False, 1, old_threads, forever(old_batches)),
                    "new": (bf16, draws, new_threads, forever(common.WindowBatches(dataset, args.batch_size, augment)))}
        step_times, latencies = {k: [] for k in settings}, {k: [] for k in settings}
        for i in range(train_steps + 1):  # the first step of each setting warms up
            for key, (in_bf16, noise_draws_k, n_threads, batches) in settings.items():
                torch.set_num_threads(n_threads)
                start = time.perf_counter()
                batch = {k: v.to(device) for k, v in next(batches).items()}
                with common.bf16_autocast(device, in_bf16):
                    loss = policy.compute_loss(batch, noise_draws_k)
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                ema.step(policy)
                if device.type == "cuda":
                    torch.cuda.synchronize()
                step_times[key].append(time.perf_counter() - start)
        policy.eval()  # acting is the same at both settings (fp32), timed in turns as a check of the load
        obs = {k: v[:1].to(device) for k, v in common.fake_batch(1, torque_scale=3.0).items() if k not in ("action", "future_torque")}
        # in contact at every step (joint 1's last reading at twice the task's threshold, phi = 1): the chunk whose
        # latency matters, where ours runs both U-Nets (a random reading can leave the current step in free space)
        obs["torque"][:, :, -1, 0] = 2 * sim_tasks.TASKS[task]["contact_threshold"]
        if obs_mode == "state":  # the task's own visible state, of its size
            obs["object_state"] = torch.as_tensor(dataset.arrays["object_state"][None, :obs["joint_pos"].shape[1]], device=device)
        for i in range(repeats + 1):
            for key in settings:
                torch.set_num_threads(settings[key][2])
                start = time.perf_counter()
                policy.predict_action(obs, args.inference_steps, args.sampler)
                if device.type == "cuda":
                    torch.cuda.synchronize()
                latencies[key].append(time.perf_counter() - start)
        steps = {k: 1 / statistics.median(v[1:]) for k, v in step_times.items()}
        samples = {k: steps[k] * args.batch_size * settings[k][1] for k in settings}
        ms = {k: 1000 * statistics.median(v[1:]) for k, v in latencies.items()}
        rows.append(dict(method=name, steps=steps, samples=samples, latency_ms=ms))
        torch.set_num_threads(old_threads)
        print(f"{name:16s} {steps['old']:6.2f} {steps['new']:6.2f}  {samples['old']:7.0f} {samples['new']:7.0f} "
              f"{samples['new'] / samples['old']:6.2f}x  {ms['old']:7.1f} {ms['new']:7.1f} {ms['new'] / ms['old']:6.2f}x", flush=True)
    print(f"(batch {args.batch_size}; a sample is one window's noise draw; chunk: {args.sampler} {args.inference_steps} steps in contact, fp32 both)")
    return rows


# ----------------------------------------------------------------------------------------------
# The offline score: checkpoints ranked on held-out demonstrations in minutes, without a rollout
# ----------------------------------------------------------------------------------------------
# held-out demonstrations: seed 1's episodes (demonstration seeds 10000 on), none of the training set's (seed 0)
# and none of the evaluation's (seeds from 1,000,000)
VALID_SEED, VALID_EPISODES = 1, 20


def validation_data(task, obs, horizons, episodes=VALID_EPISODES, seed=VALID_SEED):
    """The held-out demonstrations of a task (data/<task>-valid.npz, made when missing) as a checkpoint's
    windows, and the windows to score apart: `free` (the hand touches nothing at the window's current step)
    and `deciding` (the chunk it would execute holds the expert's decision by feel: the twist's end, the plate)."""
    path = sim_tasks.ensure_dataset(task, episodes, seed=seed, path=os.path.join("data", f"{task}-valid.npz"))
    dataset = common.SequenceDataset(path, *horizons, demos=episodes, obs=obs)
    with np.load(path) as z:
        free, decision, ends = z["free"], z["decision"], z["episode_ends"][:episodes]
    current = dataset.frames[:, dataset.obs_horizon - 1]  # each window's last observed step
    decided_at = np.array([s + np.flatnonzero(decision[s:e])[0] for s, e in zip(np.r_[0, ends[:-1]], ends)])
    decided_at = decided_at[np.searchsorted(ends, current, side="right")]  # that of the window's own episode
    action_horizon = horizons[2]
    return dataset, dict(free=free[current], deciding=(current <= decided_at) & (decided_at < current + action_horizon))


@torch.no_grad()
def action_errors(policy, dataset, device, window_sets, inference_steps=10, sampler="ddim", batch_size=256, seed=0):
    """An offline score of a checkpoint, on held-out demonstrations: at every window the action chunk the policy
    would execute (predict_action: sampled, DDIM by default, the noise of batch i drawn from seed + i) against the
    demonstration's own next actions, as the mean squared error in normalised units (each action number in [-1, 1]).
    window_sets {name: (N,) bool}: the subsets of windows to score apart -> {"all": mse, name: mse, ...}."""
    errors = []
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False)
    for i, batch in enumerate(loader):
        batch = {k: v.to(device) for k, v in batch.items()}
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):  # training's RNG stays as it was
            torch.manual_seed(seed + i)
            executed, _ = policy.predict_action(batch, inference_steps, sampler)  # (B, action_horizon, 7), raw units
        start = dataset.obs_horizon - 1  # the demonstration's actions from the last observed step on
        demo = batch["action"][:, start:start + executed.shape[1]]
        norm = lambda a: policy.normalizer.normalize("action", a)  # noqa: E731
        errors.append(((norm(executed) - norm(demo)) ** 2).mean(dim=(1, 2)).cpu())
    errors = torch.cat(errors)
    scores = {"all": errors.mean().item()}
    for name, mask in window_sets.items():
        mask = torch.as_tensor(mask, dtype=torch.bool)
        scores[name] = errors[mask].mean().item() if mask.any() else float("nan")
    return scores


def load_policy(path, expected=None, device="cpu"):
    """A checkpoint's policy, rebuilt by its method's script from the config the checkpoint holds ->
    (the script's module, the policy in eval mode, the checkpoint)."""
    state = common.load_checkpoint(path, expected or {})
    module, config = importlib.import_module(RUNS[state["method"]][0]), state["config"]
    kwargs = {k: config[k] for k in list(inspect.signature(module.Policy).parameters)[1:] if k in config}
    policy = module.Policy(common.Normalizer.from_state_dict(state["model"]), **kwargs).to(device)
    policy.load_state_dict(state["model"])
    return module, policy.eval(), state


def eval_actor(module, policy):
    """The policy's actor as `--eval-only` runs it at its script's own defaults (DDIM, 10 denoising steps), on the
    CPU: the probes under results/probes act through it."""
    return module.make_actor(policy, module.parse_args([]), torch.device("cpu"))


def score(paths, device, episodes=VALID_EPISODES, seed=VALID_SEED):
    """`--score`: each checkpoint's offline score (action_errors) on its task's held-out demonstrations,
    over every window, the free-space ones and the deciding ones; a row each, printed as it comes."""
    rows = []
    print(f"{'checkpoint':60s} {'step':>6s} {'all':>7s} {'free':>7s} {'deciding':>8s}   (action MSE, normalised units)")
    for path in paths:
        _, policy, state = load_policy(path, device=device)
        config = state["config"]
        horizons = (config["obs_horizon"], config["pred_horizon"], config["action_horizon"])
        dataset, windows = validation_data(state["task"], config.get("obs", "image"), horizons, episodes, seed)
        errors = action_errors(policy, dataset, device, windows)
        rows.append(dict(checkpoint=str(path), method=state["method"], task=state["task"], step=state["train_info"]["steps"],
                         windows=len(dataset), deciding_windows=int(windows["deciding"].sum()), **errors))
        print(f"{str(path)[-60:]:60s} {rows[-1]['step']:6d} {errors['all']:7.4f} {errors['free']:7.4f} {errors['deciding']:8.4f}",
              flush=True)
    return rows


# ----------------------------------------------------------------------------------------------
# A learning curve: a run's checkpoints, each evaluated (--eval-only) and scored (--score); several runs
# are drawn side by side, each named by its checkpoints' folder and its world's version
# ----------------------------------------------------------------------------------------------
def curve_point(result, ckpt, score_row=None):
    """One checkpoint's row: its run (the checkpoint's folder), step, success and the episode funnel (how far the
    episodes got, how they ended), and its offline score where given."""
    episodes, stages = result["evaluation"]["per_episode"], sim_tasks.FUNNEL[result["task"]]
    reached, ended = funnel_counts(episodes, stages)  # reached: stages[1:], "touched" to "success"
    wins = sum(e["outcome"] == "success" for e in episodes)
    run = f"{os.path.basename(os.path.dirname(os.path.abspath(ckpt)))} (sim {sim_version(result)})"
    row = dict(run=run, step=result["training"]["steps"], success=wins, episodes=len(episodes),
               ci95=list(sim_tasks.wilson_interval(wins, len(episodes))), **dict(zip(stages[2:-1], reached[1:-1])), ended=ended)
    return dict(row, **{f"score_{k}": score_row[k] for k in ("all", "free", "deciding")}) if score_row else row


def plot_curve(rows, path, title):
    """Success (with its 95% Wilson interval) against the training step, and beside it the offline score's
    deciding-window error, a line for each run: does the score rank the checkpoints as success does?"""
    runs = list(dict.fromkeys(r["run"] for r in rows))
    extra = 16 * max(0, (len(runs) + 1) // 2 - 2)  # the legend's rows past two, two runs a row
    width, height = 900, 360 + extra
    canvas = np.full((height, width, 3), 255, np.uint8)
    steps = sorted({r["step"] for r in rows})
    scores = [r["score_deciding"] for r in rows if "score_deciding" in r]
    panels = [("success (%)", lambda r: 100 * r["success"] / r["episodes"], (0, 100)),
              ("offline score: action MSE, deciding windows", lambda r: r.get("score_deciding", float("nan")),
               (0, max(scores) * 1.1 if scores else 1))]
    for k, (label, value, y_range) in enumerate(panels):
        x0 = 60 + k * width // 2
        plot = plots.LinePlot(width, height, (x0, 40, width - x0 - width // 2 + 80, 70 + extra), (0, max(steps) * 1.05), y_range, canvas)
        for v in np.linspace(*y_range, 5):
            plot.hline(v, (225, 225, 225))
            plot.text(f"{v:.3g}", (x0 - 45, plot.py(v) + 4), 0.35)
        for j, run in enumerate(runs):
            colour = plots.JOINT_COLOURS[j % len(plots.JOINT_COLOURS)]
            points = [(r["step"], value(r), r) for r in rows if r["run"] == run and value(r) == value(r)]
            plot.line([s for s, _, _ in points], [v for _, v, _ in points], colour)
            for s, v, r in points:
                cv2.circle(plot.img, (plot.px(s), plot.py(v)), 4, colour, -1, cv2.LINE_AA)
                if k == 0:  # the success's 95% interval
                    lo, hi = (100 * c for c in r["ci95"])
                    cv2.line(plot.img, (plot.px(s), plot.py(lo)), (plot.px(s), plot.py(hi)), colour, 1)
        last = -1e9
        for s in steps:  # a step's label where it does not run into the last one drawn
            if plot.px(s) - last >= 30:
                plot.text(f"{s // 1000}k", (plot.px(s) - 8, plot.bottom + 16), 0.35)
                last = plot.px(s)
        plot.frame()
        plot.text(label, (x0, 32), 0.45)
    for j, run in enumerate(runs):  # the legend, under the panels
        colour = plots.JOINT_COLOURS[j % len(plots.JOINT_COLOURS)]
        at = (60 + (j % 2) * width // 2, height - 34 - extra + 16 * (j // 2))
        cv2.line(canvas, (at[0], at[1] - 4), (at[0] + 20, at[1] - 4), colour, 2, cv2.LINE_AA)
        cv2.putText(canvas, run, (at[0] + 26, at[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(canvas, title, (10, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(canvas, "training step", (width // 2 - 50, height - 46 - extra), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    plots.LinePlot(width, height, (0, 0, 0, 0), (0, 1), (0, 1), canvas).save(path)


def learning_curve(results_paths, scores=None, out=None, title="learning curve"):
    """`--curve`: the rows of a learning curve from its checkpoints' evaluation results (and their --score rows,
    by checkpoint path), written as <out>.json and <out>.png beside each other when out is given."""
    rows, scores = [], {os.path.abspath(k): v for k, v in (scores or {}).items()}
    for path in results_paths:
        with open(path) as f:
            result = json.load(f)
        # its --score row's key: an --eval-only run's checkpoint, or a trained run's own, the ckpt.pt beside its results
        ckpt = result.get("config", {}).get("ckpt") or os.path.join(os.path.dirname(path), "ckpt.pt")
        rows.append(curve_point(result, ckpt, scores.get(os.path.abspath(ckpt))))
    rows.sort(key=lambda r: (r["run"], r["step"]))
    for r in rows:
        print(f"{r['run']} step {r['step']:6d}: {r['success']}/{r['episodes']} success, " + ", ".join(
            f"{k} {v}" for k, v in r.items() if k not in ("run", "step", "success", "episodes", "ci95")), flush=True)
    if out:
        common.write_json(out + ".json", rows)
        plot_curve(rows, out + ".png", title)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--report", action="store_true", help="write results/README.md and the README's results section")
    p.add_argument("--speed", action="store_true", help="measure training and acting speed instead")
    p.add_argument("--score", nargs="+", default=None, metavar="CKPT",
                   help="the offline score of these checkpoints on held-out demonstrations, instead (minutes, no rollouts)")
    p.add_argument("--score-episodes", type=int, default=VALID_EPISODES, help="--score: held-out demonstrations per task")
    p.add_argument("--curve", nargs="+", default=None, metavar="RESULTS",
                   help="learning curves from these results.json of runs' checkpoints, a line a run (with --score: of those checkpoints)")
    p.add_argument("--curve-out", default=None, help="--curve: write <this>.json and <this>.png")
    p.add_argument("--curve-title", default="learning curve", help="--curve: the figure's title")
    p.add_argument("--methods", nargs="+", default=None, choices=list(RUNS),
                   help="run names (default: all; moe_gated then runs on the bottle only)")
    p.add_argument("--tasks", nargs="+", default=TASK_ORDER, choices=list(sim_tasks.TASKS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--device", default="auto", help="cpu, cuda or auto")
    p.add_argument("--jobs", type=int, default=1, help="runs at once (for more cores or a GPU)")
    p.add_argument("--obs", choices=("image", "state"), default=None,
                   help="the scripts' observation (default theirs); state runs are named <method>-state")
    p.add_argument("--steps", type=int, default=None, help="override each method's training steps")
    p.add_argument("--lr", type=float, default=None, help="override each method's learning rate")
    p.add_argument("--demos", type=int, default=None, help="override the demonstrations per task")
    p.add_argument("--eval-episodes", type=int, default=None, help="override the evaluation episodes")
    p.add_argument("--repeats", type=int, default=7, help="--speed: timed action-chunk predictions per method")
    p.add_argument("--train-steps", type=int, default=5, help="--speed: timed training steps per method and setting")
    p.add_argument("--noise-draws", type=int, default=None, help="--speed: the new setting's noise draws (default: the scripts')")
    p.add_argument("--threads", type=int, default=None, help="--speed: the new setting's CPU threads (default: the scripts')")
    args = p.parse_args(argv)
    if args.curve:
        rows = score(args.score, common.resolve_device(args.device), args.score_episodes) if args.score else []
        learning_curve(args.curve, {os.path.normpath(r["checkpoint"]): r for r in rows}, args.curve_out, args.curve_title)
    elif args.score:
        score(args.score, common.resolve_device(args.device), args.score_episodes)
    elif args.speed:
        speed([m for m in args.methods or list(RUNS) if m != "moe_gated"], args.tasks[0], common.resolve_device(args.device),
              args.repeats, args.train_steps, args.noise_draws, args.threads, args.obs)
    elif args.report:
        print(write_report())
    else:
        run_all(args)


if __name__ == "__main__":
    main()
