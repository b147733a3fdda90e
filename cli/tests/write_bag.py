#!/usr/bin/env python3
"""Writes a rosbag2 MCAP bag with rosbags (an MCAP writer and CDR serialiser independent of
the project's): the drive a test rendered, as a ROS 2 robot records it.

  write_bag.py DRIVE.json OUT_DIR

DRIVE.json: {"width", "height", "k": [9 floats], "frame_id", "base_frame",
"mount": {"translation": [3], "rotation": [x, y, z, w]}, "odometry": [[stamp_ns, x, y, z,
qx, qy, qz, qw], ...], "frames": [{"stamp_ns", "rgb": FILE (RGB8 bytes), "depth": FILE
(uint16 millimetres, little-endian)}, ...]}; colour is written as bgr8, depth as 16UC1.
"""
import json
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore


def main(drive_path, out):
    d = json.loads(Path(drive_path).read_text())
    base = Path(drive_path).parent
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]

    def header(ns, frame):
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    w, h = d["width"], d["height"]
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as bag:
        con = {name: bag.add_connection(topic, kind, typestore=ts) for name, topic, kind in [
            ("image", "/camera/color/image_raw", "sensor_msgs/msg/Image"),
            ("depth", "/camera/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image"),
            ("info", "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo"),
            ("odom", "/odom", "nav_msgs/msg/Odometry"),
            ("tf", "/tf_static", "tf2_msgs/msg/TFMessage"),
            ("chatter", "/chatter", "std_msgs/msg/String"),
        ]}
        m = d["mount"]
        V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
        tf = T["tf2_msgs/msg/TFMessage"](transforms=[T["geometry_msgs/msg/TransformStamped"](
            header=header(0, d["base_frame"]), child_frame_id=d["frame_id"],
            transform=T["geometry_msgs/msg/Transform"](translation=V3(x=m["translation"][0], y=m["translation"][1], z=m["translation"][2]),
                                                       rotation=Q(x=m["rotation"][0], y=m["rotation"][1], z=m["rotation"][2], w=m["rotation"][3])))])
        events = [(0, "tf", tf), (0, "chatter", T["std_msgs/msg/String"](data="not a sensor"))]
        Roi = T["sensor_msgs/msg/RegionOfInterest"]
        info = T["sensor_msgs/msg/CameraInfo"](
            header=header(0, d["frame_id"]), height=h, width=w, distortion_model="plumb_bob",
            d=np.zeros(5), k=np.array(d["k"], dtype=np.float64), r=np.eye(3).ravel(),
            p=np.array([d["k"][0], 0, d["k"][2], 0, 0, d["k"][4], d["k"][5], 0, 0, 0, 1, 0], dtype=np.float64),
            binning_x=0, binning_y=0, roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        Pose, Point = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"]
        for o in d["odometry"]:
            ns = int(o[0])
            odom = T["nav_msgs/msg/Odometry"](
                header=header(ns, "odom"), child_frame_id=d["base_frame"],
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=Pose(position=Point(x=o[1], y=o[2], z=o[3]), orientation=Q(x=o[4], y=o[5], z=o[6], w=o[7])), covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)), covariance=np.zeros(36)))
            events.append((ns, "odom", odom))
        Image = T["sensor_msgs/msg/Image"]
        for f in d["frames"]:
            ns = int(f["stamp_ns"])
            rgb = np.frombuffer((base / f["rgb"]).read_bytes(), np.uint8).reshape(h, w, 3)
            bgr = np.ascontiguousarray(rgb[..., ::-1]).ravel()
            depth = np.frombuffer((base / f["depth"]).read_bytes(), "<u2")
            events.append((ns, "image", Image(header=header(ns, d["frame_id"]), height=h, width=w, encoding="bgr8", is_bigendian=0, step=3 * w, data=bgr)))
            events.append((ns + 1_000_000, "depth", Image(header=header(ns + 1_000_000, d["frame_id"]), height=h, width=w, encoding="16UC1", is_bigendian=0, step=2 * w, data=depth.view(np.uint8))))
            events.append((ns, "info", info))
        events.sort(key=lambda e: e[0])
        for ns, name, msg in events:
            bag.write(con[name], ns, ts.serialize_cdr(msg, con[name].msgtype))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
