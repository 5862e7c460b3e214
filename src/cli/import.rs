//! `avatar import REC -o SEQ`: a recording in another layout into the sequence layout.

use crate::io::sequence::SequenceWriter;
use crate::io::{calib, recording};
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use std::fmt::Write as _;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
#[command(after_help = "\
Recordings read: TUM RGB-D folders (rgb.txt and depth.txt with `timestamp filename` lines,
16-bit depth PNGs at 5000 per metre). Depth frames are paired with the nearest colour frame
within 0.02 s (TUM's associate.py); a depth frame without one is kept without colour. The
calibration is the dataset's published one for the Kinect the folder's name gives
(freiburg1/2/3; ROS's default otherwise) unless --calib names a .calib file. Depth is written in
TUM's own units (%UNIT 0.2 in depth.calib), so nothing is rounded.

Writes SEQ/depth/, SEQ/color/, depth.calib, color.calib and timestamps.csv (frame;depth_s;color_s).

Examples:
  avatar import rgbd_dataset_freiburg3_walking_xyz -o seqs/walking
  avatar detect seqs/walking")]
pub struct Args {
    /// The recording (a TUM RGB-D folder).
    pub recording: PathBuf,
    /// The sequence folder to write (refused if it exists, unless --force).
    #[arg(short, long)]
    pub output: PathBuf,
    /// A .calib file for the camera instead of the dataset's published values.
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
        bail!(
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
