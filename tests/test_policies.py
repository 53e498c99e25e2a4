"""Each method's Policy on its own, as a reader who copies one method file would use it: built from explicit
keyword arguments (no argparse Namespace, no sim_tasks), it computes a loss and predicts an action chunk."""
import importlib
import inspect

import pytest
import torch

import common
import sim_tasks
from conftest import TINY, fake_obs

# (module, the keyword arguments beyond the network sizes); the thresholds are in Nm
POLICIES = {"vision_only": ("vision_only", {}), "concat": ("concat", {}), "gating": ("gating", dict(contact_threshold=2.5)),
            "aux_torque": ("aux_torque", dict(alpha=0.1)), "moe": ("moe", {}),
            "moe_raw_torque": ("moe", dict(variant="moe_raw_torque")),
            "moe_gated": ("moe", dict(variant="moe_gated", contact_threshold=2.5)), "ours": ("ours", dict(contact_threshold=2.5))}


@pytest.mark.parametrize("name", list(POLICIES))
def test_policy_from_keyword_arguments_alone(name, monkeypatch):
    """Policy(normalizer, **kwargs) trains and acts on a random batch while sim_tasks.TASKS is empty, so it reads
    nothing from the simulator: one finite loss with gradients, one (B, action_horizon, 7) chunk of finite actions."""
    script, kwargs = POLICIES[name]
    module = importlib.import_module(script)
    monkeypatch.setattr(sim_tasks, "TASKS", {})
    torch.manual_seed(0)
    policy = module.Policy(common.Normalizer(), **TINY, **kwargs)
    assert "sim_tasks" not in inspect.getsource(module.Policy)
    loss = policy.compute_loss(common.fake_batch(2, torque_scale=3.0))
    loss.backward()
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert all(p.grad is not None for n, p in policy.named_parameters() if n != "f_star")  # f_star: see test_fusion_methods
    actions, shown = policy.eval().predict_action(fake_obs(2, torque_scale=3.0), inference_steps=2)
    assert actions.shape == (2, 8, common.ACTION_DIM) and torch.isfinite(actions).all()
    assert set(shown) == {"vision_only": set(), "concat": set(), "gating": {"phi"}, "aux_torque": set(), "moe": {"w_vision", "w_torque"},
                          "moe_raw_torque": {"w_vision", "w_torque"}, "moe_gated": {"phi", "w_vision", "w_torque"},
                          "ours": {"phi", "w_torque"}}[name]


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
