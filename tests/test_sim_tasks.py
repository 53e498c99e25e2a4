"""Fast checks of the simulated tasks: each test runs at most a few short episodes."""
import json
import multiprocessing
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor

import cv2
import mujoco
import numpy as np
import pytest

import sim_audit
import sim_tasks as st

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def run_until_phase(env, expert, phase, seed, options=None, max_steps=150):
    obs, info = env.reset(seed=seed, options=options)
    for _ in range(max_steps):
        action = expert(obs)
        if expert.phase >= phase:
            return obs, info
        obs, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated), info["outcome"]
    raise AssertionError(f"expert never reached phase {phase}")


def test_unknown_task_names_the_known_ones():
    with pytest.raises(ValueError, match="lid, bottle, connector"):
        st.make_env("drawer")
    out = subprocess.run([sys.executable, "sim_tasks.py", "--task", "drawer"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode != 0 and "known tasks: lid, bottle, connector" in out.stderr


def test_bad_actions_raise_and_large_ones_are_clipped():
    env = st.make_env("lid")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0, 0]))
    before = env.target_pos.copy()
    obs, _, _, _, info = env.step(np.array([5.0, 0, 0, 0, 0, 0, 3.0]))
    assert np.linalg.norm(env.target_pos - before) == pytest.approx(st.MAX_POS_DELTA)
    assert env.gripper_cmd == 1.0 and info["grasp_attempts"] == 1
    assert obs["torque"].shape == (10, 7) and obs["joint_pos"].shape == (8,)
    assert obs["agentview_image"].shape == (64, 64, 3) and obs["agentview_image"].dtype == np.uint8


@pytest.mark.parametrize("task,a,b", [("lid", 0.8, 1.5), ("bottle", 0.05, 0.55), ("connector", 0.6, 1.3)])
def test_hidden_value_is_invisible_at_reset(task, a, b):
    env = st.make_env(task)
    obs_a, info_a = env.reset(seed=3, options={"hidden": a})
    obs_b, info_b = env.reset(seed=3, options={"hidden": b})
    assert info_a["hidden"] == a and info_b["hidden"] == b
    for cam in ("agentview_image", "wrist_image"):
        assert np.array_equal(obs_a[cam], obs_b[cam])
        assert obs_a[cam].std() > 10  # a real picture, not a blank frame
    obs_c, _ = env.reset(seed=4, options={"hidden": a})
    assert not np.array_equal(obs_a["agentview_image"], obs_c["agentview_image"])  # positions do vary


@pytest.mark.parametrize("task,a,b,size", [("lid", 0.8, 1.5, 17), ("bottle", 0.05, 0.55, 22), ("connector", 0.6, 1.3, 17)])
def test_the_visible_state_holds_poses_and_never_the_hidden_value(task, a, b, size):
    """--obs state's object_state: the same at reset whatever the hidden value; mid-task, computed from the
    bodies' positions alone: a stop angle or a mass put into the model changes nothing until physics moves."""
    env = st.make_env(task)
    obs_a, _ = env.reset(seed=3, options={"hidden": a})
    obs_b, _ = env.reset(seed=3, options={"hidden": b})
    assert obs_a["object_state"].shape == (size,) and obs_a["object_state"].dtype == np.float32
    assert np.array_equal(obs_a["object_state"], obs_b["object_state"])
    assert not np.array_equal(obs_a["object_state"], env.reset(seed=4)[0]["object_state"])  # the layout shows
    obs, _ = run_until_phase(env, st.make_expert(env), 4, seed=3, options={"hidden": a})  # grasped, working it
    before = env.object_state().copy()
    env._apply_hidden(b)
    env.hidden = b
    assert np.array_equal(env.object_state(), before) and np.array_equal(obs["object_state"], before.astype(np.float32))


def test_torque_near_zero_at_rest():
    env = st.make_env("lid")
    env.reset(seed=1)
    for _ in range(15):
        obs, *_ = env.step(np.zeros(7))
    assert np.abs(obs["torque"][-5:]).max() < 0.5


def test_static_force_on_hand_reads_as_jacobian_transpose():
    env = st.make_env("lid")
    env.reset(seed=2)
    m, d = env.model, env.data
    for _ in range(10):
        obs, *_ = env.step(np.zeros(7))
    tau_before = obs["torque"][-3:].mean(axis=0)
    hand = m.body("hand").id
    force = np.array([8.0, -6.0, -15.0])
    d.xfrc_applied[hand, :3] = force
    for _ in range(15):
        obs, _, terminated, _, info = env.step(np.zeros(7))
        assert not terminated, info["outcome"]
    jacp = np.zeros((3, m.nv))
    mujoco.mj_jacBodyCom(m, d, jacp, None, hand)
    expected = jacp[:, env.arm_dof].T @ force  # tau_ext = J(q)^T F at the point where F acts
    change = obs["torque"][-3:].mean(axis=0) - tau_before
    assert np.abs(expected).max() > 3  # the check is not trivially small
    np.testing.assert_allclose(change, expected, atol=1.3)  # joint friction is unmodelled (<= 1.14 Nm)


@pytest.mark.parametrize("task,twist_phase", [("lid", 3), ("connector", 3)])
def test_lifting_before_the_stop_trips_the_reflex(task, twist_phase):
    env = st.make_env(task)
    expert = st.make_expert(env)
    obs, info = run_until_phase(env, expert, twist_phase, seed=5)  # grasped, not yet twisted
    direction = np.array([0, 0, 1.0]) if task == "lid" else st.PLUG_AXIS
    for _ in range(30):
        obs, _, terminated, _, info = env.step(np.r_[direction * 0.02, 0, 0, 0, 1])
        if terminated:
            break
    assert info["outcome"] == "reflex" and info["reached_stop"] is False
    assert info["reflex_cause"] == "pulling against the latch" and info["stage"] == "grasped"
    assert np.abs(obs["torque"][-1]).max() > 5


@pytest.mark.parametrize("task", ["lid", "connector"])
def test_twisting_on_past_the_stop_fails_but_not_within_a_chunk(task):
    """A policy that notices the stop at its next chunk start (at most 8 steps on) is safe; one that
    twists on is not, and the stop shows in the torque at once."""
    env = st.make_env(task, 16)
    expert = st.make_expert(env)
    obs, info = run_until_phase(env, expert, 3, seed=4, options={"hidden": 0.8})
    axis = np.array([0, 0, 1.0]) if task == "lid" else st.PLUG_AXIS
    twist = np.r_[0, 0, 0, axis * 0.075, 1]  # the fastest twist of the demonstrations
    for _ in range(40):
        obs, _, terminated, _, info = env.step(twist)
        assert not terminated, info["outcome"]
        if info["past_stop"] > 0:
            break
        assert st.TwistExpert.felt(obs["torque"][-1]) < st.FEEL_STOP  # nothing to feel before the stop
    peaks = []
    for k in range(1, 40):
        obs, _, terminated, _, info = env.step(twist)
        peaks.append(st.TwistExpert.felt(obs["torque"][-1]))  # the wrist's, as the experts feel it
        if terminated:
            break
    assert min(peaks[1:]) > st.FEEL_STOP  # the stop's jump, within a step of reaching it
    assert info["outcome"] == "forced" and info["stage"] == "at the stop"
    assert 8 < k < 20, k  # twisted k steps past the stop before it broke


@pytest.mark.parametrize("task", list(st.TASKS))
def test_the_wrist_camera_sees_what_the_hand_grasps(task):
    """At the expert's first closing step the grasped part fills a tenth of the wrist image or more. Before version 4
    the near plane (64 mm) cut it away: the lid's handle covered 0% of the image there, the sleeve 0.7%, the bottle 8%."""
    env = st.make_env(task)
    run_until_phase(env, st.make_expert(env), 2, seed=0)  # phase 2: close, the fingers round the object
    grasped = np.flatnonzero(env.object_geoms) if task == "bottle" else [env.model.geom(dict(lid="handle", connector="sleeve")[task]).id]
    renderer = mujoco.Renderer(env.model, env.image_size, env.image_size)
    renderer.enable_segmentation_rendering()
    renderer.update_scene(env.data, camera="wrist")
    ids = renderer.render()  # (H, W, 2): each pixel's object id and type
    share = (np.isin(ids[..., 0], grasped) & (ids[..., 1] == mujoco.mjtObj.mjOBJ_GEOM)).mean()
    renderer.close()
    assert share > 0.1, share


@pytest.mark.parametrize("task", ["lid", "connector"])
def test_expert_ends_the_twist_only_after_the_stop(task):
    """The demonstrations carry the cue before the decision: the twist ends 1-4 steps past the stop."""
    env = st.make_env(task, 16)
    for seed in range(3):
        steps, info = sim_audit.run_episode(env, st.make_expert(env), st.demo_seed(0, seed))
        assert info["success"], info["outcome"]
        twist = [s for s in steps if s["acting"] == "twist"]
        past = [s["past_stop"] > 0 for s in twist]
        assert 1 <= sum(past) <= 4 and past[-1], past


@pytest.mark.parametrize("error", [(0.01, 0, 0.02), (0, -0.01, -0.02), (-0.007, 0.007, 0.01)])
def test_bottle_grasp_has_margin(error):
    """The expert with its grasp point off by up to 2 cm vertically and 1 cm sideways still succeeds."""
    env = st.make_env("bottle", 16)
    _, info = sim_audit.run_episode(env, st.BottleExpert(env, grasp_error=error), st.demo_seed(0, 2))
    assert info["success"], info["outcome"]


def test_the_bottle_expert_carries_straight_to_the_plate():
    """Version 5: the carry's goal is read from the hand, not from the commanded pose that runs ahead of it.
    Version 4's expert chased its own lag over the plate for 29-78 steps with 4-19 reversals (30 demos)."""
    env = st.make_env("bottle", 16)
    expert = st.make_expert(env)
    for i in (0, 10):  # version 4's slowest carries: 74 and 78 steps
        obs, _ = env.reset(seed=st.demo_seed(0, i))
        carry = []
        while env.outcome == "running":  # a timeout ends it too
            action = expert(obs)
            if expert.acting == "carry":
                carry.append(action[:2])
            obs, *_ = env.step(action)
        along = np.array(carry) @ (carry[0] / np.linalg.norm(carry[0]))  # each step's move along the first one's, m
        assert env.outcome == "success" and len(carry) <= 25, (env.outcome, len(carry))
        assert along.min() > -1e-3, along  # never back by a millimetre (version 4: by 22 and 19 mm in these two)


def late_and_plain_bottle_phase(env, phase, read):
    """The late-hand and the plain expert on the bottle's demo_seed(0, 1) (3 steps late): for each, the episode's
    outcome, the expert, and read(expert, hand) at each step of `phase`, as an array."""
    out = []
    for expert in (st.make_expert(env), st.make_expert(env, late_hand=False)):
        obs, _ = env.reset(seed=st.demo_seed(0, 1))
        steps = []
        while env.outcome == "running":
            hand = expert(obs)
            if expert.acting == phase:
                steps.append(read(expert, hand))
            obs, *_ = env.step(hand)
        out.append((env.outcome, expert, np.array(steps)))
    return out


def test_the_late_hand_leaves_the_bottle_slowly_while_the_data_rises():
    """Version 6: in a late demonstration (3 steps late) the hand rises from the set-down bottle at a quarter of the speed the
    expert means, so the data holds more steps near the bottle it let go, each labelled 'rise'."""
    env = st.make_env("bottle", 16)
    # per retreat step: the label's and the hand's rise, and the hand above the bottle's top
    read = lambda expert, hand: (expert.label[2], hand[2], env.tcp_pos()[2] - env.bottle_state()[0][2] - st.BOTTLE_H / 2)
    (outcome, late, steps), (plain_outcome, plain, plain_steps) = late_and_plain_bottle_phase(env, "retreat", read)
    assert outcome == plain_outcome == "success" and late.late == 3 and plain.late == 0, (outcome, plain_outcome, late.late)
    assert len(steps) > late.late, len(steps)  # the slow steps, then at least one at full speed
    np.testing.assert_allclose(steps[:, 0], late.v)  # the label: rise at the expert's speed throughout
    np.testing.assert_allclose(steps[:late.late, 1], late.v / 4)  # the hand: a quarter of it for `late` steps,
    np.testing.assert_allclose(steps[late.late:, 1], late.v)  # then as it means
    np.testing.assert_allclose(plain_steps[:, 1], plain_steps[:, 0])  # the plain hand does as it means
    # the retreat's steps before the hand clears the bottle's top by 3 cm (version 6 counted those above the top
    # only; since version 7 the late hand has pressed the bottle first, and starts its slow rise alongside it)
    near = lambda s: int((s[:, 2] < 0.03).sum())
    assert near(steps) >= near(plain_steps) + 2, (near(steps), near(plain_steps))
    env.close()


def test_the_late_hand_presses_the_set_down_bottle_while_the_data_lets_go():
    """Version 7: in a late demonstration (3 steps late) the hand lowers on, still closed, past the set-down, while
    the label is the expert's 'ease off and open'; the bottle is pressed into the plate and the episode still succeeds."""
    env = st.make_env("bottle", 16)
    # per 'open' step: the label's and the hand's z and grip, and the bottle's force on the plate
    read = lambda expert, hand: (expert.label[2], expert.label[6], hand[2], hand[6], env.bottle_on_scene_force())
    (outcome, late, steps), (plain_outcome, plain, plain_steps) = late_and_plain_bottle_phase(env, "open", read)
    assert outcome == plain_outcome == "success" and late.late == 3 and plain.late == 0, (outcome, plain_outcome, late.late)
    assert len(steps) == late.late + late.hold and len(plain_steps) == plain.hold, (len(steps), len(plain_steps))
    np.testing.assert_allclose(steps[:, :2], [[0.002, -1]] * len(steps))  # the label: ease off and open throughout
    np.testing.assert_allclose(steps[:late.late, 2:4], [[-st.LATE_LOWER, 1]] * late.late)  # the hand: lower on, closed,
    np.testing.assert_allclose(steps[late.late:, 2:4], steps[late.late:, :2])  # then as the expert means
    np.testing.assert_allclose(plain_steps[:, 2:4], plain_steps[:, :2])
    assert steps[:, 4].max() > 1.5 * plain_steps[:, 4].max(), (steps[:, 4].max(), plain_steps[:, 4].max())  # pressed harder
    env.close()


def test_a_set_down_that_sees_the_plate_5_mm_too_far_lets_go_by_feel_at_chunk_starts():
    """The chunked set-down (sim_audit.ChunkedSetDown) seeing the gap under the bottle 5 mm too large sets a full and
    an empty bottle down where it feels the landing at a chunk start, and without feel presses them into the plate
    until the reflex trips (at 1-3 cm too large version 7's set-down presses down in 8-12 of 20 even with feel)."""
    env = st.make_env("bottle", 16)
    masses = set()
    for seed in (st.eval_seed(0, 0), st.eval_seed(0, 1)):  # one full and one empty bottle
        steps, felt = sim_audit.run_episode(env, sim_audit.ChunkedSetDown(env, 0.005, feel=True), seed)
        blind = sim_audit.run_episode(env, sim_audit.ChunkedSetDown(env, 0.005, feel=False), seed)[1]
        assert felt["outcome"] == "success", felt
        assert blind["outcome"] == "reflex" and blind["reflex_cause"] == "pressing down", blind
        masses.add(steps[0]["hidden"])
    assert masses == {st.BOTTLE_FULL, st.BOTTLE_EMPTY}
    env.close()


def test_audit_meets_its_targets_on_a_few_episodes():
    """A reduced `--audit` (6 episodes a task): the expert and the torque-reading chunked policy
    succeed, deciding blind does not, the cue separates and phi flags work and not free space."""
    # the tasks in two fresh processes (spawned: a forked one would inherit this one's EGL context), one a core
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        rows = list(pool.map(sim_audit.audit_task, st.TASKS, [6] * len(st.TASKS)))
    for row in rows:
        assert row["expert"] == 1.0 and row["torque_policy"] >= 5 / 6, row
        assert row["blind_policy"] <= 4 / 6, row
        assert row["cue_accuracy"] >= 0.95 and row["phi_loaded"] >= 0.8 and row["phi_free"] <= 0.05, row
    assert rows[1]["task"] == "bottle" and rows[1]["blind_policy"] == 0.5  # full and empty alternate in pairs
    table = sim_audit.audit_table(rows)
    assert table.count("\n") == 5 and "| bottle | 100% |" in table


def test_blind_reader_reads_a_separable_cue_and_not_noise():
    """The audit's column (f): a feature that tells the label is read on held-out episodes, noise is not."""
    rng = np.random.default_rng(0)
    episode = np.repeat(np.arange(20), 30)
    labels = rng.random(len(episode)) < 0.3
    noise = rng.normal(size=(len(episode), 4))
    told = np.c_[noise, labels + 0.2 * rng.normal(size=len(episode))]
    assert sim_audit.blind_reader_accuracy(told, labels, episode) > 0.95
    assert abs(sim_audit.blind_reader_accuracy(noise, labels, episode) - 0.5) < 0.06
    assert sim_audit.blind_reader_accuracy(told, np.zeros_like(labels), episode) == 0.5  # one class only


def test_full_bottle_feels_different_from_empty():
    readings = {}
    for mass in (0.05, 0.55):
        env = st.make_env("bottle")
        expert = st.make_expert(env)
        obs, info = run_until_phase(env, expert, 4, seed=6, options={"hidden": mass})  # lifted
        taus = []
        for _ in range(4):  # the weighing: held still
            obs, *_ = env.step(expert(obs))
            taus.append(obs["torque"][-1])
        assert info["contact"]
        readings[mass] = np.mean(taus, axis=0)
    difference = readings[0.55] - readings[0.05]
    assert np.abs(difference).max() > 1.5, difference  # 0.5 kg at about half a metre


def test_the_grasp_width_does_not_tell_the_bottles_mass():
    """Simulator version 2's leak: the solver's mass-scaled contact softness let the pads sink 4.9 mm
    into the empty bottle and 1.4 mm into the full one, so the opening in joint_pos told the mass."""
    openings = {}
    for mass in (st.BOTTLE_EMPTY, st.BOTTLE_FULL):
        env = st.make_env("bottle", 16)
        obs, info = run_until_phase(env, st.make_expert(env), 4, seed=6, options={"hidden": mass})  # lifted
        assert info["contact"] and env.model.body("bottle").mass[0] == mass
        openings[mass] = obs["joint_pos"][7]
    assert 0.040 < openings[st.BOTTLE_EMPTY] < 0.049, openings  # closed on the 4.8 cm bottle
    assert abs(openings[st.BOTTLE_FULL] - openings[st.BOTTLE_EMPTY]) < 1e-4, openings


@pytest.mark.parametrize("task", list(st.TASKS))
def test_expert_succeeds(task):
    env = st.make_env(task)
    record, info = st.run_expert_episode(env, st.make_expert(env), st.demo_seed(0, 1))
    assert info["success"], info["outcome"]
    assert any(record["contact"]) and not record["contact"][0]


def twist_run(env, expert, seed):
    """One lid episode: per step the phase, the action the expert meant, the hand's, and how far past its stop."""
    obs, info = env.reset(seed=seed)
    steps = []
    while True:
        hand = expert(obs)
        steps.append((expert.acting, expert.label, hand, info["past_stop"]))
        obs, _, terminated, truncated, info = env.step(hand)
        if terminated or truncated:
            return steps, info


def test_a_slipped_hand_grasps_off_centre_while_the_data_aims_at_the_centre():
    # DART-style (version 5): in SLIP_FRACTION of the lid's demonstrations the hand closes on the handle off its centre
    env = st.make_env("lid", 16)
    for expert in (st.make_expert(env), st.make_expert(env, late_hand=False)):
        obs, info = env.reset(seed=st.demo_seed(0, 4))
        steps, landed, done = [], None, False
        while not done:
            command = env.target_pos.copy()  # the hand's command before this step
            hand = expert(obs)
            if expert.acting == "twist" and landed is None:  # closed on the handle: how far along its bar from the centre
                bar, centre = env.slip_axis(), env.grasp_pose()[0]  # before the twist turns it
                landed = (env.tcp_pos() - centre) @ bar
            steps.append((expert.acting, expert.label, hand, obs["torque"], command))
            obs, _, terminated, truncated, info = env.step(hand)
            done = terminated or truncated
        assert info["success"], info["outcome"]
        approach = [s for s in steps if s[0] in ("hover", "reach")]
        if not expert.late_hand:  # the plain expert aims at the centre, and its hand goes there
            assert expert.slip == 0 and abs(landed) < 0.003, landed
            continue
        assert abs(expert.slip) > 0.005 and np.sign(landed) == np.sign(expert.slip) and abs(landed) > 0.003, (expert.slip, landed)
        # the labels are the moves the expert planned (version 6): from the hand's first command they sum to its aim, the
        # centre (and its jitter), and a chunk of them from any of the last CHUNK approach steps carries the command no
        # further off the centre than the hand's own command at the close (version 5's, each a correction from where
        # the hand was, summed to far past the centre)
        labels = np.array([s[1][:3] for s in approach])
        assert np.allclose(approach[0][4] + labels.sum(0), expert.grasp_pos + 0.5 * expert.jitter, atol=1e-6)
        closed_at = abs((steps[len(approach)][4] - centre) @ bar)  # the command as the close begins
        for t in range(len(approach) - sim_audit.CHUNK, len(approach)):
            assert abs((approach[t][4] + labels[t:].sum(0) - centre) @ bar) <= closed_at + 1e-4, t
        # from this grasp the twist strains other joints past FEEL_STOP before the stop: version 4's rule (max_j |tau_j|
        # over it twice running) would have lifted early; the wrist's |tau_7| felt the stop, and the lid came off
        twist = [s[3][-2:] for s in steps if s[0] == "twist"]
        assert any((np.abs(t).max(axis=1) > st.FEEL_STOP).all() for t in twist[:-1])
    env.close()
    connector = st.make_env("connector", 16)
    assert not connector.slip_axis().any()  # the plug never slips
    connector.close()


def test_the_late_hand_twists_on_while_the_data_holds_still():
    # DART-style demonstrations: the hand reacts `late` steps after the expert felt the stop; the label is the expert's
    env = st.make_env("lid", 16)
    late, plain = st.make_expert(env), st.make_expert(env, late_hand=False)
    steps, info = twist_run(env, late, st.demo_seed(0, 0))
    assert info["success"] and late.late >= 3, (info["outcome"], late.late)
    felt = [s[0] for s in steps].index("pause") - 1  # the step the expert felt the stop
    held = [i for i, s in enumerate(steps) if s[0] == "pause" or i == felt]
    for i in held:
        assert not steps[i][1][3:6].any()  # the expert meant to hold still from the felt stop on
    twisting = [i for i in held if steps[i][2][3:6].any()]
    assert twisting == held[:late.late]  # the hand twisted on for `late` steps from there
    plain_steps, plain_info = twist_run(env, plain, st.demo_seed(0, 0))
    assert plain_info["success"] and plain.late == 0 and not any(s[2][3:6].any() for s in plain_steps if s[0] == "pause")
    # each late step turns the lid on by about 2 degrees past where the plain expert leaves it
    overshoot = max(s[3] for s in steps) - max(s[3] for s in plain_steps)
    assert overshoot > np.radians(1.0) * late.late, np.degrees(overshoot)
    assert sim_audit.ChunkedTwistExpert(env, "torque").late_hand is False  # the audit's chunked expert is late enough
    env.close()


def test_dataset_is_deterministic_and_complete(tmp_path):
    a = st.make_dataset("connector", 2, seed=1, path=str(tmp_path / "a.npz"), progress=False)
    b = st.make_dataset("connector", 2, seed=1, path=str(tmp_path / "b.npz"), progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b.npz"]  # no temporary files left
    with np.load(a) as za, np.load(b) as zb:
        for key in za.files:
            assert np.array_equal(za[key], zb[key]), key
        n = za["episode_ends"][-1]
        assert za["agentview_image"].shape == (n, 64, 64, 3) and za["torque"].shape == (n, 10, 7)
        assert za["action"].shape == (n, 7) and za["contact"].dtype == bool and len(za["hidden"]) == 2
        assert za["object_state"].shape == (n, 17) and za["decision"].dtype == bool
        # the expert decides by feel once an episode: its decision shows at one step, after the grasp
        starts = np.r_[0, za["episode_ends"][:-1]]
        assert [int(za["decision"][s:e].sum()) for s, e in zip(starts, za["episode_ends"])] == [1, 1]
        meta = json.loads(str(za["meta"]))
    assert meta["task"] == "connector" and meta["sim_version"] == st.SIM_VERSIONS["connector"] and meta["episodes"] == 2


def test_wilson_interval_closed_form():
    lo, hi = st.wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    assert st.wilson_interval(0, 20)[0] == 0.0 and st.wilson_interval(20, 20)[1] == 1.0
    assert st.wilson_interval(0, 20)[1] == pytest.approx(0.1611, abs=1e-4)


def test_evaluate_records_episodes_and_video(tmp_path, monkeypatch):
    env = st.make_env("lid")
    expert = st.make_expert(env)
    # the scripted expert reads its env's state, so evaluate must run in that same env
    monkeypatch.setattr(st, "make_env", lambda task, image_size=64: env)

    def policy(window):
        return [expert(window[-1])], {"phi": 1.0}

    video = tmp_path / "eval.mp4"
    result = st.evaluate(policy, "lid", episodes=1, seed=0, video=str(video), progress=False)
    episode = result["per_episode"][0]
    assert result["success_rate"] == 1.0 and result["outcomes"] == {"success": 1}
    assert result["ci95"] == pytest.approx(list(st.wilson_interval(1, 1)))
    assert episode["seed"] == st.eval_seed(0, 0) and episode["grasp_attempts"] == 1
    assert episode["reached_stop"] is True  # the lid came off, so it was turned to its stop
    assert episode["stage"] == "success" and episode["reflex_cause"] is None
    assert len(episode["contact"]) == episode["steps"] == len(episode["shown"]["phi"])
    assert any(episode["contact"])
    cap = cv2.VideoCapture(str(video))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == episode["steps"]


def test_plot_writes_a_png(tmp_path):
    out = subprocess.run([sys.executable, "sim_tasks.py", "--task", "bottle", "--plot", str(tmp_path / "t.png")],
                         cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    image = cv2.imread(str(tmp_path / "t.png"))
    assert image.shape == (420, 900, 3) and (image < 250).mean() > 0.02
