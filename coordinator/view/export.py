"""``shoal export --format rosbag2``: a run as a ROS 2 bag (MCAP storage) with standard messages,
written with the ``rosbags`` library, so Foxglove opens it and ``ros2 bag play`` replays it.

Every message's bag timestamp and ``header.stamp`` are the tick's mission time (``s`` of the tick
record, ns = round(s * 1e9)); ``frame_id`` is ``world`` (x right, y up, metres, z = 0).

Topics (message types from the ROS 2 Jazzy type store; the definitions are embedded in the bag):

=============================  ===============================  =================================
``/shoal/robots``              geometry_msgs/msg/PoseArray       every tick: the live robots' poses
                                                                 sorted by id (yaw = heading)
``/shoal/robot_<id>/pose``     geometry_msgs/msg/PoseStamped     every tick the robot is alive
``/shoal/obstacles``           visualization_msgs/msg/MarkerArray first tick and each phase change
                                                                 (offered QoS transient local):
                                                                 DELETEALL, then one CUBE_LIST per
                                                                 obstacle (ns ``obstacles``; later
                                                                 phases' in ns ``obstacles_later``,
                                                                 translucent)
``/shoal/targets``             visualization_msgs/msg/MarkerArray every tick: DELETEALL, per target
                                                                 a SPHERE (ns ``targets``, id =
                                                                 target id; pending: group colour,
                                                                 captured: grey, hidden: faint) and
                                                                 a TEXT_VIEW_FACING label
``/shoal/groups``              visualization_msgs/msg/MarkerArray every tick: DELETEALL, per robot an
                                                                 ARROW in its group's colour (ns
                                                                 ``robots``, id = robot id), per
                                                                 group a SPHERE_LIST of its members
                                                                 (ns ``groups``, id = group + 1)
``/shoal/pilots``              visualization_msgs/msg/MarkerArray every tick: DELETEALL, per pilot a
                                                                 gold CYLINDER (ns ``pilots``, id =
                                                                 robot id)
``/shoal/events``              std_msgs/msg/String               each tick-log event, as JSON
=============================  ===============================  =================================
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

from coordinator.view.replay import (CAPTURED, HIDDEN, PENDING, PILOT_COLOUR, Frame, GROUP_COLOURS, Replay,
                                     RunDirError, group_colour, load_run)

FRAME_ID = "world"
TOPIC_ROBOTS, TOPIC_OBSTACLES, TOPIC_TARGETS = "/shoal/robots", "/shoal/obstacles", "/shoal/targets"
TOPIC_GROUPS, TOPIC_PILOTS, TOPIC_EVENTS = "/shoal/groups", "/shoal/pilots", "/shoal/events"
POSE_ARRAY, POSE_STAMPED = "geometry_msgs/msg/PoseArray", "geometry_msgs/msg/PoseStamped"
MARKER_ARRAY, STRING = "visualization_msgs/msg/MarkerArray", "std_msgs/msg/String"


def robot_topic(rid: int) -> str:
    return f"/shoal/robot_{rid}/pose"


def stamp_ns(s: float) -> int:
    """A tick's mission time in nanoseconds (the bag timestamp and ``header.stamp``)."""
    return int(round(float(s) * 1e9))


class _Messages:
    """Builds the ROS messages of one run from the type store's classes."""

    def __init__(self, typestore):
        T = typestore.types
        self.T = T
        self.Marker = T["visualization_msgs/msg/Marker"]

    def header(self, ns: int):
        T = self.T
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000,
                                                                                nanosec=ns % 1_000_000_000),
                                        frame_id=FRAME_ID)

    def pose(self, x: float, y: float, yaw: float, z: float = 0.0):
        T = self.T
        yaw = yaw if yaw is not None and math.isfinite(yaw) else 0.0
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z)),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))

    def point(self, x: float, y: float, z: float = 0.0):
        return self.T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=float(z))

    def colour(self, hex_colour: str, a: float = 1.0):
        n = int(hex_colour.lstrip("#"), 16)
        return self.T["std_msgs/msg/ColorRGBA"](r=(n >> 16) / 255, g=((n >> 8) & 255) / 255, b=(n & 255) / 255, a=a)

    def marker(self, ns: int, namespace: str, mid: int, kind: int, *, pose=None, scale=(1.0, 1.0, 1.0),
               colour=None, points=(), text: str = "", action: Optional[int] = None):
        T, M = self.T, self.Marker
        return M(header=self.header(ns), ns=namespace, id=int(mid), type=kind,
                 action=M.ADD if action is None else action,
                 pose=pose if pose is not None else self.pose(0.0, 0.0, 0.0),
                 scale=T["geometry_msgs/msg/Vector3"](x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
                 color=colour if colour is not None else self.colour("#000000", 0.0),
                 lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
                 points=list(points), colors=[], texture_resource="",
                 texture=T["sensor_msgs/msg/CompressedImage"](header=self.header(ns), format="", data=_empty_u8()),
                 uv_coordinates=[], text=text, mesh_resource="",
                 mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=_empty_u8()),
                 mesh_use_embedded_materials=False)

    def delete_all(self, ns: int):
        return self.marker(ns, "", 0, self.Marker.ARROW, action=self.Marker.DELETEALL)

    def array(self, markers: list):
        return self.T[MARKER_ARRAY](markers=markers)


def _empty_u8():
    import numpy as np

    return np.zeros(0, dtype=np.uint8)


def _obstacles(m: _Messages, replay: Replay, f: Frame, ns: int):
    M = m.Marker
    out = [m.delete_all(ns)]
    for i, o in enumerate(replay.info.obstacles):
        active = o.phase <= f.phase
        cells = []
        for x0, y0, x1, y1 in o.rects:  # cells of 1 m: centres at integer coordinates
            for cx in range(int(math.ceil(x0)), int(math.floor(x1)) + 1):
                for cy in range(int(math.ceil(y0)), int(math.floor(y1)) + 1):
                    cells.append(m.point(cx, cy, 0.5))
        out.append(m.marker(ns, "obstacles" if active else "obstacles_later", i, M.CUBE_LIST, scale=(1.0, 1.0, 1.0),
                            colour=m.colour("#2b2f33", 1.0 if active else 0.25), points=cells))
    return m.array(out)


def _targets(m: _Messages, replay: Replay, f: Frame, ns: int):
    M = m.Marker
    by_id = {t.id: t for t in replay.info.targets}
    out = [m.delete_all(ns)]
    for tid, state, by, _at in f.targets:
        t = by_id[tid]
        colour = GROUP_COLOURS[tid % len(GROUP_COLOURS)]
        rgba = {PENDING: m.colour(colour), CAPTURED: m.colour("#9aa0a6", 0.8), HIDDEN: m.colour(colour, 0.15)}[state]
        out.append(m.marker(ns, "targets", tid, M.SPHERE, pose=m.pose(t.x, t.y, 0.0, 0.5), scale=(1.5, 1.5, 1.5),
                            colour=rgba))
        label = f"T{tid}" + {PENDING: "", CAPTURED: f" captured by r{by}", HIDDEN: f" (phase {t.phase})"}[state]
        out.append(m.marker(ns, "target_labels", tid, M.TEXT_VIEW_FACING, pose=m.pose(t.x, t.y, 0.0, 2.0),
                            scale=(1.0, 1.0, 1.2), colour=m.colour("#1d2329"), text=label))
    return m.array(out)


def _groups(m: _Messages, f: Frame, ns: int):
    M = m.Marker
    out = [m.delete_all(ns)]
    members: dict[int, list] = {}
    for (rid, x, y, heading), g in zip(f.poses, f.groups):
        if x is None or y is None:
            continue
        out.append(m.marker(ns, "robots", rid, M.ARROW, pose=m.pose(x, y, heading, 0.3), scale=(1.6, 0.5, 0.5),
                            colour=m.colour(group_colour(g))))
        members.setdefault(g, []).append(m.point(x, y, 0.3))
    for g, pts in sorted(members.items()):
        out.append(m.marker(ns, "groups", g + 1, M.SPHERE_LIST, scale=(0.8, 0.8, 0.8),
                            colour=m.colour(group_colour(g), 0.5), points=pts))
    return m.array(out)


def _pilots(m: _Messages, f: Frame, ns: int):
    M = m.Marker
    where = {p[0]: p for p in f.poses}
    out = [m.delete_all(ns)]
    for rid in f.pilots:
        _r, x, y, _h = where[rid]
        if x is None or y is None:
            continue
        out.append(m.marker(ns, "pilots", rid, M.CYLINDER, pose=m.pose(x, y, 0.0, 0.05), scale=(2.6, 2.6, 0.1),
                            colour=m.colour(PILOT_COLOUR, 0.9)))
    return m.array(out)


def export_rosbag2(run_dir: Path, out: Optional[Path] = None) -> Path:
    """Write ``RUN_DIR`` as a rosbag2 (MCAP) directory at ``out`` (default ``RUN_DIR/rosbag2``;
    it must not exist yet) and return its path."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                    QosTime)
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.errors import WriterError
    from rosbags.typesys import Stores, get_typestore

    replay = load_run(run_dir)
    out = Path(out) if out is not None else Path(run_dir) / "rosbag2"
    if out.exists():
        raise RunDirError(f"{out} exists already (a bag is written to a new directory)")
    ts = get_typestore(Stores.ROS2_JAZZY)
    m = _Messages(ts)
    ser = ts.serialize_cdr
    try:
        with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as bag:
            conn = {topic: bag.add_connection(topic, kind, typestore=ts) for topic, kind in (
                (TOPIC_ROBOTS, POSE_ARRAY), (TOPIC_TARGETS, MARKER_ARRAY), (TOPIC_GROUPS, MARKER_ARRAY),
                (TOPIC_PILOTS, MARKER_ARRAY), (TOPIC_EVENTS, STRING))}
            zero = QosTime(0, 0)  # 0 = the ROS default (no deadline, infinite lifespan)
            latched = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
                          QosLiveliness.AUTOMATIC, zero, False)
            # obstacles are sent on change only: latched, so a subscriber joining later still gets them
            conn[TOPIC_OBSTACLES] = bag.add_connection(TOPIC_OBSTACLES, MARKER_ARRAY, typestore=ts,
                                                       offered_qos_profiles=[latched])
            for rid in replay.info.robots:
                conn[robot_topic(rid)] = bag.add_connection(robot_topic(rid), POSE_STAMPED, typestore=ts)
            phase = None
            for f in replay.frames:
                ns = stamp_ns(f.s)
                poses = [p for p in f.poses if p[1] is not None and p[2] is not None]
                pa = ts.types[POSE_ARRAY](header=m.header(ns), poses=[m.pose(x, y, h) for _r, x, y, h in poses])
                bag.write(conn[TOPIC_ROBOTS], ns, ser(pa, POSE_ARRAY))
                for rid, x, y, h in poses:
                    topic = robot_topic(rid)
                    if topic not in conn:  # a robot the header did not list
                        conn[topic] = bag.add_connection(topic, POSE_STAMPED, typestore=ts)
                    msg = ts.types[POSE_STAMPED](header=m.header(ns), pose=m.pose(x, y, h))
                    bag.write(conn[topic], ns, ser(msg, POSE_STAMPED))
                if f.phase != phase:
                    phase = f.phase
                    bag.write(conn[TOPIC_OBSTACLES], ns, ser(_obstacles(m, replay, f, ns), MARKER_ARRAY))
                bag.write(conn[TOPIC_TARGETS], ns, ser(_targets(m, replay, f, ns), MARKER_ARRAY))
                bag.write(conn[TOPIC_GROUPS], ns, ser(_groups(m, f, ns), MARKER_ARRAY))
                bag.write(conn[TOPIC_PILOTS], ns, ser(_pilots(m, f, ns), MARKER_ARRAY))
                for e in f.events:
                    text = json.dumps(e, sort_keys=True, default=str)
                    bag.write(conn[TOPIC_EVENTS], ns, ser(ts.types[STRING](data=text), STRING))
    except WriterError as e:
        raise RunDirError(f"cannot write {out}: {e}") from None
    return out
