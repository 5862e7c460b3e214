//! A recording played out as a live sensor, on its own clock: `--live openni2:FILE.oni` replays
//! an OpenNI recording as OpenNI2's file device would, but through the Rust reader (OpenNI2's
//! file driver with Debian's libopenni2 lists an `.oni`'s frames and never delivers one), so
//! the real-time loop's frame dropping, latency and `--record` work on recordings too, and in a
//! default build.

use super::{LiveFrame, LiveSource};
use crate::geom::Calibration;
use crate::io::recording::Recording;
use anyhow::Result;
use std::time::{Duration, Instant};

pub struct ReplaySource<R: Recording + Send> {
    recording: R,
    path: String,
    /// When the first frame was handed out, and its time on the recording's clock.
    start: Option<(Instant, f64)>,
    frame_no: u64,
    rate_hz: f64,
}

impl<R: Recording + Send> ReplaySource<R> {
    pub fn new(recording: R, path: &str, rate_hz: f64) -> Self {
        ReplaySource {
            recording,
            path: path.to_string(),
            start: None,
            frame_no: 0,
            rate_hz,
        }
    }
}

impl<R: Recording + Send> LiveSource for ReplaySource<R> {
    fn describe(&self) -> String {
        format!(
            "{} replayed in real time ({})",
            self.path,
            self.recording.header().source
        )
    }

    fn calibration(&self) -> &Calibration {
        &self.recording.header().depth
    }

    fn color_calibration(&self) -> Option<&Calibration> {
        self.recording.header().color.as_ref()
    }

    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// Each frame is handed out when its time on the recording's clock has come (counted from
    /// the first frame), as the sensor delivered it.
    fn next_frame(&mut self) -> Option<Result<LiveFrame>> {
        let frame = match self.recording.next_frame()? {
            Ok(f) => f,
            Err(e) => return Some(Err(e)),
        };
        let (start, t0) = *self
            .start
            .get_or_insert((Instant::now(), frame.depth_time_s));
        let due = start + Duration::from_secs_f64((frame.depth_time_s - t0).max(0.0));
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        self.frame_no += 1;
        Some(Ok(LiveFrame {
            frame_no: self.frame_no,
            captured: Instant::now(),
            depth: frame.depth,
            color: frame.color,
            detections: None,
            truth: None,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The Dummy device's recording (fixtures): every depth frame handed out in order, on the
    /// recording's clock (33 ms apart at 30 fps), with the recording's calibration.
    #[test]
    fn an_oni_replays_its_frames_on_its_own_clock() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures/recordings/openni2_dummy_jpeg.oni");
        let mut src = super::super::open(&format!("openni2:{}", path.display())).unwrap();
        assert_eq!(src.calibration().intrinsics.width, 320);
        assert!(src.describe().contains("replayed"), "{}", src.describe());
        let t = Instant::now();
        let mut n = 0;
        while let Some(f) = src.next_frame() {
            let f = f.unwrap();
            n += 1;
            assert_eq!(f.frame_no, n);
            assert_eq!((f.depth.width, f.depth.height), (320, 240));
        }
        assert!(n >= 10, "{n} frames");
        // n frames at 30 fps span (n - 1) / 30 s; the replay must not run ahead of them.
        let span = (n - 1) as f64 / 30.0;
        assert!(
            t.elapsed().as_secs_f64() >= 0.9 * span,
            "{n} frames in {:?}",
            t.elapsed()
        );
    }
}
