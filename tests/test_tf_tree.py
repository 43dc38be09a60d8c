"""The TF tree of REP 105 and the robots' URDFs: the chains equal the controllers' kinematics, and in the
MARCO graph every frame has one parent, the camera hangs from odom through the pan and tilt joints, and
every header names a frame."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vs_common.transforms import make_transform
from vs_control.marco_kinematics import MarcoKinematics, MarcoParams
from vs_control.robot_description import arm_urdf, marco_urdf, rig_camera_frame
from vs_control.serial_arm import ARM_MODELS, make_arm
from vs_control.stereo_rig import ParallelStereoRig
from vs_control.urdf import KinematicTree

RNG_SEED = 7


def test_marco_urdf_chain_is_the_kinematics_camera_pose():
    # every offset non-zero, so that none can be dropped or swapped unseen
    params = MarcoParams(dx=0.11, h=0.23, r=0.09, a0=0.012, b0=0.05, h0=0.021)
    kin, tree = MarcoKinematics(params), KinematicTree.from_urdf(marco_urdf(params))
    assert tree.root == "base_link" and sorted(tree.moving) == ["pan", "tilt"]
    rng = np.random.default_rng(RNG_SEED)
    for x, y, theta, pan, tilt in rng.uniform(-3.0, 3.0, (200, 5)):
        odom_base = make_transform(Rotation.from_euler("z", theta), (x, y, 0.0))  # the driver's odom -> base_link
        got = odom_base @ tree.pose("camera_optical_frame", {"pan": pan, "tilt": tilt})
        np.testing.assert_allclose(got, kin.camera_pose(x, y, theta, pan, tilt), atol=1e-9)


@pytest.mark.parametrize("model", ARM_MODELS)
def test_arm_urdf_chain_is_the_arms_forward_kinematics(model):
    arm = make_arm(model)
    rig = ParallelStereoRig(300.0, 450.0, 100.0, 100.0, 0.118, 200, 200)
    T_tool_rig = make_transform(Rotation.from_euler("xyz", [-90.0, 10.0, 20.0], degrees=True), (0.01, -0.02, -0.06))
    tree = KinematicTree.from_urdf(arm_urdf(arm, rig, T_tool_rig))
    assert tree.root == "base_link" and sorted(tree.moving) == sorted(arm.joint_names)
    rng = np.random.default_rng(RNG_SEED)
    for q in rng.uniform(arm.qlim[:, 0], arm.qlim[:, 1], (100, arm.n)):
        positions = dict(zip(arm.joint_names, q))
        np.testing.assert_allclose(tree.pose("tool0", positions), arm.fkine(q), atol=1e-9)
        for side, offset in rig.camera_positions().items():
            np.testing.assert_allclose(tree.pose(rig_camera_frame(side), positions),
                                       arm.fkine(q, T_tool_rig) @ make_transform(None, offset), atol=1e-9)


@pytest.mark.parametrize("joints, problem", [
    ('<joint name="a" type="fixed"><parent link="x"/><child link="y"/></joint>'
     '<joint name="b" type="fixed"><parent link="z"/><child link="y"/></joint>', "two parents"),
    ('<joint name="a" type="fixed"><parent link="x"/><child link="y"/></joint>'
     '<joint name="b" type="fixed"><parent link="z"/><child link="w"/></joint>', "one root"),
    ('<joint name="a" type="revolute"><parent link="x"/><child link="y"/><axis xyz="0 nan 1"/></joint>', "finite"),
    ('<joint name="a" type="floating"><parent link="x"/><child link="y"/></joint>', "type 'floating'"),
])
def test_a_urdf_that_is_no_tree_is_refused_with_its_reason(joints, problem):
    with pytest.raises(ValueError, match=problem):
        KinematicTree.from_urdf(f"<robot name='r'>{joints}</robot>")


# the MARCO graph's topics with a header (desired_features is another issue's), under /marco
HEADER_TOPICS = {"features": "PolygonStamped", "camera/camera_info": "CameraInfo", "ground_truth/features":
                 "PolygonStamped", "cmd_vel": "TwistStamped", "pan_tilt/cmd": "JointState", "sim/cmd_vel":
                 "TwistStamped", "sim/pan_tilt/cmd": "JointState", "sim/odom": "Odometry", "sim/joint_states":
                 "JointState", "odom": "Odometry", "joint_states": "JointState"}
MOVING = {("odom", "base_link"), ("base_link", "pan_link"), ("pan_link", "tilt_link"),
          ("world", "ground_truth/base_link"), ("world", "ground_truth/camera_optical_frame")}
FIXED = {("world", "odom"), ("tilt_link", "camera_link"), ("camera_link", "camera_optical_frame")}


def _matrix(t) -> np.ndarray:
    r, p = t.transform.rotation, t.transform.translation
    return make_transform(Rotation.from_quat([r.x, r.y, r.z, r.w]), (p.x, p.y, p.z))


def test_marco_graph_tf_tree_frames_and_chain(monkeypatch, tmp_path):
    """One run of config/launch/marco_sim.launch.yaml held by a latched e-stop, so that the robot stands still and
    its TF chain must give the simulator's true camera pose exactly."""
    from graph_helpers import private_env, spin_until
    from marco_helpers import latched_bool_publisher
    from vs_common.tf import TF_QOS, TF_STATIC_LISTENER_QOS
    from vs_runtime import interfaces
    from vs_runtime.ros import qos_profile_latched
    from vs_tools.demo import graph_run

    for key, value in private_env().items():
        monkeypatch.setenv(key, value)
    tf: dict[tuple[str, str], object] = {}
    static: dict[tuple[str, str], object] = {}
    parents: dict[str, set[str]] = {}
    frames: dict[str, set[str]] = {topic: set() for topic in HEADER_TOPICS}
    description: list[str] = []

    def on_tf(into):
        def callback(msg):
            for t in msg.transforms:
                into[(t.header.frame_id, t.child_frame_id)] = t
                parents.setdefault(t.child_frame_id, set()).add(t.header.frame_id)
        return callback

    with graph_run("marco_sim", None, tmp_path / "launch.log", {"real_time_factor": "0.0"},
                   max_duration=120.0) as (launcher, node):
        latched_bool_publisher(node, "/marco/e_stop", True)
        node.create_subscription(interfaces.TFMessage, "/tf", on_tf(tf), TF_QOS)
        node.create_subscription(interfaces.TFMessage, "/tf_static", on_tf(static), TF_STATIC_LISTENER_QOS)
        node.create_subscription(interfaces.String, "/marco/robot_description", lambda m: description.append(m.data),
                                 qos_profile_latched)
        for topic, kind in HEADER_TOPICS.items():
            node.create_subscription(getattr(interfaces, kind), f"/marco/{topic}",
                                     lambda m, t=topic: frames[t].add(m.header.frame_id), 10)
        spin_until(node, lambda: MOVING <= set(tf) and FIXED <= set(static) and description
                   and all(frames.values()) and node.sim_time > 1.0, 90.0,
                   "every TF edge, robot_description and a message on each header topic",
                   context=lambda: f"tf {sorted(tf)}, static {sorted(static)}, silent "
                                   f"{[t for t, f in frames.items() if not f]}\n{(tmp_path / 'launch.log').read_text()[-3000:]}")
    assert set(tf) == MOVING and set(static) == FIXED, (sorted(tf), sorted(static))
    assert all(len(p) == 1 for p in parents.values()), parents
    unnamed = [topic for topic, seen in frames.items() if "" in seen]
    assert not unnamed, f"headers without a frame_id on {unnamed}"
    assert frames["cmd_vel"] == frames["sim/cmd_vel"] == frames["joint_states"] == {"base_link"}
    assert frames["odom"] == {"odom"} and frames["features"] == {"camera_optical_frame"}

    # the chain from the camera up to the root, and its product against the simulator's truth
    edges = {child: (parent, t) for (parent, child), t in {**tf, **static}.items()}
    chain, frame, pose = ["camera_optical_frame"], "camera_optical_frame", np.eye(4)
    while frame in edges:
        frame, t = edges[frame][0], edges[frame][1]
        pose = _matrix(t) @ pose
        chain.append(frame)
    assert chain == ["camera_optical_frame", "camera_link", "tilt_link", "pan_link", "base_link", "odom", "world"]
    np.testing.assert_allclose(pose, _matrix(tf[("world", "ground_truth/camera_optical_frame")]), atol=1e-9)
    np.testing.assert_allclose(_matrix(tf[("odom", "base_link")]), _matrix(tf[("world", "ground_truth/base_link")]),
                               atol=1e-9)
    urdf = KinematicTree.from_urdf(description[-1])
    assert urdf.root == "base_link" and sorted(urdf.moving) == ["pan", "tilt"]
