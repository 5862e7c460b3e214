use super::*;
use nalgebra::{Matrix3, Rotation3};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/recordings")
        .join(name)
}

const LZ4: &str = "realsense_d455_lz4.bag";
const BZ2: &str = "realsense_d435_bz2.bag";
/// The colour lens pipeline/make_realsense_bag.py writes (a D455's).
const COLOR_D: [f64; 5] = [-0.055, 0.068, -0.00074, 0.0007, -0.0216];
const T0: f64 = 1_700_000_000.25;

fn read_all(rec: &mut RealSenseBag) -> Vec<Result<RecordedFrame>> {
    std::iter::from_fn(|| rec.next_frame()).collect()
}

/// Both fixtures hold the same scene; see pipeline/make_realsense_bag.py.
fn check_fixture(name: &str, model: &str) {
    let mut rec = open(&fixture(name)).unwrap();
    let h = rec.header().clone();
    let k = h.depth.intrinsics;
    assert_eq!((k.width, k.height), (160, 120));
    assert_eq!((k.fx, k.fy, k.cx, k.cy), (140.0, 140.5, 79.6, 60.2));
    assert_eq!(h.depth.distortion, [0.0; 5]);
    assert!(h.depth.camera_from_world.is_none());
    // Depth Units 0.0001 m per count.
    assert!(
        (h.depth.depth_unit_mm - 0.1).abs() < 1e-12,
        "{}",
        h.depth.depth_unit_mm
    );
    assert_eq!(h.frames_hint, Some(5));

    let c = h.color.clone().expect("colour is its own camera");
    let ck = c.intrinsics;
    assert_eq!((ck.width, ck.height), (320, 240));
    assert_eq!((ck.fx, ck.fy, ck.cx, ck.cy), (305.5, 304.25, 159.3, 121.7));
    for (a, b) in c.distortion.iter().zip(COLOR_D) {
        assert!((a - b).abs() < 1e-15, "{:?}", c.distortion);
    }
    assert!(
        h.calibration_source.contains(model),
        "{}",
        h.calibration_source
    );
    // The extrinsic maps depth-camera points (mm) into the colour camera: 15 mm baseline.
    let m = c.camera_from_world.unwrap();
    let t = Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    assert!((t - Vector3::new(15.0, 0.2, -0.1)).norm() < 1e-9, "{t}");
    assert!((t.norm() - 15.001666574).abs() < 1e-6, "{}", t.norm());
    let want: Matrix3<f64> = *(Rotation3::from_axis_angle(&Vector3::x_axis(), 0.2f64.to_radians())
        * Rotation3::from_axis_angle(&Vector3::y_axis(), 0.5f64.to_radians()))
    .matrix();
    let got = m.fixed_view::<3, 3>(0, 0).into_owned();
    assert!((got - want).abs().max() < 1e-12, "{got} vs {want}");

    let frames = read_all(&mut rec);
    assert_eq!(frames.len(), 5);
    let frames: Vec<RecordedFrame> = frames.into_iter().map(|f| f.unwrap()).collect();
    assert_eq!(frames.iter().filter(|f| f.color.is_some()).count(), 4);
    for (i, f) in frames.iter().enumerate() {
        let t = T0 + i as f64 / 30.0;
        assert!(
            (f.depth_time_s - t).abs() < 1e-6,
            "frame {i}: {}",
            f.depth_time_s
        );
        let d = &f.depth;
        assert_eq!((d.width, d.height), (160, 120));
        // Within the unit (0.1 mm): the plane, the box, no reading, a sub-mm value.
        assert!((d.at(10, 10) - 1500.0).abs() < 0.05, "{}", d.at(10, 10));
        assert!((d.at(80, 60) - 1000.0).abs() < 0.05, "{}", d.at(80, 60));
        assert_eq!(d.at(2, 50), 0.0);
        assert!((d.at(150, 100) - 1234.5).abs() < 0.05, "{}", d.at(150, 100));
        // The box moves 4 px a frame (frames come in order); row padding skipped.
        let edge = 60 + 4 * i as u32;
        assert!((d.at(edge, 60) - 1000.0).abs() < 0.05);
        assert!((d.at(edge - 1, 60) - 1500.0).abs() < 0.05);
        assert!((d.at(159, 119) - 1500.0).abs() < 0.05);
        assert_eq!(d.valid_count(), 160 * 120 - 5 * 120);
        match (i, &f.color) {
            (3, None) => assert!(f.color_time_s.is_none()),
            (3, Some(_)) => panic!("depth frame 3 has no colour partner"),
            (_, None) => panic!("depth frame {i} lost its colour"),
            (_, Some(img)) => {
                assert_eq!(img.dimensions(), (320, 240));
                // The marker names the colour frame: its stamp (4 ms after depth's)
                // paired it, not its bag time (25 ms after, nearer the next depth frame).
                assert_eq!(img.get_pixel(2, 2).0, [10 * (i as u8 + 1), 200, 50]);
                assert_eq!(img.get_pixel(140, 120).0, [200, 20, 20]);
                assert_eq!(img.get_pixel(319, 239).0, [30, 60, 90]);
                let ct = f.color_time_s.unwrap();
                assert!((ct - (t + 0.004)).abs() < 1e-6, "{ct}");
            }
        }
    }
    assert!(rec.next_frame().is_none());
    let w = rec.warnings();
    assert!(
        w.iter()
            .any(|w| w.contains("1 depth frames have no colour")),
        "{w:?}"
    );
}

#[test]
fn lz4_fixture_reads_calibration_depth_and_paired_colour() {
    let rec = open(&fixture(LZ4)).unwrap();
    assert_eq!(rec.header().source, "Intel RealSense D455 .bag");
    assert!(rec.chunks.iter().all(|c| c.compression == Compression::Lz4));
    assert!(rec.chunks.len() > 1);
    check_fixture(LZ4, "Inverse Brown Conrady taken as OpenCV's");
}

#[test]
fn bz2_fixture_reads_the_same_scene() {
    let rec = open(&fixture(BZ2)).unwrap();
    assert_eq!(rec.header().source, "Intel RealSense D435 .bag");
    assert!(rec.chunks.iter().all(|c| c.compression == Compression::Bz2));
    check_fixture(BZ2, "librealsense");
}

#[test]
fn recording_open_reads_a_bag() {
    let rec = crate::io::recording::open(&fixture(LZ4), None).unwrap();
    assert_eq!(rec.header().frames_hint, Some(5));
    assert!(rec.header().source.contains("RealSense"));
}

#[test]
fn the_modified_brown_model_is_measured_against_opencv() {
    // A D455 colour lens at 640x480: the models differ by far less than a pixel.
    let k = Intrinsics {
        width: 640,
        height: 480,
        fx: 378.8,
        fy: 378.4,
        cx: 312.0,
        cy: 246.2,
    };
    let e = modified_brown_error_px(&[-0.055, 0.068, -0.00074, 0.0007, -0.0216], &k);
    assert!(e > 1e-4 && e < 0.02, "{e}");
    // Without tangential terms the two are one model.
    assert!(modified_brown_error_px(&[-0.055, 0.068, 0.0, 0.0, -0.0216], &k) < 1e-12);
    let info = |model: &str, d: Vec<f64>| CameraInfo {
        width: 640,
        height: 480,
        model: model.to_string(),
        d,
        k: [378.8, 0.0, 312.0, 0.0, 378.4, 246.2, 0.0, 0.0, 1.0],
    };
    let (d, note) =
        opencv_distortion(&info("Brown Conrady", vec![0.1, 0.0, 0.0, 0.0, 0.0]), &k).unwrap();
    assert_eq!((d[0], note), (0.1, None));
    let e = opencv_distortion(&info("Kannala Brandt4", vec![0.1, 0.0, 0.0, 0.0]), &k);
    assert!(e.unwrap_err().to_string().contains("Kannala Brandt4"));
    let (d, _) = opencv_distortion(&info("Kannala Brandt4", vec![0.0; 4]), &k).unwrap();
    assert_eq!(d, [0.0; 5]);
}

#[test]
fn yuyv_and_bgra_decode_to_rgb() {
    let data = [235, 128, 16, 128, 81, 90, 81, 240];
    let img = ImageMsg {
        width: 4,
        height: 1,
        encoding: "yuyv".into(),
        big_endian: false,
        step: 8,
        data: &data,
        depth_units: None,
    };
    let rgb = decode_color(&img).unwrap();
    assert_eq!(rgb.get_pixel(0, 0).0, [255, 255, 255]);
    assert_eq!(rgb.get_pixel(1, 0).0, [0, 0, 0]);
    // BT.601 red (Y 81, U 90, V 240) comes back red.
    let r = rgb.get_pixel(2, 0).0;
    assert!(r[0] > 250 && r[1] < 5 && r[2] < 5, "{r:?}");
    let data = [1, 2, 3, 4];
    let img = ImageMsg {
        width: 1,
        height: 1,
        encoding: "bgra8".into(),
        big_endian: false,
        step: 4,
        data: &data,
        depth_units: None,
    };
    assert_eq!(decode_color(&img).unwrap().get_pixel(0, 0).0, [3, 2, 1]);
}

#[test]
fn a_truncated_bag_is_an_error_naming_the_file() {
    let bytes = std::fs::read(fixture(LZ4)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.bag");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = format!("{:#}", open(&path).err().unwrap());
    assert!(e.contains("cut.bag") && e.contains("truncated"), "{e}");
    // Every cut, in a chunk, between records, inside the index: an error, never a panic.
    for n in (0..bytes.len())
        .step_by(61)
        .chain(bytes.len() - 40..bytes.len())
    {
        std::fs::write(&path, &bytes[..n]).unwrap();
        let e = format!("{:#}", open(&path).err().expect("a cut bag opened"));
        assert!(e.contains("cut.bag"), "{n}: {e}");
    }
}

#[test]
fn damaged_bytes_never_panic() {
    let bytes = std::fs::read(fixture(BZ2)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.bag");
    for at in (0..bytes.len()).step_by(37) {
        let mut b = bytes.clone();
        b[at] ^= 0x5A;
        std::fs::write(&path, &b).unwrap();
        if let Ok(mut rec) = open(&path) {
            for f in read_all(&mut rec) {
                if let Err(e) = f {
                    assert!(format!("{e:#}").contains("damaged.bag"));
                }
            }
        }
    }
}

// A minimal ROS1 bag writer (uncompressed chunk), for layouts the fixtures do not have.

fn field(name: &str, value: &[u8]) -> Vec<u8> {
    let mut f = ((name.len() + 1 + value.len()) as u32)
        .to_le_bytes()
        .to_vec();
    f.extend(name.as_bytes());
    f.push(b'=');
    f.extend(value);
    f
}

fn record(fields: &[Vec<u8>], data: &[u8]) -> Vec<u8> {
    let h = fields.concat();
    let mut r = (h.len() as u32).to_le_bytes().to_vec();
    r.extend(h);
    r.extend((data.len() as u32).to_le_bytes());
    r.extend(data);
    r
}

fn ros_str(s: &str) -> Vec<u8> {
    let mut v = (s.len() as u32).to_le_bytes().to_vec();
    v.extend(s.as_bytes());
    v
}

fn ros_header_bytes(stamp_ns: u64) -> Vec<u8> {
    let mut v = 0u32.to_le_bytes().to_vec();
    v.extend(((stamp_ns / 1_000_000_000) as u32).to_le_bytes());
    v.extend(((stamp_ns % 1_000_000_000) as u32).to_le_bytes());
    v.extend(ros_str("0"));
    v
}

fn image_msg(stamp_ns: u64, w: u32, h: u32, encoding: &str, pixels: &[u8]) -> Vec<u8> {
    let mut v = ros_header_bytes(stamp_ns);
    v.extend(h.to_le_bytes());
    v.extend(w.to_le_bytes());
    v.extend(ros_str(encoding));
    v.push(0);
    v.extend(((pixels.len() as u32) / h.max(1)).to_le_bytes());
    v.extend((pixels.len() as u32).to_le_bytes());
    v.extend(pixels);
    v
}

fn depth_msg(stamp_ns: u64, w: u32, h: u32, count: u16) -> Vec<u8> {
    let px: Vec<u8> = (0..w * h).flat_map(|_| count.to_le_bytes()).collect();
    image_msg(stamp_ns, w, h, "mono16", &px)
}

fn camera_info_msg(w: u32, h: u32, fx: f64, model: &str, d: &[f64]) -> Vec<u8> {
    let mut v = ros_header_bytes(0);
    v.extend(h.to_le_bytes());
    v.extend(w.to_le_bytes());
    v.extend(ros_str(model));
    v.extend((d.len() as u32).to_le_bytes());
    d.iter().for_each(|x| v.extend(x.to_le_bytes()));
    let k = [
        fx,
        0.0,
        w as f64 / 2.0,
        0.0,
        fx,
        h as f64 / 2.0,
        0.0,
        0.0,
        1.0,
    ];
    k.iter()
        .chain(&[0.0; 21])
        .for_each(|x| v.extend(x.to_le_bytes()));
    v.extend([0u8; 25]);
    v
}

fn transform_msg(t: [f64; 3]) -> Vec<u8> {
    t.iter()
        .chain(&[0.0, 0.0, 0.0, 1.0])
        .flat_map(|x| x.to_le_bytes())
        .collect()
}

#[derive(Default)]
struct Synth {
    conns: Vec<(String, String)>,
    msgs: Vec<(u32, u64, Vec<u8>)>,
}

impl Synth {
    fn put(&mut self, topic: &str, ty: &str, time_ns: u64, data: Vec<u8>) {
        let conn = match self.conns.iter().position(|c| c.0 == topic) {
            Some(i) => i,
            None => {
                self.conns.push((topic.to_string(), ty.to_string()));
                self.conns.len() - 1
            }
        } as u32;
        self.msgs.push((conn, time_ns, data));
    }

    fn conn_record(&self, i: usize) -> Vec<u8> {
        let (topic, ty) = &self.conns[i];
        let ch = [
            field("topic", topic.as_bytes()),
            field("type", ty.as_bytes()),
            field("md5sum", b"*"),
            field("message_definition", b""),
        ]
        .concat();
        record(
            &[
                field("op", &[OP_CONNECTION]),
                field("conn", &(i as u32).to_le_bytes()),
                field("topic", topic.as_bytes()),
            ],
            &ch,
        )
    }

    fn bytes(&self) -> Vec<u8> {
        let mut body = Vec::new();
        for i in 0..self.conns.len() {
            body.extend(self.conn_record(i));
        }
        for (conn, t, data) in &self.msgs {
            let time = ((t / 1_000_000_000) | ((t % 1_000_000_000) << 32)).to_le_bytes();
            body.extend(record(
                &[
                    field("op", &[OP_MESSAGE]),
                    field("conn", &conn.to_le_bytes()),
                    field("time", &time),
                ],
                data,
            ));
        }
        let chunk = record(
            &[
                field("op", &[OP_CHUNK]),
                field("compression", b"none"),
                field("size", &(body.len() as u32).to_le_bytes()),
            ],
            &body,
        );
        let bag_header = |index_pos: u64| {
            record(
                &[
                    field("op", &[OP_BAG_HEADER]),
                    field("index_pos", &index_pos.to_le_bytes()),
                    field("conn_count", &(self.conns.len() as u32).to_le_bytes()),
                    field("chunk_count", &1u32.to_le_bytes()),
                ],
                &[],
            )
        };
        let chunk_pos = (MAGIC.len() + bag_header(0).len()) as u64;
        let index_pos = chunk_pos + chunk.len() as u64;
        let mut out = MAGIC.to_vec();
        out.extend(bag_header(index_pos));
        out.extend(chunk);
        for i in 0..self.conns.len() {
            out.extend(self.conn_record(i));
        }
        out.extend(record(
            &[
                field("op", &[OP_CHUNK_INFO]),
                field("ver", &1u32.to_le_bytes()),
                field("chunk_pos", &chunk_pos.to_le_bytes()),
                field("start_time", &[0; 8]),
                field("end_time", &[0; 8]),
                field("count", &0u32.to_le_bytes()),
            ],
            &[],
        ));
        out
    }

    fn write(&self, dir: &Path, name: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, self.bytes()).unwrap();
        p
    }
}

const DEPTH: &str = "/device_0/sensor_0/Depth_0";
const COLOR: &str = "/device_0/sensor_1/Color_0";

/// Depth 8x6 at 1 mm, `n` frames at 30 fps, with its camera_info.
fn depth_bag(n: u64, info: Option<Vec<u8>>) -> Synth {
    let mut s = Synth::default();
    if let Some(info) = info {
        s.put(
            &format!("{DEPTH}/info/camera_info"),
            "sensor_msgs/CameraInfo",
            0,
            info,
        );
    }
    s.put(
        "/device_0/sensor_0/option/Depth Units/value",
        "std_msgs/Float32",
        0,
        0.001f32.to_le_bytes().to_vec(),
    );
    for i in 0..n {
        let t = 5_000_000_000 + i * 33_333_333;
        s.put(
            &format!("{DEPTH}/image/data"),
            "sensor_msgs/Image",
            t,
            depth_msg(t, 8, 6, 1000 + i as u16),
        );
    }
    s
}

#[test]
fn a_bag_without_depth_or_its_camera_info_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Synth::default();
    s.put(
        &format!("{COLOR}/image/data"),
        "sensor_msgs/Image",
        1,
        image_msg(1, 2, 2, "rgb8", &[0; 12]),
    );
    let e = format!(
        "{:#}",
        open(&s.write(dir.path(), "colour_only.bag")).err().unwrap()
    );
    assert!(
        e.contains("colour_only.bag") && e.contains("no depth stream"),
        "{e}"
    );
    assert!(e.contains("Color_0/image/data"), "{e}");

    let p = depth_bag(2, None).write(dir.path(), "no_info.bag");
    let e = format!("{:#}", open(&p).err().unwrap());
    assert!(
        e.contains("no_info.bag") && e.contains("no camera_info"),
        "{e}"
    );
}

#[test]
fn impossible_intrinsics_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let p = depth_bag(
        1,
        Some(camera_info_msg(8, 6, 0.0, "Brown Conrady", &[0.0; 5])),
    )
    .write(dir.path(), "fx0.bag");
    let e = format!("{:#}", open(&p).err().unwrap());
    assert!(e.contains("fx0.bag") && e.contains("fx 0"), "{e}");
    let p = depth_bag(
        1,
        Some(camera_info_msg(0, 6, 5.0, "Brown Conrady", &[0.0; 5])),
    )
    .write(dir.path(), "w0.bag");
    let e = format!("{:#}", open(&p).err().unwrap());
    assert!(e.contains("w0.bag") && e.contains("0x6"), "{e}");
}

#[test]
fn an_undecodable_frame_is_skipped_and_reading_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = depth_bag(3, Some(camera_info_msg(8, 6, 5.0, "None", &[])));
    // Frame 1's pixels are cut short of what its data length says.
    let image = s
        .conns
        .iter()
        .position(|c| c.0.ends_with("image/data"))
        .unwrap() as u32;
    let bad = s.msgs.iter_mut().filter(|m| m.0 == image).nth(1).unwrap();
    bad.2.truncate(bad.2.len() - 10);
    let mut rec = open(&s.write(dir.path(), "bad_frame.bag")).unwrap();
    assert_eq!(rec.header().depth.depth_unit_mm, 1.0);
    assert!(rec.header().color.is_none());
    let f = read_all(&mut rec);
    assert_eq!(f.len(), 3);
    assert_eq!(f[0].as_ref().unwrap().depth.at(3, 3), 1000.0);
    let e = format!("{:#}", f[1].as_ref().err().unwrap());
    assert!(
        e.contains("bad_frame.bag") && e.contains("depth frame 1"),
        "{e}"
    );
    assert_eq!(f[2].as_ref().unwrap().depth.at(3, 3), 1002.0);
}

#[test]
fn colour_through_the_depth_camera_is_registered() {
    let dir = tempfile::tempdir().unwrap();
    let info = camera_info_msg(8, 6, 5.0, "Brown Conrady", &[0.0; 5]);
    let mut s = depth_bag(2, Some(info.clone()));
    s.put(
        &format!("{COLOR}/info/camera_info"),
        "sensor_msgs/CameraInfo",
        0,
        info,
    );
    s.put(
        &format!("{DEPTH}/tf/0"),
        "geometry_msgs/Transform",
        0,
        transform_msg([0.0; 3]),
    );
    s.put(
        &format!("{COLOR}/tf/0"),
        "geometry_msgs/Transform",
        0,
        transform_msg([0.0; 3]),
    );
    for i in 0..2u64 {
        let t = 5_000_000_000 + i * 33_333_333 + 1_000_000;
        s.put(
            &format!("{COLOR}/image/data"),
            "sensor_msgs/Image",
            t,
            image_msg(t, 8, 6, "rgb8", &[7; 144]),
        );
    }
    let mut rec = open(&s.write(dir.path(), "registered.bag")).unwrap();
    assert!(rec.header().color.is_none());
    assert!(rec.header().calibration_source.contains("registered"));
    let f = read_all(&mut rec);
    assert!(f.iter().all(|f| f.as_ref().unwrap().color.is_some()));

    // A 20 mm baseline makes it a camera of its own.
    let mut s = depth_bag(
        1,
        Some(camera_info_msg(8, 6, 5.0, "Brown Conrady", &[0.0; 5])),
    );
    s.put(
        &format!("{COLOR}/info/camera_info"),
        "sensor_msgs/CameraInfo",
        0,
        camera_info_msg(8, 6, 5.0, "Brown Conrady", &[0.0; 5]),
    );
    s.put(
        &format!("{COLOR}/tf/0"),
        "geometry_msgs/Transform",
        0,
        transform_msg([0.02, 0.0, 0.0]),
    );
    s.put(
        &format!("{COLOR}/image/data"),
        "sensor_msgs/Image",
        5_000_000_000,
        image_msg(5_000_000_000, 8, 6, "rgb8", &[7; 144]),
    );
    let rec = open(&s.write(dir.path(), "apart.bag")).unwrap();
    let m = rec
        .header()
        .color
        .as_ref()
        .unwrap()
        .camera_from_world
        .unwrap();
    assert!((m[(0, 3)] - 20.0).abs() < 1e-9, "{m}");
}

#[test]
fn stamps_on_different_clocks_fall_back_to_bag_time() {
    let dir = tempfile::tempdir().unwrap();
    let info = camera_info_msg(8, 6, 5.0, "None", &[]);
    let mut s = depth_bag(2, Some(info.clone()));
    s.put(
        &format!("{COLOR}/info/camera_info"),
        "sensor_msgs/CameraInfo",
        0,
        camera_info_msg(4, 2, 3.0, "None", &[]),
    );
    for i in 0..2u64 {
        // The colour stamps are on a clock 1000 s away; the bag times are 2 ms apart.
        let t = 5_000_000_000 + i * 33_333_333 + 2_000_000;
        s.put(
            &format!("{COLOR}/image/data"),
            "sensor_msgs/Image",
            t,
            image_msg(t + 1_000_000_000_000, 4, 2, "rgb8", &[9; 24]),
        );
    }
    let mut rec = open(&s.write(dir.path(), "clocks.bag")).unwrap();
    assert!(
        rec.warnings()
            .iter()
            .any(|w| w.contains("different clocks"))
    );
    let f = read_all(&mut rec);
    assert!(f.iter().all(|f| f.as_ref().unwrap().color.is_some()));
}
