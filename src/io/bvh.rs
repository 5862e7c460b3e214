//! Biovision BVH motions (`docs/formats.md`, "Motions"): a joint hierarchy with offsets and
//! channels, then one row of channel values per frame.
//!
//! The clip itself (`Motion`, its joints and channels) is `body::mocap`'s; this file is the text.
//! Units are whatever the file uses (CMU conversions come in inches or centimetres); callers scale
//! with [`Motion::scaled`], possibly after inferring the unit from [`Motion::rest_height`].
//! Rotation channels are in degrees, as in every BVH file.

use crate::error::InputResult;
use anyhow::{Context, Result, anyhow, bail};
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::Path;

/// Joints nested deeper than this are refused: no real skeleton comes close, and the recursive
/// parser must not be driven into a stack overflow by a hostile file.
pub const MAX_DEPTH: usize = 256;

/// BVH allows at most one channel of each kind per joint.
pub const MAX_CHANNELS: usize = 6;

pub use crate::body::mocap::{BvhJoint, Channel, Motion};

/// Reads a BVH file.
pub fn read(path: &Path) -> Result<Motion> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    parse(&text)
        .with_context(|| format!("{}", path.display()))
        .bad_input()
}

/// Writes a BVH file atomically.
pub fn write(path: &Path, motion: &Motion) -> Result<()> {
    crate::io::atomic::write_bytes(path, to_string(motion).as_bytes())
}

#[derive(Debug, Clone, Copy)]
struct Tok<'a> {
    text: &'a str,
    line: usize,
}

/// Splits a hierarchy line into words, with braces as words of their own even when glued to a
/// name (`hip{`).
fn tokenize<'a>(line: &'a str, line_no: usize, out: &mut Vec<Tok<'a>>) {
    for word in line.split_whitespace() {
        let mut rest = word;
        while let Some(pos) = rest.find(['{', '}']) {
            if pos > 0 {
                out.push(Tok {
                    text: &rest[..pos],
                    line: line_no,
                });
            }
            out.push(Tok {
                text: &rest[pos..pos + 1],
                line: line_no,
            });
            rest = &rest[pos + 1..];
        }
        if !rest.is_empty() {
            out.push(Tok {
                text: rest,
                line: line_no,
            });
        }
    }
}

struct Parser<'a> {
    toks: Vec<Tok<'a>>,
    pos: usize,
    /// Where the hierarchy ends (the MOTION line, or the last line), for end-of-input errors.
    end_line: usize,
    joints: Vec<BvhJoint>,
}

impl<'a> Parser<'a> {
    fn peek(&self) -> Option<Tok<'a>> {
        self.toks.get(self.pos).copied()
    }

    fn next(&mut self, expected: &str) -> Result<Tok<'a>> {
        let t = self.peek().ok_or_else(|| {
            anyhow!(
                "line {}: the hierarchy ends early: expected {expected}",
                self.end_line
            )
        })?;
        self.pos += 1;
        Ok(t)
    }

    fn expect(&mut self, word: &str, context: &str) -> Result<Tok<'a>> {
        let t = self.next(&format!("'{word}' {context}"))?;
        if t.text.eq_ignore_ascii_case(word) {
            Ok(t)
        } else {
            bail!(
                "line {}: expected '{word}' {context}, found '{}'",
                t.line,
                t.text
            )
        }
    }

    fn number(&mut self, what: &str) -> Result<f32> {
        let t = self.next(what)?;
        let v: f32 = t
            .text
            .parse()
            .map_err(|_| anyhow!("line {}: {what}: '{}' is not a number", t.line, t.text))?;
        if !v.is_finite() {
            bail!(
                "line {}: {what}: '{}' is not a finite number",
                t.line,
                t.text
            );
        }
        Ok(v)
    }

    fn offset(&mut self, what: &str) -> Result<Vector3<f32>> {
        Ok(Vector3::new(
            self.number(what)?,
            self.number(what)?,
            self.number(what)?,
        ))
    }

    /// Parses a joint whose ROOT/JOINT keyword has just been read.
    fn joint(&mut self, keyword: Tok<'a>, parent: Option<usize>, depth: usize) -> Result<()> {
        if depth >= MAX_DEPTH {
            bail!(
                "line {}: joints nested deeper than {MAX_DEPTH} levels",
                keyword.line
            );
        }
        // The name is the rest of the keyword's line: some exporters put spaces in names.
        let mut words = Vec::new();
        while let Some(t) = self.peek() {
            if t.line != keyword.line || t.text == "{" || t.text == "}" {
                break;
            }
            words.push(t.text);
            self.pos += 1;
        }
        if words.is_empty() {
            bail!("line {}: {} without a name", keyword.line, keyword.text);
        }
        let name = words.join(" ");
        self.expect("{", &format!("opening joint '{name}'"))?;
        let index = self.joints.len();
        self.joints.push(BvhJoint {
            name: name.clone(),
            parent,
            offset: Vector3::zeros(),
            channels: Vec::new(),
            end_site: None,
        });
        let mut offset: Option<Vector3<f32>> = None;
        let mut channels: Option<Vec<Channel>> = None;
        let mut has_children = false;
        let closing = format!("'}}' closing joint '{name}'");
        loop {
            let t = self.next(&closing)?;
            match t.text {
                "}" => break,
                w if w.eq_ignore_ascii_case("OFFSET") => {
                    if offset.is_some() {
                        bail!("line {}: joint '{name}' has a second OFFSET", t.line);
                    }
                    offset = Some(self.offset(&format!("OFFSET of joint '{name}'"))?);
                }
                w if w.eq_ignore_ascii_case("CHANNELS") => {
                    if channels.is_some() {
                        bail!("line {}: joint '{name}' has a second CHANNELS", t.line);
                    }
                    if has_children {
                        // Frame rows list channels in text order; joints are stored parents
                        // first, so a parent's channels after its children would not line up.
                        bail!(
                            "line {}: CHANNELS of joint '{name}' come after its child joints",
                            t.line
                        );
                    }
                    channels = Some(self.channels(&name)?);
                }
                w if w.eq_ignore_ascii_case("JOINT") => {
                    has_children = true;
                    self.joint(t, Some(index), depth + 1)?;
                }
                w if w.eq_ignore_ascii_case("End") => {
                    self.expect("Site", "after 'End'")?;
                    let site = self.end_site(&name)?;
                    let joint = self
                        .joints
                        .get_mut(index)
                        .ok_or_else(|| anyhow!("internal: joint {index} vanished"))?;
                    if joint.end_site.is_some() {
                        bail!("line {}: joint '{name}' has a second End Site", t.line);
                    }
                    joint.end_site = Some(site);
                }
                other => bail!("line {}: unexpected '{other}' in joint '{name}'", t.line),
            }
        }
        let offset =
            offset.ok_or_else(|| anyhow!("line {}: joint '{name}' has no OFFSET", keyword.line))?;
        let joint = self
            .joints
            .get_mut(index)
            .ok_or_else(|| anyhow!("internal: joint {index} vanished"))?;
        joint.offset = offset;
        joint.channels = channels.unwrap_or_default();
        Ok(())
    }

    fn channels(&mut self, name: &str) -> Result<Vec<Channel>> {
        let t = self.next(&format!("channel count of joint '{name}'"))?;
        let count: usize = t.text.parse().map_err(|_| {
            anyhow!(
                "line {}: channel count of joint '{name}': '{}' is not a count",
                t.line,
                t.text
            )
        })?;
        if count > MAX_CHANNELS {
            bail!(
                "line {}: joint '{name}' declares {count} channels; BVH allows at most {MAX_CHANNELS}",
                t.line
            );
        }
        let mut out = Vec::with_capacity(count);
        for _ in 0..count {
            let c = self.next(&format!("a channel name of joint '{name}'"))?;
            let channel = Channel::from_name(c.text).ok_or_else(|| {
                anyhow!(
                    "line {}: unknown channel '{}' on joint '{name}'",
                    c.line,
                    c.text
                )
            })?;
            if out.contains(&channel) {
                bail!(
                    "line {}: channel {} repeated on joint '{name}'",
                    c.line,
                    channel.name()
                );
            }
            out.push(channel);
        }
        Ok(out)
    }

    fn end_site(&mut self, name: &str) -> Result<Vector3<f32>> {
        let context = format!("of the End Site of joint '{name}'");
        self.expect("{", &context)?;
        self.expect("OFFSET", &context)?;
        let offset = self.offset(&format!("OFFSET {context}"))?;
        self.expect("}", &format!("closing the End Site of joint '{name}'"))?;
        Ok(offset)
    }
}

/// `line` without `prefix` (ASCII case ignored), if it starts with it.
fn strip_prefix_ci<'a>(line: &'a str, prefix: &str) -> Option<&'a str> {
    let head = line.get(..prefix.len())?;
    if head.eq_ignore_ascii_case(prefix) {
        line.get(prefix.len()..)
    } else {
        None
    }
}

/// Parses BVH text: any channel order, any whitespace, CRLF line ends.
pub fn parse(text: &str) -> Result<Motion> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let (toks, motion_line, last_line) = read_hierarchy_tokens(&mut lines)?;
    let joints = parse_hierarchy(toks, motion_line.unwrap_or(last_line))?;
    let motion_line = motion_line.ok_or_else(|| anyhow!("no MOTION section"))?;
    let (declared, frame_time_s) = read_frame_header(&mut lines, motion_line)?;
    let channel_count: usize = joints.iter().map(|j| j.channels.len()).sum();
    let frames = read_frames(lines, declared, channel_count)?;
    Ok(Motion {
        joints,
        frame_time_s,
        frames,
    })
}

/// The hierarchy's words: everything before the line that starts with MOTION; with that line's
/// number (`None` when there is none) and the last line read.
fn read_hierarchy_tokens<'a>(
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
) -> Result<(Vec<Tok<'a>>, Option<usize>, usize)> {
    let mut toks = Vec::new();
    let mut motion_line = None;
    let mut last_line = 1;
    for (no, line) in lines {
        last_line = no;
        if line
            .split_whitespace()
            .next()
            .is_some_and(|w| w.eq_ignore_ascii_case("MOTION"))
        {
            if line.split_whitespace().count() > 1 {
                bail!("line {no}: unexpected text after MOTION");
            }
            motion_line = Some(no);
            break;
        }
        tokenize(line, no, &mut toks);
    }
    Ok((toks, motion_line, last_line))
}

/// The joints of every ROOT after `HIERARCHY`, parents first.
fn parse_hierarchy(toks: Vec<Tok>, end_line: usize) -> Result<Vec<BvhJoint>> {
    let mut p = Parser {
        toks,
        pos: 0,
        end_line,
        joints: Vec::new(),
    };
    match p.peek() {
        None => bail!("no HIERARCHY: the file is empty"),
        Some(t) if !t.text.eq_ignore_ascii_case("HIERARCHY") => bail!(
            "line {}: expected HIERARCHY, found '{}' (not a BVH file?)",
            t.line,
            t.text
        ),
        Some(_) => p.pos += 1,
    }
    while let Some(t) = p.peek() {
        if !t.text.eq_ignore_ascii_case("ROOT") {
            if p.joints.is_empty() {
                bail!("line {}: expected ROOT, found '{}'", t.line, t.text);
            }
            bail!(
                "line {}: unexpected '{}' after the hierarchy (unbalanced braces?)",
                t.line,
                t.text
            );
        }
        p.pos += 1;
        p.joint(t, None, 0)?;
    }
    if p.joints.is_empty() {
        bail!("line {}: the hierarchy has no ROOT joint", p.end_line);
    }
    Ok(p.joints)
}

/// The `Frames:` count and the `Frame Time:` (seconds) that follow MOTION.
fn read_frame_header<'a>(
    lines: &mut impl Iterator<Item = (usize, &'a str)>,
    motion_line: usize,
) -> Result<(usize, f32)> {
    let mut next_nonblank = |what: &str| -> Result<(usize, &str)> {
        for (no, line) in lines.by_ref() {
            let line = line.trim();
            if !line.is_empty() {
                return Ok((no, line));
            }
        }
        bail!("the file ends after MOTION (line {motion_line}) without {what}")
    };

    let (no, line) = next_nonblank("a 'Frames:' line")?;
    let normalized = line.split_whitespace().collect::<Vec<_>>().join(" ");
    let declared: usize = strip_prefix_ci(&normalized, "Frames:")
        .ok_or_else(|| anyhow!("line {no}: expected 'Frames: <count>', found '{line}'"))?
        .trim()
        .parse()
        .map_err(|_| anyhow!("line {no}: 'Frames:' needs a whole number, found '{line}'"))?;

    let (no, line) = next_nonblank("a 'Frame Time:' line")?;
    let normalized = line.split_whitespace().collect::<Vec<_>>().join(" ");
    let frame_time_s: f32 = strip_prefix_ci(&normalized, "Frame Time:")
        .ok_or_else(|| anyhow!("line {no}: expected 'Frame Time: <seconds>', found '{line}'"))?
        .trim()
        .parse()
        .map_err(|_| anyhow!("line {no}: 'Frame Time:' needs a number, found '{line}'"))?;
    if !(frame_time_s.is_finite() && frame_time_s > 0.0) {
        bail!("line {no}: frame time {frame_time_s} s is not a positive number");
    }
    Ok((declared, frame_time_s))
}

/// The frame rows, exactly as many as `Frames:` declares.
fn read_frames<'a>(
    lines: impl Iterator<Item = (usize, &'a str)>,
    declared: usize,
    channel_count: usize,
) -> Result<Vec<Vec<f32>>> {
    let rest: Vec<(usize, &str)> = lines.filter(|(_, l)| !l.trim().is_empty()).collect();
    // Capacity from the rows that are there, not from the header's claim.
    let mut frames = Vec::with_capacity(declared.min(rest.len()));
    for (no, line) in rest {
        if frames.len() == declared {
            bail!("line {no}: more frame rows than the {declared} declared by 'Frames:'");
        }
        frames.push(parse_frame_row(no, line, channel_count)?);
    }
    if frames.len() < declared {
        bail!(
            "'Frames: {declared}' but the file has only {} frame rows",
            frames.len()
        );
    }
    Ok(frames)
}

/// One frame row: a finite value for each channel of the hierarchy.
fn parse_frame_row(no: usize, line: &str, channel_count: usize) -> Result<Vec<f32>> {
    let mut row = Vec::with_capacity(channel_count);
    for word in line.split_whitespace() {
        if row.len() == channel_count {
            let found = line.split_whitespace().count();
            bail!(
                "line {no}: {found} values in a frame row; the hierarchy has {channel_count} channels"
            );
        }
        let v: f32 = word
            .parse()
            .map_err(|_| anyhow!("line {no}: '{word}' is not a number"))?;
        if !v.is_finite() {
            bail!("line {no}: '{word}' is not a finite number");
        }
        row.push(v);
    }
    if row.len() != channel_count {
        bail!(
            "line {no}: {} values in a frame row; the hierarchy has {channel_count} channels",
            row.len()
        );
    }
    Ok(row)
}

/// Formats a motion as BVH text (tab-indented, shortest round-trip floats). Joints are written
/// depth first from the roots, with each frame's values reordered to match, so a hand-built
/// `joints` list in any parents-first order comes out as a valid file.
pub fn to_string(motion: &Motion) -> String {
    let n = motion.joints.len();
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut roots = Vec::new();
    for (i, j) in motion.joints.iter().enumerate() {
        match j.parent.filter(|&p| p < n && p != i) {
            Some(p) => children[p].push(i),
            None => roots.push(i),
        }
    }
    let mut first_channel = Vec::with_capacity(n);
    let mut sum = 0usize;
    for j in &motion.joints {
        first_channel.push(sum);
        sum += j.channels.len();
    }

    enum Step {
        Open(usize, usize),
        Close(usize, usize),
    }
    let mut s = String::from("HIERARCHY\n");
    let mut order = Vec::with_capacity(n);
    let mut visited = vec![false; n];
    // Roots first; then anything a parent cycle made unreachable, as a root of its own.
    let starts: Vec<usize> = roots.iter().copied().chain(0..n).collect();
    for start in starts {
        if visited[start] {
            continue;
        }
        let mut stack = vec![Step::Open(start, 0)];
        while let Some(step) = stack.pop() {
            match step {
                Step::Open(i, depth) => {
                    if visited[i] {
                        continue;
                    }
                    visited[i] = true;
                    order.push(i);
                    let j = &motion.joints[i];
                    let pad = "\t".repeat(depth);
                    let keyword = if depth == 0 { "ROOT" } else { "JOINT" };
                    let _ = writeln!(s, "{pad}{keyword} {}", j.name);
                    let _ = writeln!(s, "{pad}{{");
                    let _ = writeln!(
                        s,
                        "{pad}\tOFFSET {} {} {}",
                        j.offset.x, j.offset.y, j.offset.z
                    );
                    let names: Vec<&str> = j.channels.iter().map(|c| c.name()).collect();
                    let _ = writeln!(
                        s,
                        "{pad}\tCHANNELS {}{}{}",
                        names.len(),
                        if names.is_empty() { "" } else { " " },
                        names.join(" ")
                    );
                    stack.push(Step::Close(i, depth));
                    for &c in children[i].iter().rev() {
                        if !visited[c] {
                            stack.push(Step::Open(c, depth + 1));
                        }
                    }
                }
                Step::Close(i, depth) => {
                    let pad = "\t".repeat(depth);
                    if let Some(e) = motion.joints[i].end_site {
                        let _ = writeln!(s, "{pad}\tEnd Site");
                        let _ = writeln!(s, "{pad}\t{{");
                        let _ = writeln!(s, "{pad}\t\tOFFSET {} {} {}", e.x, e.y, e.z);
                        let _ = writeln!(s, "{pad}\t}}");
                    }
                    let _ = writeln!(s, "{pad}}}");
                }
            }
        }
    }
    let _ = writeln!(s, "MOTION");
    let _ = writeln!(s, "Frames: {}", motion.frames.len());
    let _ = writeln!(s, "Frame Time: {}", motion.frame_time_s);
    for row in &motion.frames {
        let mut first = true;
        for &i in &order {
            for k in 0..motion.joints[i].channels.len() {
                let v = row.get(first_channel[i] + k).copied().unwrap_or(0.0);
                if !first {
                    s.push(' ');
                }
                first = false;
                let _ = write!(s, "{v}");
            }
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn braces_glued_to_words_are_split() {
        let mut t = Vec::new();
        tokenize("ROOT hip{ }", 3, &mut t);
        let words: Vec<&str> = t.iter().map(|t| t.text).collect();
        assert_eq!(words, ["ROOT", "hip", "{", "}"]);
        assert!(t.iter().all(|t| t.line == 3));
    }

    #[test]
    fn prefix_match_ignores_case_and_multibyte_boundaries() {
        assert_eq!(strip_prefix_ci("frames: 3", "Frames:"), Some(" 3"));
        assert_eq!(strip_prefix_ci("Fr", "Frames:"), None);
        assert_eq!(strip_prefix_ci("Framé:xyz", "Frames:"), None);
    }
}
