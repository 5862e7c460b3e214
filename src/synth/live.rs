//! A simulated live sensor: `synth seq`'s person, room and sensor model played out on the
//! wall clock, frame `i` delivered at `i / fps` seconds after the first. It stands in for
//! hardware wherever a test needs a live source: frames arrive at the sensor's rate whether or
//! not the tracker keeps up, and the truth comes with each one. It lives with the generators
//! it films through, as one more `live::LiveSource`, so the sensors in `live` need no stage.

use anyhow::{Context, Result, bail};
use std::time::{Duration, Instant};

use super::scene::StudioScratch;
use super::seq::{Filming, MotionSource, SeqOptions, motion_poses};
use crate::geom::Calibration;
use crate::live::{LiveFrame, LiveSource};

/// `--live sim:person=M1,motion=walk,frames=300,fps=30,seed=1,unregistered,furnished,detections=none`.
#[derive(Debug, Clone, PartialEq)]
pub struct SimSpec {
    pub person: String,
    pub motion: String,
    pub frames: usize,
    pub fps: f32,
    pub seed: u64,
    pub unregistered: bool,
    pub furnished: bool,
    /// Deliver the simulated detector's detections with each frame (else the built-in
    /// detector finds them in the colour image).
    pub detections: bool,
}

impl Default for SimSpec {
    fn default() -> Self {
        SimSpec {
            person: "M1".into(),
            motion: "walk".into(),
            frames: 300,
            fps: 30.0,
            seed: 1,
            unregistered: false,
            furnished: false,
            detections: true,
        }
    }
}

impl SimSpec {
    pub fn parse(s: &str) -> Result<SimSpec> {
        let mut spec = SimSpec::default();
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (key, value) = part.split_once('=').unwrap_or((part, ""));
            let bad = || format!("--live sim: {part:?}");
            match key {
                "person" => spec.person = value.to_string(),
                "motion" => spec.motion = value.to_string(),
                "frames" => spec.frames = value.parse().with_context(bad)?,
                "fps" => spec.fps = value.parse().with_context(bad)?,
                "seed" => spec.seed = value.parse().with_context(bad)?,
                "unregistered" => spec.unregistered = true,
                "furnished" => spec.furnished = true,
                "detections" => {
                    spec.detections = match value {
                        "sim" => true,
                        "none" | "builtin" => false,
                        _ => bail!("--live sim: detections={value:?}: expected sim or none"),
                    }
                }
                _ => bail!(
                    "--live sim: unknown setting {key:?} (person, motion, frames, fps, seed, \
                     unregistered, furnished, detections)"
                ),
            }
        }
        if spec.frames == 0 || !(spec.fps > 0.0 && spec.fps <= 1000.0) {
            bail!(
                "--live sim: frames must be at least 1 and fps in (0, 1000], not {} and {}",
                spec.frames,
                spec.fps
            );
        }
        Ok(spec)
    }
}

pub struct SimSource {
    spec: SimSpec,
    filming: Filming,
    scratch: StudioScratch,
    started: Option<Instant>,
    next: usize,
}

impl SimSource {
    pub fn new(spec: &SimSpec) -> Result<SimSource> {
        let model = super::person_model(&spec.person)?;
        let options = SeqOptions {
            frames: Some(spec.frames),
            fps: spec.fps,
            seed: spec.seed,
            color_camera: spec
                .unregistered
                .then(super::scene::unregistered_color_camera),
            furnished: spec.furnished,
            ..SeqOptions::default()
        };
        let source = MotionSource::parse(&spec.motion)?;
        let (motion, _notes) = motion_poses(&model, &source, &options)?;
        let filming = Filming::new(&model, &motion, &Calibration::default(), &options)?;
        Ok(SimSource {
            spec: spec.clone(),
            filming,
            scratch: StudioScratch::default(),
            started: None,
            next: 0,
        })
    }
}

impl LiveSource for SimSource {
    fn describe(&self) -> String {
        format!(
            "simulated sensor: person {}, motion {}, {} frames at {} fps{}{}",
            self.spec.person,
            self.spec.motion,
            self.filming.len(),
            self.spec.fps,
            if self.spec.unregistered {
                ", unregistered colour camera"
            } else {
                ""
            },
            if self.spec.furnished {
                ", furnished room"
            } else {
                ""
            }
        )
    }

    fn calibration(&self) -> &Calibration {
        self.filming.calibration()
    }

    fn color_calibration(&self) -> Option<&Calibration> {
        self.filming.color_calibration()
    }

    fn detects(&self) -> bool {
        self.spec.detections
    }

    fn rate_hz(&self) -> f64 {
        self.spec.fps as f64
    }

    /// Frame `i` is due `i / fps` after the first; one the renderer could not finish by its
    /// time is skipped, as a sensor's driver loses frames nobody took, so the frame numbers
    /// show the gap.
    fn next_frame(&mut self) -> Option<Result<LiveFrame>> {
        let started = *self.started.get_or_insert_with(Instant::now);
        let period = 1.0 / self.spec.fps as f64;
        let due_index = (started.elapsed().as_secs_f64() / period).floor() as usize;
        let last = self.filming.len();
        if self.next >= last {
            return None;
        }
        // However late, the stream ends with its last frame, as a recording's does.
        let i = self.next.max(due_index.min(last - 1));
        let frame = self.filming.frame(i, &mut self.scratch);
        let due = started + Duration::from_secs_f64(i as f64 * period);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        self.next = i + 1;
        Some(Ok(LiveFrame {
            frame_no: i as u64,
            captured: Instant::now(),
            depth: frame.depth,
            color: Some(frame.color),
            detections: self.spec.detections.then_some(frame.detections),
            truth: Some(frame.joints),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spec_reads_its_settings_and_refuses_unknown_ones() {
        let s = SimSpec::parse("person=F1,frames=20,fps=15,unregistered,detections=none").unwrap();
        assert_eq!(
            (
                s.person.as_str(),
                s.frames,
                s.fps,
                s.unregistered,
                s.detections
            ),
            ("F1", 20, 15.0, true, false)
        );
        assert_eq!(SimSpec::parse("").unwrap(), SimSpec::default());
        assert!(SimSpec::parse("colour=red").is_err());
        assert!(SimSpec::parse("fps=0").is_err());
        assert!(SimSpec::parse("frames=x").is_err());
    }

    #[test]
    fn frames_arrive_on_the_sensor_clock() {
        let mut s = SimSource::new(&SimSpec::parse("frames=4,fps=30").unwrap()).unwrap();
        assert_eq!(s.filming.len(), 4);
        let t0 = Instant::now();
        let mut numbers = Vec::new();
        while let Some(f) = s.next_frame() {
            let f = f.unwrap();
            assert!(f.truth.is_some() && f.detections.is_some());
            numbers.push(f.frame_no);
        }
        // Frame 3 of a 30 fps sensor is due 100 ms after the first; a renderer late for a
        // frame skips it, but the last one is always delivered.
        assert!(
            t0.elapsed() >= Duration::from_millis(95),
            "{:?}",
            t0.elapsed()
        );
        assert_eq!(numbers.last(), Some(&3));
        assert!(numbers.windows(2).all(|w| w[0] < w[1]));
    }
}
