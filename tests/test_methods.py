"""Every method script runs end to end on a tiny budget; unit checks of what can be wrong quietly in the
first three (vision-only, concatenation, gating; the fusions' are in test_fusion_methods.py)."""
import importlib
import inspect
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import common
from conftest import CONTACT_THRESHOLD, TINY, act, fake_obs
import concat
import gating
import sim_tasks
import vision_only

ROOT = Path(__file__).resolve().parents[1]
# run name -> (script, flags, the values each step shows, Policy's keyword arguments beyond the network sizes)
RUNS = {"vision_only": ("vision_only", [], set(), {}),
        "concat": ("concat", [], set(), {}),
        "gating": ("gating", [], {"phi"}, dict(contact_threshold=2.5)),
        "aux_torque": ("aux_torque", [], set(), dict(alpha=0.1)),
        "moe": ("moe", [], {"w_vision", "w_torque"}, dict(variant="moe", contact_threshold=None)),
        "moe_raw_torque": ("moe", ["--raw-torque"], {"w_vision", "w_torque"}, dict(variant="moe_raw_torque", contact_threshold=None)),
        "moe_gated": ("moe", ["--gated"], {"phi", "w_vision", "w_torque"}, dict(variant="moe_gated", contact_threshold=2.5)),
        "ours": ("ours", [], {"phi", "w_torque"}, dict(contact_threshold=2.5, expert_loss=False)),
        "ours-expert-loss": ("ours", ["--expert-loss"], {"phi", "w_torque"}, dict(contact_threshold=2.5, expert_loss=True))}
TINY_FLAGS = ["--down-dims", "16", "32", "64", "--batch-size", "16", "--inference-steps", "2"]


@pytest.mark.parametrize("script", sorted({script for script, *_ in RUNS.values()}))
def test_each_observation_has_its_own_widths_and_budget_unless_the_flags_say(script):
    module = importlib.import_module(script)
    for obs in ("image", "state"):
        args = module.parse_args(["--obs", obs])
        assert (args.steps, args.down_dims) == (common.RECIPES[obs]["steps"], common.RECIPES[obs]["down_dims"])
    # the image mode trains under bf16 where it is native (None), the state mode in fp32 on every CPU
    assert (module.parse_args(["--obs", "image"]).bf16, module.parse_args(["--obs", "state"]).bf16) == (None, False)
    args = module.parse_args(["--obs", "state", "--steps", "7", "--down-dims", "8", "16", "32", "--bf16"])
    assert (args.steps, args.down_dims, args.bf16) == (7, [8, 16, 32], True)
    assert common.RECIPES["state"]["down_dims"] != common.RECIPES["image"]["down_dims"]


def test_a_script_runs_as_a_command(lid_cwd, tmp_path):
    """`python ours.py ...` in a fresh process: it finds data/lid.npz, trains, evaluates and says how it went."""
    run = tmp_path / "run"
    out = subprocess.run([sys.executable, str(ROOT / "ours.py"), "--task", "lid", "--demos", "2", "--steps", "3",
                          "--eval-episodes", "1", *TINY_FLAGS, "--no-video", "--out", str(run)],
                         cwd=lid_cwd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.splitlines()[-1].startswith("ours lid seed 0: success") and "steps/s" in out.stdout
    assert json.loads((run / "results.json").read_text())["training"]["steps"] == 3


@pytest.mark.parametrize("name", ["gating", "ours"])
def test_a_script_sees_the_scene_as_the_objects_poses_with_obs_state(name, lid_cwd, tmp_path, monkeypatch, capsys):
    """--obs state trains on the demonstrations' object_state, never loads an image, names its run apart and
    keeps the mode in its checkpoint: --eval-only with the cameras refuses it."""
    script, flags, _, _ = RUNS[name]
    module = importlib.import_module(script)
    monkeypatch.chdir(lid_cwd)
    argv = ["--task", "lid", "--demos", "2", "--steps", "2", "--eval-episodes", "1", *TINY_FLAGS, "--no-video", "--obs", "state", *flags]
    results = module.main(argv + ["--seed", "7"])  # the run's name: runs/lid/<method>-state-seed7
    run = lid_cwd / "runs" / "lid" / f"{name}-state-seed7"
    assert json.loads((run / "results.json").read_text())["config"]["obs"] == "state" and results["training"]["steps"] == 2
    state = torch.load(run / "ckpt.pt", weights_only=True)
    assert state["model"]["normalizer.object_state_scale"].shape == (17,)  # the lid's visible state
    assert not any("image_encoders" in k for k in state["model"]) and any("state_encoder" in k for k in state["model"])
    with pytest.raises(ValueError, match="obs=state in the checkpoint but image here"):
        module.main(["--task", "lid", "--eval-only", "--ckpt", str(run / "ckpt.pt"), *TINY_FLAGS, *flags])


@pytest.mark.parametrize("name", list(RUNS))
def test_script_runs_end_to_end(name, lid_cwd, tmp_path, monkeypatch, capsys):
    """A 3-step run of the script's main on the suite's two demonstrations trains, evaluates one episode and
    writes a consistent results file, video and checkpoint; --eval-only on that checkpoint rebuilds the same policy.
    In this process (test_a_script_runs_as_a_command runs one as a command), so torch is imported once."""
    script, flags, shown_keys, policy_kwargs = RUNS[name]
    module = importlib.import_module(script)
    run = tmp_path / "run"
    monkeypatch.chdir(lid_cwd)
    module.main(["--task", "lid", "--demos", "2", "--steps", "3", "--eval-episodes", "1", *TINY_FLAGS, "--out", str(run), *flags])
    out = capsys.readouterr().out
    assert out.splitlines()[-1].startswith(f"{name} lid seed 0: success") and "steps/s" in out
    results = json.loads((run / "results.json").read_text())
    assert results["method"] == name and results["task"] == "lid" and results["episodes"] == 1
    assert results["versions"] == common.package_versions() and set(results["versions"]) == {"torch", "numpy", "mujoco"}
    # the rate and its interval are those of the recorded episodes
    episodes = results["evaluation"]["per_episode"]
    wins = sum(e["outcome"] == "success" for e in episodes)
    assert results["training"]["steps"] == 3 and len(episodes) == 1 and results["evaluation"]["outcomes"] == {episodes[0]["outcome"]: 1}
    assert results["success_rate"] == wins / len(episodes) and results["ci95"] == list(sim_tasks.wilson_interval(wins, len(episodes)))
    # each step shows the method's values: phi in {0, 1}, MoE's weights summing to 1, ours's w_torque 0 out of contact
    shown = episodes[0]["shown"]
    assert set(shown) == shown_keys and all(len(v) == episodes[0]["steps"] for v in shown.values())
    assert set(shown.get("phi", [])) <= {0.0, 1.0}
    if name.startswith("moe"):
        assert all(abs(v + t - 1) < 1e-5 for v, t in zip(shown["w_vision"], shown["w_torque"]))
    if name.startswith("ours"):
        assert all(w == 0.0 for p, w in zip(shown["phi"], shown["w_torque"]) if p == 0.0)
    # the two-expert fusions log w_torque and each expert's error at every log step, and draw it
    assert ("fusion" in results["training"]) == (name.startswith(("moe", "ours")))
    assert (run / "fusion.png").exists() == (name.startswith(("moe", "ours")))
    assert (run / "eval.mp4").stat().st_size > 1000
    # the checkpoint holds what rebuilds its Policy ...
    state = torch.load(run / "ckpt.pt", weights_only=True)
    assert state["method"] == name
    assert {k: state["config"][k] for k in inspect.signature(module.Policy).parameters if k != "normalizer"} == dict(
        obs="image", image_encoder="resnet18", image_width=8, down_dims=[16, 32, 64], **policy_kwargs)
    # ... and --eval-only rebuilds it from the same flags and keeps the training record (time and loss); once per script
    if name in ("vision_only", "concat", "gating", "aux_torque", "moe_gated", "ours-expert-loss"):
        again = module.main(["--task", "lid", "--eval-only", "--ckpt", str(run / "ckpt.pt"), "--eval-episodes", "1", *TINY_FLAGS,
                             "--no-video", "--out", str(tmp_path / "again"), *flags])
        assert again["training"] == results["training"] and again["method"] == name
        # the same episodes, action for action: the sampler's noise does not depend on what ran before the evaluation
        assert again["evaluation"]["per_episode"] == results["evaluation"]["per_episode"]


def test_eval_only_refuses_another_methods_checkpoint(tmp_path, lid_data):
    normalizer = common.Normalizer.from_data(common.SequenceDataset(lid_data).arrays)
    policy = concat.Policy(normalizer, **TINY)
    config = dict(image_width=8, down_dims=[16, 32, 64], obs_horizon=2, pred_horizon=16, action_horizon=8)
    ckpt = tmp_path / "ckpt.pt"
    common.save_checkpoint(ckpt, dict(method="concat", task="lid", config=config, model=policy.state_dict(), train_info={}))
    out = subprocess.run([sys.executable, str(ROOT / "gating.py"), "--task", "lid", "--eval-only", "--ckpt", str(ckpt),
                          "--image-width", "8", "--down-dims", "16", "32", "64"], cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode != 0 and "made for method=concat" in out.stderr


def test_vision_only_ignores_the_torque():
    policy = vision_only.Policy(common.Normalizer(), **TINY).eval()
    obs = fake_obs()
    loud = dict(obs, torque=obs["torque"] * 50 + 20)
    assert torch.equal(act(policy, obs), act(policy, loud))
    assert not torch.equal(act(policy, obs, seed=0), act(policy, obs, seed=1))  # the check can see a change


def test_concat_uses_the_torque():
    policy = concat.Policy(common.Normalizer(), **TINY).eval()
    obs = fake_obs()
    assert not torch.allclose(act(policy, obs), act(policy, dict(obs, torque=obs["torque"] * 50 + 20)))


def test_gating_uses_exactly_f_star_without_contact():
    policy = gating.Policy(common.Normalizer(), **TINY, contact_threshold=CONTACT_THRESHOLD).eval()
    with torch.no_grad():
        policy.f_star.copy_(torch.randn(64))
    quiet = fake_obs(torque_scale=0.0)
    quiet["torque"] += 0.5 * torch.rand(quiet["torque"].shape)  # all below the 2.5 Nm threshold
    cond, shown = policy.encode(quiet)
    assert torch.equal(shown["phi"], torch.zeros(2))
    gated = cond.reshape(2, 2, -1)[..., -64:]  # the last 64 features of each step
    assert torch.equal(gated, policy.f_star.expand_as(gated))
    other = dict(quiet, torque=quiet["torque"] * 0.5)  # different torques, still no contact
    assert torch.equal(act(policy, quiet), act(policy, other))
    loud = dict(quiet, torque=quiet["torque"] + 10.0)
    cond, shown = policy.encode(loud)
    assert torch.equal(shown["phi"], torch.ones(2))
    assert not torch.equal(cond.reshape(2, 2, -1)[..., -64:], policy.f_star.expand_as(gated))

