"""The pybullet I.Ca.Ro. (vs_sim.icaro_scene) against the model of vs_control.icaro and the loop's geometry."""
from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from vs_perception.blobs import BlobParams, find_blobs
from vs_sim.icaro_loop import IcaroScenario
from vs_sim.icaro_scene import R_WORLD_E, CylinderTarget, EyeInHandCamera, IcaroBody
from vs_sim.nxc100_scene import rendering_camera
from vs_sim.world import SimWorld

SCENARIO = IcaroScenario.load()
BASE = np.array([0.0, 0.0, 1.3])  # O_q above the table


@pytest.fixture
def world():
    w = SimWorld(1e-3, "auto")
    yield w
    w.close()


def test_pybullet_chain_has_the_model_s_mass_matrix_gravity_load_and_kinematics(world):
    robot = SCENARIO.robot
    body = IcaroBody(world, robot, BASE, SCENARIO.q0)
    q = [0.2, 0.31, 0.27]
    body.reset(q)
    M = np.array(pb.calculateMassMatrix(body.body, q, physicsClientId=world.client))
    assert np.allclose(M, robot.mass_matrix, atol=5e-3)
    g = np.array(pb.calculateInverseDynamics(body.body, q, [0.0] * 3, [0.0] * 3, physicsClientId=world.client))
    assert np.allclose(g, robot.gravity(q), rtol=1e-3, atol=0.05)
    link = pb.getLinkState(body.body, 2, computeForwardKinematics=True, physicsClientId=world.client)
    assert np.allclose(link[4], BASE + R_WORLD_E @ robot.position(q), atol=1e-9)
    assert np.allclose(body.platform_pose_world()[:3, 3], link[4], atol=1e-9)


def test_forces_accelerate_the_platform_as_the_model_says(world):
    robot = SCENARIO.robot
    body = IcaroBody(world, robot, BASE, SCENARIO.q0)
    rng = np.random.default_rng(2)
    for _ in range(5):
        q0, qd0 = SCENARIO.q0 + rng.uniform(-0.02, 0.02, 3), rng.uniform(-0.1, 0.1, 3)
        tau = robot.gravity() + rng.uniform(-150, 150, 3)
        body.reset(q0, qd0)
        body.apply(tau)
        world.step()
        _, qd1 = body.joint_state()
        measured = (qd1 - qd0) / world.time_step
        assert np.allclose(measured, robot.acceleration(q0, qd0, tau), rtol=0.02, atol=0.02), (measured, tau)
    body.reset(SCENARIO.q0)
    for _ in range(200):  # gravity compensated, at rest: it stays (within what the 1 g stand-ins for
        body.apply(robot.gravity())  # massless links 1 and 2, which the model does not have, let it sag)
        world.step()
    assert np.allclose(body.joint_state()[0], SCENARIO.q0, atol=1e-4)


def test_the_camera_sees_the_circles_where_the_loop_projects_them(world):
    robot = SCENARIO.robot
    body = IcaroBody(world, robot, BASE, SCENARIO.goal_q())
    points_world = BASE + SCENARIO.target_points @ R_WORLD_E.T
    CylinderTarget(world, points_world, SCENARIO.params["target.circle_diameter"])
    eye = EyeInHandCamera(SCENARIO.camera, SCENARIO.R_e_c_true, SCENARIO.camera_position_e)
    image = world.render(rendering_camera(SCENARIO.camera, world.renderer), eye.pose_world(body.platform_pose_world()))
    # binary centroids, as the CVS's particle analysis computes them: the renderer shades the discs
    # (a highlight), which pulls the coverage-weighted centroid by up to 2 px
    found = find_blobs(image, BlobParams(polarity="bright", min_area=50.0, centroid="mask")).points
    expected = SCENARIO.camera.project(SCENARIO.points_in_camera(SCENARIO.goal_q()))
    assert len(found) == 4, f"{len(found)} blobs"
    nearest = np.linalg.norm(found[:, None] - expected[None], axis=2).min(axis=0)
    assert nearest.max() < 1.0, nearest


def test_the_gripper_carries_the_part_only_when_it_closes_at_it_and_sets_it_down_where_it_lets_go(world):
    from vs_control.icaro_torque_loop import TorqueLoop
    from vs_sim.icaro_cell import IcaroCell

    loop = TorqueLoop.from_params({**SCENARIO.params, "vision.delay": 0.0}, "pbvs")
    cell = IcaroCell(world, SCENARIO, BASE, loop)
    robot, start = SCENARIO.robot, cell.part_position()
    cell.body.reset(SCENARIO.goal_q() + robot.J @ [0.0, 0.0, -0.01])  # 10 mm above the grasp: out of reach
    assert not cell.set_gripper(True), "picked a part 10 mm away"
    cell.set_gripper(False)
    cell.body.reset(SCENARIO.goal_q())
    assert cell.set_gripper(True)

    def move(goal, steps):
        loop.set_move(goal)
        for k in range(steps):
            cell.step(k * 1e-3)
            world.step()

    grasp = robot.position(SCENARIO.goal_q())
    move(grasp + [0.05, 0.03, -0.05], 2500)
    carried = cell.part_position() - start
    assert np.allclose(carried, [0.05, 0.03, -0.05], atol=5e-4), carried  # the part's weight sags it a little
    move(grasp + [0.05, 0.03, -0.002], 1500)
    cell.set_gripper(False)
    for _ in range(300):
        world.step()
    placed = cell.part_position() - start
    assert np.allclose(placed, [0.05, 0.03, 0.0], atol=5e-4), placed  # on the table, where it was let go
    # the camera's truth follows the part
    assert np.allclose(cell.target.points_world.mean(axis=0), cell.target.top_world)
    # picked again and let go high above the table: it falls
    cell.body.reset(robot.joints(grasp + [0.05, 0.03, 0.0]))
    assert cell.set_gripper(True)
    move(grasp + [0.05, 0.03, -0.05], 1500)
    cell.set_gripper(False)
    for _ in range(300):
        world.step()
    assert cell.part_position()[2] > start[2] + 0.1, "a part let go in the air stayed there"
