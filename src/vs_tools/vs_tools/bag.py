"""rosbag2 directories: summary (``vs bag info``) and replay with the recorded timing (``vs bag play``)."""
from __future__ import annotations

import time
from pathlib import Path

from rosbags.rosbag2 import Reader


def bag_summary(path: str | Path) -> str:
    """What ``ros2 bag info`` prints: duration, start and end, message counts per topic."""
    with Reader(path) as reader:
        dur = reader.duration / 1e9
        files = sorted(p.name for p in Path(path).iterdir() if p.suffix in (".mcap", ".db3"))
        lines = [f"Files:             {', '.join(files)}",
                 f"Storage id:        {'mcap' if files and files[0].endswith('.mcap') else 'sqlite3'}",
                 f"ROS distro:        {reader.ros_distro or 'unknown'}",
                 f"Duration:          {dur:.3f} s",
                 f"Start:             {reader.start_time / 1e9:.3f}",
                 f"End:               {reader.end_time / 1e9:.3f}",
                 f"Messages:          {reader.message_count}",
                 "Topic information:"]
        for conn in sorted(reader.connections, key=lambda c: c.topic):
            lines.append(f"  Topic: {conn.topic} | Type: {conn.msgtype} | Count: {conn.msgcount} | "
                         f"Serialization Format: {conn.ext.serialization_format}")
    return "\n".join(lines)


def play(node, path: str | Path, rate: float = 1.0, topics: list[str] | None = None,
         wait_for_subscribers: float = 2.0) -> int:
    """Republish a bag's messages on ``node`` with their recorded spacing (divided by ``rate``)."""
    from vs_runtime.interfaces import get_message
    from vs_runtime.ros import QoSProfile

    if rate <= 0:
        raise ValueError(f"playback rate must be positive, got {rate}")
    sent = 0
    with Reader(path) as reader:
        conns = [c for c in reader.connections if not topics or c.topic in topics]
        if topics and len(conns) != len(set(topics)):
            missing = set(topics) - {c.topic for c in conns}
            raise ValueError(f"{path} has no topic(s) {sorted(missing)}")
        pubs = {c.id: node.create_publisher(get_message(c.msgtype), c.topic, QoSProfile(depth=100)) for c in conns}
        # as with any publisher, samples before a reader matches go to nobody: give readers a moment
        deadline = time.monotonic() + wait_for_subscribers
        while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs.values()):
            time.sleep(0.02)
        start_wall, start_bag = None, None
        for conn, stamp, data in reader.messages(connections=conns):
            if start_wall is None:
                start_wall, start_bag = time.monotonic(), stamp
            due = start_wall + (stamp - start_bag) / 1e9 / rate
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pubs[conn.id].publish(bytes(data))
            sent += 1
    return sent
