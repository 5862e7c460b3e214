//! `avatar import` and `avatar info` on OpenNI `.oni` recordings that OpenNI2's own Recorder made
//! from its Dummy device (pipeline/make_oni/make_oni.cpp), checked against the frames the live
//! streams delivered while they were recorded: every depth pixel of every frame, the timestamps
//! the recorder wrote, the colour frames (to the byte uncompressed, within JPEG's error), and a
//! cut or damaged copy read without a panic.

mod common;

use image::RgbImage;
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/recordings")
        .join(name)
}

/// What the generator saw live: per stream, each frame's timestamp on the recorder's clock and
/// its pixels.
struct Truth {
    depth_us: Vec<u64>,
    color_us: Vec<u64>,
    depth: Vec<Vec<u16>>,
    color: Vec<RgbImage>,
}

const W: u32 = 320;
const H: u32 = 240;

fn truth(stem: &str) -> Truth {
    let csv = std::fs::read_to_string(fixture(&format!("{stem}.truth.csv"))).unwrap();
    let (mut depth_us, mut color_us) = (Vec::new(), Vec::new());
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(';').collect();
        let (index, recorded): (usize, u64) = (f[1].parse().unwrap(), f[4].parse().unwrap());
        let list = if f[0] == "depth" {
            &mut depth_us
        } else {
            &mut color_us
        };
        assert_eq!(index, list.len(), "{line}");
        list.push(recorded);
    }
    let strip = image::open(fixture(&format!("{stem}.truth-depth.png")))
        .unwrap()
        .into_luma16();
    assert_eq!(strip.dimensions(), (W, H * depth_us.len() as u32));
    let depth = strip
        .as_raw()
        .chunks_exact((W * H) as usize)
        .map(|c| c.to_vec())
        .collect();
    let strip = image::open(fixture(&format!("{stem}.truth-color.png")))
        .unwrap()
        .into_rgb8();
    assert_eq!(strip.dimensions(), (W, H * color_us.len() as u32));
    let color = strip
        .as_raw()
        .chunks_exact((W * H * 3) as usize)
        .map(|c| RgbImage::from_raw(W, H, c.to_vec()).unwrap())
        .collect();
    Truth {
        depth_us,
        color_us,
        depth,
        color,
    }
}

/// The colour frame each depth frame should get: the one on the same 33 ms tick of the
/// recorder's clock (within half a frame), each used once.
fn expected_pairs(t: &Truth) -> Vec<Option<usize>> {
    let mut used = vec![false; t.color_us.len()];
    t.depth_us
        .iter()
        .map(|&d| {
            let j = (0..t.color_us.len())
                .filter(|&j| !used[j] && (t.color_us[j] as i64 - d as i64).abs() <= 16_666)
                .min_by_key(|&j| (t.color_us[j] as i64 - d as i64).abs())?;
            used[j] = true;
            Some(j)
        })
        .collect()
}

fn read_depth_counts(path: &Path) -> Vec<u16> {
    let img = image::open(path).unwrap().into_luma16();
    assert_eq!(img.dimensions(), (W, H), "{}", path.display());
    img.into_raw()
}

/// The records of an `.oni`: where each starts, its type and node, and its total length.
fn records(bytes: &[u8]) -> Vec<(usize, u32, u32, usize)> {
    let word = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    let mut out = Vec::new();
    let mut at = 24;
    while at + 28 <= bytes.len() {
        assert_eq!(word(at), 0x0052_494E, "a record at byte {at}");
        let len = word(at + 12) as usize + word(at + 16) as usize;
        out.push((at, word(at + 4), word(at + 8), len));
        if word(at + 4) == 0x0B {
            break;
        }
        at += len;
    }
    out
}

/// Imports `stem.oni` and checks every frame against the truth, colour by `color_ok(decoded,
/// live)`, then `avatar info` on it.
fn import_matches_truth(stem: &str, color_ok: &dyn Fn(&RgbImage, &RgbImage) -> bool) {
    let t = truth(stem);
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("seq");
    let oni = fixture(&format!("{stem}.oni"));
    let stdout = common::ok(&["import", oni.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    let pairs = expected_pairs(&t);
    let unpaired = pairs.iter().filter(|p| p.is_none()).count();
    assert!(
        stdout.contains(&format!(
            "imported {} frames ({unpaired} without colour, 0 skipped)",
            t.depth.len()
        )),
        "{stdout}"
    );
    assert!(stdout.contains("OpenNI .oni"), "{stdout}");
    // Millimetres, one count each: the PNGs hold the device's values unchanged.
    let seq = avatar::io::sequence::Sequence::open(&out).unwrap();
    assert_eq!(seq.calibration().depth_unit_mm, 1.0);
    let (mut pixels, mut differing) = (0usize, 0usize);
    for (i, want) in t.depth.iter().enumerate() {
        let got = read_depth_counts(&out.join(format!("depth/{i:06}.png")));
        pixels += got.len();
        differing += got.iter().zip(want).filter(|(a, b)| a != b).count();
    }
    println!(
        "{stem}: {} depth frames, {pixels} pixels compared, {differing} differ",
        t.depth.len()
    );
    assert_eq!(differing, 0);
    // The timestamps the recorder wrote, and the colour frame paired with each depth frame.
    let stamps = std::fs::read_to_string(out.join("timestamps.csv")).unwrap();
    let lines: Vec<&str> = stamps.lines().collect();
    assert_eq!(lines[0], "frame;depth_s;color_s");
    assert_eq!(lines.len(), t.depth.len() + 1);
    let mut colors = 0;
    for (i, line) in lines[1..].iter().enumerate() {
        let color_s = pairs[i].map_or(String::new(), |j| {
            format!("{:.6}", t.color_us[j] as f64 / 1e6)
        });
        assert_eq!(
            *line,
            format!("{i};{:.6};{color_s}", t.depth_us[i] as f64 / 1e6),
            "frame {i}"
        );
        let png = out.join(format!("color/{i:06}.png"));
        match pairs[i] {
            Some(j) => {
                let got = image::open(&png).unwrap().into_rgb8();
                assert!(
                    color_ok(&got, &t.color[j]),
                    "{stem}: colour of frame {i} (live frame {j})"
                );
                colors += 1;
            }
            None => assert!(!png.exists(), "{}", png.display()),
        }
    }
    println!("{stem}: {colors} colour frames compared");
    // `avatar info` reads it through the same way.
    let info = common::ok(&["info", oni.to_str().unwrap()]);
    assert!(
        info.contains(&format!(
            "depth frames: {} ({} paired with a colour frame, 0 unreadable)",
            t.depth.len(),
            t.depth.len() - unpaired
        )),
        "{info}"
    );
    assert!(info.contains("OpenNI .oni (format 1.0.1.0)"), "{info}");
    assert!(
        info.contains("calibration: none in the recording"),
        "{info}"
    );
    assert!(info.contains("colour: registered to depth"), "{info}");
}

#[test]
fn an_oni_with_uncompressed_colour_imports_to_the_byte() {
    import_matches_truth("openni2_dummy_rgb", &|got, want| {
        let differing = got
            .pixels()
            .zip(want.pixels())
            .filter(|(a, b)| a != b)
            .count();
        println!("colour pixels differing: {differing} of {}", W * H);
        differing == 0
    });
}

#[test]
fn an_oni_with_jpeg_colour_imports_within_jpegs_error() {
    import_matches_truth("openni2_dummy_jpeg", &|got, want| {
        let diffs: Vec<u32> = got
            .as_raw()
            .iter()
            .zip(want.as_raw())
            .map(|(&a, &b)| (a as i32 - b as i32).unsigned_abs())
            .collect();
        let mean = diffs.iter().sum::<u32>() as f64 / diffs.len() as f64;
        let within = diffs.iter().filter(|&&d| d <= 32).count() as f64 / diffs.len() as f64;
        println!("colour: mean difference {mean:.3}, {:.4} within 32", within);
        mean < 1.0 && within > 0.995
    });
}

#[test]
fn a_cut_oni_imports_the_frames_before_the_cut() {
    let tmp = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture("openni2_dummy_jpeg.oni")).unwrap();
    let t = truth("openni2_dummy_jpeg");
    // Cut inside the last depth frame (node 1's last new-data record).
    let last = *records(&bytes)
        .iter()
        .rev()
        .find(|r| r.1 == 0x0A && r.2 == 1)
        .unwrap();
    let cut = tmp.path().join("cut.oni");
    std::fs::write(&cut, &bytes[..last.0 + 40 + 100]).unwrap();
    let out = tmp.path().join("cut");
    let (stdout, stderr) =
        common::ok_with_log(&["import", cut.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    let n = t.depth.len();
    assert!(
        stdout.contains(&format!("imported {} frames", n - 1)),
        "{stdout}"
    );
    assert!(stdout.contains("1 skipped"), "{stdout}");
    assert!(
        stderr.contains("cut.oni")
            && stderr.contains("truncated")
            && stderr.contains(&format!("frame {} skipped", n - 1)),
        "{stderr}"
    );
    assert!(stderr.contains("without OpenNI's end record"), "{stderr}");
    for i in 0..n - 1 {
        assert_eq!(
            read_depth_counts(&out.join(format!("depth/{i:06}.png"))),
            t.depth[i]
        );
    }
    let info = common::ok(&["info", cut.to_str().unwrap()]);
    assert!(info.contains("1 unreadable"), "{info}");
    // Cut anywhere: frames or one clear error, never a panic.
    for k in 1..8 {
        std::fs::write(&cut, &bytes[..bytes.len() * k / 8]).unwrap();
        let out = tmp.path().join(format!("cut{k}"));
        let o = common::avatar(&["import", cut.to_str().unwrap(), "-o", out.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            o.status.code() == Some(0) || stderr.contains("cut.oni"),
            "{stderr}"
        );
    }
}

#[test]
fn a_damaged_record_header_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let mut bytes = std::fs::read(fixture("openni2_dummy_jpeg.oni")).unwrap();
    let recs = records(&bytes);
    let (at, ..) = recs[recs.len() / 2];
    bytes[at..at + 4].copy_from_slice(b"JUNK");
    let bad = tmp.path().join("damaged.oni");
    std::fs::write(&bad, &bytes).unwrap();
    let out = tmp.path().join("damaged");
    let e = common::fails(
        &["import", bad.to_str().unwrap(), "-o", out.to_str().unwrap()],
        "damaged.oni",
    );
    assert!(e.contains(&format!("no record at byte {at}")), "{e}");
    assert!(!out.exists());
    common::fails(&["info", bad.to_str().unwrap()], "damaged.oni");
}
