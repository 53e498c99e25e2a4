"""Method scripts: each runs end to end on a tiny budget; unit checks of what can be wrong quietly."""
import inspect
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import common
from conftest import CONTACT_THRESHOLD, TINY, act, fake_obs, tiny_args
import concat
import gating
import sim_tasks
import vision_only

ROOT = Path(__file__).resolve().parents[1]
METHODS = ["vision_only", "concat", "gating"]


@pytest.mark.parametrize("method", METHODS)
def test_script_runs_end_to_end(method, tmp_path):
    """A 3-step run trains, evaluates one episode and writes a consistent results file, video and checkpoint."""
    module = {"vision_only": vision_only, "concat": concat, "gating": gating}[method]
    out = subprocess.run([sys.executable, str(ROOT / f"{method}.py"), "--task", "lid", "--demos", "2", "--steps", "3",
                          "--eval-episodes", "1", "--inference-steps", "2", "--out", str(tmp_path / "run")],
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["method"] == method and results["task"] == "lid" and results["episodes"] == 1
    # the rate and its interval are those of the recorded episodes, and the checkpoint holds what rebuilds its Policy
    episodes = results["evaluation"]["per_episode"]
    wins = sum(e["outcome"] == "success" for e in episodes)
    assert results["training"]["steps"] == 3 and len(episodes) == 1 and results["evaluation"]["outcomes"] == {episodes[0]["outcome"]: 1}
    assert results["success_rate"] == wins / len(episodes) and results["ci95"] == list(sim_tasks.wilson_interval(wins, len(episodes)))
    assert (tmp_path / "run" / "eval.mp4").stat().st_size > 1000
    config = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=True)["config"]
    wanted = dict(image_width=8, down_dims=[64, 128, 256], **(dict(contact_threshold=2.5) if method == "gating" else {}))
    assert {k: config[k] for k in inspect.signature(module.Policy).parameters if k != "normalizer"} == wanted
    assert "success" in out.stdout.splitlines()[-1] and "steps/s" in out.stdout
    if method == "gating":
        shown = results["evaluation"]["per_episode"][0]["shown"]["phi"]
        assert set(shown) <= {0.0, 1.0} and len(shown) == results["evaluation"]["per_episode"][0]["steps"]
        # --eval-only on the final checkpoint keeps the training record (time and loss)
        again = subprocess.run([sys.executable, str(ROOT / "gating.py"), "--task", "lid", "--eval-only", "--ckpt",
                                str(tmp_path / "run" / "ckpt.pt"), "--eval-episodes", "1", "--inference-steps", "2",
                                "--no-video", "--out", str(tmp_path / "again")], cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert again.returncode == 0, again.stderr[-2000:]
        assert json.loads((tmp_path / "again" / "results.json").read_text())["training"] == results["training"]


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


def test_loss_falls_on_a_tiny_dataset(lid_data):
    torch.manual_seed(0)
    dataset = common.SequenceDataset(lid_data)
    args = tiny_args(gating, steps=150, batch_size=16, lr=1e-3)
    policy = gating.Policy(common.Normalizer.from_data(dataset.arrays), **TINY, contact_threshold=CONTACT_THRESHOLD)
    batch = next(iter(torch.utils.data.DataLoader(dataset, batch_size=16, shuffle=True)))
    before = np.mean([policy.compute_loss(batch).item() for _ in range(5)])
    _, info = gating.train(policy, dataset, args, torch.device("cpu"))
    after = np.mean([policy.compute_loss(batch).item() for _ in range(5)])
    assert info["steps"] == 150 and after < 0.85 * before, (before, after)
