"""sensor_msgs/PointCloud2 <-> numpy, for any field layout a LiDAR driver or FAST-LIO produces.

Fields are found by name and offset (never by position), so Livox's packed 26-byte points with an
unaligned float64 timestamp, PCL's padded PointXYZINormal and plain xyz all read the same way;
point_step, row_step padding and is_bigendian are honoured, and NaN/inf points are dropped.
(sensor_msgs_py is not on PyPI; this is the numpy equivalent of its read_points/create_cloud.)
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

_NUMPY_OF = {
    PointField.INT8: "i1",
    PointField.UINT8: "u1",
    PointField.INT16: "i2",
    PointField.UINT16: "u2",
    PointField.INT32: "i4",
    PointField.UINT32: "u4",
    PointField.FLOAT32: "f4",
    PointField.FLOAT64: "f8",
}

# name, datatype, offset; then point_step. The layouts the sim bridge can publish.
LAYOUTS: dict[str, tuple[tuple[tuple[str, int, int], ...], int]] = {
    "xyz": ((("x", PointField.FLOAT32, 0), ("y", PointField.FLOAT32, 4),
             ("z", PointField.FLOAT32, 8)), 12),
    # livox_ros_driver2, xfer_format 0 (docs/nodes.md): packed, timestamp unaligned.
    "livox": ((("x", PointField.FLOAT32, 0), ("y", PointField.FLOAT32, 4),
               ("z", PointField.FLOAT32, 8), ("intensity", PointField.FLOAT32, 12),
               ("tag", PointField.UINT8, 16), ("line", PointField.UINT8, 17),
               ("timestamp", PointField.FLOAT64, 18)), 26),
    # PCL PointXYZINormal as FAST-LIO publishes it: 16-byte aligned groups, 48-byte points.
    "fastlio": ((("x", PointField.FLOAT32, 0), ("y", PointField.FLOAT32, 4),
                 ("z", PointField.FLOAT32, 8), ("normal_x", PointField.FLOAT32, 16),
                 ("normal_y", PointField.FLOAT32, 20), ("normal_z", PointField.FLOAT32, 24),
                 ("intensity", PointField.FLOAT32, 32), ("curvature", PointField.FLOAT32, 36)),
                48),
}


class CloudFormatError(ValueError):
    """A PointCloud2 that cannot be decoded (missing x/y/z, inconsistent sizes)."""


def read_xyz(msg: PointCloud2) -> np.ndarray:
    """Finite x, y, z of every point as float32 [N, 3], whatever the field layout."""
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in ("x", "y", "z") if n not in fields]
    if missing:
        raise CloudFormatError(f"PointCloud2 has no field(s) {missing}; fields: {sorted(fields)}")
    step, width, height = msg.point_step, msg.width, msg.height
    n = width * height
    if n == 0:
        return np.zeros((0, 3), np.float32)
    order = ">" if msg.is_bigendian else "<"
    for name in ("x", "y", "z"):
        f = fields[name]
        size = np.dtype(_NUMPY_OF[f.datatype]).itemsize if f.datatype in _NUMPY_OF else step + 1
        if f.offset + size > step:
            raise CloudFormatError(f"field {name!r}: datatype {f.datatype} at offset {f.offset}")
    dtype = np.dtype(
        {
            "names": ["x", "y", "z"],
            "formats": [order + _NUMPY_OF[fields[c].datatype] for c in ("x", "y", "z")],
            "offsets": [fields[c].offset for c in ("x", "y", "z")],
            "itemsize": step,
        }
    )
    data = np.frombuffer(msg.data, np.uint8)  # bytes or array.array: no copy
    row_step = msg.row_step or width * step
    if len(data) < (height - 1) * row_step + width * step:
        raise CloudFormatError(
            f"data has {len(data)} bytes, expected {height} rows of {row_step} "
            f"({width} points of {step} bytes each)"
        )
    if row_step != width * step:  # rows padded: drop the padding of each row
        rows = np.lib.stride_tricks.as_strided(
            data, shape=(height, width * step), strides=(row_step, 1)
        )
        data = np.ascontiguousarray(rows).reshape(-1)
    x, y, z = (fields[c] for c in ("x", "y", "z"))
    if (
        x.datatype == y.datatype == z.datatype == PointField.FLOAT32
        and y.offset == x.offset + 4
        and z.offset == x.offset + 8
    ):
        # The usual case: one strided copy of the 12 xyz bytes of each point, each point's
        # bytes one opaque 12-byte item: numpy then moves one item per point, not twelve 1-byte
        # elements, and needs no per-field access (slow on packed, unaligned layouts).
        raw = np.ndarray((n,), np.dtype((np.void, 12)), data, x.offset, (step,))
        xyz = np.ascontiguousarray(raw).view(order + "f4").reshape(n, 3)
        xyz = xyz.astype(np.float32, copy=False)  # a copy only to swap big-endian bytes
    else:
        points = np.frombuffer(data[: n * step].tobytes(), dtype)
        xyz = np.stack([points["x"], points["y"], points["z"]], axis=1).astype(np.float32)
    # A NaN/inf coordinate makes the row sum non-finite (so would |coordinates| > 1e38 m); a
    # matmul is ~10x faster than numpy's axis=1 reduction over rows of three.
    finite = np.isfinite(xyz @ np.ones(3, np.float32))
    return xyz if finite.all() else xyz[finite]


def make_cloud(
    points: np.ndarray,
    header: Header,
    layout: str = "xyz",
    extra: dict[str, np.ndarray] | None = None,
    bigendian: bool = False,
) -> PointCloud2:
    """An unorganised PointCloud2 (height 1) of float [N,3] points in one of :data:`LAYOUTS`.

    ``extra`` fills other fields of the layout by name (intensity, timestamp, ...); the rest
    are zero.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"unknown cloud layout {layout!r}; choose one of {sorted(LAYOUTS)}")
    spec, step = LAYOUTS[layout]
    order = ">" if bigendian else "<"
    dtype = np.dtype(
        {
            "names": [name for name, _, _ in spec],
            "formats": [order + _NUMPY_OF[datatype] for _, datatype, _ in spec],
            "offsets": [offset for _, _, offset in spec],
            "itemsize": step,
        }
    )
    points = np.asarray(points)
    buf = np.zeros(len(points), dtype)
    for i, axis in enumerate("xyz"):
        buf[axis] = points[:, i]
    for name, values in (extra or {}).items():
        buf[name] = values
    msg = PointCloud2()
    msg.header = header
    msg.height, msg.width = 1, len(points)
    msg.fields = [
        PointField(name=name, offset=offset, datatype=datatype, count=1)
        for name, datatype, offset in spec
    ]
    msg.is_bigendian = bigendian
    msg.point_step, msg.row_step = step, step * len(points)
    msg.data = buf.tobytes()
    msg.is_dense = bool(np.isfinite(points).all())
    return msg

