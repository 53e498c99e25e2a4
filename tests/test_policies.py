"""Each method's Policy on its own, as a reader who copies one method file would use it: built from explicit
keyword arguments (no argparse Namespace), in a Python where the simulator cannot be imported, it computes a
loss with gradients and samples an action chunk."""
import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import common
from conftest import TINY, fake_obs

ROOT = Path(__file__).resolve().parents[1]
# run name -> (module, the keyword arguments beyond the network sizes; the thresholds are in Nm)
POLICIES = {"vision_only": ("vision_only", {}), "concat": ("concat", {}), "gating": ("gating", dict(contact_threshold=2.5)),
            "aux_torque": ("aux_torque", dict(alpha=0.1)), "moe": ("moe", {}),
            "moe_raw_torque": ("moe", dict(variant="moe_raw_torque")),
            "moe_gated": ("moe", dict(variant="moe_gated", contact_threshold=2.5)), "ours": ("ours", dict(contact_threshold=2.5)),
            "ours-expert-loss": ("ours", dict(contact_threshold=2.5, expert_loss=True))}
SHOWN = {"vision_only": set(), "concat": set(), "gating": {"phi"}, "aux_torque": set(), "moe": {"w_vision", "w_torque"},
         "moe_raw_torque": {"w_vision", "w_torque"}, "moe_gated": {"phi", "w_vision", "w_torque"},
         "ours": {"phi", "w_torque"}, "ours-expert-loss": {"phi", "w_torque"}}

# Run in a fresh Python where `import sim_tasks` and `import mujoco` fail (a None in sys.modules makes an import
# raise ImportError): every method file imports, and every variant's Policy trains a step and acts, seeing the scene
# through both cameras and (obs="state") as the objects' poses.
WITHOUT_THE_SIMULATOR = """
import importlib, json, os, sys
sys.modules["sim_tasks"] = sys.modules["mujoco"] = None
sys.path[:0] = sys.argv[1].split(os.pathsep)
import torch
import common
policies, tiny = json.loads(sys.argv[2]), json.loads(sys.argv[3])
report = {}
for (name, (script, kwargs)), obs in [(item, obs) for item in policies.items() for obs in ("image", "state")]:
    torch.manual_seed(0)
    normalizer = common.Normalizer(state_dim=common.FAKE_STATE_DIM)
    policy = importlib.import_module(script).Policy(normalizer, obs=obs, **tiny, **kwargs)
    loss = policy.compute_loss(common.fake_batch(2, torque_scale=3.0))
    loss.backward()
    window = {k: v for k, v in common.fake_batch(2, seed=1, torque_scale=3.0).items() if k not in ("action", "future_torque")}
    actions, shown = policy.eval().predict_action(window, inference_steps=2)
    report[f"{name} {obs}"] = dict(loss=loss.item(), without_grad=[n for n, p in policy.named_parameters() if p.grad is None],
                                   actions=list(actions.shape), finite=bool(torch.isfinite(actions).all()), shown=sorted(shown),
                                   encoders=sorted({n.split(".")[1] for n, _ in policy.named_parameters() if n.startswith("scene_encoder.")}))
report["imported"] = sorted(m for m in ("sim_tasks", "mujoco") if sys.modules.get(m) is not None)
print(json.dumps(report))
"""


def test_every_policy_trains_and_acts_without_the_simulator():
    out = subprocess.run([sys.executable, "-c", WITHOUT_THE_SIMULATOR, str(ROOT), json.dumps(POLICIES), json.dumps(TINY)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout.splitlines()[-1])
    assert report.pop("imported") == []
    for key, row in report.items():
        name, obs = key.split()
        assert row["loss"] > 0 and row["actions"] == [2, 8, common.ACTION_DIM] and row["finite"], key
        assert row["without_grad"] in ([], ["f_star"]), key  # f_star: see test_fusion_methods
        assert set(row["shown"]) == SHOWN[name], key
        assert row["encoders"] == (["image_encoders"] if obs == "image" else ["state_encoder"]), key
    assert set(report) == {f"{name} {obs}" for name in POLICIES for obs in ("image", "state")}


def test_the_check_can_see_a_method_file_that_needs_the_simulator(tmp_path):
    """The same script fails on a method file that imports sim_tasks at its top, as they all once did."""
    (tmp_path / "needs_sim.py").write_text("import sim_tasks\nfrom vision_only import Policy\n")
    out = subprocess.run([sys.executable, "-c", WITHOUT_THE_SIMULATOR, f"{tmp_path}{os.pathsep}{ROOT}",
                          json.dumps({"needs_sim": ["needs_sim", {}]}), json.dumps(TINY)], capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and "import of sim_tasks halted" in out.stderr


@pytest.mark.parametrize("name", [n for n, (_, kwargs) in POLICIES.items() if "contact_threshold" in kwargs])
def test_contact_threshold_is_the_one_passed(name):
    """phi = 1[max_j |tau_j| > contact_threshold], with the threshold given to Policy: the same reading of
    3 Nm is contact under a 2.5 Nm threshold and free space under a 3.5 Nm one."""
    script, kwargs = POLICIES[name]
    obs = dict(fake_obs(2), torque=torch.full((2, 2, 10, 7), 3.0))
    for threshold, phi in ((2.5, 1.0), (3.5, 0.0)):
        policy = importlib.import_module(script).Policy(common.Normalizer(), **TINY, **dict(kwargs, contact_threshold=threshold))
        with torch.no_grad():
            _, shown = policy.eval().encode(obs)
        assert torch.equal(shown["phi"], torch.full((2,), phi)), threshold
