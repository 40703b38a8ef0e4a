"""ROS bags for tests: PointCloud2 messages of any layout, and bags (ROS 1, ROS 2 with SQLite or
MCAP storage) written with ``rosbags`` (the ``ros`` extra)."""

from __future__ import annotations

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

ROS2 = get_typestore(Stores.ROS2_HUMBLE)
ROS1 = get_typestore(Stores.ROS1_NOETIC)
PC2 = "sensor_msgs/msg/PointCloud2"


def pc2_msg(store, pts, *, dtype="<f4", point_step=None, row_step=None, height=1,
            bigendian=False, names="xyz", offsets=None, datatype=None, pad_rows=0,
            data_cut=0, ros1=False):
    """A PointCloud2 message with x, y, z (+ intensity) at the given layout."""
    T = store.types
    d = np.dtype(dtype).newbyteorder(">" if bigendian else "<")
    size = d.itemsize
    offsets = offsets or [i * size for i in range(len(names))]
    point_step = point_step or (max(offsets) + size + 4)  # + an intensity float
    n = len(pts)
    width = n // height
    row_step = row_step or width * point_step + pad_rows
    buf = np.zeros(height * max(row_step, width * point_step) + 64, dtype=np.uint8)
    dt_code = datatype or {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7,
                           "f8": 8}[d.str[1:]]
    for r in range(height):
        for c in range(width):
            base = r * row_step + c * point_step
            for j, off in enumerate(offsets):
                buf[base + off: base + off + size] = np.frombuffer(
                    np.array([pts[r * width + c, j]], dtype=d).tobytes(), np.uint8)
    buf = buf[:height * row_step - data_cut]
    PF = T["sensor_msgs/msg/PointField"]
    fields = [PF(name=nm, offset=off, datatype=dt_code, count=1)
              for nm, off in zip(names, offsets)]
    fields.append(PF(name="intensity", offset=point_step - 4, datatype=7, count=1))
    hk = {"stamp": T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), "frame_id": "lidar"}
    if ros1:
        hk["seq"] = 0
    return T[PC2](header=T["std_msgs/msg/Header"](**hk), height=height, width=width,
                  fields=fields, is_bigendian=bigendian, point_step=point_step,
                  row_step=row_step, data=buf, is_dense=True)


def write_bag(path, topics, kind="ros2", plugin=StoragePlugin.SQLITE3):
    """``topics``: {topic: [message, ...]} (PointCloud2 or std_msgs/String)."""
    store = ROS1 if kind == "ros1" else ROS2
    writer = Writer1(path) if kind == "ros1" else Writer2(path, version=9, storage_plugin=plugin)
    with writer as w:
        for t, (topic, msgs) in enumerate(topics.items()):
            typ = PC2 if hasattr(msgs[0], "fields") else "std_msgs/msg/String"
            conn = w.add_connection(topic, typ, typestore=store)
            for i, m in enumerate(msgs):
                raw = store.serialize_ros1(m, typ) if kind == "ros1" else store.serialize_cdr(m, typ)
                w.write(conn, 1000 * (i + 1) + t, raw)
    return path


def string_msg(store, text="hello"):
    return store.types["std_msgs/msg/String"](data=text)
