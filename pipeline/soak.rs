//! The soak run's two halves (issue 33; `pipeline/soak` drives them):
//!
//! - `make OUT --seed N --every F --second DIR --foreign DIR SEGMENT...` joins `avatar synth
//!   seq` segments into one long sequence in OUT (hard links, so 10,000 frames cost no copy),
//!   numbered 0, 1, ... with one ground truth, and injects a fault every F frames or so at
//!   seeded random places, each kind in turn: a truncated depth file, a missing depth file, a
//!   run of 1-5 frames without their detections file, a 60-frame burst with a second person
//!   (SECOND's person, moved sideways in the image and merged into the depth by nearest
//!   surface, its detections listed first), a frame from another sequence (FOREIGN's depth and
//!   detections in place of the frame's own), and a wrong pose forced on the tracker (the
//!   frames go to `OUT/wrong_pose.txt` for `avatar track --force-wrong-pose`). Each event
//!   keeps 20 frames clear of the next and of the joins between segments, so that each
//!   recovery is measured alone. `OUT/faults.csv` lists them (`kind;first;frames`).
//! - `report OUT RUN [--unforced RUN] [--rss FRAMES=KB]...` (the peak RSS the driver read after
//!   so many frames) scores the run's `joints.csv` against OUT's truth frame by frame (a frame
//!   the run lacks holds its last estimate, as `avatar eval` does), and prints, per kind of
//!   fault, how many were injected, what the run's summary counted, the error on the faulty
//!   frames, and how many frames the track took to come back. After a forced pose, counted from
//!   the forced frame: to within 10 mm of the error of the same frame in the `--unforced` run
//!   (the same frames tracked without forcing: what the track would have had). After a fault in
//!   the data, counted from the first frame after it: to within the 90th percentile of the
//!   error on the clean frames (20 or more frames from any fault or join) of the same segment,
//!   as the motions track unequally well. Exits 1 when a forced pose took more than 10 frames.
//!
//! (`pipeline/soak.rs`, registered as an example in `Cargo.toml`.)
use anyhow::{Context, Result, bail};
use avatar::io::depth::{self, DepthFrame};
use avatar::io::ground_truth::{self, JointTrack};
use avatar::io::openpose;
use avatar::io::sequence::Sequence;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Frames each event keeps clear after it (and each join between segments).
const CLEAR: usize = 20;
/// The longest recovery the issue allows, in frames.
const RECOVERY_MAX: usize = 10;
/// Frames of one second-person burst.
const SECOND_FRAMES: usize = 60;
/// How far the second person is moved in the image, pixels (at 4 m, about 1.4 m sideways).
const SECOND_SHIFT_PX: i64 = 180;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    TruncatedDepth,
    MissingDepth,
    MissingDetections,
    SecondPerson,
    ForeignFrame,
    WrongPose,
    /// A join between two segments (not injected: the motion changes at once).
    Join,
}

const INJECTED: [Kind; 6] = [
    Kind::TruncatedDepth,
    Kind::MissingDepth,
    Kind::MissingDetections,
    Kind::SecondPerson,
    Kind::ForeignFrame,
    Kind::WrongPose,
];

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::TruncatedDepth => "truncated_depth",
            Kind::MissingDepth => "missing_depth",
            Kind::MissingDetections => "missing_detections",
            Kind::SecondPerson => "second_person",
            Kind::ForeignFrame => "foreign_frame",
            Kind::WrongPose => "wrong_pose",
            Kind::Join => "join",
        }
    }

    fn parse(s: &str) -> Result<Kind> {
        INJECTED
            .iter()
            .chain(&[Kind::Join])
            .copied()
            .find(|k| k.name() == s)
            .with_context(|| format!("unknown fault kind {s:?}"))
    }

    fn frames(self, rng: &mut ChaCha8Rng) -> usize {
        match self {
            Kind::MissingDetections => rng.random_range(1..=5),
            Kind::SecondPerson => SECOND_FRAMES,
            _ => 1,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Event {
    kind: Kind,
    first: usize,
    frames: usize,
}

impl Event {
    fn covers(&self, g: usize) -> bool {
        (self.first..self.first + self.frames).contains(&g)
    }

    /// The frames it keeps from others: its own and `CLEAR` after.
    fn span(&self) -> std::ops::Range<usize> {
        self.first..self.first + self.frames + CLEAR
    }

    /// Where its recovery is counted from: the forced frame itself (the tracker starts it from
    /// the wrong pose), else the first frame after the faulty ones.
    fn recovery_from(&self) -> usize {
        match self.kind {
            Kind::WrongPose => self.first,
            _ => self.first + self.frames,
        }
    }
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("make") => make(&args[1..]),
        Some("report") => {
            let ok = report(&args[1..])?;
            std::process::exit(if ok { 0 } else { 1 })
        }
        _ => bail!(
            "usage: soak make OUT --seed N --every F --second DIR --foreign DIR SEGMENT...\n       \
             soak report OUT RUN [--rss FRAMES=KB]..."
        ),
    }
}

/// `--name value` pairs, and the positional arguments.
type Options = (Vec<(String, String)>, Vec<String>);

fn options(args: &[String]) -> Result<Options> {
    let (mut named, mut positional) = (Vec::new(), Vec::new());
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if let Some(name) = a.strip_prefix("--") {
            let value = it
                .next()
                .with_context(|| format!("--{name} needs a value"))?;
            named.push((name.to_string(), value.clone()));
        } else {
            positional.push(a.clone());
        }
    }
    Ok((named, positional))
}

fn named<'a>(named: &'a [(String, String)], name: &str) -> Result<&'a str> {
    named
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| v.as_str())
        .with_context(|| format!("--{name} is needed"))
}

/// One frame of the joined sequence: its segment and place there.
#[derive(Clone, Copy)]
struct Source {
    segment: usize,
    index: usize,
}

fn make(args: &[String]) -> Result<()> {
    let (opts, pos) = options(args)?;
    let [out, segments @ ..] = pos.as_slice() else {
        bail!("soak make: OUT and at least one SEGMENT");
    };
    if segments.is_empty() {
        bail!("soak make: at least one SEGMENT");
    }
    let seed: u64 = named(&opts, "seed")?.parse().context("--seed")?;
    let every: usize = named(&opts, "every")?.parse().context("--every")?;
    let second = Sequence::open(Path::new(named(&opts, "second")?))?;
    let foreign = Sequence::open(Path::new(named(&opts, "foreign")?))?;
    let segs = segments
        .iter()
        .map(|s| Sequence::open(Path::new(s)))
        .collect::<Result<Vec<_>>>()?;
    let sources: Vec<Source> = segs
        .iter()
        .enumerate()
        .flat_map(|(segment, s)| (0..s.len()).map(move |index| Source { segment, index }))
        .collect();
    let joins: Vec<Event> = sources
        .iter()
        .enumerate()
        .filter(|(g, s)| *g > 0 && s.index == 0)
        .map(|(g, _)| Event {
            kind: Kind::Join,
            first: g,
            frames: 0,
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let events = schedule(sources.len(), every, &joins, &mut rng);

    let out = PathBuf::from(out);
    if out.exists() {
        bail!("{}: exists (remove it first)", out.display());
    }
    for d in ["depth", "color", "dnnOut"] {
        std::fs::create_dir_all(out.join(d))?;
    }
    for calib in ["depth.calib", "color.calib"] {
        let from = segs[0].dir().join(calib);
        if from.is_file() {
            std::fs::copy(&from, out.join(calib))?;
        }
    }
    let unit = segs[0].calibration().depth_unit_mm;
    let mut counters = [0usize; 2];
    for (g, src) in sources.iter().enumerate() {
        let seq = &segs[src.segment];
        let event = events.iter().find(|e| e.covers(g));
        let others = Others {
            second: &second,
            foreign: &foreign,
            unit,
        };
        write_frame(&out, g, seq, src.index, event, &others, &mut counters)?;
    }
    write_truth(&out, &segs, &sources)?;
    write_faults(&out, &events, &joins)?;
    let wrong: Vec<String> = forced_places(&events)
        .iter()
        .map(|p| p.to_string())
        .collect();
    std::fs::write(out.join("wrong_pose.txt"), wrong.join(",") + "\n")?;
    println!(
        "wrote {}: {} frames from {} segments, {} faults",
        out.display(),
        sources.len(),
        segs.len(),
        events.len()
    );
    Ok(())
}

/// About one event every `every` frames, the kinds in turn, each at a random place clear of
/// the others and of the joins (and of the first `CLEAR` frames, where the track starts).
fn schedule(len: usize, every: usize, joins: &[Event], rng: &mut ChaCha8Rng) -> Vec<Event> {
    let wanted = len / every.max(1);
    let mut events: Vec<Event> = Vec::new();
    let clashes = |e: &Event, others: &[Event]| {
        let a = e.first.saturating_sub(CLEAR)..e.span().end;
        others
            .iter()
            .any(|o| o.span().start < a.end && a.start < o.span().end)
    };
    for n in 0..wanted {
        let kind = INJECTED[n % INJECTED.len()];
        let frames = kind.frames(rng);
        for _ in 0..1000 {
            let e = Event {
                kind,
                first: rng.random_range(CLEAR..len.saturating_sub(frames + CLEAR).max(CLEAR + 1)),
                frames,
            };
            if !clashes(&e, &events) && !clashes(&e, joins) {
                events.push(e);
                break;
            }
        }
    }
    events.sort_by_key(|e| e.first);
    events
}

struct Others<'a> {
    second: &'a Sequence,
    foreign: &'a Sequence,
    unit: f64,
}

/// Frame `g` of the joined sequence: `seq`'s frame `index` linked in, or what its fault makes
/// of it. `counters` walk through the second and foreign sequences' frames.
fn write_frame(
    out: &Path,
    g: usize,
    seq: &Sequence,
    index: usize,
    event: Option<&Event>,
    others: &Others,
    counters: &mut [usize; 2],
) -> Result<()> {
    let name = format!("{g:06}");
    let depth_to = out.join("depth").join(format!("{name}.png"));
    let json_to = out.join("dnnOut").join(format!("{name}.json"));
    if let Some(color) = seq.color_path(index) {
        link(color, &out.join("color").join(format!("{name}.png")))?;
    }
    let depth_from = seq.depth_path(index).context("a frame without depth")?;
    let json_from = seq.detections_path(index);
    let kind = event.map(|e| e.kind);
    match kind {
        Some(Kind::TruncatedDepth) => {
            let bytes = std::fs::read(depth_from)?;
            std::fs::write(&depth_to, &bytes[..bytes.len() / 2])?;
        }
        Some(Kind::MissingDepth) => {}
        Some(Kind::ForeignFrame) => {
            let i = counters[1] % others.foreign.len();
            counters[1] += 1;
            link(
                others.foreign.depth_path(i).context("foreign depth")?,
                &depth_to,
            )?;
            if let Some(j) = others.foreign.detections_path(i) {
                link(j, &json_to)?;
            }
            return Ok(());
        }
        Some(Kind::SecondPerson) => {
            let i = counters[0] % others.second.len();
            counters[0] += 1;
            let shift = if (g / SECOND_FRAMES).is_multiple_of(2) {
                SECOND_SHIFT_PX
            } else {
                -SECOND_SHIFT_PX
            };
            let mine = depth::read(depth_from, others.unit)?;
            let theirs = others.second.read_depth(i)?;
            depth::write_png(&depth_to, &merged(&mine, &theirs, shift)?, others.unit)?;
            let mut d = match json_from {
                Some(p) => openpose::read(p)?,
                None => openpose::Detections::default(),
            };
            if let Some(p) = others.second.detections_path(i) {
                let mut them = openpose::read(p)?;
                for person in &mut them.people {
                    for k in &mut person.keypoints {
                        k.x_px += shift as f32;
                    }
                }
                d.people.splice(0..0, them.people);
            }
            openpose::write(&json_to, &d)?;
            return Ok(());
        }
        _ => link(depth_from, &depth_to)?,
    }
    if kind != Some(Kind::MissingDetections)
        && let Some(j) = json_from
    {
        link(j, &json_to)?;
    }
    Ok(())
}

/// `mine` with `theirs` moved `shift` pixels sideways in front of it where it is nearer.
fn merged(mine: &DepthFrame, theirs: &DepthFrame, shift: i64) -> Result<DepthFrame> {
    let (w, h) = (mine.width, mine.height);
    let mut mm = mine.mm.clone();
    for v in 0..h.min(theirs.height) {
        for u in 0..w {
            let from = u as i64 - shift;
            if from < 0 || from >= theirs.width as i64 {
                continue;
            }
            let t = theirs.at(from as u32, v);
            let m = &mut mm[(v * w + u) as usize];
            if t > 0.0 && (*m <= 0.0 || t < *m - 50.0) {
                *m = t;
            }
        }
    }
    DepthFrame::new(w, h, mm)
}

fn link(from: &Path, to: &Path) -> Result<()> {
    std::fs::hard_link(from, to)
        .or_else(|_| std::fs::copy(from, to).map(|_| ()))
        .with_context(|| format!("{} -> {}", from.display(), to.display()))
}

/// Every joined frame's truth, numbered as the joined sequence is (missing depth included:
/// a lost frame still counts against the run).
fn write_truth(out: &Path, segs: &[Sequence], sources: &[Source]) -> Result<()> {
    let mut frames = Vec::with_capacity(sources.len());
    for (g, s) in sources.iter().enumerate() {
        let seq = &segs[s.segment];
        let truth = seq
            .ground_truth()
            .with_context(|| format!("{}: no groundTruth.csv", seq.dir().display()))?;
        let number: u64 = seq.stems()[s.index]
            .parse()
            .context("a stem not a number")?;
        let joints = truth
            .get(number)
            .with_context(|| format!("{}: no truth of frame {number}", seq.dir().display()))?;
        frames.push((g as u64, *joints));
    }
    ground_truth::write(
        &out.join("groundTruth.csv"),
        &JointTrack::from_frames(frames)?,
    )
}

/// Where `--force-wrong-pose` must force each wrong pose: it takes places among the frames the
/// sequence has, and a missing depth file is no frame, so each one before a forced pose moves
/// its place one back from its frame number.
fn forced_places(events: &[Event]) -> Vec<usize> {
    let missing_before = |frame: usize| -> usize {
        events
            .iter()
            .filter(|e| e.kind == Kind::MissingDepth && e.first < frame)
            .map(|e| e.frames.min(frame - e.first))
            .sum()
    };
    events
        .iter()
        .filter(|e| e.kind == Kind::WrongPose)
        .map(|e| e.first - missing_before(e.first))
        .collect()
}

fn write_faults(out: &Path, events: &[Event], joins: &[Event]) -> Result<()> {
    let mut all: Vec<&Event> = events.iter().chain(joins).collect();
    all.sort_by_key(|e| e.first);
    let mut text = String::from("kind;first;frames\n");
    for e in all {
        writeln!(text, "{};{};{}", e.kind.name(), e.first, e.frames)?;
    }
    std::fs::write(out.join("faults.csv"), text)?;
    Ok(())
}

fn read_faults(path: &Path) -> Result<Vec<Event>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(';').collect();
            let [kind, first, frames] = f.as_slice() else {
                bail!("{}: bad line {l:?}", path.display());
            };
            Ok(Event {
                kind: Kind::parse(kind)?,
                first: first.parse()?,
                frames: frames.parse()?,
            })
        })
        .collect()
}

/// Each frame's recovery band, mm: the 90th percentile of the error on the clean frames (20 or
/// more frames from any fault or join) of its segment, since the motions differ in how well
/// they track (a person turning side-on and back tracks far worse than one raising an arm).
fn segment_bands(errors: &[f64], events: &[Event]) -> Vec<f64> {
    let faulty = |g: usize| events.iter().any(|e| (e.first..e.span().end).contains(&g));
    let mut starts: Vec<usize> = std::iter::once(0)
        .chain(
            events
                .iter()
                .filter(|e| e.kind == Kind::Join)
                .map(|e| e.first),
        )
        .collect();
    starts.sort_unstable();
    starts.push(errors.len());
    let mut bands = vec![f64::INFINITY; errors.len()];
    for w in starts.windows(2) {
        let mut clean: Vec<f64> = (w[0] + CLEAR..w[1])
            .filter(|&g| !faulty(g))
            .map(|g| errors[g])
            .collect();
        clean.sort_by(f64::total_cmp);
        if !clean.is_empty() {
            let band = avatar::eval::percentile(&clean, 0.9);
            bands[w[0]..w[1]].fill(band);
        }
    }
    bands
}

/// A forced wrong pose counts as recovered from on the first frame whose error is within this
/// of the unforced run's on the same frame.
const UNFORCED_SLACK_MM: f64 = 10.0;

/// Frames from `from` until `back(frame)` holds (up to three times the allowed recovery).
fn recovery(from: usize, len: usize, back: impl Fn(usize) -> bool) -> Option<usize> {
    (0..=3 * RECOVERY_MAX).find(|k| from + k >= len || back(from + k))
}

fn read_run(run: &Path, truth: &JointTrack) -> Result<(Vec<f64>, serde_json::Value)> {
    let joints = ground_truth::read(&run.join("joints.csv"))?;
    let summary = serde_json::from_str(
        &std::fs::read_to_string(run.join("summary.json"))
            .with_context(|| format!("{}: the run's summary.json", run.display()))?,
    )?;
    // A frame the run lacks holds its last estimate, as Δ does.
    let errors = avatar::eval::compare(&joints, truth)?
        .per_frame_mm()
        .to_vec();
    Ok((errors, summary))
}

fn report(args: &[String]) -> Result<bool> {
    let (opts, pos) = options(args)?;
    let [out, run] = pos.as_slice() else {
        bail!("soak report OUT RUN [--unforced RUN] [--rss FRAMES=KB]...");
    };
    let out = Path::new(out);
    let truth = ground_truth::read(&out.join("groundTruth.csv"))?;
    let (errors, summary) = read_run(Path::new(run), &truth)?;
    let unforced = match named(&opts, "unforced") {
        Ok(dir) => Some(read_run(Path::new(dir), &truth)?),
        Err(_) => None,
    };
    let events = read_faults(&out.join("faults.csv"))?;
    // The run forces its wrong poses by place; the faults list frames.
    let forced: Vec<u64> = summary["forced_wrong_pose_frames"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_u64()).collect())
        .unwrap_or_default();
    let places: Vec<u64> = forced_places(&events).iter().map(|&p| p as u64).collect();
    if !forced.is_empty() && forced != places {
        bail!(
            "{run}: the run forced its wrong poses at places {forced:?}, not where faults.csv puts \
             them ({places:?}: its frames less the missing depth files before each)"
        );
    }
    let bands = segment_bands(&errors, &events);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    print_overview(&errors, &summary, unforced.as_ref(), &events, &bands);
    print_rss(&opts);
    println!(
        "| fault | events | frames | the run's summary | Δ on them (mm) | recovery (frames): mean / worst | within {RECOVERY_MAX} |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    let count = |key: &str| summary[key].as_u64().map_or("?".into(), |n| n.to_string());
    let mut ok = true;
    for kind in INJECTED.iter().chain(&[Kind::Join]) {
        let these: Vec<&Event> = events.iter().filter(|e| e.kind == *kind).collect();
        if these.is_empty() {
            continue;
        }
        let frames: Vec<f64> = these
            .iter()
            .flat_map(|e| e.first..e.first + e.frames)
            .filter_map(|g| errors.get(g).copied())
            .collect();
        let recoveries: Vec<Option<usize>> = these
            .iter()
            .map(|e| match (&unforced, e.kind) {
                (Some((u, _)), Kind::WrongPose) => recovery(e.recovery_from(), errors.len(), |g| {
                    errors[g] <= u[g] + UNFORCED_SLACK_MM
                }),
                _ => recovery(e.recovery_from(), errors.len(), |g| errors[g] <= bands[g]),
            })
            .collect();
        let within = recoveries
            .iter()
            .filter(|r| r.is_some_and(|r| r <= RECOVERY_MAX))
            .count();
        if *kind == Kind::WrongPose {
            ok &= within == these.len();
        }
        for (e, r) in these.iter().zip(&recoveries) {
            if r.is_none_or(|r| r > RECOVERY_MAX) {
                let from = e.recovery_from();
                let trace: Vec<String> = (from.saturating_sub(3)..(from + 15).min(errors.len()))
                    .map(|g| match &unforced {
                        Some((u, _)) => format!("{:.0}/{:.0}", errors[g], u[g]),
                        None => format!("{:.0}", errors[g]),
                    })
                    .collect();
                eprintln!(
                    "slow: {} at frame {} (band {:.0} mm): error from 3 frames before{}: {}",
                    kind.name(),
                    e.first,
                    bands[e.first.min(bands.len() - 1)],
                    if unforced.is_some() {
                        " (run/unforced)"
                    } else {
                        ""
                    },
                    trace.join(" ")
                );
            }
        }
        let found: Vec<f64> = recoveries.iter().flatten().map(|&r| r as f64).collect();
        let worst = match recoveries.iter().map(|r| r.unwrap_or(usize::MAX)).max() {
            Some(usize::MAX) => format!("> {}", 3 * RECOVERY_MAX),
            Some(w) => w.to_string(),
            None => "-".into(),
        };
        let counted = match kind {
            Kind::TruncatedDepth => format!("{} unreadable", count("failed_reads")),
            Kind::MissingDepth => format!("{} missing", count("missing_frames")),
            Kind::MissingDetections => {
                format!("{} without detections", count("without_detections"))
            }
            Kind::WrongPose => format!(
                "{} forced",
                summary["forced_wrong_pose_frames"]
                    .as_array()
                    .map_or(0, Vec::len)
            ),
            _ => "-".into(),
        };
        println!(
            "| {} | {} | {} | {} | {} | {:.1} / {} | {} of {} |",
            kind.name(),
            these.len(),
            these.iter().map(|e| e.frames).sum::<usize>(),
            counted,
            if frames.is_empty() {
                "-".into()
            } else {
                format!("{:.1}", mean(&frames))
            },
            mean(&found),
            worst,
            within,
            these.len()
        );
    }
    Ok(ok)
}

fn print_overview(
    errors: &[f64],
    summary: &serde_json::Value,
    unforced: Option<&(Vec<f64>, serde_json::Value)>,
    events: &[Event],
    bands: &[f64],
) {
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let delta = |s: &serde_json::Value| {
        s["delta_mm"]
            .as_f64()
            .map_or("-".into(), |d| format!("{d:.1} mm"))
    };
    println!(
        "{} frames: Δ {:.1} mm over every frame (the run's summary: {}), {:.2} fps",
        errors.len(),
        mean(errors),
        delta(summary),
        summary["fps"].as_f64().unwrap_or(0.0)
    );
    let mut seen = Vec::new();
    for &b in bands {
        if seen.last() != Some(&b) {
            seen.push(b);
        }
    }
    let seen: Vec<String> = seen.iter().map(|b| format!("{b:.1}")).collect();
    println!(
        "recovery bands (90th percentile of each segment's clean frames): {} mm",
        seen.join(", ")
    );
    if let Some((u, us)) = unforced {
        let first = events
            .iter()
            .filter(|e| e.kind == Kind::WrongPose)
            .map(|e| e.first)
            .min()
            .unwrap_or(errors.len());
        let same = (0..first.min(u.len())).all(|g| errors[g].to_bits() == u[g].to_bits());
        println!(
            "the same run without the forced poses: Δ {:.1} mm ({}); frames before the first forced pose ({first}) identical: {}",
            mean(u),
            delta(us),
            if same { "yes" } else { "NO" }
        );
    }
}

fn print_rss(opts: &[(String, String)]) {
    let rss: Vec<(&str, &str)> = opts
        .iter()
        .filter(|(k, _)| k == "rss")
        .filter_map(|(_, v)| v.split_once('='))
        .collect();
    println!();
    if !rss.is_empty() {
        println!("| frames tracked | peak RSS (MiB) |");
        println!("| --- | --- |");
        for (frames, kb) in rss {
            let mib = kb
                .parse::<f64>()
                .map_or("?".into(), |k| format!("{:.0}", k / 1024.0));
            println!("| {frames} | {mib} |");
        }
        println!();
    }
}
