#!/usr/bin/env python3
"""A ROS 2 peer written with Eclipse Cyclone DDS's Python binding (cyclonedds 11.0.1), as
any ROS 2 node on rmw_cyclonedds_cpp sees the DDS wire: the ROS 2 type names
(pkg::msg::dds_::Type_), topics rt/<name>, plain CDR. Nothing here comes from poise.

  read --domain D --topic /poise/x/joint_states --seconds S      one JSON line per message
  publications --domain D --seconds S                             the built-in publication topic
  discovery --domain D --seconds S                                ros_discovery_info's nodes
  cmd-vel --domain D --topic /poise/x/cmd_vel --speeds 0.2,nan --hz 20 [--unstamped]
"""

import argparse
import json
import math
import signal
import sys
import time
from dataclasses import dataclass

from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
from cyclonedds.core import Qos, Policy
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int16, int32, sequence, uint8, uint32, uint64, int64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Imu(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
    header: Header
    orientation: Quaternion
    orientation_covariance: array[float64, 9]
    angular_velocity: Vector3
    angular_velocity_covariance: array[float64, 9]
    linear_acceleration: Vector3
    linear_acceleration_covariance: array[float64, 9]


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header
    twist: Twist


@dataclass
class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
    data: array[uint8, 16]


@dataclass
class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
    node_namespace: str
    node_name: str
    reader_gid_seq: sequence[Gid]
    writer_gid_seq: sequence[Gid]


@dataclass
class ParticipantEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
    gid: Gid
    node_entities_info_seq: sequence[NodeEntitiesInfo]


@dataclass
class LoopWindow(IdlStruct, typename="poise_msgs::msg::dds_::LoopWindow_"):
    ticks: uint64
    overruns: uint64
    latency_p50_ns: int64
    latency_p99_ns: int64
    latency_max_ns: int64
    compute_max_ns: uint64
    histogram: array[uint64, 32]


@dataclass
class Gains(IdlStruct, typename="poise_msgs::msg::dds_::Gains_"):
    header: Header
    gain_id: uint64
    applied_tick: uint64
    source: str
    controller: str
    values: sequence[float64]


@dataclass
class Garbage(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    """A writer that claims the type but sends one byte: what a broken peer does."""
    junk: uint8


TYPES = {"joint_states": JointState, "imu/data": Imu, "odom": Odometry, "poise/gains": Gains}


def plain(v):
    """A message as JSON: dataclasses as objects, NaN as null."""
    if hasattr(v, "__dataclass_fields__"):
        return {k: plain(getattr(v, k)) for k in v.__dataclass_fields__}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def sensor_qos():
    return Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(100), Policy.Durability.Volatile)


def latched_qos():
    return Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(1),
        Policy.Durability.TransientLocal,
    )


STOP = []


def stop_on_signal():
    """SIGTERM or SIGINT end a read, which still prints its summary."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: STOP.append(True))


def stamp_ns(m):
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


def percentile(v, q):
    v = sorted(v)
    return v[min(len(v) - 1, int(q * len(v)))] if v else None


def cmd_read(a):
    """Messages as they come (a WaitSet, no polling delay); with --summary only the
    figures: count, rate, gaps in the stamps, and tick -> reader latency (the stamp is the
    daemon's CLOCK_MONOTONIC at the tick's start, on this same host)."""
    stop_on_signal()
    dp = DomainParticipant(a.domain)
    kind = next(k for k in TYPES if a.topic.endswith("/" + k))
    qos = latched_qos() if kind == "poise/gains" else sensor_qos()
    reader = DataReader(dp, Topic(dp, "rt" + a.topic, TYPES[kind]), qos=qos)
    start = time.monotonic()
    end = start + a.seconds + a.wait_s
    stamps, lat_ns = [], []
    n = 0
    while time.monotonic() < end and not STOP:
        for m in reader.take_iter(timeout=duration(milliseconds=200)):
            now = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
            if n == 0:
                # The first message starts the measured window.
                end = time.monotonic() + a.seconds
            n += 1
            if kind != "poise/gains":
                stamps.append(stamp_ns(m))
                lat_ns.append(now - stamp_ns(m))
            if not a.summary:
                print(json.dumps({"recv_ns": now, "msg": plain(m)}))
            if time.monotonic() >= end or STOP or (a.count and n >= a.count):
                break
        if a.count and n >= a.count:
            break
    period = percentile([b - a_ for a_, b in zip(stamps, stamps[1:])], 0.5) if len(stamps) > 2 else None
    gaps = sum(1 for a_, b in zip(stamps, stamps[1:]) if period and b - a_ > 1.5 * period)
    span = (stamps[-1] - stamps[0]) / 1e9 if len(stamps) > 1 else 0.0
    print(json.dumps({"summary": {
        "received": n,
        "span_s": span,
        "rate_hz": (len(stamps) - 1) / span if span > 0 else 0.0,
        "gaps": gaps,
        "latency_p50_ms": percentile(lat_ns, 0.5) / 1e6 if lat_ns else None,
        "latency_p99_ms": percentile(lat_ns, 0.99) / 1e6 if lat_ns else None,
        "latency_max_ms": max(lat_ns) / 1e6 if lat_ns else None,
    }}))
    sys.stdout.flush()


def qos_of(q):
    """Reliability and durability as announced (DDS does not announce a writer's history)."""
    out = {}
    for p in q:
        r = repr(p)
        for key in ("Reliability", "Durability"):
            if r.startswith(f"Policy.{key}."):
                out[key.lower()] = r[len(f"Policy.{key}."):].split("(")[0]
    return out


def cmd_publications(a):
    dp = DomainParticipant(a.domain)
    reader = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    seen = {}
    end = time.monotonic() + a.seconds
    while time.monotonic() < end:
        for p in reader.take(N=100):
            if hasattr(p, "topic_name"):
                seen[p.topic_name] = {"type_name": p.type_name, "qos": qos_of(p.qos)}
        time.sleep(0.05)
    print(json.dumps(seen))


def cmd_discovery(a):
    dp = DomainParticipant(a.domain)
    reader = DataReader(dp, Topic(dp, "ros_discovery_info", ParticipantEntitiesInfo), qos=Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)),
        Policy.History.KeepLast(10),
        Policy.Durability.TransientLocal,
    ))
    nodes = {}
    end = time.monotonic() + a.seconds
    while time.monotonic() < end:
        for p in reader.take(N=100):
            for n in p.node_entities_info_seq:
                nodes[f"{n.node_namespace.rstrip('/')}/{n.node_name}"] = {
                    "readers": len(n.reader_gid_seq), "writers": len(n.writer_gid_seq)}
        time.sleep(0.05)
    print(json.dumps(nodes))


def cmd_cmd_vel(a):
    dp = DomainParticipant(a.domain)
    t = Garbage if a.garbage else Twist if a.unstamped else TwistStamped
    writer = DataWriter(dp, Topic(dp, "rt" + a.topic, t), qos=Qos(
        Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.History.KeepLast(10)))
    # Wait for the bridge's reader to match, as ROS's teleop would before it matters.
    end = time.monotonic() + a.match_s
    while time.monotonic() < end and writer.get_matched_subscriptions() == []:
        time.sleep(0.05)
    matched = len(writer.get_matched_subscriptions())
    sent = 0
    for s in a.speeds.split(","):
        v = float(s)
        period = 1.0 / a.hz
        until = time.monotonic() + a.each_s
        while time.monotonic() < until:
            twist = Twist(Vector3(v, 0.0, 0.0), Vector3(0.0, 0.0, 0.0))
            if a.garbage:
                writer.write(Garbage(7))
            elif a.unstamped:
                writer.write(twist)
            else:
                ns = time.clock_gettime_ns(time.CLOCK_REALTIME)
                writer.write(TwistStamped(Header(Time(ns // 10**9, ns % 10**9), "base_link"), twist))
            sent += 1
            time.sleep(period)
    print(json.dumps({"matched": matched, "sent": sent}))


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("read")
    r.add_argument("--domain", type=int, required=True)
    r.add_argument("--topic", required=True)
    r.add_argument("--seconds", type=float, default=5.0, help="measured time from the first message")
    r.add_argument("--count", type=int, default=0)
    r.add_argument("--wait-s", type=float, default=20.0, help="how long to wait for the first message")
    r.add_argument("--summary", action="store_true")
    p = sub.add_parser("publications")
    p.add_argument("--domain", type=int, required=True)
    p.add_argument("--seconds", type=float, default=3.0)
    d = sub.add_parser("discovery")
    d.add_argument("--domain", type=int, required=True)
    d.add_argument("--seconds", type=float, default=3.0)
    c = sub.add_parser("cmd-vel")
    c.add_argument("--domain", type=int, required=True)
    c.add_argument("--topic", required=True)
    c.add_argument("--speeds", required=True)
    c.add_argument("--hz", type=float, default=20.0)
    c.add_argument("--each-s", type=float, default=1.0)
    c.add_argument("--match-s", type=float, default=10.0)
    c.add_argument("--unstamped", action="store_true")
    c.add_argument("--garbage", action="store_true", help="one byte claiming to be a TwistStamped")
    a = ap.parse_args()
    {"read": cmd_read, "publications": cmd_publications, "discovery": cmd_discovery,
     "cmd-vel": cmd_cmd_vel}[a.cmd](a)


if __name__ == "__main__":
    main()
