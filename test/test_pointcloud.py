"""PointCloud2 decoding for every layout a Mid-360 + FAST-LIO vehicle produces."""

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from dnav_ros.nodes.pointcloud import LAYOUTS, CloudFormatError, make_cloud, read_xyz

RNG = np.random.default_rng(0)
POINTS = RNG.normal(size=(500, 3)).astype(np.float32) * 5


@pytest.mark.parametrize("layout", sorted(LAYOUTS))
@pytest.mark.parametrize("bigendian", [False, True])
def test_round_trip_every_layout(layout, bigendian):
    msg = make_cloud(POINTS, Header(frame_id="body"), layout, bigendian=bigendian)
    assert msg.point_step == LAYOUTS[layout][1]
    np.testing.assert_array_equal(read_xyz(msg), POINTS)


def test_livox_layout_is_the_drivers():
    msg = make_cloud(POINTS[:3], Header(), "livox", extra={"timestamp": np.array([1.5, 2.5, 3.5])})
    offsets = {f.name: (f.offset, f.datatype) for f in msg.fields}
    assert msg.point_step == 26
    assert offsets["timestamp"] == (18, PointField.FLOAT64)
    assert offsets["tag"] == (16, PointField.UINT8) and offsets["line"] == (17, PointField.UINT8)
    ts = np.frombuffer(bytes(msg.data), np.uint8).reshape(3, 26)[:, 18:26].copy().view("<f8")
    np.testing.assert_array_equal(ts[:, 0], [1.5, 2.5, 3.5])


def test_nan_and_inf_points_dropped():
    pts = POINTS[:6].copy()
    pts[1, 0], pts[3, 2], pts[4, 1] = np.nan, np.inf, -np.inf
    out = read_xyz(make_cloud(pts, Header(), "fastlio"))
    np.testing.assert_array_equal(out, pts[[0, 2, 5]])


def hand_built(points, fields, step, row_pad=0, bigendian=False, height=1):
    """A cloud assembled byte by byte, independent of make_cloud."""
    order = ">" if bigendian else "<"
    width = len(points) // height
    rows = []
    for r in range(height):
        row = bytearray()
        for p in points[r * width : (r + 1) * width]:
            item = bytearray(step)
            for name, (offset, fmt) in fields.items():
                value = {"x": p[0], "y": p[1], "z": p[2]}.get(name, 7)
                item[offset : offset + np.dtype(fmt).itemsize] = np.array(
                    value, order + fmt
                ).tobytes()
            row += item
        rows.append(bytes(row) + b"\xaa" * row_pad)
    msg = PointCloud2()
    msg.height, msg.width = height, width
    types = {"f4": PointField.FLOAT32, "f8": PointField.FLOAT64, "u2": PointField.UINT16}
    msg.fields = [PointField(name=n, offset=o, datatype=types[f], count=1) for n, (o, f) in
                  fields.items()]
    msg.point_step, msg.row_step = step, width * step + row_pad
    msg.is_bigendian = bigendian
    msg.data = b"".join(rows)
    return msg


def test_float64_fields_reordered_offsets_row_padding_big_endian():
    # z before x, float64 coordinates, an extra ring field, rows padded, big-endian, 2 rows.
    fields = {"ring": (0, "u2"), "z": (2, "f8"), "x": (10, "f8"), "y": (18, "f8")}
    msg = hand_built(POINTS[:10], fields, step=32, row_pad=5, bigendian=True, height=2)
    np.testing.assert_allclose(read_xyz(msg), POINTS[:10], rtol=1e-7)


def test_empty_cloud_and_errors():
    assert read_xyz(make_cloud(np.zeros((0, 3)), Header(), "xyz")).shape == (0, 3)
    no_z = hand_built(POINTS[:2], {"x": (0, "f4"), "y": (4, "f4")}, step=8)
    with pytest.raises(CloudFormatError, match="z"):
        read_xyz(no_z)
    short = make_cloud(POINTS[:4], Header(), "xyz")
    short.data = bytes(short.data)[:30]
    with pytest.raises(CloudFormatError, match="bytes"):
        read_xyz(short)
