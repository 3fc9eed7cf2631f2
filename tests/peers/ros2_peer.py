#!/usr/bin/env python3
"""A ROS 2 peer that shares no code with the stack: Eclipse Cyclone DDS (the DDS of
ROS 2's rmw_cyclonedds) with the ROS 2 message types written here from their IDL, named
as ROS 2 names them on DDS (topics `rt/<name>`, types `<pkg>::msg::dds_::<Type>_`),
encoded as ROS 2 encodes them (XCDR1, final structures).

It reads commands from stdin, one JSON object per line, and answers each on stdout with
one JSON object:

  {"op": "state"}                          what it has received so far
  {"op": "goal", "x":, "y":, "yaw":, "frame":}   publishes one goal_pose
  {"op": "twist", "v":, "w":, "for":, "hz":}     publishes cmd_vel for a while
  {"op": "call", "service": "estop" | "estop_reset"}   calls a std_srvs/Trigger
  {"op": "quit"}

Usage: ros2_peer.py DOMAIN NAMESPACE
"""

import json
import sys
import threading
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: t.array[t.float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: t.array[t.float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: t.sequence[TransformStamped] = field(default_factory=list)


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: t.sequence[str] = field(default_factory=list)
    position: t.sequence[t.float64] = field(default_factory=list)
    velocity: t.sequence[t.float64] = field(default_factory=list)
    effort: t.sequence[t.float64] = field(default_factory=list)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class Path(IdlStruct, typename="nav_msgs::msg::dds_::Path_"):
    header: Header = field(default_factory=Header)
    poses: t.sequence[PoseStamped] = field(default_factory=list)


@dataclass
class MapMetaData(IdlStruct, typename="nav_msgs::msg::dds_::MapMetaData_"):
    map_load_time: Time = field(default_factory=Time)
    resolution: t.float32 = 0.0
    width: t.uint32 = 0
    height: t.uint32 = 0
    origin: Pose = field(default_factory=Pose)


@dataclass
class OccupancyGrid(IdlStruct, typename="nav_msgs::msg::dds_::OccupancyGrid_"):
    header: Header = field(default_factory=Header)
    info: MapMetaData = field(default_factory=MapMetaData)
    data: t.sequence[t.int8] = field(default_factory=list)


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: t.byte = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: t.sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: t.sequence[DiagnosticStatus] = field(default_factory=list)


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class TriggerRequest(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Request_"):
    structure_needs_at_least_one_member: t.uint8 = 0


@dataclass
class TriggerResponse(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Response_"):
    success: bool = False
    message: str = ""


def qos(latched=False, reliable=True, depth=10):
    """ROS 2's QoS: reliable keep-last 10, or a latched topic's transient local keep-last 1."""
    policies = [
        Policy.Reliability.Reliable(duration(seconds=1))
        if reliable
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if latched else Policy.Durability.Volatile,
        Policy.History.KeepLast(1 if latched else depth),
        # ROS 2 encodes XCDR1.
        Policy.DataRepresentation(use_cdrv0_representation=True),
    ]
    return Qos(*policies)


def yaw(q):
    import math

    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class Peer:
    def __init__(self, domain, ns):
        self.dp = DomainParticipant(domain)
        self.ns = "" if ns == "/" else ns.rstrip("/")
        self.lock = threading.Lock()
        self.odom = []  # (arrival, stamp, x, y, yaw, v, w, frame, child)
        self.counts = {}
        self.latest = {}
        self.events = []
        self.readers = []
        for name, ty, latched, glob in [
            ("odom", Odometry, False, False),
            ("tf", TFMessage, False, True),
            ("tf_static", TFMessage, True, True),
            ("joint_states", JointState, False, False),
            ("plan", Path, True, False),
            ("map", OccupancyGrid, True, False),
            ("diagnostics", DiagnosticArray, False, False),
            ("wmr/events", String, False, False),
        ]:
            topic = Topic(self.dp, self.dds(name, glob), ty)
            depth = 100 if name == "wmr/events" else 10
            self.readers.append((name, DataReader(self.dp, topic, qos=qos(latched, depth=depth))))
        self.writers = {}
        self.stop = False
        self.thread = threading.Thread(target=self.poll, daemon=True)
        self.thread.start()

    def dds(self, name, glob=False, prefix="rt"):
        return f"{prefix}/{name}" if glob or not self.ns else f"{prefix}{self.ns}/{name}"

    def poll(self):
        while not self.stop:
            for name, reader in self.readers:
                for s in reader.take(N=64):
                    # A writer that left disposes of its instance: no data.
                    if type(s).__name__ != "InvalidSample":
                        self.received(name, s)
            time.sleep(0.005)

    def received(self, name, s):
        now = time.time()
        with self.lock:
            self.counts[name] = self.counts.get(name, 0) + 1
            if name == "odom":
                p = s.pose.pose
                self.odom.append(
                    {
                        "arrival": now,
                        "stamp": s.header.stamp.sec + 1e-9 * s.header.stamp.nanosec,
                        "x": p.position.x,
                        "y": p.position.y,
                        "yaw": yaw(p.orientation),
                        "v": s.twist.twist.linear.x,
                        "w": s.twist.twist.angular.z,
                        "frame": s.header.frame_id,
                        "child": s.child_frame_id,
                        "cov0": s.pose.covariance[0],
                    }
                )
            elif name in ("tf", "tf_static"):
                self.latest[name] = [
                    {
                        "parent": tr.header.frame_id,
                        "child": tr.child_frame_id,
                        "x": tr.transform.translation.x,
                        "y": tr.transform.translation.y,
                        "z": tr.transform.translation.z,
                    }
                    for tr in s.transforms
                ]
            elif name == "joint_states":
                self.latest[name] = {"name": list(s.name), "position": list(s.position), "velocity": list(s.velocity)}
            elif name == "plan":
                ps = s.poses
                self.latest[name] = {
                    "frame": s.header.frame_id,
                    "poses": len(ps),
                    "first": [ps[0].pose.position.x, ps[0].pose.position.y] if ps else None,
                    "last": [ps[-1].pose.position.x, ps[-1].pose.position.y] if ps else None,
                }
            elif name == "map":
                d = list(s.data)
                self.latest[name] = {
                    "frame": s.header.frame_id,
                    "width": s.info.width,
                    "height": s.info.height,
                    "resolution": s.info.resolution,
                    "origin": [s.info.origin.position.x, s.info.origin.position.y],
                    "occupied": sum(1 for c in d if c == 100),
                    "free": sum(1 for c in d if c == 0),
                    "cells": len(d),
                }
            elif name == "diagnostics":
                self.latest[name] = [
                    {"name": st.name, "level": int(st.level), "message": st.message,
                     "values": {kv.key: kv.value for kv in st.values}}
                    for st in s.status
                ]
            elif name == "wmr/events":
                self.events.append(json.loads(s.data))

    def state(self):
        with self.lock:
            return {"counts": dict(self.counts), "odom": self.odom[-200:], "odom_count": len(self.odom),
                    "latest": dict(self.latest), "events": list(self.events)}

    def writer(self, name, ty, reliable=True):
        if name not in self.writers:
            topic = Topic(self.dp, self.dds(name), ty)
            self.writers[name] = DataWriter(self.dp, topic, qos=qos(reliable=reliable))
        return self.writers[name]

    def matched(self, w, timeout=10.0):
        end = time.time() + timeout
        while time.time() < end:
            if w.get_publication_matched_status().current_count > 0:
                return True
            time.sleep(0.05)
        return False

    def goal(self, x, y, yaw_, frame, wait):
        import math

        w = self.writer("goal_pose", PoseStamped)
        ok = self.matched(w, wait)
        w.write(PoseStamped(header=Header(frame_id=frame),
                            pose=Pose(position=Point(x=x, y=y),
                                      orientation=Quaternion(z=math.sin(yaw_ / 2), w=math.cos(yaw_ / 2)))))
        return {"matched": ok}

    def twist(self, v, w_, seconds, hz, wait):
        w = self.writer("cmd_vel", Twist)
        ok = self.matched(w, wait)
        n = 0
        end = time.time() + seconds
        while time.time() < end:
            w.write(Twist(linear=Vector3(x=v), angular=Vector3(z=w_)))
            n += 1
            time.sleep(1.0 / hz)
        return {"matched": ok, "sent": n}

    def call(self, service, timeout):
        req_topic = Topic(self.dp, self.dds(f"wmr/{service}Request", prefix="rq"), TriggerRequest)
        rep_topic = Topic(self.dp, self.dds(f"wmr/{service}Reply", prefix="rr"), TriggerResponse)
        reader = DataReader(self.dp, rep_topic, qos=qos())
        writer = DataWriter(self.dp, req_topic, qos=qos())
        end = time.time() + timeout
        while time.time() < end and (
            writer.get_publication_matched_status().current_count == 0
            or reader.get_subscription_matched_status().current_count == 0
        ):
            time.sleep(0.05)
        writer.write(TriggerRequest())
        while time.time() < end:
            for r in reader.take(N=4):
                return {"success": bool(r.success), "message": r.message}
            time.sleep(0.02)
        return {"error": "no reply"}


def main():
    peer = Peer(int(sys.argv[1]), sys.argv[2] if len(sys.argv) > 2 else "/")
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        cmd = json.loads(line)
        op = cmd["op"]
        if op == "state":
            out = peer.state()
        elif op == "goal":
            out = peer.goal(float(cmd["x"]), float(cmd["y"]), float(cmd["yaw"]),
                            cmd.get("frame", "map"), cmd.get("wait", 10.0))
        elif op == "twist":
            out = peer.twist(float(cmd["v"]), float(cmd["w"]), cmd["for"], cmd.get("hz", 10),
                             cmd.get("wait", 10.0))
        elif op == "call":
            out = peer.call(cmd["service"], cmd.get("wait", 15.0))
        elif op == "quit":
            break
        else:
            out = {"error": f"unknown op {op}"}
        print(json.dumps(out), flush=True)
    peer.stop = True


if __name__ == "__main__":
    main()
