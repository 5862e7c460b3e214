//! The stages of [`open`](super::open): the depth track, the factory calibration, the colour
//! stream and the clocks, each checked as the recording is opened so that a recording the
//! tracker cannot use is refused before any frame is read.

use super::*;

pub(super) fn fourcc(private: &[u8]) -> Option<([u8; 4], i32, i32)> {
    if private.len() < 40 {
        return None;
    }
    let i32_at =
        |i: usize| i32::from_le_bytes([private[i], private[i + 1], private[i + 2], private[i + 3]]);
    let mut cc = [0u8; 4];
    cc.copy_from_slice(&private[16..20]);
    Some((cc, i32_at(4), i32_at(8)))
}

pub(super) fn tag<'a>(tags: &'a [Tag], name: &str) -> Option<&'a Tag> {
    tags.iter().find(|t| t.name == name)
}

/// The track the SDK would pick: the one whose UID a `K4A_*_TRACK` tag names, else by name.
pub(super) fn find_track<'a>(
    tracks: &'a [Track],
    tags: &[Tag],
    name: &str,
    tag_name: &str,
) -> Option<&'a Track> {
    tag(tags, tag_name)
        .and_then(|t| t.value.trim().parse::<u64>().ok())
        .and_then(|uid| tracks.iter().find(|t| t.uid == uid))
        .or_else(|| tracks.iter().find(|t| t.name == name))
}

pub(super) fn signed_tag(tags: &[Tag], name: &str, path: &str) -> Result<Option<i64>> {
    tag(tags, name)
        .map(|t| {
            t.value
                .trim()
                .parse::<i64>()
                .map_err(|_| anyhow!("{path}: tag {name} = {:?} is not a number", t.value))
        })
        .transpose()
}

/// Whether the file holds less than the segment declares; a cut recording still opens, with a
/// warning, since the frames before the cut are good.
pub(super) fn check_truncation(
    layout: &Layout,
    src: &Src,
    p: &str,
    warnings: &mut Vec<String>,
) -> bool {
    let declared_end = layout.declared_end;
    let truncated = declared_end.is_some_and(|e| e > src.len);
    if truncated {
        warnings.push(format!(
            "{p}: truncated: the recording declares {} bytes, the file holds {}; frames past the \
             end are lost",
            declared_end.unwrap_or(0),
            src.len
        ));
    }
    truncated
}

/// A message about something missing from the header, naming the header elements the cut
/// removed, since those are the likely reason it is missing.
pub(super) fn lost_message(layout: &Layout, p: &str, what: &str) -> String {
    if layout.lost.is_empty() {
        format!("{p}: {what}")
    } else {
        format!(
            "{p}: {what} (the file is cut short: its {} lie past the end)",
            layout.lost.join(" and ")
        )
    }
}

/// The depth track with how its samples are stored and the depth mode it was recorded in.
pub(super) struct DepthTrack<'a> {
    pub(super) track: &'a Track,
    pub(super) bytes: DepthBytes,
    pub(super) mode: DepthMode,
}

impl DepthTrack<'_> {
    pub(super) fn size(&self) -> (u32, u32) {
        (self.track.width, self.track.height)
    }
}

pub(super) fn read_depth_track<'a>(
    tracks: &'a [Track],
    tags: &[Tag],
    p: &str,
) -> Result<DepthTrack<'a>> {
    let depth = find_depth_track(tracks, tags, p)?;
    if depth.encoded {
        bail!("{p}: the DEPTH track is compressed (ContentEncoding), which k4arecorder never does");
    }
    let (cc, bw, bh) = fourcc(&depth.private)
        .filter(|_| depth.codec == "V_MS/VFW/FOURCC")
        .ok_or_else(|| {
            anyhow!(
                "{p}: DEPTH track has codec {:?} without a BITMAPINFOHEADER; k4arecorder writes \
                 V_MS/VFW/FOURCC b16g",
                depth.codec
            )
        })?;
    let bytes = match &cc {
        b"b16g" => DepthBytes::BigEndian,
        b"YUY2" => DepthBytes::LittleEndian,
        _ => bail!(
            "{p}: DEPTH track FourCC {:?}, expected b16g (16-bit big-endian)",
            String::from_utf8_lossy(&cc)
        ),
    };
    let (w, h) = (depth.width, depth.height);
    if (bw.unsigned_abs(), bh.unsigned_abs()) != (w, h) {
        bail!(
            "{p}: DEPTH track is {w}x{h} but its BITMAPINFOHEADER says {}x{}",
            bw,
            bh.unsigned_abs()
        );
    }
    let mode = read_depth_mode(tags, w, h, p)?;
    Ok(DepthTrack {
        track: depth,
        bytes,
        mode,
    })
}

fn find_depth_track<'a>(tracks: &'a [Track], tags: &[Tag], p: &str) -> Result<&'a Track> {
    find_track(tracks, tags, "DEPTH", "K4A_DEPTH_TRACK").ok_or_else(|| {
        let mode = tag(tags, "K4A_DEPTH_MODE").map(|t| t.value.as_str());
        if mode == Some("PASSIVE_IR") {
            anyhow!("{p}: a PASSIVE_IR recording has no DEPTH track: nothing to track")
        } else {
            anyhow!(
                "{p}: no DEPTH track (tracks: {}): not an Azure Kinect depth recording",
                tracks
                    .iter()
                    .map(|t| format!("{:?}", t.name))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    })
}

/// The tagged mode, which must agree with the track's size; untagged, the size decides.
fn read_depth_mode(tags: &[Tag], w: u32, h: u32, p: &str) -> Result<DepthMode> {
    Ok(match tag(tags, "K4A_DEPTH_MODE") {
        Some(t) => {
            let m = DepthMode::from_name(t.value.trim())
                .ok_or_else(|| anyhow!("{p}: unknown depth mode {:?}", t.value))?;
            if m.size() != (w, h) && !(m == DepthMode::PassiveIr && (w, h) == (1024, 1024)) {
                bail!(
                    "{p}: depth mode {} is {}x{}, the DEPTH track is {w}x{h}",
                    m.name(),
                    m.size().0,
                    m.size().1
                );
            }
            m
        }
        None => DepthMode::from_size(w, h).ok_or_else(|| {
            anyhow!("{p}: no K4A_DEPTH_MODE tag and {w}x{h} is no Azure Kinect depth mode")
        })?,
    })
}

/// The attachment the K4A_CALIBRATION_FILE tag names (by UID, then by file name), else the one
/// called calibration.json, parsed.
pub(super) fn read_factory_calibration(
    src: &mut Src,
    layout: &Layout,
    p: &str,
) -> Result<FactoryCalibration> {
    let attachments = layout.attachments.as_deref().unwrap_or(&[]);
    let calib_tag = tag(&layout.tags, "K4A_CALIBRATION_FILE");
    let calib = calib_tag
        .and_then(|t| {
            t.attachment_uids
                .iter()
                .find_map(|uid| attachments.iter().find(|a| a.uid == *uid))
                .or_else(|| attachments.iter().find(|a| a.name == t.value))
        })
        .or_else(|| attachments.iter().find(|a| a.name == "calibration.json"))
        .ok_or_else(|| {
            anyhow!(lost_message(
                layout,
                p,
                "no calibration.json attachment (the device's calibration)"
            ))
        })?;
    let data = calib
        .data
        .with_context(|| format!("{p}: attachment {:?} has no data", calib.name))?;
    let json = src.body(&data, MAX_CALIBRATION, "calibration.json")?;
    parse_calibration(&json).with_context(|| format!("{p}: calibration.json"))
}

pub(super) fn calibrate_depth(
    factory: &FactoryCalibration,
    mode: DepthMode,
    p: &str,
) -> Result<(Calibration, LensFit)> {
    let depth_k = factory.depth.depth_intrinsics(mode);
    let depth_fit = fit_opencv5(
        &factory.depth.lens,
        &depth_k,
        Some(depth_field_of_view(mode)),
    )
    .with_context(|| format!("{p}: calibration.json: depth camera"))?;
    let mut depth_cal = Calibration::new(depth_k);
    depth_cal.distortion = depth_fit.distortion;
    depth_cal.depth_unit_mm = 1.0;
    Ok((depth_cal, depth_fit))
}

/// A colour stream that can be read, with its camera placed relative to the depth camera.
pub(super) struct ColorSetup {
    pub(super) stream: ColorStream,
    pub(super) calibration: Calibration,
    pub(super) fit: LensFit,
}

/// The colour stream, if there is one this reader can use; a colour track it cannot read is
/// warned about and left out, since depth alone still tracks.
pub(super) fn read_color_stream(
    tracks: &[Track],
    tags: &[Tag],
    factory: &FactoryCalibration,
    p: &str,
    warnings: &mut Vec<String>,
) -> Result<Option<ColorSetup>> {
    let Some(t) = find_track(tracks, tags, "COLOR", "K4A_COLOR_TRACK") else {
        return Ok(None);
    };
    match (color_format(t), &factory.color) {
        (None, _) => warnings.push(format!(
            "{p}: COLOR track codec {:?} is not one k4arecorder writes; colour not read",
            t.codec
        )),
        (_, None) => warnings.push(format!(
            "{p}: calibration.json has no colour camera (PV0); colour not read"
        )),
        (Some(_), _) if t.encoded => warnings.push(format!(
            "{p}: the COLOR track is compressed (ContentEncoding); colour not read"
        )),
        (Some(format), Some(cam)) => {
            return calibrate_color(t, format, cam, factory, p, warnings).map(Some);
        }
    }
    Ok(None)
}

fn color_format(t: &Track) -> Option<ColorFormat> {
    match (t.codec.as_str(), fourcc(&t.private)) {
        ("V_MS/VFW/FOURCC", Some((cc, _, _))) => match &cc {
            b"MJPG" => Some(ColorFormat::Mjpg),
            b"NV12" => Some(ColorFormat::Nv12),
            b"YUY2" => Some(ColorFormat::Yuy2),
            b"BGRA" => Some(ColorFormat::Bgra),
            _ => None,
        },
        ("V_MJPEG", _) => Some(ColorFormat::Mjpg),
        _ => None,
    }
}

fn calibrate_color(
    t: &Track,
    format: ColorFormat,
    cam: &FactoryCamera,
    factory: &FactoryCalibration,
    p: &str,
    warnings: &mut Vec<String>,
) -> Result<ColorSetup> {
    let k = cam
        .color_intrinsics(t.width, t.height)
        .with_context(|| format!("{p}: COLOR track"))?;
    let fit = fit_opencv5(&cam.lens, &k, None)
        .with_context(|| format!("{p}: calibration.json: colour camera"))?;
    let known = [
        (1280, 720),
        (1920, 1080),
        (2560, 1440),
        (2048, 1536),
        (3840, 2160),
        (4096, 3072),
    ];
    if !known.contains(&(t.width, t.height)) {
        warnings.push(format!(
            "{p}: colour {}x{} is no Azure Kinect mode; its calibration follows the \
             SDK's scale-and-crop rule",
            t.width, t.height
        ));
    }
    let depth_from_ref = factory.depth.camera_from_reference;
    let ref_from_depth = depth_from_ref
        .try_inverse()
        .with_context(|| format!("{p}: depth Rt is singular"))?;
    let mut c = Calibration::new(k);
    c.distortion = fit.distortion;
    c.camera_from_world = Some(cam.camera_from_reference * ref_from_depth);
    c.depth_unit_mm = 1.0;
    Ok(ColorSetup {
        stream: ColorStream {
            number: t.number,
            format,
            width: t.width,
            height: t.height,
        },
        calibration: c,
        fit,
    })
}

/// The recording's clock offset, the depth delay, the capture period and the shifts that line
/// the two streams up.
pub(super) struct Clocks {
    pub(super) start_offset_ns: i64,
    pub(super) depth_delay_ns: i64,
    pub(super) frame_period_ns: i64,
    pub(super) depth_sync_ns: i64,
    pub(super) color_sync_ns: i64,
}

pub(super) fn read_clocks(
    tags: &[Tag],
    depth: &Track,
    p: &str,
    warnings: &mut Vec<String>,
) -> Result<Clocks> {
    let start_offset_ns = signed_tag(tags, "K4A_START_OFFSET_NS", p)?.unwrap_or(0);
    let depth_delay_ns = signed_tag(tags, "K4A_DEPTH_DELAY_NS", p)?.unwrap_or(0);
    if depth_delay_ns.unsigned_abs() > 1_000_000_000 {
        bail!("{p}: K4A_DEPTH_DELAY_NS = {depth_delay_ns}: more than a second is impossible");
    }
    let frame_period_ns = depth
        .default_duration_ns
        .filter(|&d| (1_000_000..=1_000_000_000).contains(&d))
        .map(|d| d as i64)
        .unwrap_or_else(|| {
            warnings.push(format!(
                "{p}: the DEPTH track gives no frame period; pairing colour within 1/60 s"
            ));
            33_333_333
        });
    // As the SDK's playback: colour is shifted by a positive delay, depth by a negative one,
    // and blocks within half a frame period of each other form one capture.
    let (depth_sync_ns, color_sync_ns) = if depth_delay_ns >= 0 {
        (0, depth_delay_ns)
    } else {
        (-depth_delay_ns, 0)
    };
    Ok(Clocks {
        start_offset_ns,
        depth_delay_ns,
        frame_period_ns,
        depth_sync_ns,
        color_sync_ns,
    })
}

pub(super) fn describe_source(depth: &DepthTrack, color: Option<&ColorStream>) -> String {
    let (w, h) = depth.size();
    let color_text = color
        .map(|c| format!(", colour {} {}x{}", c.format.name(), c.width, c.height))
        .unwrap_or_default();
    format!(
        "Azure Kinect / Orbbec K4A .mkv: depth {} {w}x{h}{color_text}",
        depth.mode.name()
    )
}

/// Where the calibration came from and how closely OpenCV's five terms follow it, for
/// [`RecordingHeader::calibration_source`].
pub(super) fn describe_calibration(
    factory: &FactoryCalibration,
    mode: DepthMode,
    depth_fit: &LensFit,
    color_fit: Option<&LensFit>,
) -> String {
    let serial = factory
        .serial
        .as_deref()
        .map(|s| format!(", serial {s}"))
        .unwrap_or_default();
    let device = factory.device.clone().unwrap_or_else(|| "device".into());
    let (fov_h, fov_v) = depth_field_of_view(mode);
    let mut fits = format!(
        "depth worst {:.3} px (RMS {:.3} px; {:.3} px within its lit {fov_h}x{fov_v} degree \
         field of view)",
        depth_fit.max_residual_px, depth_fit.rms_residual_px, depth_fit.max_residual_in_view_px
    );
    if let Some(f) = color_fit {
        fits += &format!(
            "; colour worst {:.3} px (RMS {:.3} px) over its image",
            f.max_residual_px, f.rms_residual_px
        );
    }
    format!(
        "calibration.json in the recording ({device}{serial} factory calibration); its \
         rational lens model fitted to OpenCV's k1 k2 p1 p2 k3 over each image: {fits}"
    )
}
