//! The opt-in per-frame log: one self-contained SVG with the colour frame, the detections, the
//! estimated skeleton, the ground truth when known, box B and the score terms.

use super::tracker::FrameEstimate;
use crate::geom::Intrinsics;
use crate::io::ground_truth::JointSet;
use base64::Engine as _;
use nalgebra::Point3;
use std::fmt::Write as _;

/// Bones between evaluation joints (`pose::EVAL_JOINTS` order) for drawing.
pub const BONES: [(usize, usize); 14] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (0, 4),
    (4, 5),
    (5, 6),
    (0, 7),
    (0, 10),
    (7, 10),
    (7, 8),
    (8, 9),
    (10, 11),
    (11, 12),
    (1, 4),
];

/// The SVG of one tracked frame; `color` is an encoded image (bytes, MIME type) in the depth
/// camera's pixels.
pub fn frame_svg(
    stem: &str,
    e: &FrameEstimate,
    color: Option<(&[u8], &str)>,
    truth: Option<&JointSet>,
    k: &Intrinsics,
) -> String {
    let (w, h) = (k.width, k.height);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}">"#
    );
    let _ = write!(s, r##"<rect width="{w}" height="{h}" fill="#202020"/>"##);
    if let Some((bytes, mime)) = color {
        let b64 = base64::engine::general_purpose::STANDARD.encode(bytes);
        let _ = write!(
            s,
            r#"<image width="{w}" height="{h}" href="data:{mime};base64,{b64}"/>"#
        );
    }
    let b = e.box_px;
    let _ = write!(
        s,
        r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#ffd000" stroke-dasharray="6 4"/>"##,
        b.min.0,
        b.min.1,
        b.max.0 - b.min.0,
        b.max.1 - b.min.1
    );
    let project = |p: &Point3<f32>| k.project(p).map(|q| (q.x, q.y));
    if let Some(t) = truth {
        let pts: Vec<Option<(f32, f32)>> = t.iter().map(|p| p.as_ref().and_then(project)).collect();
        skeleton(&mut s, &pts, "#40a0ff", "4 3");
    }
    let est: Vec<Option<(f32, f32)>> = e.joints.iter().map(project).collect();
    skeleton(&mut s, &est, "#30e060", "");
    for p in e.joints_2d_px.iter().flatten() {
        let _ = write!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="4" fill="none" stroke="#ff5030" stroke-width="2"/>"##,
            p.x, p.y
        );
    }
    let sc = e.score;
    let _ = write!(
        s,
        r##"<text x="8" y="18" font-family="monospace" font-size="13" fill="#ffffff">frame {stem}  E {:.1}  E_D {:.1} mm  E_J2D {:.1} px  E_J3D {:.1} mm  {} joints{}</text>"##,
        sc.total,
        sc.depth_mm,
        sc.joints_2d_px,
        sc.joints_3d_mm,
        e.detected,
        if e.initialised { "  (initialised)" } else { "" }
    );
    let _ = write!(
        s,
        r##"<text x="8" y="{}" font-family="monospace" font-size="12" fill="#ffffff"><tspan fill="#30e060">estimate</tspan>  <tspan fill="#40a0ff">ground truth</tspan>  <tspan fill="#ff5030">detections</tspan>  <tspan fill="#ffd000">box B</tspan></text>"##,
        h - 8
    );
    s.push_str("</svg>\n");
    s
}

fn skeleton(s: &mut String, pts: &[Option<(f32, f32)>], colour: &str, dash: &str) {
    for &(a, b) in &BONES {
        if let (Some(p), Some(q)) = (pts[a], pts[b]) {
            let _ = write!(
                s,
                r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{colour}" stroke-width="3" stroke-dasharray="{dash}" stroke-linecap="round"/>"#,
                p.0, p.1, q.0, q.1
            );
        }
    }
    for p in pts.iter().flatten() {
        let _ = write!(
            s,
            r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{colour}"/>"#,
            p.0, p.1
        );
    }
}
