//! `avatar import REC -o SEQ`: a recording in another layout into the sequence layout.

use crate::io::sequence::SequenceWriter;
use crate::io::{calib, recording};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
#[command(after_help = "\
Recordings read (the format is told from the file's first bytes, not its name):
  TUM RGB-D folders: rgb.txt and depth.txt with `timestamp filename` lines, 16-bit depth PNGs at
    5000 per metre. Depth frames are paired with the nearest colour frame within 0.02 s (TUM's
    associate.py). The calibration is the dataset's published one for the Kinect the folder's
    name gives (freiburg1/2/3; ROS's default otherwise) unless --calib names a .calib file.
  Intel RealSense .bag (ROS1 bags from realsense-viewer or rs-record; lz4, bz2 or no
    compression): the first Depth and Color streams, each camera's camera_info, the colour
    camera's place from tf, and the Depth Units option.
  Azure Kinect / Orbbec Femto .mkv (k4arecorder, Orbbec's K4A wrapper): DEPTH (b16g) and COLOR
    (MJPG, NV12, YUY2 or BGRA) tracks, the factory calibration from the calibration.json
    attachment for the recording's depth and colour modes.
  OpenNI .oni (OpenNI 1.x and OpenNI2 recorders: Asus Xtion, PrimeSense Carmine, Kinect v1):
    depth (16z, 16zP, 16zT or raw) and colour (JPEG, RGB888, YUV422 or raw), paired by the
    recorder's timestamps; the depth camera's pinhole from the field of view the recorder
    stored (else PrimeSense's zero-plane values, else its nominal 58 x 45 degree camera).
A depth frame without a colour partner is kept without colour; one that cannot be decoded is
skipped and counted. Depth is written in the recording's own unit (%UNIT in depth.calib), so
nothing is rounded; a colour camera of its own gets its own color.calib (intrinsics,
distortion, extrinsic).

Writes SEQ/depth/, SEQ/color/, depth.calib, color.calib and timestamps.csv (frame;depth_s;color_s).

Examples:
  avatar import rgbd_dataset_freiburg3_walking_xyz -o seqs/walking
  avatar import session.bag -o seqs/session
  avatar import capture.mkv -o seqs/capture
  avatar import xtion.oni -o seqs/xtion
  avatar detect seqs/capture")]
pub struct Args {
    /// The recording: a TUM RGB-D folder, a RealSense .bag, an Azure Kinect .mkv or an OpenNI
    /// .oni.
    pub recording: PathBuf,
    /// The sequence folder to write (refused if it exists, unless --force).
    #[arg(short, long)]
    pub output: PathBuf,
    /// A .calib file for the depth camera instead of the recording's (or the dataset's)
    /// calibration; the depth unit stays the recording's.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Replace the output folder if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: &Args) -> Result<()> {
    let given = args.calib.as_deref().map(calib::read).transpose()?;
    let mut rec = recording::open(&args.recording, given)?;
    let header = rec.header().clone();
    let mut writer = if args.force {
        SequenceWriter::create_overwrite(&args.output, &header.depth)?
    } else {
        SequenceWriter::create(&args.output, &header.depth)?
    };
    if let Some(c) = &header.color {
        writer.set_color_calibration(c.clone());
    }
    let pb = match header.frames_hint {
        Some(n) => ProgressBar::new(n as u64).with_style(
            ProgressStyle::with_template("importing {bar:30} {pos}/{len} frames, eta {eta}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        ),
        None => ProgressBar::new_spinner().with_style(
            ProgressStyle::with_template("importing {spinner} {pos} frames")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        ),
    };
    let mut stamps = String::from("frame;depth_s;color_s\n");
    let (mut seen, mut written, mut skipped, mut without_color) = (0usize, 0usize, 0usize, 0usize);
    let mut warnings = Vec::new();
    while let Some(frame) = rec.next_frame() {
        pb.inc(1);
        seen += 1;
        let frame = match frame {
            Ok(f) => f,
            Err(e) => {
                warnings.push(format!("{e:#}: frame {} skipped", seen - 1));
                skipped += 1;
                continue;
            }
        };
        let dims = (frame.depth.width, frame.depth.height);
        let want = (
            header.depth.intrinsics.width,
            header.depth.intrinsics.height,
        );
        if dims != want {
            warnings.push(format!(
                "frame {}: depth is {}x{}, the calibration says {}x{}: frame skipped",
                seen - 1,
                dims.0,
                dims.1,
                want.0,
                want.1
            ));
            skipped += 1;
            continue;
        }
        without_color += frame.color.is_none() as usize;
        writer
            .write_frame(written, frame.color.as_ref(), &frame.depth, None)
            .with_context(|| format!("frame {} of {}", seen - 1, args.recording.display()))?;
        let _ = writeln!(
            stamps,
            "{written};{:.6};{}",
            frame.depth_time_s,
            frame
                .color_time_s
                .map_or(String::new(), |t| format!("{t:.6}"))
        );
        written += 1;
    }
    pb.finish_and_clear();
    warnings.extend(rec.warnings());
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    if written == 0 {
        crate::bail_input!(
            "{}: none of its {seen} depth frames could be read",
            args.recording.display()
        );
    }
    let out = writer.finish(None)?;
    crate::io::atomic::write_bytes(&out.join("timestamps.csv"), stamps.as_bytes())?;
    println!(
        "imported {written} frames ({without_color} without colour, {skipped} skipped) from {} ({}) \
         with the {} calibration{}; wrote {}",
        args.recording.display(),
        header.source,
        header.calibration_source,
        if header.color.is_some() {
            " (colour is its own camera: color.calib)"
        } else {
            ""
        },
        out.display()
    );
    Ok(())
}
