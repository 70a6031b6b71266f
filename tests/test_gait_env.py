"""The batched gait-selection environment: the batched controller's isolation of bad robots,
the VecEnv and gymnasium APIs, the MDP's bookkeeping, and (slow) PPO smoke training."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from envs import _core
from envs.batch import EVAL_SEED_OFFSET, BatchSim, batch_course, course_seed
from envs.errors import ConfigError, ShapeError
from envs.gait_env import GaitEnv, GaitVecEnv, make_config, observation_doc


@pytest.fixture(scope="module")
def sim() -> BatchSim:
    return BatchSim(3, nthread=1)


def test_a_bad_robot_stops_alone_and_comes_back_on_reset(sim: BatchSim) -> None:
    for i in range(3):
        sim.reset(i, sim.terrains[i])
    sim.commands[:, 0] = 0.3
    for _ in range(20):
        assert sim.step().all()
    sim.qpos[1, 3] = math.nan  # a diverged simulation
    ok = sim.step()
    assert list(ok) == [True, False, True]
    assert np.all(sim.ctrl[1] == 0.0)  # no NaN torque, no torque at all
    assert np.isfinite(sim.ctrl).all()
    assert "qpos" in (sim.controller.failure(1) or "")
    assert sim.tallies()["fallen"][1]
    for _ in range(20):
        ok = sim.step()
    assert list(ok) == [True, False, True]
    assert list(sim.tallies()["fallen"]) == [False, True, False]
    sim.reset(1, sim.terrains[1])
    assert sim.step().all()
    assert not sim.tallies()["fallen"].any()


def test_the_controller_tallies_work_and_latches_falls(sim: BatchSim) -> None:
    for i in range(3):
        sim.reset(i, sim.terrains[i])
    sim.commands[:, 0] = 0.5
    for _ in range(200):
        sim.step()
    tallies = sim.tallies()
    assert not tallies["fallen"].any()
    assert (tallies["positive_work_j"] > 0.0).all() and (tallies["torque_sq_s"] > 0.0).all()
    # The same power model summed in numpy over a further 50 steps (τ·q̇ at each step's start).
    expected = np.zeros(3)
    for _ in range(50):
        qd = np.array(sim.qvel[:, 6:18])
        sim.step()
        expected += np.maximum(sim.ctrl * qd, 0.0).sum(axis=1) * sim.dt
    work = sim.tallies()["positive_work_j"] - tallies["positive_work_j"]
    np.testing.assert_allclose(work, expected, rtol=1e-9)
    # Tipped over (robot 0) and a knee sensor reading contact (robot 2): both latch.
    sim.qpos[0, 3:7] = (math.cos(0.6), math.sin(0.6), 0.0, 0.0)  # rolled 69°, past 60°
    sensordata = np.array(sim.sensordata)
    sensordata[2, sim._fall_columns[1]] = 5.0
    sim.controller.step(sim.qpos, sim.qvel, sim.commands, sensordata)
    assert list(sim.tallies()["fallen"]) == [True, False, True]
    frozen = sim.tallies()["positive_work_j"][[0, 2]]
    sim.step()
    assert list(sim.tallies()["positive_work_j"][[0, 2]]) == list(frozen)
    with pytest.raises(ShapeError, match="sensordata"):
        sim.controller.step(sim.qpos, sim.qvel, sim.commands, sim.sensordata[:2])
    for i in range(3):
        sim.reset(i, sim.terrains[i])


def test_advance_is_a_control_step_then_mj_step_for_each_robot() -> None:
    # The native loop of BatchController.advance against the same loop in Python, on copies
    # of the same models and states (the copies start without the constraint solver's warm
    # start, hence the 1e-9).
    import mujoco

    sim = BatchSim(2, nthread=1)
    sim.reset(1, batch_course(0.3, 7))
    sim.commands[:, 0] = 0.5
    sim.step(30)
    twin = BatchSim(2, nthread=1)
    for i in range(2):
        twin.reset(i, sim.terrains[i])
    twin.commands[:] = sim.commands
    twin.step(30)
    models = [twin.models[i] for i in range(2)]
    datas = [mujoco.MjData(m) for m in models]
    for i, d in enumerate(datas):
        d.qpos[:], d.qvel[:], d.ctrl[:] = twin.qpos[i], twin.qvel[i], twin.ctrl[i]
        d.time = twin.time[i]
        mujoco.mj_forward(models[i], d)
    sim.step(40)
    for _ in range(40):
        qpos = np.stack([d.qpos for d in datas])
        qvel = np.stack([d.qvel for d in datas])
        tau, _ = twin.controller.step(qpos, qvel, twin.commands)
        for i, d in enumerate(datas):
            d.ctrl[:] = tau[i]
            mujoco.mj_step(models[i], d)
    for i, d in enumerate(datas):
        np.testing.assert_allclose(sim.qpos[i], d.qpos, atol=1e-9)
        np.testing.assert_allclose(sim.ctrl[i], d.ctrl, atol=1e-6)
        np.testing.assert_allclose(sim.com()[i], d.subtree_com[sim.torso], atol=1e-12)
        assert sim.time[i] == pytest.approx(d.time)


def test_advance_refuses_missing_simulations_and_bad_objects() -> None:
    sim = BatchSim(1, nthread=1)
    masses = np.ones(13)
    bare = _core.BatchController(masses, np.zeros((13, 3)), np.tile(np.eye(3), (13, 1, 1)), 1)
    state = (sim.commands, sim.qpos, sim.qvel, sim.ctrl, sim.sensordata, sim._com, sim.time)
    with pytest.raises(ShapeError, match="set_mj_step"):
        bare.advance(1, *state)
    with pytest.raises(ShapeError, match="null"):
        bare.set_mj_step(0)
    with pytest.raises(ShapeError, match="MjData"):
        bare.attach(0, sim.models[0], object(), sim.torso)
    with pytest.raises(ShapeError, match="subtree_com"):
        bare.attach(0, sim.models[0], sim.datas[0], 999)
    with pytest.raises(ShapeError, match="qpos"):
        sim.controller.advance(1, sim.commands, sim.qpos[:, :7], *state[2:])


def test_ground_heights_come_from_each_robots_own_terrain() -> None:
    sim = BatchSim(2, nthread=1)
    sim.reset(0, batch_course(0.6, 5, kinds=("stairs",)))  # boxes
    sim.reset(1, batch_course(0.6, 6, kinds=("rocks",)))  # heightfield
    rng = np.random.default_rng(0)
    points = np.stack(
        (rng.uniform(-3.0, 32.0, (2, 400)), rng.uniform(-3.0, 3.0, (2, 400))), axis=-1
    )  # some outside the extent: clamped
    got = sim.controller.ground_heights(points)
    for i in range(2):
        want = sim.terrains[i].height(points[i], outside="clamp")
        np.testing.assert_allclose(got[i], want, atol=1e-9)
    assert np.ptp(got[0]) > 0.3 and np.ptp(got[1]) > 0.05
    with pytest.raises(ShapeError, match="points"):
        sim.controller.ground_heights(points[:1])


def test_the_batched_controller_checks_shapes_and_indices(sim: BatchSim) -> None:
    with pytest.raises(ShapeError, match="qpos"):
        sim.controller.step(sim.qpos[:2], sim.qvel, sim.commands)
    with pytest.raises(ShapeError, match="out of range"):
        sim.controller.request_gait(7, "trot")
    with pytest.raises(ConfigError, match="gait"):
        sim.controller.request_gait(0, "canter")
    masses = np.ones(13)
    with pytest.raises(ConfigError, match="num_envs"):
        _core.BatchController(masses, np.zeros((13, 3)), np.tile(np.eye(3), (13, 1, 1)), 0)


def test_batch_courses_share_one_grid_and_the_seed_ranges_are_disjoint() -> None:
    a, b = batch_course(0.8, 1), batch_course(0.2, 2)
    assert a.heights.shape == b.heights.shape
    assert (a.x_max, a.y_min) == (b.x_max, b.y_min)
    assert course_seed("train", EVAL_SEED_OFFSET - 1) < course_seed("eval", 0)
    with pytest.raises(ConfigError):
        course_seed("test", 0)


def test_the_vec_env_steps_logs_reward_terms_and_autoresets() -> None:
    env = GaitVecEnv(2, make_config(episode_s=1.0, level=0.0), nthread=1)
    obs = env.reset()
    assert obs.shape == (2, env.config.obs_size) and obs.dtype == np.float32
    assert len(observation_doc(env.config)) == env.config.obs_size
    done_seen = False
    travelled = np.zeros(2)
    for _ in range(4):
        obs, rewards, dones, infos = env.step(np.array([0, 0]))
        travelled += [info["reward_terms"]["progress"] for info in infos]
        assert np.isfinite(obs).all() and np.isfinite(rewards).all()
        assert set(infos[0]["reward_terms"]) == {"progress", "time", "fall", "energy", "switch"}
        assert infos[0]["reward_terms"]["progress"] > 0.0  # trotting forward
        if dones.any():
            done_seen = True
            i = int(np.flatnonzero(dones)[0])
            assert infos[i]["TimeLimit.truncated"] is True
            assert infos[i]["terminal_observation"].shape == (env.config.obs_size,)
            assert "episode" in infos[i]
            # Distance is the CoM's travel over the episode: the sum of its progress terms.
            assert infos[i]["distance_m"] == pytest.approx(travelled[i], abs=1e-9)
    assert done_seen
    masks = env.env_method("action_masks")
    assert len(masks) == 2 and masks[0].dtype == bool and masks[0].all()
    with pytest.raises(ShapeError):
        env.step_async(np.array([0, 1, 0]))
    with pytest.raises(ConfigError):
        env.step_async(np.array([0, 5]))
    env.close()


def test_the_simulation_profile_is_configurable_and_checked() -> None:
    # The fast profile: 4 ms steps, impratio 30, MPC 20 Hz × 7; the decision period fits 4 ms.
    env = GaitVecEnv(2, make_config("fast", level=0.0), nthread=1)
    assert env.sim.dt == 0.004 and env.substeps == 60
    assert all(m.opt.timestep == 0.004 and m.opt.impratio == 30.0 for m in env.sim.models)
    env.reset()
    for _ in range(4):
        _, rewards, dones, infos = env.step(np.array([0, 1]))
        assert np.isfinite(rewards).all() and not dones.any()
    assert all(info["reward_terms"]["progress"] > 0.0 for info in infos)
    env.close()
    with pytest.raises(ConfigError, match="decision_s"):
        GaitVecEnv(1, make_config(sim_dt=0.004), nthread=1)  # 0.25 s is 62.5 steps
    with pytest.raises(ConfigError, match="timeconst"):
        make_config(sim_dt=0.005)  # the 8 ms foot contact needs dt ≤ 4 ms
    with pytest.raises(ConfigError, match="profile"):
        make_config("fastest")
    with pytest.raises(ConfigError, match="mpc_horizon"):
        make_config("fast", mpc_horizon=1)


def test_a_diverged_robot_ends_its_own_episode_only() -> None:
    env = GaitVecEnv(2, make_config(level=0.0), nthread=1)
    env.reset()
    env.step(np.array([0, 0]))
    env.sim.qvel[0, 0] = math.inf
    obs, _, dones, infos = env.step(np.array([0, 0]))
    assert dones[0] and not dones[1]
    assert infos[0]["fell"] and np.isfinite(infos[0]["terminal_observation"]).all()
    assert np.isfinite(obs).all()
    env.close()


def test_the_single_env_passes_the_checkers() -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(GaitEnv(make_config(level=0.0)), skip_render_check=True)
    sb3_check_env(GaitEnv(make_config(level=0.0)))
    env = gym.make("quadgait/GaitSelect-v0")
    obs, info = env.reset(seed=3)
    assert info["course_seed"] == 3
    assert env.observation_space.contains(obs)
    env.close()


def test_the_vec_env_works_under_monitor_and_normalize() -> None:
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    env = VecNormalize(VecMonitor(GaitVecEnv(2, make_config(level=0.0), nthread=1)))
    obs = env.reset()
    for _ in range(3):
        obs, rewards, _, _ = env.step(np.array([1, 0]))
    assert np.isfinite(obs).all() and np.isfinite(rewards).all()
    env.close()


@pytest.mark.render
def test_rgb_array_renders_one_environment() -> None:
    env = GaitEnv(make_config(level=0.0), render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame is not None and frame.shape == (360, 640, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0
    env.close()


@pytest.mark.slow
def test_ppo_and_maskable_ppo_train_end_to_end_without_nan() -> None:
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    for algo in (PPO, MaskablePPO):
        env = VecMonitor(GaitVecEnv(4, make_config(level=0.3), nthread=0))
        model = algo("MlpPolicy", env, n_steps=256, batch_size=256, n_epochs=2, seed=0, verbose=0)
        model.learn(total_timesteps=2048)
        params = [p.detach().numpy() for p in model.policy.parameters()]
        assert all(np.isfinite(p).all() for p in params), algo.__name__
        env.close()


def test_asking_for_the_gait_running_cancels_a_pending_switch() -> None:
    env = GaitVecEnv(1, make_config(level=0.0, start_gait="bound"), nthread=1)
    env.reset()
    bound, trot = env.config.gaits.index("bound"), env.config.gaits.index("trot")
    # A switch to trot queued, not yet made (no physics step since the request).
    env.sim.controller.request_gait(0, "trot")
    env._episodes[0].target = "trot"
    assert env.sim.controller.status()["pending"][0] == 1.0
    assert env.action_masks()[0].all()  # the running gait and the target both allowed
    _, _, _, infos = env.step(np.array([bound]))
    assert infos[0]["switch_cancelled"] and not infos[0]["switch_requested"]
    status = env.sim.controller.status()
    assert status["pending"][0] == 0.0 and status["gait"][0] == "bound"
    assert status["gait_switches"][0] == 0.0  # it never switched
    # And asked for again, it is queued again.
    _, _, _, infos = env.step(np.array([trot]))
    assert infos[0]["switch_requested"]


def test_min_dwell_masks_a_switch_back_inside_the_dwell() -> None:
    cfg = make_config(level=0.0, start_gait="bound", min_dwell_s=1.5)
    env = GaitVecEnv(1, cfg, nthread=1)
    env.reset()
    bound, trot = cfg.gaits.index("bound"), cfg.gaits.index("trot")
    env.step(np.array([bound]))  # the first decision: the gait it starts in
    _, _, _, infos = env.step(np.array([trot]))
    assert infos[0]["switch_requested"]
    asked = env._episodes[0].decided_at
    masks = env.action_masks()[0]
    assert masks[trot] and not masks[bound]  # neither a cancel nor a switch back
    _, _, _, infos = env.step(np.array([bound]))  # refused: taken as asking for trot
    assert infos[0]["masked"] and not infos[0]["switch_cancelled"]
    t = asked
    while float(env.sim.time[0]) - asked < 1.5 - 1e-9:
        assert not env.action_masks()[0][bound], float(env.sim.time[0]) - t
        env.step(np.array([trot]))
    assert env.sim.controller.status()["gait"][0] == "trot"  # the switch was made
    assert env.action_masks()[0][bound]  # the dwell is over
    with pytest.raises(ConfigError, match="min_dwell_s"):
        make_config(min_dwell_s=-1.0)


def test_the_first_decision_picks_the_first_gait_at_no_switch_cost() -> None:
    cfg = make_config(level=0.0, start_gait="trot")
    env = GaitVecEnv(2, cfg, nthread=1, course_indices=[3, 3])  # both on one course
    first = env._observe()
    trot, bound = env.config.gaits.index("trot"), env.config.gaits.index("bound")
    x0 = env.sim.com()[:, 0].copy()
    _, _, _, infos = env.step(np.array([trot, bound]))
    status = env.sim.controller.status()
    assert list(status["gait"]) == ["trot", "bound"] and list(status["gait_switches"]) == [0, 0]
    assert infos[1]["reward_terms"]["switch"] == 0.0 and not infos[1]["switch_requested"]
    # Both started from the same state: the same first observation, the same place.
    assert np.array_equal(first[0], first[1]) and x0[0] == x0[1]
    # Later decisions switch as usual.
    _, _, _, infos = env.step(np.array([bound, bound]))
    assert infos[0]["switch_requested"]
