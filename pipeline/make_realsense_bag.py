#!/usr/bin/env python3
"""Writes the Intel RealSense `.bag` fixtures that `src/io/realsense_bag/tests.rs` read.

The bags follow what librealsense's recorder (realsense-viewer, rs-record, `rs2::recorder`)
writes: ROS1 bag v2.0, its topic names (`/device_0/sensor_N/<Stream>_<index>/...`), its
message types with the standard ROS1 message definitions and md5sums (taken from rosbags'
typesys), connection headers of `topic`, `type`, `md5sum` and `message_definition` only (no
callerid or latching, as rosbag's C++ writer without a node), static information at bag time 0,
and a connection record first written inside the chunk where its topic's first message lies.

Two fixtures, one each of the chunk compressions a ROS1 bag can carry:

- `realsense_d455_lz4.bag`: the layout of librealsense >= 2.50 (file version 4): image headers
  carry `frame_id = "1"` and every `sensor_msgs/Image` has librealsense's extra float32
  `depth_units` appended after `data`; colour is `rgb8` with the D455's
  "Inverse Brown Conrady" distortion model.
- `realsense_d435_bz2.bag`: an older recorder's layout (file version 3): `frame_id = "0"`, no
  appended `depth_units`, colour `bgr8`, distortion model `plumb_bob` (ROS's name for OpenCV's
  k1 k2 p1 p2 k3, as realsense-ros writes it).

Both hold the same scene (the values the tests check):

- depth, 160x120 mono16, 30 fps, Depth Units 0.0001 m (0.1 mm per count), row step 336 bytes
  (16 bytes of 0xFF padding per row): a plane at 1500 mm, a box at 1000 mm over x in
  [60 + 4i, 100 + 4i), y in [40, 80) in frame i, columns 0..5 zero (no reading), pixel
  (150, 100) = 12345 counts = 1234.5 mm; 5 frames with header stamps
  1700000000.25 s + i/30 s; intrinsics fx 140.0 fy 140.5 cx 79.6 cy 60.2, no distortion.
- colour, 320x240, row step 968 bytes (8 bytes of 0xEE padding per row): background
  (30, 60, 90), a red box (200, 20, 20) over x in [100, 180), y in [80, 160), the top-left 8x8
  block (10 (i + 1), 200, 50) naming the frame; stamps 4 ms after depth's; frame 3 is missing,
  so depth frame 3 has no partner. Bag times (arrival) are 25 ms after depth's, so pairing by bag
  time would pair colour i with depth i + 1: only the header stamps pair them right.
  Intrinsics fx 305.5 fy 304.25 cx 159.3 cy 121.7, k1 k2 p1 p2 k3 =
  -0.055 0.068 -0.00074 0.0007 -0.0216.
- extrinsic depth -> colour (`Color_0/tf/0`; `Depth_0/tf/0` is the identity, depth being the
  reference): translation (0.015, 0.0002, -0.0001) m, rotation 0.5 degrees about y then
  0.2 degrees about x (R = Rx Ry).

Rerun (from the repository root; it refuses to overwrite, so remove the old bags first):

    python3 -m venv .venv-rosbags
    .venv-rosbags/bin/pip install rosbags
    rm -f fixtures/recordings/realsense_*.bag
    .venv-rosbags/bin/python pipeline/make_realsense_bag.py fixtures/recordings
"""

import math
import struct
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

# librealsense's own message (third-party/realsense-file/.../realsense_msgs/StreamInfo.h).
STREAM_INFO_MSG = """\
uint32 fps
string encoding
bool is_recommended
"""

T0_NS = 1_700_000_000_250_000_000
DEPTH_FRAMES = 5
MISSING_COLOR = 3
FPS = 30
DEPTH_UNITS_M = 0.0001

DEPTH_W, DEPTH_H, DEPTH_STEP = 160, 120, 336
COLOR_W, COLOR_H, COLOR_STEP = 320, 240, 968
DEPTH_K = (140.0, 140.5, 79.6, 60.2)
COLOR_K = (305.5, 304.25, 159.3, 121.7)
COLOR_D = [-0.055, 0.068, -0.00074, 0.0007, -0.0216]
TRANSLATION_M = (0.015, 0.0002, -0.0001)


def depth_counts(i):
    d = np.full((DEPTH_H, DEPTH_W), 15000, dtype=np.uint16)
    d[40:80, 60 + 4 * i:100 + 4 * i] = 10000
    d[:, 0:5] = 0
    d[100, 150] = 12345
    return d


def color_rgb(i):
    c = np.empty((COLOR_H, COLOR_W, 3), dtype=np.uint8)
    c[:, :] = (30, 60, 90)
    c[80:160, 100:180] = (200, 20, 20)
    c[0:8, 0:8] = (10 * (i + 1), 200, 50)
    return c


def padded(rows, step, fill):
    """Rows of bytes each padded to `step` bytes, as a driver's stride leaves them."""
    h = rows.shape[0]
    flat = rows.reshape(h, -1)
    out = np.full((h, step), fill, dtype=np.uint8)
    out[:, :flat.shape[1]] = flat
    return out.reshape(-1)


def quaternion_rx_ry(ax, ay):
    """Quaternion (x, y, z, w) of R = Rx(ax) Ry(ay)."""
    qx = (math.sin(ax / 2), 0.0, 0.0, math.cos(ax / 2))
    qy = (0.0, math.sin(ay / 2), 0.0, math.cos(ay / 2))
    x1, y1, z1, w1 = qx
    x2, y2, z2, w2 = qy
    return (
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    )


def write_bag(path, compression, modern):
    ts = get_typestore(Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(STREAM_INFO_MSG, 'realsense_msgs/msg/StreamInfo'))
    T = ts.types
    Time = T['builtin_interfaces/msg/Time']
    Header = T['std_msgs/msg/Header']
    version = '1' if modern else '0'

    writer = Writer(path)
    writer.set_compression(compression)
    # Several chunks, as a real recording has (rosbag's C++ writer closes one at 768 KiB).
    writer.chunk_threshold = 200_000
    conns = {}
    with writer:

        def write(topic, msgtype, time_ns, data):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], time_ns, data)

        def put(topic, msgtype, time_ns, msg):
            write(topic, msgtype, time_ns, bytes(ts.serialize_ros1(msg, msgtype)))

        def key_value(topic, key, value):
            put(topic, 'diagnostic_msgs/msg/KeyValue', 0,
                T['diagnostic_msgs/msg/KeyValue'](key=key, value=value))

        name = 'Intel RealSense D455' if modern else 'Intel RealSense D435'
        put('/file_version', 'std_msgs/msg/UInt32', 0,
            T['std_msgs/msg/UInt32'](data=4 if modern else 3))
        for key, value in [('Name', name), ('Serial Number', '123456789012'),
                           ('Firmware Version', '5.13.0.50'),
                           ('Product Id', '0B5C' if modern else '0B07'),
                           ('Product Line', 'D400')]:
            key_value('/device_0/info', key, value)
        key_value('/device_0/sensor_0/info', 'Name', 'Stereo Module')
        key_value('/device_0/sensor_1/info', 'Name', 'RGB Camera')

        color_encoding = 'rgb8' if modern else 'bgr8'
        for prefix, enc in [('/device_0/sensor_0/Depth_0', 'mono16'),
                            ('/device_0/sensor_1/Color_0', color_encoding)]:
            put(prefix + '/info', 'realsense_msgs/msg/StreamInfo', 0,
                T['realsense_msgs/msg/StreamInfo'](fps=FPS, encoding=enc, is_recommended=True))

        def camera_info(w, h, k, model, d):
            fx, fy, cx, cy = k
            return T['sensor_msgs/msg/CameraInfo'](
                header=Header(seq=0, stamp=Time(sec=0, nanosec=0), frame_id=''),
                height=h, width=w, distortion_model=model,
                D=np.array(d, dtype=np.float64),
                K=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64),
                R=np.zeros(9), P=np.zeros(12), binning_x=0, binning_y=0,
                roi=T['sensor_msgs/msg/RegionOfInterest'](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))

        put('/device_0/sensor_0/Depth_0/info/camera_info', 'sensor_msgs/msg/CameraInfo', 0,
            camera_info(DEPTH_W, DEPTH_H, DEPTH_K, 'Brown Conrady', [0.0] * 5))
        put('/device_0/sensor_1/Color_0/info/camera_info', 'sensor_msgs/msg/CameraInfo', 0,
            camera_info(COLOR_W, COLOR_H, COLOR_K,
                        'Inverse Brown Conrady' if modern else 'plumb_bob', COLOR_D))

        Vector3 = T['geometry_msgs/msg/Vector3']
        Quaternion = T['geometry_msgs/msg/Quaternion']
        Transform = T['geometry_msgs/msg/Transform']
        put('/device_0/sensor_0/Depth_0/tf/0', 'geometry_msgs/msg/Transform', 0,
            Transform(translation=Vector3(x=0.0, y=0.0, z=0.0),
                      rotation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)))
        qx, qy, qz, qw = quaternion_rx_ry(math.radians(0.2), math.radians(0.5))
        tx, ty, tz = TRANSLATION_M
        put('/device_0/sensor_1/Color_0/tf/0', 'geometry_msgs/msg/Transform', 0,
            Transform(translation=Vector3(x=tx, y=ty, z=tz),
                      rotation=Quaternion(x=qx, y=qy, z=qz, w=qw)))

        put('/device_0/sensor_0/option/Depth Units/value', 'std_msgs/msg/Float32', 0,
            T['std_msgs/msg/Float32'](data=DEPTH_UNITS_M))
        put('/device_0/sensor_0/option/Depth Units/description', 'std_msgs/msg/String', 0,
            T['std_msgs/msg/String'](data='Number of meters represented by a single depth unit'))

        def image(seq, stamp_ns, w, h, enc, step, data, depth_units):
            msg = T['sensor_msgs/msg/Image'](
                header=Header(seq=seq, stamp=Time(sec=stamp_ns // 10**9,
                                                  nanosec=stamp_ns % 10**9),
                              frame_id=version),
                height=h, width=w, encoding=enc, is_bigendian=0, step=step, data=data)
            raw = bytes(ts.serialize_ros1(msg, 'sensor_msgs/msg/Image'))
            # librealsense's Image serializer appends float32 depth_units when the header's
            # frame_id (its "version" field) is "1".
            return raw + struct.pack('<f', depth_units) if modern else raw

        # Frames in arrival order: depth i at 50 ms + i/30 s, colour i 25 ms after it.
        for i in range(DEPTH_FRAMES):
            period_ns = round(i * 1e9 / FPS)
            stamp = T0_NS + period_ns
            arrival = 50_000_000 + period_ns
            counts = depth_counts(i).astype('<u2').view(np.uint8).reshape(DEPTH_H, -1)
            data = padded(counts, DEPTH_STEP, 0xFF)
            write('/device_0/sensor_0/Depth_0/image/data', 'sensor_msgs/msg/Image', arrival,
                  image(1000 + i, stamp, DEPTH_W, DEPTH_H, 'mono16', DEPTH_STEP, data,
                        DEPTH_UNITS_M))
            key_value_msg = T['diagnostic_msgs/msg/KeyValue'](
                key='timestamp_domain', value='Global Time')
            put('/device_0/sensor_0/Depth_0/image/metadata', 'diagnostic_msgs/msg/KeyValue',
                arrival, key_value_msg)
            if i == MISSING_COLOR:
                continue
            rgb = color_rgb(i)
            pixels = rgb if modern else rgb[:, :, ::-1]
            data = padded(np.ascontiguousarray(pixels), COLOR_STEP, 0xEE)
            write('/device_0/sensor_1/Color_0/image/data', 'sensor_msgs/msg/Image',
                  arrival + 25_000_000,
                  image(500 + i, stamp + 4_000_000, COLOR_W, COLOR_H, color_encoding,
                        COLOR_STEP, data, 0.0))
            put('/device_0/sensor_1/Color_0/image/metadata', 'diagnostic_msgs/msg/KeyValue',
                arrival + 25_000_000, key_value_msg)


def main():
    out = Path(sys.argv[1] if len(sys.argv) > 1 else 'fixtures/recordings')
    out.mkdir(parents=True, exist_ok=True)
    write_bag(out / 'realsense_d455_lz4.bag', Writer.CompressionFormat.LZ4, modern=True)
    write_bag(out / 'realsense_d435_bz2.bag', Writer.CompressionFormat.BZ2, modern=False)
    for p in sorted(out.glob('realsense_*.bag')):
        print(p, p.stat().st_size, 'bytes')


if __name__ == '__main__':
    main()
