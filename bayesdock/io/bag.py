"""ROS bags (``.bag``, ``.db3``, ``.mcap``, a ROS 2 bag folder): sensor_msgs/PointCloud2 through
rosbags (the optional ``ros`` extra)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bayesdock.errors import InputError
from bayesdock.io.base import missing_extra

#: sensor_msgs/PointField datatypes -> NumPy type codes (byte order added later)
POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def decode_pointcloud2(*, height, width, fields, point_step, row_step, is_bigendian, data,
                       path=None) -> np.ndarray:
    """Decode the x, y, z of a ``sensor_msgs/PointCloud2`` message.

    Parameters
    ----------
    height, width : int
        Rows and points per row (``height > 1``: an organized cloud).
    fields : sequence of (name, offset, datatype, count)
        The message's ``PointField`` entries (datatype 1..8: INT8, UINT8,
        INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64).
    point_step, row_step : int
        Bytes per point and per row.
    is_bigendian : bool
    data : bytes-like
        ``height * row_step`` bytes (at least ``(height - 1) * row_step +
        width * point_step``).
    path : optional
        For messages.

    Returns
    -------
    ndarray, shape (height * width, 3), float64
        Invalid (NaN) points are kept; :func:`validate_points` drops them.

    Raises
    ------
    InputError
        Missing x/y/z, unknown datatypes, fields beyond ``point_step``, rows
        beyond ``row_step``, or fewer data bytes than the layout needs.
    """
    height, width = int(height), int(width)
    point_step, row_step = int(point_step), int(row_step)
    if height < 0 or width < 0 or height * width == 0:
        raise InputError(f"PointCloud2 message holds no points (width {width}, height "
                         f"{height})", path)
    byname = {}
    for name, off, dt, cnt in fields:
        byname.setdefault(str(name).lower(), (str(name), int(off), int(dt), int(cnt)))
    missing = [k for k in "xyz" if k not in byname]
    if missing:
        raise InputError(
            f"PointCloud2 has no field{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
            f"(fields: {' '.join(str(f[0]) for f in fields) or 'none'})", path)
    order = ">" if is_bigendian else "<"
    specs = []
    for k in "xyz":
        name, off, dt, cnt = byname[k]
        if dt not in POINTFIELD_TYPES:
            raise InputError(f"PointCloud2 field {name!r} has unknown datatype {dt}", path)
        d = np.dtype(order + POINTFIELD_TYPES[dt])
        if off < 0 or off + d.itemsize > point_step:
            raise InputError(
                f"PointCloud2 field {name!r} (offset {off}, {d.itemsize} bytes) lies beyond "
                f"point_step {point_step}", path)
        specs.append((off, d))
    if row_step < width * point_step:
        raise InputError(
            f"PointCloud2 row_step {row_step} is smaller than width {width} x point_step "
            f"{point_step}", path)
    buf = memoryview(data).cast("B") if not isinstance(data, np.ndarray) else \
        np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    nbytes = int(buf.nbytes if isinstance(buf, np.ndarray) else len(buf))
    need = (height - 1) * row_step + width * point_step
    if nbytes < need:
        raise InputError(
            f"truncated PointCloud2: {height} x {width} points need {need} bytes "
            f"(row_step {row_step}, point_step {point_step}) but data has {nbytes}", path)
    cols = []
    for off, d in specs:
        a = np.ndarray(shape=(height, width), dtype=d, buffer=buf, offset=off,
                       strides=(row_step, point_step))
        cols.append(a.reshape(-1).astype(np.float64))
    return np.stack(cols, axis=1)


def _is_pointcloud2(msgtype: str) -> bool:
    return msgtype.replace("/msg/", "/") == "sensor_msgs/PointCloud2"


def _choose_topic(present: dict, topic, kind: str, path):
    """The PointCloud2 topic to read: ``topic`` checked against the bag's topics, or the only one."""
    listing = ", ".join(f"{t} ({m})" for t, m in sorted(present.items())) or "none"
    clouds = sorted(t for t, m in present.items() if _is_pointcloud2(m))
    if topic is None:
        if not clouds:
            raise InputError(
                f"{kind} has no sensor_msgs/PointCloud2 topic (topics: {listing})", path)
        if len(clouds) > 1:
            raise InputError(
                f"{kind} has {len(clouds)} PointCloud2 topics, choose one with topic= "
                f"(PointCloud2 topics: {', '.join(clouds)})", path)
        topic = clouds[0]
    elif topic not in present:
        raise InputError(f"no topic {topic!r} in the {kind} (topics: {listing})", path)
    elif not _is_pointcloud2(present[topic]):
        raise InputError(
            f"topic {topic!r} holds {present[topic]}, not sensor_msgs/PointCloud2 "
            f"(PointCloud2 topics: {', '.join(clouds) or 'none'})", path)
    return topic


def _nth_message(reader, sel: list, topic: str, index: int, path):
    """Message ``index`` of the connections ``sel``: ``(i, n_msgs, (conn, stamp, raw))``, ``i >= 0``."""
    n_msgs = sum(int(c.msgcount) for c in sel)
    i = index + n_msgs if index < 0 else index
    if not 0 <= i < n_msgs:
        raise InputError(
            f"message index {index} out of range: topic {topic!r} has {n_msgs} "
            f"message{'s' if n_msgs != 1 else ''}", path)
    found = None
    for j, (conn, stamp, raw) in enumerate(reader.messages(connections=sel)):
        if j == i:
            found = (conn, stamp, raw)
            break
    if found is None:
        raise InputError(
            f"message index {index} out of range: topic {topic!r} yields fewer "
            f"messages than its count {n_msgs}", path)
    return i, n_msgs, found


def read_bag(path: Path, topic: str | None, index: int):
    """The x, y, z of message ``index`` on PointCloud2 ``topic`` of a ROS 1 or ROS 2 bag: ``(points, meta)``."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise missing_extra(".bag", "ros", path) from None
    is_dir = path.is_dir()
    kind = "ROS 2 bag" if is_dir or path.suffix.lower() != ".bag" else "ROS 1 bag"
    try:
        # ROS 2 bags before Iron carry no message definitions: use Humble's
        store = get_typestore(Stores.ROS2_HUMBLE)
        with AnyReader([path], default_typestore=store) as reader:
            conns = list(reader.connections)
            present = {}
            for c in conns:
                present.setdefault(c.topic, c.msgtype)
            topic = _choose_topic(present, topic, kind, path)
            sel = [c for c in conns if c.topic == topic]
            i, n_msgs, (conn, stamp, raw) = _nth_message(reader, sel, topic, index, path)
            msg = reader.deserialize(raw, conn.msgtype)
    except (InputError, MemoryError):
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags/sqlite/mcap/yaml raise many kinds
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"cannot read {kind} ({msg[:200]})", path) from None
    fields = [(f.name, f.offset, f.datatype, f.count) for f in msg.fields]
    try:
        pts = decode_pointcloud2(height=msg.height, width=msg.width, fields=fields,
                                 point_step=msg.point_step, row_step=msg.row_step,
                                 is_bigendian=bool(msg.is_bigendian), data=msg.data)
    except InputError as exc:
        raise InputError(f"topic {topic!r} message {i}: {exc}", path) from None
    return pts, _bag_meta(msg, fields, kind=kind, topic=topic, index=i, n_messages=n_msgs,
                          topics=present, msgtype=conn.msgtype, stamp=stamp)


def _bag_meta(msg, fields: list, *, kind, topic, index, n_messages, topics, msgtype, stamp) -> dict:
    """The scan's meta: the message's layout, its ``fields`` and where in the bag it was found."""
    header = getattr(msg, "header", None)
    meta = {
        "bag": "ros2" if kind.startswith("ROS 2") else "ros1",
        "topic": topic,
        "index": index,
        "n_messages": n_messages,
        "topics": topics,
        "msgtype": msgtype,
        "timestamp_ns": int(stamp),
        "frame_id": getattr(header, "frame_id", None),
        "fields": [f[0] for f in fields],
        "width": int(msg.width),
        "height": int(msg.height),
        "organized": int(msg.height) > 1,
        "is_dense": bool(msg.is_dense),
        "original_count": int(msg.width) * int(msg.height),
    }
    return meta
