#!/usr/bin/env python3
"""Makes fixtures/recordings/k4a_nfov_binned_720p.mkv: a small recording in the layout the Azure
Kinect Sensor SDK's recorder (k4arecorder, k4a_record_*) writes, for the tests of
src/io/k4a_mkv/.

Microsoft's recorder needs the device, so the file is made by the Matroska ecosystem's own writers
instead: ffmpeg wraps the frames in AVI (which carries a BITMAPINFOHEADER, the codec private data
of a `V_MS/VFW/FOURCC` track), mkvmerge muxes them as k4arecorder does (track names, FourCCs,
microsecond timestamps, default duration, the calibration.json attachment), and mkvpropedit sets
fixed UIDs and the K4A_* tags (one tag per name, targeted at its track or attachment, as
k4arecorder writes them). Only the Python standard library is used.

Rerun (from the repository root; needs Debian's ffmpeg and mkvtoolnix):

    apt-get install -y ffmpeg mkvtoolnix
    python3 pipeline/make_k4a_mkv.py            # writes fixtures/recordings/k4a_nfov_binned_720p.mkv
    python3 pipeline/make_k4a_mkv.py OUT.mkv    # or anywhere else

The output is the same byte for byte on every run with the same tool versions (fixed UIDs, no
date). The tests assert the values written below: if you change one, change them too.

What the recording holds (depth mode NFOV_2X2BINNED, colour MJPG_720P, 30 fps, depth delay 20 ms):

- COLOR (track 1): MJPG 1280x720, 3 frames at 0, 33.333, 100 ms (the third capture's colour frame
  is missing, as when the device drops one). Grey (90, 90, 90) with a blue (30, 60, 200) patch at
  x 48..208, y 48..176 in every frame and a red (200, 30, 40) patch 160x128 at y 304..432 whose left
  edge is x = 208 + 288 k for the k-th capture (k = 0, 1, 3), so a test can tell which capture a
  colour frame belongs to.
- DEPTH (track 2): b16g (16-bit big-endian, mm) 320x288, 4 frames at 20, 53.333, 86.667, 120 ms
  (depth runs 20 ms behind colour: K4A_DEPTH_DELAY_NS = 20000000). A plane at 1500 mm, a box at
  1000 mm over x 120+8i..200+8i, y 100..180 in frame i, no reading (0) in columns 0..9.
- IR (track 3): b16g 320x288 at the depth frames' times, 400 + (x mod 50) + 100 i, so a reader that
  took IR for depth would be caught.
- calibration.json (application/octet-stream): an Azure Kinect factory calibration (D0 depth
  1024x1024 and PV0 colour 4096x3072, Brown-Conrady 14-parameter model, Rt in metres, colour 32 mm
  beside depth and tilted 5.5 degrees, IMU entries), values of our own modelled on real devices.
- Tags: K4A_START_OFFSET_NS = 411277000 (the device time of the first block, so block timestamps
  count from 0), K4A_DEPTH_MODE, K4A_COLOR_MODE, K4A_IR_MODE, K4A_*_TRACK (track UIDs),
  K4A_CALIBRATION_FILE, firmware versions, serial number, K4A_WIRED_SYNC_MODE.

How it differs from a k4arecorder file: no IMU track (k4arecorder --imu OFF writes none either);
WritingApp/MuxingApp name mkvtoolnix, not k4arecord/libmatroska-1.4.9; the depth and IR
BITMAPINFOHEADER have a negative biHeight (ffmpeg's top-down DIB; k4arecorder writes it positive)
and the colour one a non-zero biSizeImage; mkvmerge lays out clusters and cues its own way
(k4arecorder writes short clusters and a cue per cluster) and adds its own Void elements.
"""

import json
import math
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "fixtures" / "recordings" / "k4a_nfov_binned_720p.mkv"

DEPTH_W, DEPTH_H = 320, 288
COLOR_W, COLOR_H = 1280, 720
START_OFFSET_NS = 411_277_000
DEPTH_DELAY_NS = 20_000_000
COLOR_TIMES_MS = ["0", "33.333", "100"]
COLOR_CAPTURES = [0, 1, 3]
DEPTH_TIMES_MS = ["20", "53.333", "86.667", "120"]

UID_COLOR = 578352916047113729
UID_DEPTH = 396851720417552873
UID_IR = 1040297261958836431
UID_CALIBRATION = 714354825252198241
SEGMENT_UID = "4b3441564154415246495854555245ab"


def depth_frame(i):
    rows = []
    for y in range(DEPTH_H):
        row = []
        for x in range(DEPTH_W):
            if x < 10:
                d = 0
            elif 120 + 8 * i <= x < 200 + 8 * i and 100 <= y < 180:
                d = 1000
            else:
                d = 1500
            row.append(d)
        rows.append(struct.pack(">%dH" % DEPTH_W, *row))
    return b"".join(rows)


def ir_frame(i):
    row = struct.pack(">%dH" % DEPTH_W, *[400 + (x % 50) + 100 * i for x in range(DEPTH_W)])
    return row * DEPTH_H


def color_frame(k):
    grey, blue, red = bytes((90, 90, 90)), bytes((30, 60, 200)), bytes((200, 30, 40))
    red_x0 = 208 + 288 * k
    out = bytearray()
    for y in range(COLOR_H):
        for x in range(COLOR_W):
            if 48 <= x < 208 and 48 <= y < 176:
                out += blue
            elif red_x0 <= x < red_x0 + 160 and 304 <= y < 432:
                out += red
            else:
                out += grey
    return bytes(out)


def rotation(ax, ay, az):
    """Rz(az) Ry(ay) Rx(ax), row-major, as the Rt.Rotation of calibration.json."""
    cx, sx, cy, sy, cz, sz = (math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay),
                              math.cos(az), math.sin(az))
    rx = [[1, 0, 0], [0, cx, -sx], [0, sx, cx]]
    ry = [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]
    rz = [[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]

    def mul(a, b):
        return [[sum(a[r][k] * b[k][c] for k in range(3)) for c in range(3)] for r in range(3)]

    m = mul(rz, mul(ry, rx))
    return [m[r][c] for r in range(3) for c in range(3)]


def calibration_json():
    identity = {"Rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "Translation": [0, 0, 0]}
    depth = {
        "Intrinsics": {
            "ModelParameterCount": 14,
            # cx cy fx fy (normalised to the sensor, 0 at the top-left pixel's corner),
            # k1..k6, codx cody, p2 p1: the SDK's k4a_calibration_intrinsic_parameters_t order.
            "ModelParameters": [0.50856, 0.51202, 0.49281, 0.49296, 0.5312, -0.0341, -0.0019,
                                0.8736, 0.0699, -0.0117, 0, 0, -6.9e-05, 2.4e-05],
            "ModelType": "CALIBRATION_LensDistortionModelBrownConrady",
        },
        "Location": "CALIBRATION_CameraLocationD0",
        "Purpose": "CALIBRATION_CameraPurposeDepth",
        "MetricRadius": 1.74,
        "Rt": identity,
        "SensorHeight": 1024,
        "SensorWidth": 1024,
        "Shutter": "CALIBRATION_ShutterTypeUndefined",
        "ThermalAdjustmentParams": {"Params": [0] * 12},
    }
    color = {
        "Intrinsics": {
            "ModelParameterCount": 14,
            "ModelParameters": [0.49972, 0.50553, 0.47811, 0.63748, 0.3412, -2.4611, 1.4213,
                                0.2207, -2.2821, 1.3475, 0, 0, -0.000131, -0.000158],
            "ModelType": "CALIBRATION_LensDistortionModelBrownConrady",
        },
        "Location": "CALIBRATION_CameraLocationPV0",
        "Purpose": "CALIBRATION_CameraPurposePhotoVideo",
        "MetricRadius": 0,
        "Rt": {
            # Maps depth-camera points (m) into the colour camera: the colour camera sits 32 mm
            # beside depth, and depth is tilted 5.5 degrees down from it, as on the device.
            "Rotation": rotation(math.radians(-5.5), math.radians(0.03), math.radians(-0.06)),
            "Translation": [-0.0320115, -0.0021347, 0.0039162],
        },
        "SensorHeight": 3072,
        "SensorWidth": 4096,
        "Shutter": "CALIBRATION_ShutterTypeUndefined",
        "ThermalAdjustmentParams": {"Params": [0] * 12},
    }

    def imu(sensor, rt, noise, bias):
        return {
            "BiasTemperatureModel": [bias[0], 0, 0, 0, bias[1], 0, 0, 0, bias[2], 0, 0, 0],
            "BiasUncertainty": [0.0001, 0.0001, 0.0001],
            "Id": "CALIBRATION_InertialSensorId_LSM6DSM",
            "MixingMatrixTemperatureModel": [1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
                                             0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0,
                                             0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0],
            "ModelTypeMask": 16 if sensor == "Gyro" else 56,
            "Noise": [noise, noise, noise, 0, 0, 0],
            "Rt": rt,
            "SecondOrderScaling": [0] * 9,
            "SensorType": "CALIBRATION_InertialSensorType_" + sensor,
            "TemperatureBounds": [5, 60],
            "TemperatureC": 0,
        }

    imu_rotation = rotation(math.radians(-96.3), math.radians(0.1), math.radians(-90.1))
    doc = {
        "CalibrationInformation": {
            "Cameras": [depth, color],
            "InertialSensors": [
                imu("Gyro", {"Rotation": imu_rotation, "Translation": [0, 0, 0]}, 0.00095,
                    [-0.0004, 0.0066, 0.0012]),
                imu("Accelerometer",
                    {"Rotation": imu_rotation, "Translation": [-0.0509, 0.0035, 0.0013]},
                    0.0107, [0.141, 0.0054, -0.429]),
            ],
            "Metadata": {
                "SerialId": "000123456789",
                "FactoryCalDate": "1/2/2020 10:00:00 AM GMT",
                "Version": {"Major": 1, "Minor": 2},
                "DeviceName": "AzureKinect-PV",
                "Notes": "PV0_max_radius_invalid",
            },
        }
    }
    # The device stores the JSON on one line, as the recorder attaches it.
    return json.dumps(doc, separators=(",", ":")).encode()


def tags_xml():
    def tag(name, value, target=""):
        return (f"  <Tag>\n    <Targets>{target}</Targets>\n"
                f"    <Simple><Name>{name}</Name><String>{value}</String></Simple>\n  </Tag>\n")

    def track(uid):
        return f"<TrackUID>{uid}</TrackUID>"

    body = "".join([
        tag("K4A_COLOR_TRACK", UID_COLOR, track(UID_COLOR)),
        tag("K4A_COLOR_MODE", "MJPG_720P", track(UID_COLOR)),
        tag("K4A_DEPTH_TRACK", UID_DEPTH, track(UID_DEPTH)),
        tag("K4A_DEPTH_MODE", "NFOV_2X2BINNED", track(UID_DEPTH)),
        tag("K4A_IR_TRACK", UID_IR, track(UID_IR)),
        tag("K4A_IR_MODE", "ACTIVE", track(UID_IR)),
        tag("K4A_DEPTH_DELAY_NS", DEPTH_DELAY_NS),
        tag("K4A_WIRED_SYNC_MODE", "STANDALONE"),
        tag("K4A_COLOR_FIRMWARE_VERSION", "1.6.110"),
        tag("K4A_DEPTH_FIRMWARE_VERSION", "1.6.79"),
        tag("K4A_DEVICE_SERIAL_NUMBER", "000123456789"),
        tag("K4A_CALIBRATION_FILE", "calibration.json",
            f"<AttachmentUID>{UID_CALIBRATION}</AttachmentUID>"),
        tag("K4A_START_OFFSET_NS", START_OFFSET_NS),
    ])
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<!DOCTYPE Tags SYSTEM "matroskatags.dtd">\n<Tags>\n' + body + "</Tags>\n")


def run(*args):
    subprocess.run([str(a) for a in args], check=True)


def main():
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_OUT
    for tool in ("ffmpeg", "mkvmerge", "mkvpropedit"):
        if shutil.which(tool) is None:
            sys.exit(f"{tool} not found: apt-get install -y ffmpeg mkvtoolnix")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        (t / "depth.raw").write_bytes(b"".join(depth_frame(i) for i in range(4)))
        (t / "ir.raw").write_bytes(b"".join(ir_frame(i) for i in range(4)))
        (t / "color.raw").write_bytes(b"".join(color_frame(k) for k in COLOR_CAPTURES))
        (t / "calibration.json").write_bytes(calibration_json())
        (t / "tags.xml").write_text(tags_xml())
        for name, times in (("color", COLOR_TIMES_MS), ("depth", DEPTH_TIMES_MS)):
            (t / f"{name}_ts.txt").write_text("# timestamp format v2\n" + "\n".join(times) + "\n")

        ff = ["ffmpeg", "-v", "error", "-y", "-f", "rawvideo"]
        # ffmpeg's AVI muxer refuses 16-bit grey rawvideo, so the big-endian words go in as
        # yuyv422 (also 2 bytes a pixel, copied as they are); mkvmerge then sets the FourCC.
        for name in ("depth", "ir"):
            run(*ff, "-pix_fmt", "yuyv422", "-s", f"{DEPTH_W}x{DEPTH_H}", "-r", "30",
                "-i", t / f"{name}.raw", "-c:v", "rawvideo", "-pix_fmt", "yuyv422",
                t / f"{name}.avi")
        # The device's MJPEG is 4:2:2; a coarse quantiser keeps the fixture small.
        run(*ff, "-pix_fmt", "rgb24", "-s", f"{COLOR_W}x{COLOR_H}", "-r", "30",
            "-i", t / "color.raw", "-c:v", "mjpeg", "-pix_fmt", "yuvj422p", "-q:v", "12",
            "-vtag", "MJPG", t / "color.avi")

        def track(name, fourcc, ts):
            return ["--track-name", f"0:{name}", "--language", "0:eng", "--fourcc",
                    f"0:{fourcc}", "--default-duration", "0:33333333ns",
                    "--timestamps", f"0:{ts}"]

        tmp_out = t / "out.mkv"
        run("mkvmerge", "-q", "-o", tmp_out, "--no-date", "--segment-uid", SEGMENT_UID,
            "--title", "Azure Kinect", "--timestamp-scale", "1000",
            "--disable-track-statistics-tags",
            *track("COLOR", "MJPG", t / "color_ts.txt"), t / "color.avi",
            *track("DEPTH", "b16g", t / "depth_ts.txt"), t / "depth.avi",
            *track("IR", "b16g", t / "depth_ts.txt"), t / "ir.avi",
            "--attachment-name", "calibration.json",
            "--attachment-mime-type", "application/octet-stream",
            "--attach-file", t / "calibration.json")
        run("mkvpropedit", "-q", tmp_out,
            "--edit", "track:1", "--set", f"track-uid={UID_COLOR}",
            "--edit", "track:2", "--set", f"track-uid={UID_DEPTH}",
            "--edit", "track:3", "--set", f"track-uid={UID_IR}",
            "--attachment-uid", str(UID_CALIBRATION), "--update-attachment", "1",
            "--tags", f"all:{t / 'tags.xml'}")
        shutil.copyfile(tmp_out, out)
    print(f"wrote {out} ({out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
