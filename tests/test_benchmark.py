"""benchmark.py: the report's numbers on a small fixture, and a tiny end-to-end pass."""
import argparse
import importlib
import inspect
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import benchmark
import common
import plots
import sim_tasks

ROOT = Path(__file__).resolve().parents[1]


def fake_result(method, task, seed, outcomes, hidden=None, attempts=None, shown=None, contact=None, reached_stop=None,
                stage=None, reflex_cause=None, sim_version=None):
    episodes = []
    for i, outcome in enumerate(outcomes):
        episodes.append(dict(seed=i, hidden=(hidden or [0.0] * len(outcomes))[i], outcome=outcome, steps=10 + i,
                             grasp_attempts=(attempts or [1] * len(outcomes))[i],
                             contact=contact or [False, True], shown=shown or {}))
        if reached_stop is not None:
            episodes[-1]["reached_stop"] = reached_stop[i]
        if stage is not None:
            episodes[-1].update(stage=stage[i], reflex_cause=(reflex_cause or [None] * len(outcomes))[i])
    wins = outcomes.count("success")
    evaluation = dict(per_episode=episodes, eval_seconds=60.0, **({"sim_version": sim_version} if sim_version else {}))
    return dict(method=method, task=task, seed=seed, success_rate=wins / len(outcomes), episodes=len(outcomes),
                ci95=[0, 1], training=dict(steps=3, train_seconds=120.0), evaluation=evaluation)


def write(folder, task, name, seed, result):
    path = folder / "results" / task / f"{name}-seed{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result))


def test_report_tables_on_a_fixture(tmp_path):
    write(tmp_path, "lid", "gating", 0, fake_result("gating", "lid", 0, ["success"] * 7 + ["reflex"] * 3,
                                                    attempts=[1, 1, 2, 2, 2, 1, 1, 1, 1, 1],
                                                    reached_stop=[True] * 7 + [False, True, False]))
    write(tmp_path, "lid", "gating", 1, fake_result("gating", "lid", 1, ["success"] * 5 + ["timeout"] * 5,
                                                    contact=[False, False]))
    write(tmp_path, "bottle", "ours", 0, fake_result(
        "ours", "bottle", 0, ["success", "success", "wrong_plate", "success"], hidden=[0.05, 0.55, 0.55, 0.05],
        shown={"phi": [0.0, 1.0], "w_torque": [0.0, 0.6]}, contact=[False, True]))
    readme = tmp_path / "README.md"
    readme.write_text("# Title\n\nintro\n")
    text = benchmark.write_report(str(readme), str(tmp_path / "results"))
    lines = text.splitlines()
    gating = next(line for line in lines if line.startswith("| Torque Gating |"))
    # lid pools both seeds: 12/20, Wilson [39, 78]; two seeds in that cell, at 70% and 50% each
    assert "12/20 = 60% [39, 78] (2 seeds: 50-70%)" in gating and "(incomplete)" in gating
    ours = next(line for line in lines if line.startswith("| Ours |"))
    assert "3/4 = 75% [30, 95]" in ours
    table_ii = lines[lines.index("### Table II: bottle, empty versus full"):]
    ours_ii = next(line for line in table_ii if line.startswith("| Ours |"))
    assert "2/2 = 100%" in ours_ii and "1/2 = 50%" in ours_ii
    table_iii = lines[lines.index("### Table III: lid, first-attempt success and executed steps"):]
    gating_iii = next(line for line in table_iii if line.startswith("| Torque Gating |"))
    assert "9/20 = 45%" in gating_iii and "| 14.5 |" in gating_iii  # seed 0: 4 first-attempt wins, seed 1: 5
    table_iv = lines[lines.index("### Table IV: ablation on the bottle, and the weights in and out of contact"):]
    assert "| 0.000 / 0.600 |" in next(line for line in table_iv if line.startswith("| Ours |"))
    assert "| bottle | Ours | 3/4 = 75% [30, 95] | - | 0.000 / 0.600 |" in lines
    # what the rollouts show; seed 1 predates the reached_stop record, so only seed 0's 3 failures count
    assert ("- `gating` on `lid`: 8 failures, most often `timeout` (5); in 2 of the 3 failures that record it, "
            "the lid had not reached its stop; 5 never touched the lid.") in lines
    assert "- `ours` on `bottle`: 1 failure, most often `wrong_plate` (1); 1 wrong plate, 1 with the full bottle." in lines
    body = readme.read_text()
    assert body.startswith("# Title\n\nintro\n") and benchmark.README_START in body
    again = benchmark.write_report(str(readme), str(tmp_path / "results"))
    assert again == text and readme.read_text() == body  # regenerates byte for byte
    assert (tmp_path / "results" / "fig5_w_torque.png").exists() and (tmp_path / "results" / "fig4_torque.png").exists()
    section = body[body.index(benchmark.README_START):]
    assert "| Torque Gating |" in section and "Table II" not in section  # the README gets Table I alone
    assert "](results/README.md)" in section
    assert "![Fig. 5](fig5_w_torque.png)" in (tmp_path / "results" / "README.md").read_text()  # linked from where it sits


def test_table_i_pools_the_seeds_of_a_cell_and_shows_their_spread(tmp_path):
    for seed, wins in enumerate([3, 4, 2]):  # three seeds of vision_only on the lid: 30%, 40%, 20%
        write(tmp_path, "lid", "vision_only", seed, fake_result("vision_only", "lid", seed, ["success"] * wins + ["timeout"] * (10 - wins)))
    write(tmp_path, "bottle", "vision_only", 0, fake_result("vision_only", "bottle", 0, ["success"] * 3 + ["reflex"] * 7))
    cells = benchmark.load_results(str(tmp_path / "results"))
    assert [r["seed"] for r in cells["lid", "vision_only"]] == [0, 1, 2]
    row = next(line for line in benchmark.report_markdown(cells).splitlines() if line.startswith("| Vision-only |"))
    cells_of_row = [c.strip() for c in row.strip("|").split("|")]
    # bottle, connector, lid: the lid's 30 episodes pooled (9/30, Wilson [17, 48]) and the seeds' 20-40% beside them;
    # one seed has no spread to show; the paper's real-robot counts stay in the last column
    assert cells_of_row[1:4] == ["3/10 = 30% [11, 60] (1 seed)", "-", "9/30 = 30% [17, 48] (3 seeds: 20-40%)"]
    assert cells_of_row[-1] == "8/20, 0/10, 7/20, 30.0%"


def test_disagreements_with_the_paper_are_ranked_by_gap_and_at_most_five(tmp_path):
    # on the lid the simulation orders Table I nearly the other way round from the paper's robot (ours 18/20 there)
    lid = dict(vision_only=6, aux_torque=5, moe=4, moe_raw_torque=3, concat=2, gating=1, ours=0)  # wins of 10
    for name, wins in lid.items():
        write(tmp_path, "lid", name, 0, fake_result(name, "lid", 0, ["success"] * wins + ["timeout"] * (10 - wins)))
    text = benchmark.report_markdown(benchmark.load_results(str(tmp_path / "results")))
    lines = text.splitlines()
    section = lines[lines.index("### Where this disagrees with the paper"):lines.index("### What the failed rollouts show")]
    sentences = [line for line in section if line.startswith("- ")]
    # gaps: vision_only > ours 60 + 55 points, aux_torque > ours 50 + 55, moe > ours 40 + 55,
    # vision_only > gating 50 + 40, all four beyond the noise; then the largest within it, aux_torque >
    # gating 40 + 40 (5/10 against 1/10); the smaller ones are left off
    assert sentences == [
        "- On `lid`, Vision-only (6/10 = 60%) beats Ours (0/10 = 0%), unlike the paper (7/20 = 35% vs 18/20 = 90% on the real robot).",
        "- On `lid`, Auxiliary Goals (5/10 = 50%) beats Ours (0/10 = 0%), unlike the paper (7/20 = 35% vs 18/20 = 90% on the real robot).",
        "- On `lid`, MoE (4/10 = 40%) beats Ours (0/10 = 0%), unlike the paper (7/20 = 35% vs 18/20 = 90% on the real robot).",
        "- On `lid`, Vision-only (6/10 = 60%) beats Torque Gating (1/10 = 10%), unlike the paper (7/20 = 35% vs 15/20 = 75% on the real robot).",
        "- On `lid`, Torque Gating (1/10 = 10%) does no better than Auxiliary Goals (5/10 = 50%), unlike the paper (15/20 = 75% vs 7/20 = 35% on the real robot)."]
    assert len(benchmark.disagreements(benchmark.load_results(str(tmp_path / "results")), limit=100)) > 5
    # the failure lists keep their own heading, apart from the sentences
    failures = lines[lines.index("### What the failed rollouts show"):]
    assert "- `ours` on `lid`: 10 failures, most often `timeout` (10)." in failures and "- `ours` on `lid`" not in "".join(section)


def test_a_reversal_within_the_noise_is_told_as_no_better_and_comes_after_a_clear_one(tmp_path):
    # Newcombe's interval of the difference: 5/10 vs 0/10 is clear, 5/10 vs 1/10 and 25/50 vs 20/50 are not
    assert benchmark.clearly_ahead(5, 10, 0, 10) and not benchmark.clearly_ahead(5, 10, 1, 10)
    assert not benchmark.clearly_ahead(25, 50, 20, 50) and not benchmark.clearly_ahead(20, 50, 25, 50)
    # vision_only leads ours by one episode (gap 2 + 55 points), and gating by 19 (38 + 40 points)
    for name, wins in dict(vision_only=21, ours=20, gating=2).items():
        write(tmp_path, "lid", name, 0, fake_result(name, "lid", 0, ["success"] * wins + ["timeout"] * (50 - wins)))
    # the robot's 1/10 against 0/10 on the connector is itself within the noise: no disagreement to tell
    for name, wins in dict(concat=25, aux_torque=7).items():
        write(tmp_path, "connector", name, 0, fake_result(name, "connector", 0, ["success"] * wins + ["timeout"] * (50 - wins)))
    assert benchmark.disagreements(benchmark.load_results(str(tmp_path / "results"))) == [
        "On `lid`, Vision-only (21/50 = 42%) beats Torque Gating (2/50 = 4%), unlike the paper (7/20 = 35% vs 15/20 = 75% on the real robot).",
        "On `lid`, Ours (20/50 = 40%) does no better than Vision-only (21/50 = 42%), unlike the paper (18/20 = 90% vs 7/20 = 35% on the real robot)."]


def test_a_tie_in_the_paper_or_an_agreeing_order_is_no_disagreement(tmp_path):
    # the paper has vision_only and aux_torque at 7/20 on the lid, and gating above both
    for name, wins in dict(vision_only=6, aux_torque=2, gating=8).items():
        write(tmp_path, "lid", name, 0, fake_result(name, "lid", 0, ["success"] * wins + ["timeout"] * (10 - wins)))
    assert benchmark.disagreements(benchmark.load_results(str(tmp_path / "results"))) == []


def test_the_success_figure_draws_each_run_with_its_interval_and_regenerates_byte_for_byte(tmp_path):
    write(tmp_path, "lid", "gating", 0, fake_result("gating", "lid", 0, ["success"] * 7 + ["reflex"] * 3))
    write(tmp_path, "lid", "gating", 1, fake_result("gating", "lid", 1, ["success"] * 5 + ["reflex"] * 5))
    write(tmp_path, "lid", "ours-expert-loss", 0, fake_result("ours-expert-loss", "lid", 0, ["success"] * 2 + ["reflex"] * 8))
    write(tmp_path, "bottle", "moe_gated", 0, fake_result("moe_gated", "bottle", 0, ["success"] * 3 + ["reflex"]))
    write(tmp_path, "bottle", "ours", 0, fake_result("ours", "bottle", 0, ["success"] * 4))
    write(tmp_path, "lid", "ours", 0, fake_result("ours", "lid", 0, ["reflex"] * 4))
    cells = benchmark.load_results(str(tmp_path / "results"))
    drawn = benchmark.plot_success(cells, str(tmp_path / "success.png"))
    # Table I's order, the variant right after its method, the torque-gated MoE after Table I; seeds pooled
    assert [(d["run"], d["task"], d["wins"], d["n"]) for d in drawn] == [
        ("gating", "lid", 12, 20), ("ours", "bottle", 4, 4), ("ours", "lid", 0, 4), ("ours-expert-loss", "lid", 2, 10),
        ("moe_gated", "bottle", 3, 4)]
    img = cv2.cvtColor(cv2.imread(str(tmp_path / "success.png")), cv2.COLOR_BGR2RGB)
    lid = plots.JOINT_COLOURS[benchmark.TASK_ORDER.index("lid")]
    gating = drawn[0]
    x, y = gating["at"]
    assert tuple(img[y, x]) == lid  # the point sits at its rate, in its task's colour
    # the error bar spans the Wilson interval: the point divides it as 60% divides [38.7%, 78.1%]
    xs = [k for k in range(img.shape[1] - 120) if tuple(img[y, k]) == lid]  # left of the legend
    lo, hi = sim_tasks.wilson_interval(12, 20)
    assert abs((x - xs[0]) / (xs[-1] - xs[0]) - (0.6 - lo) / (hi - lo)) < 0.03
    # write_report draws it beside the report, linked from both files, and draws it again byte for byte
    readme = tmp_path / "README.md"
    benchmark.write_report(str(readme), str(tmp_path / "results"))
    figure = tmp_path / "results" / "success.png"
    first = figure.read_bytes()
    assert first == (tmp_path / "success.png").read_bytes()
    figure.unlink()
    benchmark.write_report(str(readme), str(tmp_path / "results"))
    assert figure.read_bytes() == first
    assert "![success](results/success.png)" in readme.read_text()
    assert "![success](success.png)" in (tmp_path / "results" / "README.md").read_text()


def test_a_run_at_another_budget_is_reported_beside_the_default_and_kept_out_of_table_i(tmp_path):
    write(tmp_path, "lid", "gating", 0, fake_result("gating", "lid", 0, ["success"] * 3 + ["reflex"] * 7))
    longer = fake_result("gating", "lid", 0, ["success"] * 4 + ["reflex"] * 6)
    longer["training"]["steps"] = 8000
    args = argparse.Namespace(steps=8000, lr=None, demos=None, eval_episodes=None)
    name = benchmark.variant("gating", args)
    assert name == "gating-steps8000"
    recipe = argparse.Namespace(steps=None, lr=1e-4, demos=None, eval_episodes=None)
    assert benchmark.variant("gating", recipe) == "gating-lr1e-4"
    state = argparse.Namespace(obs="state", steps=8000, lr=None, demos=None, eval_episodes=None)
    assert benchmark.variant("gating", state) == "gating-state-steps8000"  # the other observation never takes its place
    assert benchmark.base_run("gating-state-steps8000") == "gating"
    write(tmp_path, "lid", name, 0, longer)
    lines = benchmark.report_markdown(benchmark.load_results(str(tmp_path / "results"))).splitlines()
    gating = next(line for line in lines if line.startswith("| Torque Gating |"))
    assert "3/10 = 30% [11, 60] (1 seed)" in gating  # Table I holds the default run only
    assert "| lid | gating-steps8000 | 8000 | 4/10 = 40% [17, 69] | 3/10 = 30% [11, 60] (3 steps) |" in lines


def test_the_ablation_runs_on_the_bottle_unless_asked_for_by_name():
    every = benchmark.planned_runs(benchmark.TASK_ORDER, list(benchmark.RUNS), [0])
    # Table I's seven methods and the remedy ours-expert-loss on all three tasks, the ablation on the bottle
    assert len(every) == 8 * 3 + 1 and ("bottle", "moe_gated", 0) in every and ("lid", "moe_gated", 0) not in every
    assert ("connector", "ours-expert-loss", 0) in every
    named = benchmark.planned_runs(["lid", "connector"], ["moe_gated"], [0, 1], ablation_everywhere=True)
    assert named == [("lid", "moe_gated", 0), ("lid", "moe_gated", 1), ("connector", "moe_gated", 0), ("connector", "moe_gated", 1)]


def test_tiny_benchmark_pass_is_resumable(tmp_path, lid_data):
    (tmp_path / "data").mkdir()
    shutil.copyfile(lid_data, tmp_path / "data" / "lid.npz")  # the suite's two demonstrations: no new dataset to make
    cmd = [sys.executable, str(ROOT / "benchmark.py"), "--tasks", "lid", "--methods", "gating",
           "--steps", "2", "--lr", "1e-4", "--demos", "2", "--eval-episodes", "1"]
    first = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stdout[-2000:] + first.stderr[-2000:]
    assert "[1/1]" in first.stdout
    for name in ("gating",):  # named by what was overridden, never in place of a default run
        result = json.loads((tmp_path / "results" / "lid" / f"{name}-steps2-lr1e-4-demos2-episodes1-seed0.json").read_text())
        assert result["method"] == name and result["training"]["steps"] == 2 and result["config"]["lr"] == 1e-4
    assert not (tmp_path / "results" / "lid" / "gating-seed0.json").exists()
    done = tmp_path / "runs" / "lid" / "gating-steps2-lr1e-4-demos2-episodes1-seed0" / "results.json"
    start = done.stat().st_mtime
    second = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert second.returncode == 0 and done.stat().st_mtime == start


def test_fig5_names_the_task_of_the_episode_it_draws(tmp_path):
    def result(task, outcome):
        episode = {"seed": 7 if task == "lid" else 3, "outcome": outcome, "contact": [False, True],
                   "shown": {"w_torque": [0.0, 0.5], "phi": [0.0, 1.0]}}
        return {"task": task, "evaluation": {"per_episode": [episode]}}
    # the bottle run has no success, so the lid run's success is drawn and must be named as the lid's
    rollouts = benchmark.fig5_rollouts({("bottle", "ours"): [result("bottle", "timeout")], ("lid", "ours"): [result("lid", "success")]})
    (title,) = benchmark.plot_w_torque(rollouts, str(tmp_path / "f.png"))
    assert title.startswith("ours on lid, episode seed 7 (success)")


def test_fig5_draws_moe_beside_ours_on_the_same_task_and_episode_seed(tmp_path):
    ours = dict(shown={"phi": [0.0, 1.0, 1.0], "w_torque": [0.0, 1e-6, 2e-6]}, contact=[False, True, True])
    write(tmp_path, "lid", "ours", 0, fake_result("ours", "lid", 0, ["timeout", "success"], **ours))
    moe = dict(shown={"w_vision": [0.5, 0.4, 0.3], "w_torque": [0.5, 0.6, 0.7]}, contact=[False, True, True])
    write(tmp_path, "lid", "moe", 0, fake_result("moe", "lid", 0, ["success", "reflex", "success"], **moe))
    write(tmp_path, "bottle", "moe_gated", 0, fake_result("moe_gated", "bottle", 0, ["success"], **moe))  # another task
    cells = benchmark.load_results(str(tmp_path / "results"))
    rollouts = benchmark.fig5_rollouts(cells)
    # ours's first success is its episode seed 1; moe's episode of seed 1 is drawn beside it though it failed
    assert [(name, task, e["seed"], e["outcome"]) for name, task, e in rollouts] == [
        ("ours", "lid", 1, "success"), ("moe", "lid", 1, "reflex")]
    titles = benchmark.plot_w_torque(rollouts, str(tmp_path / "f.png"))
    assert titles == ["ours on lid, episode seed 1 (success): w_torque per step, max 2e-06",
                      "moe on lid, episode seed 1 (reflex): w_torque per step, max 0.7"]
    img = cv2.cvtColor(cv2.imread(str(tmp_path / "f.png")), cv2.COLOR_BGR2RGB)
    assert img.shape == (300, 1600, 3)
    line = (img == plots.JOINT_COLOURS[0]).all(axis=-1)  # w_torque's curve, in both panels
    assert line[:, :800].any() and line[:, 800:].any()
    text = benchmark.report_markdown(cells)
    assert "Fig. 5: w_torque over one rollout of ours on `lid` (left) and over one of `moe` on the same task (right" in text
    # with no MoE run on ours's task, Fig. 5 is ours alone
    assert [name for name, _, _ in benchmark.fig5_rollouts({k: v for k, v in cells.items() if k[1] != "moe"})] == ["ours"]


def test_the_weights_table_gives_a_weight_no_run_records_as_a_dash(tmp_path):
    # ours and its variants record no w_vision (their vision weight is 1 - w_torque); MoE records both
    ours = dict(shown={"phi": [0.0, 1.0, 1.0], "w_torque": [0.0, 1e-6, 2e-6]}, contact=[False, True, True])
    moe = dict(shown={"w_vision": [0.5, 0.4, 0.3], "w_torque": [0.5, 0.6, 0.7]}, contact=[False, True, True])
    for name, shown in (("ours-expert-loss", ours), ("moe", moe)):
        write(tmp_path, "lid", name, 0, fake_result(name, "lid", 0, ["success"], **shown))
    text = benchmark.report_markdown(benchmark.load_results(str(tmp_path / "results")))
    rows = {name: [line for line in text.splitlines() if line.startswith(f"| lid | {benchmark.RUNS[name][2]} | ")]
            for name in ("moe", "ours-expert-loss")}
    assert rows["moe"][0].endswith("| 0.500 / 0.350 | 0.500 / 0.650 |")
    assert rows["ours-expert-loss"][0].endswith("| - | 0.000 / 1.5e-06 |")


def test_every_method_defaults_to_the_same_learning_rate_and_budget():
    # Table I compares the methods at their defaults, so one learning rate and one budget for all of them
    lr = inspect.signature(common.make_optimizer).parameters["lr"].default
    base = importlib.import_module("vision_only").parse_args(["--task", "lid"])
    assert base.lr == lr
    for script in sorted({script for script, _, _ in benchmark.RUNS.values()}):
        args = importlib.import_module(script).parse_args(["--task", "lid"])
        assert (args.lr, args.steps, args.batch_size) == (base.lr, base.steps, base.batch_size), script


def test_speed_measures_the_old_settings_beside_the_new(capsys):
    rows = benchmark.speed(["vision_only"], "lid", torch.device("cpu"), repeats=1, train_steps=1, noise_draws=2)
    (row,) = rows
    assert row["method"] == "vision_only" and row["steps"].keys() == row["latency_ms"].keys() == {"old", "new"}
    # a sample is one window's noise draw: 64 windows a step, twice over at the new setting
    assert row["samples"]["old"] == 64 * row["steps"]["old"] and row["samples"]["new"] == 2 * 64 * row["steps"]["new"]
    out = capsys.readouterr().out
    assert "old = fp32, 1 noise draw, DataLoader" in out and "2 noise draws" in out and out.count("vision_only") == 1


def test_funnel_counts_the_stages_reached_and_how_failures_ended(tmp_path):
    write(tmp_path, "lid", "gating", 0, fake_result(
        "gating", "lid", 0, ["success", "forced", "reflex", "timeout"], sim_version="2",
        stage=["success", "at the stop", "grasped", "none"], reflex_cause=[None, None, "pulling against the latch", None]))
    write(tmp_path, "bottle", "ours", 0, fake_result("ours", "bottle", 0, ["wrong_plate", "success"], sim_version="2",
                                                     stage=["weighed", "success"]))
    text = benchmark.report_markdown(benchmark.load_results(str(tmp_path / "results")))
    lines = text.splitlines()
    assert "| lid | episodes | touched | grasped | turned 10 deg | at the stop | success | how the failures ended |" in lines
    # touched: 3 (all but "none"), grasped 3, turned 2, at the stop 2, success 1
    assert "| gating | 4 | 3 | 3 | 2 | 2 | 1 | forced: 1, reflex (pulling against the latch): 1, timeout: 1 |" in lines
    assert "| ours | 2 | 2 | 2 | 2 | 2 | 1 | wrong_plate: 1 |" in lines


def test_report_refuses_to_mix_simulator_versions(tmp_path):
    write(tmp_path, "lid", "gating", 0, fake_result("gating", "lid", 0, ["success"], sim_version="2", stage=["success"]))
    write(tmp_path, "lid", "ours", 0, fake_result("ours", "lid", 0, ["success"]))  # made before versions were recorded
    try:
        benchmark.load_results(str(tmp_path / "results"))
    except ValueError as err:
        assert "mixes runs of simulator versions 1 (1 files" in str(err) and "2 (1 files" in str(err)
    else:
        raise AssertionError("a folder of two simulator versions was reported")


def test_each_task_keeps_its_own_simulator_version(tmp_path):
    write(tmp_path, "lid", "gating", 0, fake_result("gating", "lid", 0, ["success"], sim_version="2", stage=["success"]))
    (tmp_path / "results" / "curves").mkdir()
    (tmp_path / "results" / "curves" / "lid-state.json").write_text("[]")  # a learning curve's rows beside the runs: no task
    write(tmp_path, "bottle", "gating", 0, fake_result("gating", "bottle", 0, ["success"], sim_version="3", stage=["success"]))
    cells = benchmark.load_results(str(tmp_path / "results"))
    assert benchmark.versions_line(cells) == f"bottle 3, connector {sim_tasks.SIM_VERSIONS['connector']}, lid 2"
    write(tmp_path, "bottle", "ours", 0, fake_result("ours", "bottle", 0, ["success"], sim_version="2", stage=["success"]))
    with pytest.raises(ValueError, match="bottle mixes runs of simulator versions 2 .1 files.*3 .1 files"):
        benchmark.load_results(str(tmp_path / "results"))


def test_a_run_of_an_older_world_version_is_not_skipped(tmp_path):
    result = tmp_path / "results.json"
    assert not benchmark.finished(str(result), "bottle")
    for version, done in (("2", False), (sim_tasks.SIM_VERSIONS["bottle"], True)):
        result.write_text(json.dumps(fake_result("vision_only", "bottle", 0, ["success"], sim_version=version)))
        assert benchmark.finished(str(result), "bottle") == done


def test_a_variant_is_reported_beside_the_run_it_varies():
    assert benchmark.base_run("ours-expert-loss-steps1500-episodes20") == "ours-expert-loss"
    assert benchmark.base_run("ours-expert-loss") == "ours"
    assert benchmark.base_run("moe_raw_torque-lr1e-4") == "moe_raw_torque"
    assert benchmark.base_run("gating-steps8000") == "gating"


def test_speed_trains_a_variant_with_its_own_loss(monkeypatch):
    import ours
    seen, compute_loss = [], ours.Policy.compute_loss
    monkeypatch.setattr(ours.Policy, "compute_loss", lambda self, batch, noise_draws=1:
                        seen.append(self.expert_loss) or compute_loss(self, batch, noise_draws))
    benchmark.speed(["ours-expert-loss"], "lid", torch.device("cpu"), repeats=1, train_steps=1)
    assert seen and all(seen)  # every timed step of ours-expert-loss trains with --expert-loss's loss


def test_speed_times_ours_chunk_in_contact(monkeypatch):
    # the latency that matters is in contact, where ours blends both U-Nets' predictions (in free space only one runs)
    import ours
    seen, predict_noise = [], ours.Policy.predict_noise

    def spy(self, noisy_actions, t, global_cond, experts=False):
        if not self.training:  # acting: the timed chunks
            seen.append(global_cond["phi"].tolist())
        return predict_noise(self, noisy_actions, t, global_cond, experts)
    monkeypatch.setattr(ours.Policy, "predict_noise", spy)
    benchmark.speed(["ours"], "lid", torch.device("cpu"), repeats=1, train_steps=1)
    assert seen and all(phi == [1.0] for phi in seen), seen


def test_speed_times_the_state_observation_at_its_own_sizes(monkeypatch):
    import gating
    seen, compute_loss = [], gating.Policy.compute_loss
    monkeypatch.setattr(gating.Policy, "compute_loss", lambda self, batch, noise_draws=1:
                        seen.append((self.scene_encoder.obs, [m[0].out_channels for m in self.noise_pred_net.down_modules]))
                        or compute_loss(self, batch, noise_draws))
    benchmark.speed(["gating"], "lid", torch.device("cpu"), repeats=1, train_steps=1, obs_mode="state")
    assert seen and all(s == ("state", common.RECIPES["state"]["down_dims"]) for s in seen), seen


def test_report_says_when_a_cell_pools_runs_of_different_package_versions(tmp_path):
    old = dict(torch="2.13.0", numpy="2.4.6", mujoco="4.1.0")
    for seed, versions in ((0, None), (1, old)):  # seed 0 from before versions were recorded
        result = fake_result("gating", "lid", seed, ["success"], sim_version="2", stage=["success"])
        write(tmp_path, "lid", "gating", seed, dict(result, **({"versions": versions} if versions else {})))
    first_paragraph = lambda: benchmark.report_markdown(benchmark.load_results(str(tmp_path / "results"))).split("\n\n")[1]  # noqa: E731
    assert "lid gating (seed 0: not recorded; seed 1: mujoco 4.1.0, numpy 2.4.6, torch 2.13.0)" in first_paragraph()
    write(tmp_path, "lid", "gating", 0, dict(fake_result("gating", "lid", 0, ["success"], sim_version="2", stage=["success"]),
                                             versions=dict(old, mujoco="4.2.0")))
    assert "seed 0: mujoco 4.2.0" in first_paragraph() and "different package versions" in first_paragraph()
    write(tmp_path, "lid", "gating", 0, dict(fake_result("gating", "lid", 0, ["success"], sim_version="2", stage=["success"]),
                                             versions=old))
    assert "different" not in first_paragraph() and "mujoco 4.1.0, numpy 2.4.6, torch 2.13.0" in first_paragraph()
    # no run records them (every committed result so far): the report says nothing, as before they were recorded
    for seed in (0, 1):
        write(tmp_path, "lid", "gating", seed, fake_result("gating", "lid", seed, ["success"], sim_version="2", stage=["success"]))
    assert "package" not in benchmark.report_markdown(benchmark.load_results(str(tmp_path / "results")))




def test_the_offline_score_tells_a_trained_checkpoint_from_an_untrained_one(lid_cwd, tmp_path, monkeypatch):
    """--score: each checkpoint's sampled chunks against demonstrations, over all, free-space and deciding windows.
    Scored here on the two demonstrations it trained on (seed 0; the command's default is seed 1's held-out ones),
    250 steps of training bring the error to under 0.8 of an untrained policy's over all windows and under 0.9
    over each subset (measured: 0.74, free 0.78, deciding 0.69 of it; a 2000-step run on the 150 lid
    demonstrations scores 0.07 on 20 held-out ones, 0.012 at 16000 steps)."""
    import gating
    from conftest import tiny_args
    monkeypatch.chdir(lid_cwd)
    dataset = common.SequenceDataset("data/lid.npz", obs="state")
    sizes = dict(obs="state", image_width=8, down_dims=[32, 64, 128], contact_threshold=2.5)
    paths = {}
    for name, steps in (("untrained", 0), ("trained", 250)):
        common.seed_everything(0)
        policy = gating.Policy(common.Normalizer.from_data(dataset.arrays), **sizes)
        if steps:  # its live weights: 250 steps are too few for the EMA's to catch up
            common.train(policy, dataset, tiny_args(gating, steps=steps, batch_size=32, lr=1e-3, log_every=1000), torch.device("cpu"))
        paths[name] = tmp_path / f"{name}.pt"
        common.save_checkpoint(paths[name], dict(method="gating", task="lid", model=policy.state_dict(), train_info=dict(steps=steps),
                                                 config=dict(sizes, obs_horizon=2, pred_horizon=16, action_horizon=8)))
    untrained, trained = benchmark.score([paths["untrained"], paths["trained"]], torch.device("cpu"), episodes=2, seed=0)
    assert (lid_cwd / "data" / "lid-valid.npz").exists() and untrained["windows"] == trained["windows"] == len(dataset)
    assert 0 < trained["deciding_windows"] < trained["windows"] and trained["step"] == 250
    for key, ratio in (("all", 0.8), ("free", 0.9), ("deciding", 0.9)):
        assert trained[key] < ratio * untrained[key], (key, trained[key], untrained[key])
    # the windows it scores apart: free space at the current step, and the chunk that holds the decision
    held_out, windows = benchmark.validation_data("lid", "state", (2, 16, 8), episodes=2, seed=0)
    with np.load("data/lid-valid.npz") as z:
        current = held_out.frames[:, 1]
        assert np.array_equal(windows["free"], z["free"][current])
        decided = np.flatnonzero(z["decision"])
        assert all(any(c <= d < c + 8 for d in decided) == flag for c, flag in zip(current, windows["deciding"]))


def test_a_learning_curve_counts_each_checkpoints_funnel_and_draws_each_run(tmp_path):
    paths = []
    for run in ("gating-curve-seed0", "vision_only-curve-seed0"):
        for steps, outcomes, stages, causes in ((2000, ["reflex", "reflex", "success"], ["touched", "grasped", "success"],
                                                 ["pressing down", "pressing down", None]),
                                                (4000, ["success", "forced", "success"], ["success", "at the stop", "success"],
                                                 [None, None, None])):
            result = fake_result(run.split("-")[0], "lid", 0, outcomes, stage=stages, reflex_cause=causes, sim_version="3")
            result["training"]["steps"] = steps
            result["config"] = dict(ckpt=f"runs/lid/{run}/ckpt-step{steps}.pt")
            paths.append(tmp_path / f"{run}-{steps}.json")
            paths[-1].write_text(json.dumps(result))
    scores = {os.path.normpath(f"runs/lid/gating-curve-seed0/ckpt-step{s}.pt"): dict(all=a, free=f, deciding=d)
              for s, a, f, d in ((2000, 0.2, 0.3, 0.1), (4000, 0.1, 0.2, 0.05))}
    # a trained run's own results.json (no --ckpt, no --out) is named by the folder it lies in
    final = fake_result("gating", "lid", 0, ["success"] * 3, stage=["success"] * 3, sim_version="3")
    final["training"]["steps"], final["config"] = 6000, {}
    (tmp_path / "gating-curve-seed0").mkdir()
    paths.append(tmp_path / "gating-curve-seed0" / "results.json")
    paths[-1].write_text(json.dumps(final))
    scores[str(tmp_path / "gating-curve-seed0" / "ckpt.pt")] = dict(all=0.05, free=0.1, deciding=0.02)  # its checkpoint
    rows = benchmark.learning_curve(paths[::-1], scores, str(tmp_path / "curve"), "the lid")
    assert [(r["run"], r["step"]) for r in rows] == [("gating-curve-seed0 (sim 3)", 2000), ("gating-curve-seed0 (sim 3)", 4000),
                                                     ("gating-curve-seed0 (sim 3)", 6000),
                                                     ("vision_only-curve-seed0 (sim 3)", 2000), ("vision_only-curve-seed0 (sim 3)", 4000)]
    assert [r["success"] for r in rows] == [1, 2, 3, 1, 2]
    assert rows[0]["grasped"] == 2 and rows[0]["at the stop"] == 1 and rows[0]["ended"] == {"reflex (pressing down)": 2}
    assert rows[1]["ended"] == {"forced": 1} and rows[1]["score_deciding"] == 0.05 and rows[2]["score_deciding"] == 0.02
    assert "score_deciding" not in rows[4]
    assert json.loads((tmp_path / "curve.json").read_text()) == rows
    img = cv2.imread(str(tmp_path / "curve.png"))[..., ::-1]  # RGB, as plots draws
    assert img.shape == (360, 900, 3)
    for colour in plots.JOINT_COLOURS[:2]:  # a line for each run
        assert (img == colour).all(axis=-1).sum() > 100, colour
