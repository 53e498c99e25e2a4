"""Your own robot data: every method trains on a robomimic-layout HDF5 file (robot_data.py, --dataset)."""
import importlib
import json
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch

import common
import concat
import moe
import robot_data
import sim_tasks
import vision_only
from conftest import TINY, tiny_args

ROOT = Path(__file__).resolve().parents[1]
LENGTHS = (12, 9)  # demo_0 trains, demo_1 is held out by mask/valid
TINY_FLAGS = ["--image-width", "8", "--down-dims", "16", "32", "64", "--image-size", "16", "--torque-key", "tau"]


def write_robomimic(path, action_dim=7, mask=True):
    """Two demos in robomimic's layout: 24x20 images, 7 joints, mirrored fingers (as robosuite's),
    a per-step (T, 7) torque under the key "tau"."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        for i, T in enumerate(LENGTHS):
            demo = f.create_group(f"data/demo_{i}")
            demo.attrs["num_samples"] = T
            finger = rng.uniform(0, 0.04, T).astype(np.float32)
            for key, value in dict(agentview_image=rng.integers(0, 256, (T, 24, 20, 3), dtype=np.uint8),
                                   robot0_eye_in_hand_image=rng.integers(0, 256, (T, 24, 20, 3), dtype=np.uint8),
                                   robot0_joint_pos=rng.normal(size=(T, 7)).astype(np.float32),
                                   robot0_gripper_qpos=np.stack([finger, -finger], axis=-1),
                                   tau=rng.normal(scale=3.0, size=(T, 7)).astype(np.float32)).items():
                demo[f"obs/{key}"] = value
            demo["actions"] = rng.uniform(-0.5, 2.0, (T, action_dim)).astype(np.float32)
        if mask:
            f["mask/train"] = np.array([b"demo_0"])
            f["mask/valid"] = np.array([b"demo_1"])
    return path


@pytest.fixture
def robot_file(tmp_path):
    return write_robomimic(str(tmp_path / "robot.hdf5"))


def test_windows_match_the_files_arrays(robot_file):
    dataset = robot_data.hdf5_dataset(robot_file, "train", dict(robot_data.HDF5_KEY_MAP, torque="tau"), image_size=16)
    with h5py.File(robot_file, "r") as f:
        obs = {k: v[:] for k, v in f["data/demo_0/obs"].items()}
        actions = f["data/demo_0/actions"][:]
    a = dataset.arrays
    assert dataset.meta["demos"] == ["demo_0"] and list(dataset.episode_ends) == [LENGTHS[0]]
    # images: every frame resized by OpenCV to --image-size
    assert a["agentview_image"].shape == (12, 16, 16, 3) and a["agentview_image"].dtype == np.uint8
    assert np.array_equal(a["wrist_image"][5], cv2.resize(obs["robot0_eye_in_hand_image"][5], (16, 16),
                                                          interpolation=cv2.INTER_AREA))
    # joint_pos: the 7 joints, then the opening |q_left| + |q_right| of the mirrored fingers
    assert np.array_equal(a["joint_pos"][:, :7], obs["robot0_joint_pos"])
    assert np.allclose(a["joint_pos"][:, 7], 2 * obs["robot0_gripper_qpos"][:, 0])
    # torque: frame h of step t is tau[t - 9 + h], the frames before the episode's start its first value
    tau = obs["tau"]
    assert a["torque"].shape == (12, 10, 7)
    for t in (0, 3, 11):
        expected = np.stack([tau[max(t - 9 + h, 0)] for h in range(10)])
        assert np.array_equal(a["torque"][t], expected), t
    assert np.array_equal(a["torque"][3, :7], np.repeat(tau[:1], 7, axis=0))
    # the first window: both observed steps are frame 0, the 16 actions run off the end and repeat the last
    first = dataset[0]
    assert first["agentview_image"].shape == (2, 3, 16, 16) and first["agentview_image"].dtype == torch.uint8
    assert torch.equal(first["torque"], torch.from_numpy(a["torque"][[0, 0]]))
    frames = [0] + list(range(11)) + [11] * 4
    assert torch.equal(first["action"], torch.from_numpy(actions[frames]))
    assert torch.equal(first["future_torque"], torch.from_numpy(tau[frames]))
    assert sorted(first) == ["action", "agentview_image", "future_torque", "joint_pos", "torque", "wrist_image"]
    # actions: min-max to [-1, 1] per dimension over the training demos
    normalized = common.Normalizer.from_data(a).normalize("action", torch.from_numpy(actions))
    expected = 2 * (actions - actions.min(0)) / (actions.max(0) - actions.min(0)) - 1
    assert torch.allclose(normalized, torch.from_numpy(expected), atol=1e-5)
    assert torch.allclose(normalized.min(0).values, -torch.ones(7)) and torch.allclose(normalized.max(0).values, torch.ones(7))
    valid = robot_data.hdf5_dataset(robot_file, "valid", dict(robot_data.HDF5_KEY_MAP, torque="tau"), image_size=16)
    assert valid.meta["demos"] == ["demo_1"] and len(valid) == LENGTHS[1] - 7


def test_demos_are_in_robomimics_order_and_every_demo_trains_without_a_mask(tmp_path):
    with h5py.File(tmp_path / "f.hdf5", "w") as f:
        for name in ("demo_10", "demo_2", "demo_1"):
            f.create_group(f"data/{name}")
    assert robot_data.robomimic_splits(str(tmp_path / "f.hdf5")) == dict(train=["demo_1", "demo_2", "demo_10"], valid=[])


def test_a_missing_key_or_a_wrong_action_width_is_refused_clearly(robot_file, tmp_path):
    with pytest.raises(robot_data.DatasetError) as err:
        robot_data.hdf5_dataset(robot_file, "train")  # the default torque key is not in this file
    message = str(err.value)
    assert "robot0_joint_ext_torque" in message and "--torque-key" in message
    assert all(key in message for key in ("agentview_image", "robot0_joint_pos", "robot0_gripper_qpos", "tau", "actions"))
    with pytest.raises(SystemExit, match="robot0_joint_ext_torque.*is missing"):  # the scripts: a message, no traceback
        vision_only.main(["--dataset", robot_file, *TINY_FLAGS[:-2], "--out", str(tmp_path / "run")])
    wide = write_robomimic(str(tmp_path / "wide.hdf5"), action_dim=10)
    with pytest.raises(robot_data.DatasetError, match=r"actions is \(12, 10\), but the methods predict 7 numbers"):
        robot_data.hdf5_dataset(wide, "train", dict(robot_data.HDF5_KEY_MAP, torque="tau"))


@pytest.mark.parametrize("script, flags", [("gating", []), ("ours", []), ("moe", ["--gated"])])
def test_a_method_reading_phi_on_a_file_needs_its_contact_threshold(script, flags, robot_file, capsys):
    """Gating, ours and the gated MoE gate on phi: a simulated task's threshold says nothing of your robot."""
    module = importlib.import_module(script)
    with pytest.raises(SystemExit):
        module.parse_args(["--dataset", robot_file, *flags])
    assert "--dataset needs --contact-threshold" in capsys.readouterr().err
    assert module.parse_args(["--dataset", robot_file, *flags, "--contact-threshold", "1.5"]).contact_threshold == 1.5
    assert module.parse_args(flags).contact_threshold == sim_tasks.TASKS["lid"]["contact_threshold"]  # a task: its own


def test_plain_moe_needs_no_contact_threshold(robot_file):
    """Plain MoE and MoE w/o torque encoding have no phi: nothing to ask of a file or a task."""
    for flags in ([], ["--raw-torque"]):
        assert moe.parse_args(["--dataset", robot_file, *flags]).contact_threshold is None
        assert moe.parse_args(flags).contact_threshold is None


@pytest.mark.parametrize("method", ["vision_only", "gating"])
def test_two_methods_train_on_the_file_from_the_command_line(method, robot_file, tmp_path):
    run = tmp_path / "run"
    flags = ["--contact-threshold", "2.5"] if method == "gating" else []
    out = subprocess.run([sys.executable, str(ROOT / f"{method}.py"), "--dataset", robot_file, *TINY_FLAGS, *flags,
                          "--steps", "3", "--batch-size", "4", "--out", str(run)],
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    results = json.loads((run / "results.json").read_text())
    assert results["method"] == method and results["task"] == "robot.hdf5" and not results["evaluated_in_simulator"]
    assert results["training"]["steps"] == 3 and np.isfinite(results["validation"]["loss"])
    assert results["validation"] == dict(loss=results["validation"]["loss"], split="valid", demos=1, windows=LENGTHS[1] - 7)
    assert (run / "ckpt.pt").exists() and "No simulator to evaluate in" in out.stdout
    normalizer = json.loads((run / "normalizer.json").read_text())
    assert len(normalizer["action"]["scale"]) == 7 and len(normalizer["joint_pos"]["offset"]) == 8
    if method == "vision_only":
        # the validation noise is seeded: the saved EMA weights score the same loss again (in this process)
        again = vision_only.main(["--dataset", robot_file, *TINY_FLAGS, "--eval-only", "--ckpt", str(run / "ckpt.pt"),
                                  "--out", str(tmp_path / "again")])
        assert again["validation"] == results["validation"]


def loss_curve(dataset, monkeypatch):
    """concat's training losses, step by step, at seed 0 on a tiny network, and the EMA policy."""
    args = tiny_args(concat, steps=6, batch_size=8)
    common.seed_everything(0)
    policy = concat.Policy(common.Normalizer.from_data(dataset.arrays), **TINY)
    losses, compute_loss = [], concat.Policy.compute_loss
    with monkeypatch.context() as m:
        m.setattr(concat.Policy, "compute_loss",
                  lambda self, batch, *noise_draws: losses.append(compute_loss(self, batch, *noise_draws)) or losses[-1])
        ema_policy, _ = common.train(policy, dataset, args, torch.device("cpu"))
    return [loss.item() for loss in losses], ema_policy


def test_the_simulators_export_trains_exactly_as_its_npz(lid_data, tmp_path, monkeypatch):
    export = str(tmp_path / "lid.hdf5")
    sim_tasks.main(["--task", "lid", "--episodes", "2", "--out", lid_data, "--export-hdf5", export])
    assert robot_data.robomimic_splits(export) == dict(train=["demo_0"], valid=["demo_1"])
    from_hdf5 = robot_data.hdf5_dataset(export, "train")
    from_npz = common.SequenceDataset(lid_data, demos=1)  # the export's mask/train: the first episode
    assert len(from_hdf5) == len(from_npz) and np.array_equal(from_hdf5.episode_ends, from_npz.episode_ends)
    for i in range(len(from_npz)):
        a, b = from_hdf5[i], from_npz[i]
        assert all(torch.equal(a[k], b[k]) for k in a), i
    curve_hdf5, policy_hdf5 = loss_curve(from_hdf5, monkeypatch)
    curve_npz, policy_npz = loss_curve(from_npz, monkeypatch)
    assert len(curve_hdf5) == 6 and curve_hdf5 == curve_npz
    # robomimic's low-dim `object` is the visible state --obs state trains on
    state_hdf5, state_npz = robot_data.hdf5_dataset(export, "train", obs="state"), common.SequenceDataset(lid_data, demos=1, obs="state")
    assert set(state_hdf5.arrays) == {"object_state", "joint_pos", "torque", "action"}
    assert np.array_equal(state_hdf5.arrays["object_state"], state_npz.arrays["object_state"])
    valid, held_out = robot_data.hdf5_dataset(export, "valid"), common.SequenceDataset(lid_data)
    assert np.array_equal(valid.arrays["torque"], held_out.arrays["torque"][from_npz.episode_ends[0]:])
    device = torch.device("cpu")
    assert robot_data.validation_loss(policy_hdf5, valid, device) == robot_data.validation_loss(policy_npz, valid, device)
