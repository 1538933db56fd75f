"""rosbag2 recordings of what the agent node saw and decided, and their replay.

`Recorder` writes every input message the node used and each decision (the diagnostics
JSON) to a rosbag2 folder with the pure-Python `rosbags` library, as the messages' own CDR
bytes, so any ROS 2 tool opens it. `replay` feeds a recording's inputs to a fresh agent
in the order they arrived and reports, decision by decision, where the new decisions
differ from the recorded ones: a changed planner, other weights or another camera fit
show up as the first step that went another way.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

# topic kind -> ROS type name; the agent node's inputs and its decisions
TYPES = {
    "rgb": "sensor_msgs/msg/Image", "depth": "sensor_msgs/msg/Image",
    "odom": "nav_msgs/msg/Odometry", "goal": "geometry_msgs/msg/PoseStamped",
    "camera_info": "sensor_msgs/msg/CameraInfo", "decision": "std_msgs/msg/String",
}  # fmt: skip
DECISIONS = "/hybridnav/decisions"  # where a recording keeps the decisions
SIDECAR = "hybridnav.json"  # beside the bag: which topic is which input, and the settings


class Recorder:
    """Writes messages to a new rosbag2 folder `path` (which must not exist yet)."""

    def __init__(self, path: str | Path, topics: dict[str, str], about: dict | None = None) -> None:
        """`topics`: kind -> topic name of the inputs; `about`: what `replay` needs to rebuild
        the agent (its settings), kept beside the bag as hybridnav.json."""
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; a recording goes to a new folder")
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"{self.path.parent} does not exist; create it first")
        self._writer = Writer(self.path, version=8)
        self._writer.open()
        store = get_typestore(Stores.ROS2_HUMBLE)
        self._conn = {
            kind: self._writer.add_connection(topic, TYPES[kind], typestore=store)
            for kind, topic in {**topics, "decision": DECISIONS}.items()
        }
        self.count = 0
        kinds = {t: k for k, t in {**topics, "decision": DECISIONS}.items()}
        (self.path / SIDECAR).write_text(json.dumps({"kinds": kinds, **(about or {})}, indent=1))

    def write(self, kind: str, msg: Any, stamp_ns: int) -> None:
        self._writer.write(self._conn[kind], int(stamp_ns), serialize_message(msg))
        self.count += 1

    def close(self) -> None:
        self._writer.close()


def read(path: str | Path) -> list[tuple[str, int, Any]]:
    """(kind, arrival ns, message) of a recording, in the order they were written."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import CameraInfo, Image
    from std_msgs.msg import String

    classes = {"sensor_msgs/msg/Image": Image, "nav_msgs/msg/Odometry": Odometry,
               "geometry_msgs/msg/PoseStamped": PoseStamped,
               "sensor_msgs/msg/CameraInfo": CameraInfo, "std_msgs/msg/String": String}  # fmt: skip
    p = Path(path)
    if not (p / "metadata.yaml").is_file() or not (p / SIDECAR).is_file():
        raise FileNotFoundError(f"{p} is not a recording of `hybridnav ros agent --record` "
                                f"(it needs metadata.yaml and {SIDECAR})")  # fmt: skip
    kinds = json.loads((p / SIDECAR).read_text())["kinds"]
    out = []
    with Reader(p) as reader:
        for conn, t, raw in reader.messages():
            kind = kinds[conn.topic]
            out.append((kind, int(t), deserialize_message(bytes(raw), classes[conn.msgtype])))
    return out


def about(path: str | Path) -> dict:
    """The settings a recording was made with (hybridnav.json beside the bag)."""
    return json.loads((Path(path) / SIDECAR).read_text())


def decisions_of(records: list[tuple[str, int, Any]]) -> list[dict]:
    return [json.loads(m.data) for k, _, m in records if k == "decision"]
