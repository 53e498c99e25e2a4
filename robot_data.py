"""Your own robot data: every method script's --dataset trains on a robomimic-layout HDF5 file instead
of a simulated task, and scores the policy by its validation loss (recorded data has no simulator to
act in). `python sim_tasks.py --task lid --export-hdf5 lid.hdf5` writes a simulated dataset in this
layout, to try it on.

h5py is imported only where a file is read; nothing here needs MuJoCo.
"""
import os
import time

import numpy as np
import torch

from common import (ACTION_DIM, SCENE_KEYS, TORQUE_HISTORY_SHAPE, TRAIN_STATE, Normalizer, SequenceDataset, dataset_keys,
                    load_checkpoint, package_versions, resume_state, save_checkpoint, train, write_json)


# ======================================================================================
# Reading the file
# - HDF5_KEY_MAP: which HDF5 keys feed the two cameras, the joint positions and the torques
# - robomimic_splits, load_robomimic_hdf5, hdf5_dataset: the file -> SequenceDataset windows
# ======================================================================================

# robomimic's layout: data/demo_<N>/obs/<key> (T, ...), data/demo_<N>/actions (T, 7) and, optionally,
# mask/train and mask/valid holding demo names as bytes. robomimic records no torque, so the torque
# key's default is the name `sim_tasks.py --export-hdf5` writes; name yours with --torque-key.
HDF5_KEY_MAP = dict(agentview_image="agentview_image", wrist_image="robot0_eye_in_hand_image",
                    joint_pos="robot0_joint_pos", gripper="robot0_gripper_qpos", torque="robot0_joint_ext_torque",
                    object_state="object")
KEY_FLAGS = dict(agentview_image="--agentview-key", wrist_image="--wrist-key", joint_pos="--joint-key",
                 gripper="--gripper-key", torque="--torque-key", object_state="--object-key")


class DatasetError(ValueError):
    """A file that cannot be read as demonstrations for these methods; the message says why."""


def _demo_number(name):
    # robomimic orders demos by their number (demo_2 before demo_10), not by name
    try:
        return int(name.rsplit("_", 1)[-1])
    except ValueError:
        raise DatasetError(f"demo {name!r} is not named demo_<N> as in robomimic's layout") from None


def robomimic_splits(path):
    """{"train": names, "valid": names}, each in robomimic's order. Without mask/ every demo trains
    and "valid" is empty; a mask/valid without a mask/train trains on the other demos."""
    import h5py  # only the --dataset path needs it
    if not os.path.isfile(path):
        raise DatasetError(f"no file at {path}")
    with h5py.File(path, "r") as f:
        if "data" not in f:
            raise DatasetError(f"{path} has no data/ group, so it is not in robomimic's layout; it holds {sorted(f.keys())}")
        every = sorted(f["data"].keys(), key=_demo_number)
        masks = {split: sorted((n.decode() for n in f["mask"][split][:]), key=_demo_number)
                 for split in ("train", "valid") if "mask" in f and split in f["mask"]}
    valid = masks.get("valid", [])
    train = masks.get("train") or [n for n in every if n not in set(valid)]
    unknown = sorted(set(train + valid) - set(every), key=_demo_number)
    if unknown:
        raise DatasetError(f"{path}: mask/ names demos that data/ lacks: {unknown}")
    return dict(train=train, valid=valid)


def _resize(images, size, where):
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise DatasetError(f"{where} is {images.shape} {images.dtype}; a camera must be (T, H, W, 3) uint8 RGB")
    if images.shape[1:3] == (size, size):
        return images
    import cv2  # only resizing needs it
    # INTER_AREA averages the pixels each new one covers (no aliasing); non-square images are stretched
    return np.stack([cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA) for image in images])


def torque_history(torque, history=TORQUE_HISTORY_SHAPE[0]):
    """One episode's (T, 7) per-step torques -> (T, history, 7), time-major (the last frame is the
    current step), the frames before the episode's start padded with its first value: the authors'
    recipe of 10 frames x 7 joints."""
    frames = np.maximum(np.arange(len(torque))[:, None] + np.arange(1 - history, 1)[None, :], 0)  # (T, history)
    return torque[frames]


def joint_positions(joints, gripper):
    """The 8 numbers the methods read: 7 joint angles and the gripper opening (as the simulator's).

    joints (T, 8) is taken as is. joints (T, 7) gets opening = sum_k |q_finger_k| from the gripper
    key (T, k): robosuite's Panda fingers move mirrored (+q, -q), MuJoCo Menagerie's and this
    simulator's both +q, and either way that sum is the fingers' separation. Without a gripper key
    the opening is 0 throughout, so the joint encoder learns nothing from it.
    """
    if joints.shape[-1] == 8:
        return joints.astype(np.float32)
    opening = np.zeros(len(joints)) if gripper is None else np.abs(gripper.reshape(len(gripper), -1)).sum(axis=-1)
    return np.concatenate([joints, opening[:, None]], axis=-1).astype(np.float32)  # (T, 8)


def load_robomimic_hdf5(path, demos, key_map=HDF5_KEY_MAP, image_size=64, obs="image"):
    """The named demos of a robomimic-layout file, end to end -> (arrays, episode_ends, meta), the
    raw arrays SequenceDataset.from_arrays windows: agentview_image and wrist_image (T, S, S, 3)
    uint8 at S = image_size, or with obs="state" object_state (T, D) (robomimic's low-dim `object`),
    joint_pos (T, 8), torque (T, 10, 7), action (T, 7)."""
    import h5py  # only the --dataset path needs it
    if not demos:
        raise DatasetError(f"{path}: no demos to read")
    parts, scene_keys = {k: [] for k in dataset_keys(obs)}, SCENE_KEYS[obs]  # (obs names the file's groups below)
    gripper_source = None
    with h5py.File(path, "r") as f:
        for name in demos:
            demo = f["data"][name]
            obs = demo["obs"] if "obs" in demo else {}
            have = (f"data/{name} holds {sorted(demo.keys())} and data/{name}/obs holds {sorted(obs.keys())}; "
                    f"name the keys with {', '.join(KEY_FLAGS.values())}")
            if "actions" not in demo:
                raise DatasetError(f"{path}: data/{name}/actions is missing; {have}")
            action = demo["actions"][:]
            if action.ndim != 2 or action.shape[1] != ACTION_DIM:
                raise DatasetError(f"{path}: data/{name}/actions is {action.shape}, but the methods predict 7 numbers a "
                                   "step: end-effector position delta (3), rotation delta as a rotation vector (3) "
                                   f"and gripper +-1, as the paper's authors recorded them; {have}")

            def read(role):
                if key_map[role] not in obs:
                    raise DatasetError(f"{path}: data/{name}/obs/{key_map[role]} ({role}, {KEY_FLAGS[role]}) is missing; {have}")
                value = obs[key_map[role]][:]
                if len(value) != len(action):
                    raise DatasetError(f"{path}: data/{name}/obs/{key_map[role]} has {len(value)} steps but actions has {len(action)}")
                return value
            for role in scene_keys:
                if role == "object_state":
                    state = read(role).astype(np.float32)
                    if state.ndim != 2:
                        raise DatasetError(f"{path}: data/{name}/obs/{key_map[role]} is {state.shape}; expected (T, D) numbers a step")
                    parts[role].append(state)
                else:
                    parts[role].append(_resize(read(role), image_size, f"{path}: data/{name}/obs/{key_map[role]}"))
            joints = read("joint_pos")
            if joints.ndim != 2 or joints.shape[1] not in (7, 8):
                raise DatasetError(f"{path}: data/{name}/obs/{key_map['joint_pos']} is {joints.shape}; expected "
                                   "(T, 7) joint angles or (T, 8) with the gripper opening last")
            gripper = read("gripper") if joints.shape[1] == 7 and key_map["gripper"] in obs else None
            gripper_source = key_map["joint_pos"] if joints.shape[1] == 8 else key_map["gripper"] if gripper is not None else None
            parts["joint_pos"].append(joint_positions(joints, gripper))
            torque = read("torque").astype(np.float32)
            if torque.shape[1:] == TORQUE_HISTORY_SHAPE[1:]:
                torque = torque_history(torque)
            elif torque.shape[1:] != TORQUE_HISTORY_SHAPE:
                raise DatasetError(f"{path}: data/{name}/obs/{key_map['torque']} is {torque.shape}; expected (T, 7) "
                                   "joint torques a step or (T, 10, 7) histories, time-major")
            parts["torque"].append(torque)
            parts["action"].append(action.astype(np.float32))
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    episode_ends = np.cumsum([len(a) for a in parts["action"]]).astype(np.int64)
    meta = dict(source=str(path), demos=list(demos), key_map=dict(key_map), image_size=image_size,
                gripper_opening=f"from {gripper_source}" if gripper_source else "none in the file: 0 throughout")
    return arrays, episode_ends, meta


def hdf5_dataset(path, split="train", key_map=HDF5_KEY_MAP, image_size=64, obs_horizon=2, pred_horizon=16,
                 action_horizon=8, demos=None, obs="image"):
    """SequenceDataset over one split ("train" or "valid") of a robomimic-layout file; demos=N keeps its first N."""
    names = robomimic_splits(path)[split][:demos]
    arrays, episode_ends, meta = load_robomimic_hdf5(path, names, key_map, image_size, obs)
    return SequenceDataset.from_arrays(arrays, episode_ends, dict(meta, split=split), obs_horizon, pred_horizon,
                                       action_horizon, obs)


# ======================================================================================
# Every method script's --dataset: add_dataset_args, task_default, validation_loss, train_on_dataset
# ======================================================================================

def add_dataset_args(p):
    """The --dataset flags, the same in every method script."""
    g = p.add_argument_group("your own data", "train on a robomimic-layout HDF5 file instead of a simulated task")
    g.add_argument("--dataset", default=None, help="a robomimic-layout .hdf5 file: train on it, report the validation loss")
    g.add_argument("--agentview-key", default=HDF5_KEY_MAP["agentview_image"], help="obs key of the front camera")
    g.add_argument("--wrist-key", default=HDF5_KEY_MAP["wrist_image"], help="obs key of the wrist camera")
    g.add_argument("--joint-key", default=HDF5_KEY_MAP["joint_pos"], help="obs key of the joint positions (T, 7) or (T, 8)")
    g.add_argument("--gripper-key", default=HDF5_KEY_MAP["gripper"], help="obs key of the finger positions, used when present")
    g.add_argument("--torque-key", default=HDF5_KEY_MAP["torque"], help="obs key of the joint torques (T, 7) or (T, 10, 7), Nm")
    g.add_argument("--object-key", default=HDF5_KEY_MAP["object_state"], help="--obs state: obs key of the objects' poses (T, D)")
    g.add_argument("--image-size", type=int, default=64, help="--dataset images are resized to this square size")


def task_default(p, args, flag, default):
    """A flag's default from the simulated task, refused with --dataset: the task says nothing of your robot."""
    if args.dataset:
        p.error(f"--dataset needs {flag}: a simulated task's value says nothing of your robot")
    return default


def dataset_key_map(args):
    return {role: getattr(args, flag[2:].replace("-", "_")) for role, flag in KEY_FLAGS.items()}


@torch.no_grad()
def validation_loss(policy, dataset, device, batch_size=64, seed=0):
    """The mean over every window of the method's own training loss, the noise and diffusion steps
    of batch i drawn from seed + i, so that two checkpoints are scored on the same draws."""
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False)
    total = 0.0
    for i, batch in enumerate(loader):
        batch = {k: v.to(device) for k, v in batch.items()}
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):  # training's RNG stays as it was
            torch.manual_seed(seed + i)
            total += policy.compute_loss(batch).item() * len(batch["action"])
    return total / len(dataset)


def train_on_dataset(method, Policy, policy_config, args, device, horizons, on_log=None):
    """A method script's main with --dataset: train on the file's train demos, save the checkpoint
    (the normaliser's statistics are buffers inside it) and normalizer.json, score the EMA weights
    by validation_loss on the valid demos, write results.json. Recorded data has no simulator to act
    in, so there is no success rate: that takes rollouts on the robot the data came from. The policy is
    Policy(normalizer, **policy_config), and policy_config goes into the checkpoint's config, as in main;
    on_log is common.train's."""
    start = time.time()
    name = os.path.basename(args.dataset)  # the run's "task"
    run_dir = args.out or os.path.join("runs", name, f"{method}-seed{args.seed}")
    key_map = dataset_key_map(args)
    obs_horizon, pred_horizon, action_horizon = horizons
    config = dict(policy_config, obs_horizon=obs_horizon, pred_horizon=pred_horizon, action_horizon=action_horizon,
                  image_size=args.image_size, key_map=key_map)
    try:
        dataset = None if args.eval_only else hdf5_dataset(args.dataset, "train", key_map, args.image_size, *horizons,
                                                           demos=args.demos, obs=args.obs)
        valid_split = "valid" if robomimic_splits(args.dataset)["valid"] else "train"
        valid = hdf5_dataset(args.dataset, valid_split, key_map, args.image_size, *horizons, obs=args.obs)
    except DatasetError as err:
        raise SystemExit(f"error: {err}") from None
    if args.eval_only:
        state = load_checkpoint(args.ckpt, dict(method=method, task=name, config=config))
        policy = Policy(Normalizer.from_state_dict(state["model"]), **policy_config).to(device)
        policy.load_state_dict(state["model"])
        train_info = state["train_info"]
    else:
        print(f"{method} on {args.dataset}: {len(dataset.episode_ends)} train demos, {len(dataset)} windows, "
              f"gripper opening {dataset.meta['gripper_opening']}, device {device}")
        policy = Policy(Normalizer.from_data(dataset.arrays), **policy_config).to(device)

        def save(step, model, filename=None, info=None):
            save_checkpoint(os.path.join(run_dir, filename or f"ckpt-step{step}.pt"), dict(
                method=method, task=name, config=config, model=model.state_dict(), train_info=info or dict(steps=step)))
        resume = resume_state(os.path.join(run_dir, TRAIN_STATE), dict(method=method, task=name, config=config)) if args.resume else None
        policy, train_info = train(policy, dataset, args, device, save, on_log, resume)
        save(train_info["steps"], policy, "ckpt.pt", train_info)
    policy.eval()
    scaled = [k for k in ("action", "joint_pos", "torque", "object_state") if getattr(policy.normalizer, f"{k}_scale").numel()]
    normalizer = {k: dict(scale=getattr(policy.normalizer, f"{k}_scale").tolist(),
                          offset=getattr(policy.normalizer, f"{k}_offset").tolist()) for k in scaled}
    write_json(os.path.join(run_dir, "normalizer.json"), dict(
        normalized="x * scale + offset per channel: action min-max to [-1, 1], the others z-scored", **normalizer))
    loss = validation_loss(policy, valid, device, seed=args.seed)
    results = dict(method=method, task=name, dataset=os.path.abspath(args.dataset), seed=args.seed, evaluated_in_simulator=False,
                   validation=dict(loss=loss, split=valid_split, demos=len(valid.episode_ends), windows=len(valid)),
                   training=train_info, versions=package_versions(), wall_seconds=time.time() - start,
                   config=dict(config, **vars(args)))
    write_json(os.path.join(run_dir, "results.json"), results)
    print(f"{method} {name} seed {args.seed}: validation loss {loss:.4f}, the mean denoising loss of the EMA weights "
          f"over the {len(valid)} windows of the {len(valid.episode_ends)} {valid_split} demos, noise seeded")
    if valid_split == "train":
        print(f"{name} has no mask/valid, so that loss is on the training demos and says nothing about new ones "
              "(robomimic's split_train_val_from_hdf5.py writes a mask)")
    print(f"No simulator to evaluate in: {name} is recorded data, so there is no success rate. Roll the policy out on "
          f"your robot with {os.path.join(run_dir, 'ckpt.pt')} (normaliser in {os.path.join(run_dir, 'normalizer.json')}).")
    return results
