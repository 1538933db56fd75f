"""ROS 2: the simulator as a robot and the agent as a node, over real DDS.

Needs the ROS extra (`pip install -e '.[ros]'`, which .ci/run installs); without it these
tests are skipped, saying so.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="the ROS 2 extra is not installed: "
                            "pip install -e '.[ros]'")  # fmt: skip

from geometry_msgs.msg import Twist  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from hybridnav.robot import RobotAgent, fit_to_camera  # noqa: E402
from hybridnav.ros import convert as C  # noqa: E402
from hybridnav.ros.agent_node import AgentNode  # noqa: E402
from hybridnav.ros.params import AgentParams  # noqa: E402
from hybridnav.sim.render import CameraSpec  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
# Discovery on this machine only: CI containers may have no multicast between interfaces.
LOCAL = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
os.environ.update(LOCAL)
RUN = REPO / "results" / "world2_val_redwood+" / "hybrid"


def _domain(offset: int) -> int:
    """A DDS domain of this test process's own, so parallel tests do not hear each other."""
    return 1 + (os.getpid() * 7 + offset) % 200


def _episode_12() -> dict:
    """The committed evaluation's record of val episode 12 of world 2 (the shipped pair)."""
    recs = [json.loads(line) for line in (RUN / "episodes.jsonl").read_text().splitlines()]
    return next(r for r in recs if r["episode_id"] == "12")


def _loop(tmp_path: Path, domain: int, sim_args: list[str], agent_args: list[str]):
    """`ros sim` on episode 12 (Redwood+, LoCoBot camera, as evaluated) and `ros agent` as
    two processes on DDS domain `domain`; returns (sim outcome, agent's last line)."""
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), **LOCAL}
    hn = [sys.executable, "-m", "hybridnav", "ros"]
    sim = subprocess.Popen(
        [*hn, "sim", "--split", "val", "--world", "2", "--episode-id", "12", "--noise",
         "redwood+", "--camera", "locobot", "--cull-back-faces", "--timeout", "240", *sim_args],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    agent = subprocess.run(
        [*hn, "agent", "--name", "12", "--exit-on-stop", "--timeout", "240", *agent_args],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    out, err = sim.communicate(timeout=300)
    assert sim.returncode == 0, err[-2000:]
    last = agent.stdout.strip().splitlines()[-1]
    return json.loads(out.strip().splitlines()[-1]), json.loads(last)


@pytest.mark.slow
def test_sim_and_agent_processes_replay_the_evaluated_episode(tmp_path, capsys):
    """`ros sim` and `ros agent` as two processes over DDS drive one val episode of world 2
    to success, action for action as the committed in-process evaluation of the hybrid."""
    rec = _episode_12()
    assert rec["success"] and {"0", "1"} <= set(rec["decisions"])  # both planners drove
    outcome, counters = _loop(tmp_path, _domain(1), ["--seed", "0"],
                              ["--mode", "action", "--record", str(tmp_path / "bag")])  # fmt: skip
    assert outcome["success"] and outcome["actions"] == rec["actions"]
    assert abs(outcome["spl"] - rec["spl"]) < 1e-9
    assert counters["done"] and counters["decisions"] == len(rec["actions"])
    assert counters["malformed"] == {}
    # The bag round trip: the recording replays to the same decisions; another agent on
    # the same inputs is reported where it first goes another way.
    from hybridnav.cli import main

    assert main(["ros", "replay", str(tmp_path / "bag")]) == 0
    capsys.readouterr()
    assert main(["ros", "replay", str(tmp_path / "bag"), "--classical"]) == 1
    out = capsys.readouterr().out
    res = json.loads(out[out.index("{"):])
    assert res["recorded"] == len(rec["actions"]) and res["first_differences"]
    assert res["first_differences"][0]["replayed"]["planner"] == "classical"


@pytest.mark.slow
def test_cmd_vel_execution_reaches_the_goal_within_the_stated_spl(tmp_path):
    """The same episode with the agent's twists on /cmd_vel, closed-loop on odometry, and
    the simulated base integrating them through its collision model: success, and an SPL
    within 0.15 of the discrete run's (motions end within 5 mm and 0.5 degrees of the
    commanded ones, and each image is a new draw of the depth noise, so the path differs)."""
    rec = _episode_12()
    fast = ["--mode", "cmd_vel", "--linear-speed", "0.5", "--angular-speed", "2.0"]
    outcome, _ = _loop(tmp_path, _domain(2), ["--mode", "cmd_vel"], fast)
    assert outcome["mode"] == "cmd_vel" and outcome["success"]
    assert outcome["spl"] >= rec["spl"] - 0.15


class _Rig:
    """An agent node and a test node in one process, on a domain of their own."""

    def __init__(self, params: AgentParams, offset: int) -> None:
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=_domain(offset))
        self.camera = CameraSpec.preset("locobot")
        self.agent = AgentNode(RobotAgent.classical(self.camera), params, context=self.ctx)
        self.io = rclpy.create_node("test_io", context=self.ctx)
        self.exec = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.exec.add_node(self.agent)
        self.exec.add_node(self.io)
        q = 10
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import CameraInfo

        self.pub = {"rgb": self.io.create_publisher(Image, params.rgb, q),
                    "depth": self.io.create_publisher(Image, params.depth, q),
                    "odom": self.io.create_publisher(Odometry, params.odom, q),
                    "goal": self.io.create_publisher(PoseStamped, params.goal, q),
                    "info": self.io.create_publisher(CameraInfo, params.camera_info, q),
                    }  # fmt: skip
        self.twists: list[Twist] = []
        self.diag: list[dict] = []
        self.io.create_subscription(Twist, params.cmd_vel, self.twists.append, q)
        self.io.create_subscription(String, params.diagnostics,
                                    lambda m: self.diag.append(json.loads(m.data)), q)  # fmt: skip
        end = time.monotonic() + 10.0  # DDS discovery: until both sides hear each other
        while time.monotonic() < end and not (
            all(p.get_subscription_count() for p in self.pub.values())
            and self.agent._cmd.get_subscription_count()
            and self.agent._diag.get_subscription_count()
        ):
            self.exec.spin_once(timeout_sec=0.02)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.exec.spin_once(timeout_sec=0.01)

    def spin_until(self, done, timeout: float = 10.0) -> bool:  # noqa: ANN001
        end = time.monotonic() + timeout
        while time.monotonic() < end and not done():
            self.exec.spin_once(timeout_sec=0.01)
        return bool(done())

    def send_set(self, stamp: float, depth: np.ndarray | None = None,
                 pose=(0.0, 0.0, 0.0)) -> None:  # fmt: skip
        t = C.stamp_of(stamp)
        h, w = self.camera.height, self.camera.width
        d = np.full((h, w), 2.0, np.float32) if depth is None else depth
        self.pub["rgb"].publish(C.image_message(np.zeros((h, w, 3), np.uint8), "rgb8", t, "c"))
        self.pub["depth"].publish(C.image_message(d, "32FC1", t, "c"))
        self.pub["odom"].publish(C.odometry_message(np.array(pose), t, "odom", "base_link"))

    def close(self) -> None:
        self.exec.shutdown()
        self.agent.destroy_node()
        self.io.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def rig(request):
    made = []

    def make(**kw):
        r = _Rig(AgentParams(**kw), offset=len(made) + 10 * request.node.nodeid.__hash__() % 50)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()


def test_stale_input_stops_the_robot(rig):
    r = rig(mode="cmd_vel", max_age=0.3)
    r.pub["goal"].publish(C.goal_message(np.array([3.0, 0.0]), C.stamp_of(0.0), "odom"))
    r.send_set(0.0)
    def moving() -> bool:
        return any(t.linear.x > 0 or abs(t.angular.z) > 0 for t in r.twists)

    assert r.spin_until(moving)  # it decided and started to move...
    assert r.agent.counters["decisions"] == 1
    # ...and then odometry stopped coming: stopped within the age limit, saying why
    assert r.spin_until(lambda: "stale input" in r.agent.counters["stops"], timeout=3.0)
    assert r.spin_until(lambda: any("stale input: odom" in d.get("stopped", "") for d in r.diag))
    last = r.twists[-1]
    assert last.linear.x == 0.0 and last.angular.z == 0.0
    assert r.agent._motion is None


def test_a_malformed_message_is_skipped_and_counted(rig):
    r = rig(mode="action")
    bad = C.image_message(np.zeros((120, 160), np.float32), "32FC1", C.stamp_of(0.0), "c")
    bad.data = bytes(bad.data)[:-8]  # a truncated frame
    r.pub["depth"].publish(bad)
    odd = C.image_message(np.zeros((120, 160, 3), np.uint8), "rgb8", C.stamp_of(0.0), "c")
    odd.encoding = "yuv422"
    r.pub["rgb"].publish(odd)
    assert r.spin_until(lambda: r.agent.counters["malformed"] == {"depth": 1, "rgb": 1})
    # the node goes on: a good set and a goal give a decision
    r.pub["goal"].publish(C.goal_message(np.array([3.0, 0.0]), C.stamp_of(0.0), "odom"))
    r.send_set(1.0)
    assert r.spin_until(lambda: r.agent.counters["decisions"] == 1)


def test_goal_in_another_frame_and_empty_depth_stop_with_a_reason(rig):
    r = rig(mode="action")
    r.pub["goal"].publish(C.goal_message(np.array([3.0, 0.0]), C.stamp_of(0.0), "map"))
    r.send_set(0.0)
    assert r.spin_until(lambda: "goal frame 'map' unknown" in (r.agent.stopped_for or ""))
    r.pub["goal"].publish(C.goal_message(np.array([3.0, 1.0]), C.stamp_of(0.0), "odom"))
    r.send_set(1.0, depth=np.full((120, 160), np.nan, np.float32))
    assert r.spin_until(lambda: "no valid pixel" in (r.agent.stopped_for or ""))
    assert r.agent.counters["decisions"] == 0


def test_stamps_round_trip_across_whole_seconds():
    for t in (0.0, 0.1 * 10, sum([0.1] * 10), 2.9999999999, 123.456):
        assert abs(C.stamp_seconds(C.stamp_of(t)) - t) < 1e-9


def test_millimetre_depth_is_converted_and_nan_is_no_reading():
    mm = np.array([[2000, 0], [65535, 1234]], np.uint16)
    msg = C.image_message(mm / 1000.0, "16UC1", C.stamp_of(0.0), "c")
    np.testing.assert_allclose(C.depth_image(msg), [[2.0, 0.0], [65.535, 1.234]], atol=1e-6)
    f = C.image_message(np.array([[np.nan, 1.5]], np.float32), "32FC1", C.stamp_of(0.0), "c")
    np.testing.assert_array_equal(C.depth_image(f), [[0.0, 1.5]])
    bgr = C.image_message(np.array([[[1, 2, 3]]], np.uint8), "rgb8", C.stamp_of(0.0), "c")
    bgr.encoding = "bgr8"
    np.testing.assert_array_equal(C.colour_image(bgr), [[[3, 2, 1]]])


def test_a_wider_camera_is_fitted_to_the_trained_one(rig):
    """A RealSense-like 640x480 at 87 degrees: the node crops and resizes it to the trained
    camera with the field of view its CameraInfo gives."""
    r = rig(mode="action")
    wide = CameraSpec(width=640, height=480, hfov_deg=87.0)
    r.pub["info"].publish(C.camera_info(wide, C.stamp_of(0.0), "c"))
    assert r.spin_until(lambda: r.agent.hfov is not None)
    assert abs(r.agent.hfov - 87.0) < 1e-6
    img = np.random.default_rng(0).uniform(0.5, 5.0, (480, 640)).astype(np.float32)
    got = r.agent._fit(img)
    np.testing.assert_array_equal(got, fit_to_camera(img, 87.0, r.camera))
    assert got.shape == (r.camera.height, r.camera.width)
    assert math.isclose(C.hfov_of(C.camera_info(r.camera, C.stamp_of(0.0), "c")),
                        r.camera.hfov_deg)  # fmt: skip
