use super::*;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/recordings")
        .join(name)
}

const JPEG: &str = "openni2_dummy_jpeg.oni";
const RGB: &str = "openni2_dummy_rgb.oni";

fn read_all(rec: &mut OniRecording) -> Vec<Result<RecordedFrame>> {
    std::iter::from_fn(|| rec.next_frame()).collect()
}

/// A 16z encoder of our own, using every kind of code the format has (steps packed two to a
/// byte, runs, one-byte and full values), for the round trips.
fn encode_16z(values: &[u16]) -> Vec<u8> {
    let mut out = values[0].to_le_bytes().to_vec();
    let (mut last, mut pending, mut run) = (values[0], None::<u8>, 0u8);
    let flush = |out: &mut Vec<u8>, run: &mut u8| {
        if *run > 0 {
            out.push(0xE0 + *run);
            *run = 0;
        }
    };
    for &v in &values[1..] {
        let d = last as i32 - v as i32;
        if d.abs() <= 6 {
            let nibble = (d + 6) as u8;
            match pending.take() {
                None => pending = Some(nibble),
                Some(hi) => {
                    let byte = hi << 4 | nibble;
                    if byte == 0x66 {
                        run += 1;
                        if run == 15 {
                            flush(&mut out, &mut run);
                        }
                    } else {
                        flush(&mut out, &mut run);
                        out.push(byte);
                    }
                }
            }
        } else {
            flush(&mut out, &mut run);
            out.push(pending.take().map_or(0xFF, |hi| hi << 4 | 0x0F));
            if d.abs() <= 63 {
                out.push((d + 192) as u8);
            } else {
                assert!(v < 0x8000, "a full value needs its top bit clear");
                out.extend(v.to_be_bytes());
            }
        }
        last = v;
    }
    flush(&mut out, &mut run);
    if let Some(hi) = pending {
        out.push(hi << 4 | 0x0D);
    }
    out
}

/// Depth-like values: flat runs, ramps, small noise and jumps, from a fixed seed.
fn depth_like(n: usize, seed: u64) -> Vec<u16> {
    let mut s = seed;
    let mut next = || {
        s = s
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (s >> 33) as u32
    };
    let mut v = 1000u16;
    (0..n)
        .map(|_| {
            let r = next() % 100;
            v = match r {
                0..=39 => v,
                40..=79 => v.saturating_add((next() % 13) as u16).saturating_sub(6),
                80..=89 => v.saturating_add((next() % 120) as u16).saturating_sub(60),
                90..=94 => 0,
                _ => (next() % 0x7FFF) as u16,
            }
            .min(0x7FFF);
            v
        })
        .collect()
}

#[test]
fn sixteen_z_round_trips_every_kind_of_code() {
    for seed in 0..20 {
        let values = depth_like(1 + seed as usize * 37, seed);
        let code = encode_16z(&values);
        assert_eq!(decode_16z(&code, values.len(), None).unwrap(), values);
        // 16zT: the same code over indices into the sorted distinct values.
        let mut table = values.clone();
        table.sort_unstable();
        table.dedup();
        let idx: Vec<u16> = values
            .iter()
            .map(|v| table.binary_search(v).unwrap() as u16)
            .collect();
        let mut data = (table.len() as u16).to_le_bytes().to_vec();
        table.iter().for_each(|t| data.extend(t.to_le_bytes()));
        data.extend(encode_16z(&idx));
        let f = FrameRef {
            record_pos: 0,
            payload_pos: 0,
            payload_len: data.len() as u64,
            time_us: Some(0),
            width: values.len() as u32,
            height: 1,
            format: PixelFormat::Depth1Mm,
            codec: Codec::Z16Table,
        };
        assert_eq!(decode_depth_values(&f, &data).unwrap(), values);
    }
    // Long flat stretches are runs of 15 pairs at most per byte.
    let flat = vec![700u16; 1001];
    let code = encode_16z(&flat);
    assert!(code.len() < 40, "{}", code.len());
    assert_eq!(decode_16z(&code, 1001, None).unwrap(), flat);
}

#[test]
fn damaged_16z_is_refused_not_panicked_on() {
    let values = depth_like(200, 7);
    let code = encode_16z(&values);
    let e = decode_16z(&code, 199, None).unwrap_err().to_string();
    assert!(e.contains("more than its 199 pixels"), "{e}");
    let e = decode_16z(&code, 201, None).unwrap_err().to_string();
    assert!(e.contains("200 of its 201 pixels"), "{e}");
    let e = decode_16z(&[0, 0, 0xFF], 2, None).unwrap_err().to_string();
    assert!(e.contains("stops inside a value"), "{e}");
    let e = decode_16z(&[5, 0], 1, Some(&[1, 2]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("entry 5 of a 2-entry value table"), "{e}");
    // Whatever the bytes, an answer and never a panic.
    let mut s = 1u64;
    for n in 0..3000usize {
        let bytes: Vec<u8> = (0..n % 64)
            .map(|_| {
                s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                (s >> 56) as u8
            })
            .collect();
        let _ = decode_16z(&bytes, n % 50, None);
        let _ = decode_16z(&bytes, n % 50, Some(&[0, 1, 2]));
        for codec in [Codec::Z16Table, Codec::Uncompressed, Codec::Z16] {
            let f = FrameRef {
                record_pos: 0,
                payload_pos: 0,
                payload_len: bytes.len() as u64,
                time_us: None,
                width: (n % 7) as u32 + 1,
                height: 3,
                format: PixelFormat::Depth1Mm,
                codec,
            };
            let _ = decode_depth_values(&f, &bytes);
        }
    }
}

/// Writes `.oni` files record by record, as OpenNI lays them out.
struct Writer {
    old32: bool,
    out: Vec<u8>,
}

impl Writer {
    fn new(version: (u8, u8, u16, u32)) -> Writer {
        let mut out = MAGIC.to_vec();
        out.extend([version.0, version.1]);
        out.extend(version.2.to_le_bytes());
        out.extend(version.3.to_le_bytes());
        out.extend(u64::MAX.to_le_bytes());
        out.extend(2u32.to_le_bytes());
        Writer {
            old32: version < FIRST_64BIT,
            out,
        }
    }

    fn record(&mut self, kind: u32, node: u32, fields: &[u8], payload: &[u8]) -> &mut Self {
        let header = if self.old32 { 24 } else { 28 };
        self.out.extend(RECORD_MAGIC.to_le_bytes());
        self.out.extend(kind.to_le_bytes());
        self.out.extend(node.to_le_bytes());
        self.out
            .extend(((header + fields.len()) as u32).to_le_bytes());
        self.out.extend((payload.len() as u32).to_le_bytes());
        if self.old32 {
            self.out.extend(0u32.to_le_bytes());
        } else {
            self.out.extend(0u64.to_le_bytes());
        }
        self.out.extend(fields);
        self.out.extend(payload);
        self
    }

    fn string(s: &str) -> Vec<u8> {
        let mut b = ((s.len() + 1) as u32).to_le_bytes().to_vec();
        b.extend(s.as_bytes());
        b.push(0);
        b
    }

    fn node(
        &mut self,
        kind: u32,
        id: u32,
        name: &str,
        node_type: u32,
        codec: &[u8; 4],
    ) -> &mut Self {
        let mut f = Self::string(name);
        f.extend(node_type.to_le_bytes());
        f.extend(codec);
        if kind != REC_NODE_ADDED_1_0_0_4 {
            f.extend(0u32.to_le_bytes());
            f.extend([0u8; 16]);
        }
        if kind == REC_NODE_ADDED {
            f.extend(if self.old32 {
                vec![0u8; 4]
            } else {
                vec![0u8; 8]
            });
        }
        self.record(kind, id, &f, &[])
    }

    fn prop(&mut self, kind: u32, id: u32, name: &str, data: &[u8]) -> &mut Self {
        let mut f = Self::string(name);
        f.extend((data.len() as u32).to_le_bytes());
        f.extend(data);
        self.record(kind, id, &f, &[])
    }

    fn mode(&mut self, id: u32, w: u32, h: u32, fps: u32) -> &mut Self {
        let data: Vec<u8> = [w, h, fps].iter().flat_map(|v| v.to_le_bytes()).collect();
        self.prop(REC_GENERAL_PROPERTY, id, "xnMapOutputMode", &data)
    }

    fn frame(&mut self, id: u32, time_us: u64, number: u32, payload: &[u8]) -> &mut Self {
        let mut f = time_us.to_le_bytes().to_vec();
        f.extend(number.to_le_bytes());
        self.record(REC_NEW_DATA, id, &f, payload)
    }

    fn end(&mut self) -> &mut Self {
        self.record(REC_END, 0, &[], &[])
    }

    fn save(&self, dir: &Path, name: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, &self.out).unwrap();
        p
    }
}

const W: u32 = 64;
const H: u32 = 48;

/// A recording with a field of view, 100 um depth in 16zP and UYVY colour.
fn synthetic(color_codec: &[u8; 4]) -> (Writer, Vec<Vec<u16>>) {
    let mut w = Writer::new((1, 0, 1, 0));
    w.node(REC_NODE_ADDED, 1, "Depth", NODE_DEPTH, b"16zP")
        .mode(1, W, H, 30)
        .prop(REC_INT_PROPERTY, 1, "oniPixelFormat", &101u64.to_le_bytes())
        .prop(
            REC_GENERAL_PROPERTY,
            1,
            "xnFOV",
            &[1.0f64.to_le_bytes(), 0.8f64.to_le_bytes()].concat(),
        )
        .node(REC_NODE_ADDED, 2, "Image", NODE_IMAGE, color_codec)
        .mode(2, W, H, 30)
        .prop(REC_INT_PROPERTY, 2, "xnPixelFormat", &2u64.to_le_bytes())
        .record(REC_NODE_STATE_READY, 1, &[], &[])
        .record(REC_NODE_DATA_BEGIN, 1, &[0u8; 12], &[]);
    let frames: Vec<Vec<u16>> = (0..3)
        .map(|i| depth_like((W * H) as usize, 100 + i))
        .collect();
    // UYVY mid-grey with a brighter left half.
    let uyvy: Vec<u8> = (0..W * H / 2)
        .flat_map(|i| {
            let y = if (i % (W / 2)) < W / 4 { 200 } else { 128 };
            [128, y, 128, y]
        })
        .collect();
    w.frame(1, 0, 1, &encode_16z(&frames[0]))
        .frame(2, 1_000, 1, &uyvy)
        .frame(1, 33_333, 2, &encode_16z(&frames[1]))
        .frame(2, 34_333, 2, &uyvy)
        .frame(1, 66_667, 3, &encode_16z(&frames[2]))
        .record(REC_NODE_REMOVED, 2, &[], &[])
        .record(REC_SEEK_TABLE, 1, &[], &[0u8; 80])
        .end();
    (w, frames)
}

#[test]
fn a_recording_with_a_field_of_view_gives_its_pinhole_and_its_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (w, frames) = synthetic(b"NONE");
    let mut rec = open(&w.save(dir.path(), "fov.oni")).unwrap();
    let h = rec.header().clone();
    let k = h.depth.intrinsics;
    assert_eq!((k.width, k.height), (W, H));
    assert!((k.fx - 32.0 / 0.5f64.tan()).abs() < 1e-9, "{k:?}");
    assert!((k.fy - 24.0 / 0.4f64.tan()).abs() < 1e-9, "{k:?}");
    assert_eq!((k.cx, k.cy), (31.5, 23.5));
    assert_eq!(h.depth.depth_unit_mm, 0.1);
    assert!(h.color.is_none(), "same size: seen from the depth camera");
    assert_eq!(h.frames_hint, Some(3));
    assert!(
        h.calibration_source.contains("xnFOV: 57.30 x 45.84"),
        "{}",
        h.calibration_source
    );
    assert!(
        h.source.contains("16zP") && h.source.contains("YUV422 (NONE)"),
        "{}",
        h.source
    );
    let got = read_all(&mut rec);
    assert_eq!(got.len(), 3);
    for (i, f) in got.iter().enumerate() {
        let f = f.as_ref().unwrap();
        let want: Vec<f32> = frames[i].iter().map(|&v| v as f32 * 0.1).collect();
        assert_eq!(f.depth.mm, want, "frame {i}");
        assert!((f.depth_time_s - [0.0, 0.033333, 0.066667][i]).abs() < 1e-9);
    }
    // Colour 1 ms after depth pairs; the third depth frame has none within half a period.
    let c = got[1].as_ref().unwrap();
    assert_eq!(c.color_time_s, Some(0.034333));
    let img = c.color.as_ref().unwrap();
    assert_eq!(img.get_pixel(0, 0).0, [214, 214, 214]);
    assert_eq!(img.get_pixel(W - 1, 0).0, [130, 130, 130]);
    assert!(got[2].as_ref().unwrap().color.is_none());
    assert!(rec.warnings().is_empty(), "{:?}", rec.warnings());
}

#[test]
fn old_32_bit_records_and_zero_plane_values_give_primesenses_camera() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = Writer::new((1, 0, 0, 5));
    let depth: Vec<u16> = (0..640 * 480).map(|i| (i % 5000) as u16).collect();
    let raw: Vec<u8> = depth.iter().flat_map(|v| v.to_le_bytes()).collect();
    w.node(REC_NODE_ADDED_1_0_0_5, 1, "Depth1", NODE_DEPTH, b"NONE")
        .mode(1, 640, 480, 30)
        .prop(REC_INT_PROPERTY, 1, "ZPD", &120u64.to_le_bytes())
        .prop(REC_REAL_PROPERTY, 1, "ZPPS", &0.1042f64.to_le_bytes())
        .frame(1, 5, 1, &raw)
        .end();
    let mut rec = open(&w.save(dir.path(), "old.oni")).unwrap();
    let k = rec.header().depth.intrinsics;
    // PrimeSense's VGA focal length: ZPD / (2 ZPPS).
    assert!((k.fx - 120.0 / 0.2084).abs() < 1e-6, "{k:?}");
    assert!((k.fy - 120.0 / 0.2084).abs() < 1e-6, "{k:?}");
    assert!(rec.header().calibration_source.contains("ZPD 120 mm"));
    let f = rec.next_frame().unwrap().unwrap();
    assert_eq!(f.depth.mm[4999], 4999.0);
    assert_eq!(f.depth_time_s, 5e-6);
    assert!(rec.next_frame().is_none());
}

#[test]
fn codecs_it_does_not_decode_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = Writer::new((1, 0, 1, 0));
    w.node(REC_NODE_ADDED, 1, "Depth", NODE_DEPTH, b"Im8z")
        .mode(1, W, H, 30)
        .end();
    let e = open(&w.save(dir.path(), "im8z.oni"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("im8z.oni") && e.contains("codec Im8z"), "{e}");
    // A colour stream in one is left out with a warning; depth still reads.
    let (w, _) = synthetic(b"XYZW");
    let mut rec = open(&w.save(dir.path(), "xyzw.oni")).unwrap();
    assert!(
        rec.header().source.contains("no colour"),
        "{}",
        rec.header().source
    );
    assert!(
        rec.warnings()[0].contains("codec XYZW"),
        "{:?}",
        rec.warnings()
    );
    assert!(
        read_all(&mut rec)
            .iter()
            .all(|f| f.as_ref().unwrap().color.is_none())
    );
}

#[test]
fn the_recorders_own_file_opens_with_the_nominal_camera() {
    let mut rec = open(&fixture(RGB)).unwrap();
    let h = rec.header().clone();
    let k = h.depth.intrinsics;
    assert_eq!((k.width, k.height), (320, 240));
    assert!(
        (k.fx - 160.0 / 29f64.to_radians().tan()).abs() < 1e-9,
        "{k:?}"
    );
    assert_eq!(h.depth.depth_unit_mm, 1.0);
    assert!(
        h.calibration_source.contains("nominal 58 x 45"),
        "{}",
        h.calibration_source
    );
    assert!(
        h.source.contains(
            "depth 'Depth' 320x240 at 30 fps (16zT), colour 'Image' 320x240 RGB888 (NONE)"
        ),
        "{}",
        h.source
    );
    let got = read_all(&mut rec);
    assert_eq!(Some(got.len()), h.frames_hint);
    assert!(got.iter().all(|f| f.is_ok()));
    assert!(rec.warnings().is_empty(), "{:?}", rec.warnings());
}

#[test]
fn what_follows_the_end_record_is_ignored() {
    // Debian's recorder leaves zeros after it; the fixtures have them cut off.
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(fixture(JPEG)).unwrap();
    let n = bytes.len();
    bytes.resize(2 * n, 0);
    let p = dir.path().join("padded.oni");
    std::fs::write(&p, &bytes).unwrap();
    let mut rec = open(&p).unwrap();
    let mut plain = open(&fixture(JPEG)).unwrap();
    assert_eq!(rec.header().frames_hint, plain.header().frames_hint);
    let (a, b) = (read_all(&mut rec), read_all(&mut plain));
    assert!(
        a.iter()
            .zip(&b)
            .all(|(a, b)| a.as_ref().unwrap().depth.mm == b.as_ref().unwrap().depth.mm)
    );
    assert!(rec.warnings().is_empty(), "{:?}", rec.warnings());
}

#[test]
fn a_cut_recording_keeps_its_frames_and_counts_the_cut_one() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture(JPEG)).unwrap();
    let p = dir.path().join("cut.oni");
    let whole = read_all(&mut open(&fixture(JPEG)).unwrap()).len();
    let mut cut_frames = 0;
    for len in (0..bytes.len()).step_by(97) {
        std::fs::write(&p, &bytes[..len]).unwrap();
        let Ok(mut rec) = open(&p) else {
            // Cut before the depth stream was described: an error, never a panic.
            let e = open(&p).err().unwrap().to_string();
            assert!(e.contains("cut.oni"), "{e}");
            continue;
        };
        let frames = read_all(&mut rec);
        assert!(frames.len() <= whole);
        let bad: Vec<String> = frames
            .iter()
            .filter_map(|f| f.as_ref().err().map(|e| format!("{e:#}")))
            .collect();
        assert!(bad.len() <= 1, "{bad:?}");
        if let Some(e) = bad.first() {
            assert!(e.contains("cut.oni") && e.contains("truncated"), "{e}");
            assert!(
                frames.last().unwrap().is_err(),
                "only the last frame is cut"
            );
            cut_frames += 1;
        }
        assert!(
            rec.warnings()
                .iter()
                .any(|w| w.contains("without OpenNI's end record")),
            "{len}: {:?}",
            rec.warnings()
        );
    }
    assert!(cut_frames > 10, "{cut_frames}");
}

#[test]
fn a_damaged_record_header_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(fixture(JPEG)).unwrap();
    // A record among the frames.
    let at = bytes
        .windows(4)
        .enumerate()
        .filter(|(_, w)| w == b"NIR\0")
        .nth(30)
        .unwrap()
        .0;
    bytes[at] = b'X';
    let p = dir.path().join("damaged.oni");
    std::fs::write(&p, &bytes).unwrap();
    let e = open(&p).err().unwrap().to_string();
    assert!(
        e.contains("damaged.oni") && e.contains(&format!("byte {at}")),
        "{e}"
    );
    // A size that no record has.
    let mut bytes = std::fs::read(fixture(JPEG)).unwrap();
    bytes[24 + 12..24 + 16].copy_from_slice(&3u32.to_le_bytes());
    std::fs::write(&p, &bytes).unwrap();
    let e = open(&p).err().unwrap().to_string();
    assert!(
        e.contains("damaged.oni") && e.contains("3 bytes of fields"),
        "{e}"
    );
    // Not an OpenNI file at all.
    std::fs::write(&p, b"NI10 but nothing else").unwrap();
    assert!(open(&p).is_err());
}
