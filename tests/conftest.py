import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@pytest.fixture(scope="session")
def lid_data(tmp_path_factory):
    """A 2-episode lid dataset (npz), made once for every test module that asks for it."""
    import sim_tasks
    path = tmp_path_factory.mktemp("data") / "lid.npz"
    return sim_tasks.make_dataset("lid", 2, path=str(path), progress=False)


def tiny_args(module, *flags, **overrides):
    """A method script's arguments with a tiny network, for unit tests."""
    args = module.parse_args(["--task", "lid", "--image-width", "8", "--down-dims", "16", "32", "64", *flags])
    for k, v in overrides.items():
        setattr(args, k, v)
    return args


def fake_obs(batch=2, torque_scale=1.0, seed=0):
    """Random raw observations of the dataset's shapes: (batch, obs_horizon, ...)."""
    import torch
    g = torch.Generator().manual_seed(seed)
    return {"agentview_image": torch.randint(0, 255, (batch, 2, 3, 64, 64), generator=g, dtype=torch.uint8),
            "wrist_image": torch.randint(0, 255, (batch, 2, 3, 64, 64), generator=g, dtype=torch.uint8),
            "joint_pos": torch.randn(batch, 2, 8, generator=g),
            "torque": torque_scale * torch.randn(batch, 2, 10, 7, generator=g)}


def act(policy, obs, seed=0):
    """The policy's executed action chunk, with the sampling noise seeded."""
    import torch
    torch.manual_seed(seed)
    return policy.predict_action(obs, inference_steps=3)[0]
