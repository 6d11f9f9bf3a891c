"""Reads an isochron recording in MCAP's ROS 2 profile with rosbags, a ROS 2 bag library that
shares no code with isochron, and prints what it found as one JSON object.

Each message is decoded twice: with rosbags' own definitions of the ROS 2 Jazzy types (so the
bytes have the real types' layout) and with the types parsed from the file's own `ros2msg`
schemas (so the schemas describe them); the two must agree.

    python ros2_bag.py RUN.mcap
"""

import json
import sys

from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def floats(values):
    """JSON has no NaN (a holding tick's desired observation is NaN): null instead."""
    return [None if v != v else v for v in values]


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def main(path):
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    from_bag = get_typestore(Stores.EMPTY)
    out = {"topics": {}, "joint_states": [], "joint_targets": [], "tool_pose": [], "ticks": []}
    with Reader(path) as reader:
        for c in reader.connections:
            from_bag.register(get_types_from_msg(c.msgdef.data, c.msgtype))
            out["topics"][c.topic] = {"type": c.msgtype, "count": c.msgcount}
        for c, log_time, raw in reader.messages():
            own = from_bag.deserialize_cdr(raw, c.msgtype)
            if c.msgtype.startswith("isochron_msgs/"):
                out["ticks"].append(
                    {"seq": own.seq, "phase": floats(own.phase), "desired": floats(own.desired), "stamp": stamp_ns(own.header)}
                )
                continue
            std = jazzy.deserialize_cdr(raw, c.msgtype)
            if c.topic in ("/joint_states", "/isochron/joint_targets"):
                for field in ("name", "position", "velocity", "effort"):
                    assert list(getattr(std, field)) == list(getattr(own, field)), (c.topic, field)
                out[c.topic.rsplit("/", 1)[1]].append(
                    {
                        "log_time": log_time,
                        "stamp": stamp_ns(std.header),
                        "name": list(std.name),
                        "position": list(std.position),
                        "velocity": list(std.velocity),
                        "effort": list(std.effort),
                    }
                )
            elif c.topic == "/isochron/tool_pose":
                p, q = std.pose.position, std.pose.orientation
                assert (p.x, q.w) == (own.pose.position.x, own.pose.orientation.w)
                out["tool_pose"].append(
                    {"frame": std.header.frame_id, "position": [p.x, p.y, p.z], "orientation": [q.x, q.y, q.z, q.w]}
                )
    print(json.dumps(out, allow_nan=False))


if __name__ == "__main__":
    main(sys.argv[1])
