"""An independent ROS 2 peer for the node's interop test, on Cyclone DDS (Python
`cyclonedds`), bound to the loopback interface. It speaks ROS 2's DDS conventions itself:
topics `rt/<name>`, types `<pkg>::msg::dds_::<Type>_`, CDR.

Usage: peer.py RGB_FILE DEPTH_FILE WIDTH HEIGHT FX CX CY POSE_JSON TIMEOUT_S
Publishes camera info, odometry, a malformed image and a NaN odometry (which the node must
skip), then RGB + depth pairs; waits for discovery matches (not sleeps), then for a
nav_msgs/Path stamped with one of its images, the node's velocity commands (/cmd_vel) and
its navigator status. Prints one JSON line with the result.
"""
import json
import math
import struct
import os
import sys
import time
from dataclasses import dataclass, field

os.environ["CYCLONEDDS_URI"] = (
    "<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface name='lo'/>"
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
    "<ParticipantIndex>auto</ParticipantIndex><Peers><Peer address='127.0.0.1'/></Peers>"
    "</Discovery></Domain></CycloneDDS>"
)

from cyclonedds.core import Qos, Policy  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32, float32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
    x_offset: uint32 = 0
    y_offset: uint32 = 0
    height: uint32 = 0
    width: uint32 = 0
    do_rectify: bool = False


@dataclass
class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
    header: Header
    height: uint32
    width: uint32
    distortion_model: str
    d: sequence[float64]
    k: array[float64, 9]
    r: array[float64, 9]
    p: array[float64, 12]
    binning_x: uint32
    binning_y: uint32
    roi: RegionOfInterest


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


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
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header
    pose: Pose


@dataclass
class Path(IdlStruct, typename="nav_msgs::msg::dds_::Path_"):
    header: Header
    poses: sequence[PoseStamped]


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: sequence[DiagnosticStatus]


def main():
    rgb_file, depth_file, w, h, fx, cx, cy, pose_json, timeout = sys.argv[1:10]
    w, h, fx, cx, cy, timeout = int(w), int(h), float(fx), float(cx), float(cy), float(timeout)
    x, y, z, roll, pitch, yaw = json.loads(pose_json)
    rgb = open(rgb_file, "rb").read()
    depth = open(depth_file, "rb").read()
    deadline = time.time() + timeout

    dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(2))
    reliable = Qos(Policy.Reliability.Reliable(1_000_000_000), Policy.History.KeepLast(5))
    image_w = DataWriter(dp, Topic(dp, "rt/camera/color/image_raw", Image), qos=best_effort)
    depth_w = DataWriter(dp, Topic(dp, "rt/camera/aligned_depth_to_color/image_raw", Image), qos=best_effort)
    info_w = DataWriter(dp, Topic(dp, "rt/camera/color/camera_info", CameraInfo), qos=best_effort)
    odom_w = DataWriter(dp, Topic(dp, "rt/odom", Odometry), qos=best_effort)
    goal_w = DataWriter(dp, Topic(dp, "rt/goal_pose", PoseStamped), qos=best_effort)
    path_r = DataReader(dp, Topic(dp, "rt/embodied_diffusion/path", Path), qos=reliable)
    trav_r = DataReader(dp, Topic(dp, "rt/embodied_diffusion/traversability", Image), qos=reliable)
    diag_r = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=reliable)
    cmd_r = DataReader(dp, Topic(dp, "rt/cmd_vel", Twist), qos=reliable)
    status_r = DataReader(dp, Topic(dp, "rt/embodied_diffusion/status", DiagnosticStatus),
                          qos=reliable)

    # Discovery: every writer matched by the node's reader, the path reader by its writer.
    while time.time() < deadline:
        if all(len(wr.get_matched_subscriptions()) > 0
               for wr in (image_w, depth_w, info_w, odom_w, goal_w)) \
                and all(len(rd.get_matched_publications()) > 0
                        for rd in (path_r, trav_r, diag_r, cmd_r, status_r)):
            break
        time.sleep(0.05)
    else:
        print(json.dumps({"ok": False, "why": "no discovery match within the timeout"}))
        return 1
    matched_after = timeout - (deadline - time.time())

    # The base on the floor under the camera, heading along its yaw; the node is told the
    # camera's mount (height, roll, pitch) as its camera_to_base parameter.
    def quat(r, p, yw):
        cr, sr, cp, sp, cy_, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2),
                                   math.sin(p / 2), math.cos(yw / 2), math.sin(yw / 2))
        return Quaternion(x=sr * cp * cy_ - cr * sp * sy, y=cr * sp * cy_ + sr * cp * sy,
                          z=cr * cp * sy - sr * sp * cy_, w=cr * cp * cy_ + sr * sp * sy)

    def odometry(px):
        return Odometry(
            header=Header(frame_id="odom"), child_frame_id="base_link",
            pose=PoseWithCovariance(pose=Pose(position=Point(x=px, y=y, z=0.0),
                                              orientation=quat(0.0, 0.0, yaw)),
                                    covariance=[0.0] * 36),
            twist=TwistWithCovariance(twist=Twist(), covariance=[0.0] * 36))

    k = [fx, 0.0, cx, 0.0, fx, cy, 0.0, 0.0, 1.0]
    info = CameraInfo(header=Header(frame_id="camera_color_optical_frame"), height=h, width=w,
                      distortion_model="plumb_bob", d=[0.0] * 5, k=k,
                      r=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                      p=[fx, 0.0, cx, 0.0, 0.0, fx, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
                      binning_x=0, binning_y=0, roi=RegionOfInterest())

    sent = {}
    published_at = {}
    seq = 0
    got = None
    while time.time() < deadline and got is None:
        seq += 1
        stamp = Time(sec=1000 + seq, nanosec=0)
        info_w.write(info)
        # The goal 3 m ahead of the robot, on the floor (odometry frame).
        goal_w.write(PoseStamped(header=Header(frame_id="odom"),
                                 pose=Pose(position=Point(x=x + 3.0 * math.cos(yaw),
                                                          y=y + 3.0 * math.sin(yaw), z=0.0))))
        # A NaN pose first (skipped by the node), then the real one.
        if seq == 1:
            odom_w.write(odometry(float("nan")))
        odom_w.write(odometry(x))
        # The first colour image is malformed: its data is shorter than height * step.
        colour = rgb[:100] if seq == 1 else rgb
        if seq > 1:
            published_at[stamp.sec] = time.time()
            sent[stamp.sec] = True
        for writer, encoding, step, data in ((image_w, "rgb8", 3 * w, colour),
                                             (depth_w, "16UC1", 2 * w, depth)):
            writer.write(Image(header=Header(stamp=stamp, frame_id="cam"), height=h, width=w,
                               encoding=encoding, is_bigendian=0, step=step, data=list(data)))
        t_end = time.time() + 0.5
        while time.time() < t_end:
            for p in path_r.take(10):
                if p.header.stamp.sec in sent:
                    got = p
                    break
            if got is not None:
                break
            time.sleep(0.01)
    if got is None:
        print(json.dumps({"ok": False, "why": "no path within the timeout", "frames": seq}))
        return 1
    # The traversability map of the same frame.
    trav = None
    t_end = time.time() + 5.0
    while time.time() < t_end and trav is None:
        for t in trav_r.take(10):
            if t.header.stamp.sec == got.header.stamp.sec:
                values = struct.unpack("<%df" % (len(t.data) // 4), bytes(t.data))
                trav = {"width": t.width, "height": t.height, "encoding": t.encoding,
                        "step": t.step, "in_unit_range": all(0.0 <= v <= 1.0 for v in values)}
        time.sleep(0.01)
    # The node's diagnostics (published once a second): the values after the path.
    diag = None
    t_end = time.time() + 3.0
    while time.time() < t_end:
        for d in diag_r.take(10):
            for st in d.status:
                values = {kv.key: kv.value for kv in st.values}
                if int(values.get("paths", "0")) > 0:
                    diag = values
        if diag is not None:
            break
        time.sleep(0.02)
    # Velocity commands (20 Hz) and the navigator's status (2 Hz) after the path: the
    # largest command, and the last status.
    # Odometry keeps coming (the node stops a robot whose odometry is older than 0.5 s).
    commands, status = [], None
    t_end = time.time() + 3.0
    while time.time() < t_end:
        odom_w.write(odometry(x))
        for c in cmd_r.take(50):
            commands.append([c.linear.x, c.linear.y, c.angular.z])
        for st in status_r.take(10):
            status = {kv.key: kv.value for kv in st.values}
        if status is not None and any(any(v != 0.0 for v in c) for c in commands):
            break
        time.sleep(0.02)
    print(json.dumps({
        "ok": True,
        "commands": len(commands),
        "largest_command": max(commands, key=lambda c: abs(c[0]) + abs(c[1]) + abs(c[2]),
                               default=None),
        "status": status,
        "diagnostics": diag,
        "matched_after_s": matched_after,
        "stamp": got.header.stamp.sec,
        "frame_id": got.header.frame_id,
        "poses": [[ps.pose.position.x, ps.pose.position.y, ps.pose.position.z] for ps in got.poses],
        "latency_s": time.time() - published_at[got.header.stamp.sec],
        "frames": seq,
        "traversability": trav,
    }), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
