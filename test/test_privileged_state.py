"""The asymmetric critic's ground-truth state (expert/privileged.py) against hand-computed
values, and a PPO run that trains that critic while the policy stays the D-Nav network."""

from __future__ import annotations

import math

import numpy as np
import torch
from test_expert import hand_built, place

from dnav_ros.expert.privileged import OBSTACLE_ENTRIES, UAV_ENTRIES, privileged_state


def slot(state: np.ndarray, k: int) -> np.ndarray:
    start = UAV_ENTRIES + k * OBSTACLE_ENTRIES
    return state[0, start:start + OBSTACLE_ENTRIES]


def test_a_box_and_a_crossing_mover_in_the_frame_of_the_target() -> None:
    """The goal due north (+y) of the UAV: the frame's x is north, its y west. A static box
    2 m north, 1 m east of the UAV and a cylinder moving east at 1.5 m/s, 4 m north."""
    env = hand_built(n_static=1, n_linear=2)
    w = env.world
    w.boxes[0, 0] = (11.0, 22.0, 1.0, 0.5, 0.5, 1.0, 1.0, 0.0)  # cx cy cz hx hy hz cos sin
    cyl = w.lin_cyl.start
    w.cylinders[0, cyl] = (10.0, 24.0, 0.0, 3.0, 0.4)  # cx cy z0 z1 r
    mover = w.mover_speed.shape[1] - 1
    w.mover_target[0, mover] = (40.0, 24.0)
    w.mover_speed[0, mover] = 1.5
    place(env, (10.0, 20.0, 1.5), (10.0, 35.0, 2.5))
    env.vehicle.velocity[0] = torch.tensor([0.5, 2.0, -0.2])  # east 0.5, north 2, down 0.2
    state = privileged_state(env, n_near=3, radius=6.0)
    assert state.shape == (1, UAV_ENTRIES + 3 * OBSTACLE_ENTRIES)
    uav = state[0, :UAV_ENTRIES]
    np.testing.assert_allclose(uav[:5], [15.0, 1.0, 2.0, -0.5, -0.2], atol=1e-5)
    assert uav[5] == 1.5  # above the floor
    np.testing.assert_allclose(uav[6], env.cfg.world.size[2] - 1.5, atol=1e-5)

    box, mover_slot, empty = slot(state, 0), slot(state, 1), slot(state, 2)
    # The box spans x 10.5..11.5, y 21.5..22.5, z 0..2: from (10, 20, 1.5) its nearest point
    # is its south-west edge, 0.5 m east and 1.5 m north.
    np.testing.assert_allclose(box[:4], [1.0, math.hypot(1.5, 0.5), 2.0, -1.0], atol=1e-5)
    np.testing.assert_allclose(box[4:7], [-1.5, 0.5, math.hypot(0.5, 0.5)], atol=1e-5)
    np.testing.assert_allclose(box[7:], 0.0, atol=1e-6)  # static
    np.testing.assert_allclose(mover_slot[:7], [1.0, 3.6, 4.0, 0.0, -1.5, 1.5, 0.4], atol=1e-5)
    # Moving east = to the frame's right (negative y), at its true 1.5 m/s.
    np.testing.assert_allclose(mover_slot[7:], [0.0, -1.5, 0.0, 0.0], atol=1e-5)
    # No third obstacle within reach: an empty slot at the gathering radius.
    np.testing.assert_allclose(empty, [0.0, 6.0] + [0.0] * 9, atol=1e-6)


def test_obstacles_come_nearest_first_and_far_ones_are_left_out() -> None:
    env = hand_built(n_static=6)  # three boxes, three cylinders (all parked)
    w = env.world
    for i, north in enumerate((5.0, 2.0, 9.0)):  # 2 m-wide boxes at 5, 2 and 9 m
        w.boxes[0, i] = (10.0, 20.0 + north, 2.0, 1.0, 1.0, 2.0, 1.0, 0.0)
    place(env, (10.0, 20.0, 1.5), (10.0, 35.0, 1.5))
    state = privileged_state(env, n_near=3, radius=6.0)
    distances = [slot(state, k)[1] for k in range(3)]
    np.testing.assert_allclose(distances, [1.0, 4.0, 6.0], atol=1e-5)  # the 9 m box is out
    assert [slot(state, k)[0] for k in range(3)] == [1.0, 1.0, 0.0]


def test_the_state_does_not_change_when_the_scene_turns_about_the_uav() -> None:
    """The frame follows the heading to the target: a yawed box, a mover and the goal, all
    turned 30 deg about the UAV with its velocity, give the same state (cos and sin terms)."""
    def scene(turn: float) -> np.ndarray:
        env = hand_built(n_static=2, n_linear=2)
        c, s = math.cos(turn), math.sin(turn)

        def at(dx: float, dy: float) -> tuple[float, float]:
            return 20.0 + c * dx - s * dy, 20.0 + s * dx + c * dy

        w = env.world
        yaw = 0.4 + turn
        w.boxes[0, 0] = (*at(2.5, 1.0), 1.0, 0.6, 0.3, 1.0, math.cos(yaw), math.sin(yaw))
        cyl = w.lin_cyl.start
        w.cylinders[0, cyl] = (*at(-1.0, 3.0), 0.0, 3.0, 0.4)
        mover = w.mover_speed.shape[1] - 1
        w.mover_target[0, mover] = at(9.0, 3.0)
        w.mover_speed[0, mover] = 1.2
        place(env, (20.0, 20.0, 1.5), (*at(12.0, 5.0), 2.0))
        env.vehicle.velocity[0] = torch.tensor([c * 1.5 - s * 0.5, s * 1.5 + c * 0.5, 0.3])
        return privileged_state(env, n_near=3)

    straight, turned = scene(0.0), scene(math.radians(30.0))
    assert straight[0, 7] == 1.0 and straight[0, 18] == 1.0  # both obstacles present
    np.testing.assert_allclose(turned, straight, atol=1e-4)


def test_bad_input_gives_a_zero_row_not_an_exception() -> None:
    env = hand_built()
    place(env, (10.0, 20.0, 1.5), (10.0, 35.0, 1.5))
    env.vehicle.position[0, 0] = float("nan")
    state = privileged_state(env, n_near=8)
    assert np.isfinite(state).all() and not state.any()


def test_workers_give_the_state_an_in_process_simulator_gives() -> None:
    """SkrlNavEnv's state from two simulator workers (share order) is the in-process one for
    the same seed after a reset (the layouts are per env), and after a step that ended every
    episode (a one-step horizon) it describes the new episodes."""
    import dataclasses

    from dnav_ros.sim.config import load_scenario
    from dnav_ros.sim.env import NavEnv
    from dnav_ros.sim.parallel import ParallelNavEnv
    from dnav_ros.train.skrl_adapter import SkrlNavEnv

    cfg = dataclasses.replace(load_scenario("medium_dynamic"), horizon=1)
    single = SkrlNavEnv(NavEnv(cfg, batch_size=4, seed=5, device="cpu"), privileged=True)
    pool = SkrlNavEnv(ParallelNavEnv(cfg, batch_size=4, seed=5, workers=2), privileged=True)
    try:
        single.reset()
        pool.reset()
        assert single.state().shape == (4, single.state_space.shape[0])
        np.testing.assert_allclose(pool.state().numpy(), single.state().numpy(), atol=1e-5)
        before = single.state().clone()
        single.step(torch.zeros(4, 3))
        env = single._env
        gap = (env.target - env.vehicle.position)[:, :2].norm(dim=1)
        np.testing.assert_allclose(single.state()[:, 0].numpy(), gap.numpy(), atol=1e-4)
        assert not torch.equal(single.state(), before)  # new layouts
    finally:
        single.close()
        pool.close()


def test_ppo_with_the_privileged_critic_trains_the_critic_not_the_exported_network(tmp_path):
    """skrl's PPO with the asymmetric critic: the states reach the critic (its weights move,
    its input is the ground truth's size), the policy is still the D-Nav network, the run
    resumes, and during the warm-up the whole actor stays frozen."""
    from dnav_ros.policy import load_checkpoint
    from dnav_ros.policy.export import save_checkpoint
    from dnav_ros.train.config import AGENT_STATE, TrainConfig
    from dnav_ros.train.skrl_adapter import N_NEAR, PrivilegedValue
    from dnav_ros.train.trainer import build, train

    tcfg = TrainConfig(scenario="medium_dynamic", envs=4, timesteps=32, rollouts=16,
                       mini_batches=4, log_seconds=0.0, compile=False, privileged_critic=True,
                       critic_warmup_steps=16)
    agent, env, _, pcfg, ncfg = build(tcfg, tmp_path / "fresh")
    assert isinstance(agent.value, PrivilegedValue)
    assert agent.value.net[0].in_features == UAV_ENTRIES + N_NEAR * OBSTACLE_ENTRIES
    env.close()
    init = tmp_path / "init.pt"
    save_checkpoint(init, agent.policy.network, pcfg, ncfg)
    start = {k: v.clone() for k, v in agent.policy.network.state_dict().items()}

    half = TrainConfig(**{**tcfg.__dict__, "timesteps": 16})  # the warm-up only
    warm = load_checkpoint(train(half, tmp_path / "warm", init=init))[0]
    # The whole network waits, its own critic head included: the critic is the MLP.
    assert all(torch.equal(v, start[k]) for k, v in warm.state_dict().items())
    critic = torch.load(tmp_path / "warm" / AGENT_STATE, weights_only=False)["value"]

    run = tmp_path / "run"
    trained, _, _, extra = load_checkpoint(train(tcfg, run, init=init))
    assert extra["step"] == 32 and extra["train"]["privileged_critic"]
    assert any(not torch.equal(v, start[k]) for k, v in trained.state_dict().items())
    fresh = PrivilegedValue(env.observation_space, env.action_space, env.state_space, "cpu")
    saved = torch.load(run / AGENT_STATE, weights_only=False)["value"]
    assert saved.keys() == critic.keys() == fresh.state_dict().keys()
    assert any(not torch.equal(v, critic[k]) for k, v in saved.items())  # it kept learning
    # What --resume loads: the critic and its input's running statistics are in the agent file.
    modules = torch.load(run / AGENT_STATE, weights_only=False)
    assert {"policy", "value", "state_preprocessor"} <= modules.keys()
    train(TrainConfig(**{**tcfg.__dict__, "timesteps": 48}), run, resume=True)
    assert load_checkpoint(run / "checkpoint.pt")[3]["step"] == 48
