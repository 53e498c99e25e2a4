import os
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TINY = dict(image_width=8, down_dims=(16, 32, 64))  # Policy's network sizes for unit tests
CONTACT_THRESHOLD = 2.5  # Nm, the lid's


@pytest.fixture(scope="session")
def lid_cwd(tmp_path_factory):
    """A working directory whose data/lid.npz (two lid demonstrations) is made once for the whole suite:
    every script run there finds it, as `python gating.py --task lid --demos 2` would in your checkout."""
    import sim_tasks
    cwd = tmp_path_factory.mktemp("cwd")
    sim_tasks.make_dataset("lid", 2, path=str(cwd / "data" / "lid.npz"), progress=False)
    return cwd


@pytest.fixture(scope="session")
def lid_data(lid_cwd):
    """The suite's one simulated dataset: lid_cwd's data/lid.npz."""
    return str(lid_cwd / "data" / "lid.npz")


def assert_close(actual, expected, rel=1e-5):
    """Equal within rel of the compared values' scale (their largest magnitude), on any CPU: float32 rounds
    differently with and without AVX512 / AMX kernels, by about 1e-7 of the values it sums."""
    import torch
    actual, expected = torch.as_tensor(actual), torch.as_tensor(expected)
    scale = max(expected.abs().max().item(), actual.abs().max().item())
    torch.testing.assert_close(actual, expected, rtol=rel, atol=rel * scale)


def tiny_args(module, *flags, **overrides):
    """A method script's arguments with a tiny network, for unit tests."""
    args = module.parse_args(["--task", "lid", "--image-width", "8", "--down-dims", "16", "32", "64", *flags])
    for k, v in overrides.items():
        setattr(args, k, v)
    return args


def fake_obs(batch=2, torque_scale=1.0, seed=0):
    """Random raw observations of the dataset's shapes: (batch, obs_horizon, ...)."""
    import common
    return {k: v for k, v in common.fake_batch(batch, seed, torque_scale).items() if k not in ("action", "future_torque")}


def act(policy, obs, seed=0):
    """The policy's executed action chunk, with the sampling noise seeded."""
    import torch
    torch.manual_seed(seed)
    return policy.predict_action(obs, inference_steps=3)[0]
