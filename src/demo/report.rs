//! `report.html`: one self-contained page (inline PNG and SVG as data URIs, no script, no
//! network) with a section per stage, the stage timings, and the failure when there was one.

use super::DemoOptions;
use crate::eval::svg::escape;
use anyhow::Result;
use base64::Engine as _;
use image::RgbImage;
use std::fmt::Write as _;
use std::path::Path;

/// A picture with its caption, ready to inline.
#[derive(Debug, Clone)]
pub struct Figure {
    /// `data:` URI of the image.
    pub uri: String,
    pub caption: String,
}

impl Figure {
    pub fn png(image: &RgbImage, caption: &str) -> Result<Figure> {
        let mut bytes = Vec::new();
        image.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )?;
        Ok(Figure {
            uri: format!("data:image/png;base64,{}", base64_of(&bytes)),
            caption: caption.into(),
        })
    }

    /// An SVG document, inlined as an image so that its ids and styles stay its own.
    pub fn svg(svg: &str, caption: &str) -> Figure {
        Figure {
            uri: format!("data:image/svg+xml;base64,{}", base64_of(svg.as_bytes())),
            caption: caption.into(),
        }
    }
}

fn base64_of(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// One stage's part of the page: paragraphs, figure rows and tables, in order.
#[derive(Debug, Clone, Default)]
pub struct Section {
    pub id: String,
    pub title: String,
    html: String,
}

impl Section {
    pub fn new(id: &str, title: &str) -> Section {
        Section {
            id: id.into(),
            title: title.into(),
            html: String::new(),
        }
    }

    /// A stage with nothing to show but its line in the timings.
    pub fn hidden() -> Section {
        Section::default()
    }

    pub fn is_hidden(&self) -> bool {
        self.id.is_empty()
    }

    pub fn text(mut self, text: &str) -> Section {
        let _ = write!(self.html, "<p>{}</p>", escape(text));
        self
    }

    pub fn figures(mut self, figures: Vec<Figure>) -> Section {
        self.html.push_str(r#"<div class="row">"#);
        for f in figures {
            let _ = write!(
                self.html,
                r#"<figure><img src="{}" alt="{}"><figcaption>{}</figcaption></figure>"#,
                f.uri,
                escape(&f.caption),
                escape(&f.caption)
            );
        }
        self.html.push_str("</div>");
        self
    }

    /// Links to files beside the report (relative paths, so the folder can be moved whole).
    pub fn links(mut self, links: &[(&str, &str)]) -> Section {
        self.html.push_str("<p>");
        for (i, (href, what)) in links.iter().enumerate() {
            if i > 0 {
                self.html.push_str(" &middot; ");
            }
            let _ = write!(
                self.html,
                r#"<a href="{}" download>{}</a>"#,
                escape(href),
                escape(what)
            );
        }
        self.html.push_str("</p>");
        self
    }

    pub fn table(mut self, header: &[&str], rows: Vec<Vec<String>>) -> Section {
        self.html.push_str("<table>");
        if header.iter().any(|h| !h.is_empty()) {
            self.html.push_str("<tr>");
            for h in header {
                let _ = write!(self.html, "<th>{}</th>", escape(h));
            }
            self.html.push_str("</tr>");
        }
        for row in rows {
            self.html.push_str("<tr>");
            for cell in row {
                let _ = write!(self.html, "<td>{}</td>", escape(&cell));
            }
            self.html.push_str("</tr>");
        }
        self.html.push_str("</table>");
        self
    }
}

/// A finished stage.
#[derive(Debug, Clone)]
pub struct StageRow {
    pub name: String,
    pub seconds: f64,
    pub line: String,
}

/// The page, built up as the stages finish.
#[derive(Debug, Clone)]
pub struct Report {
    intro: String,
    pub stages: Vec<StageRow>,
    sections: Vec<Section>,
    warnings: Vec<String>,
    failure: Option<(String, String)>,
    pub delta_mm: Option<f64>,
}

impl Report {
    pub fn new(options: &DemoOptions, template: &str) -> Report {
        Report {
            intro: format!(
                "Person {}, motion {}, template {template}; {} scan frames a view, {} sequence frames, {}-triangle tracking model, {} particles x {} generations, seed {}.",
                options.person,
                options.motion,
                options.scan_frames,
                options.frames,
                options.faces,
                options.particles,
                options.generations,
                options.seed
            ),
            stages: Vec::new(),
            sections: Vec::new(),
            warnings: Vec::new(),
            failure: None,
            delta_mm: None,
        }
    }

    pub fn add_stage(&mut self, name: &str, seconds: f64, line: &str, section: Section) {
        self.stages.push(StageRow {
            name: name.into(),
            seconds,
            line: line.into(),
        });
        if !section.is_hidden() {
            self.sections.push(section);
        }
    }

    pub fn warn(&mut self, warning: &str) {
        self.warnings.push(warning.into());
    }

    pub fn fail(&mut self, stage: &str, error: &str) {
        self.failure = Some((stage.into(), error.into()));
    }

    /// The whole page.
    pub fn html(&self) -> String {
        let mut s = String::new();
        s.push_str(concat!(
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">",
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">",
            "<title>avatar demo report</title><style>",
            "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;background:#fff}",
            "h1{font-size:1.6em}h2{font-size:1.25em;margin-top:2em;border-bottom:1px solid #ccc}",
            ".row{display:flex;flex-wrap:wrap;gap:12px}figure{margin:0}",
            "figure img{display:block;max-width:100%;border:1px solid #ddd}",
            "figcaption{font-size:.85em;color:#555;text-align:center}",
            "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}",
            ".delta{font-size:1.3em;font-weight:bold}.error{background:#fde8e8;border:1px solid #d33;padding:1em}",
            ".warn{color:#8a5a00}",
            ".strip figure img{width:320px}",
            "</style></head><body>\n"
        ));
        s.push_str("<h1>avatar demo: scan, rig, decimate, track, evaluate</h1>");
        let _ = write!(s, "<p>{}</p>", escape(&self.intro));
        if let Some(d) = self.delta_mm {
            let _ = write!(
                s,
                r#"<p class="delta" id="delta">Δ = {d:.1} mm (mean joint error of the tracked poses)</p>"#
            );
        }
        if let Some((stage, error)) = &self.failure {
            let _ = write!(
                s,
                r#"<div class="error" id="failure"><b>Stage `{}` failed:</b> {}<br>The sections below are the stages that ran.</div>"#,
                escape(stage),
                escape(error)
            );
        }
        s.push_str(r#"<h2 id="timings">Stages and timings</h2><table><tr><th>stage</th><th>time (s)</th><th>result</th></tr>"#);
        let mut total = 0.0;
        for st in &self.stages {
            total += st.seconds;
            let _ = write!(
                s,
                "<tr><td>{}</td><td>{:.1}</td><td>{}</td></tr>",
                escape(&st.name),
                st.seconds,
                escape(&st.line)
            );
        }
        if let Some((stage, _)) = &self.failure {
            let _ = write!(
                s,
                "<tr><td>{}</td><td></td><td>failed</td></tr>",
                escape(stage)
            );
        }
        let _ = write!(
            s,
            "<tr><th>all</th><th>{total:.1}</th><th></th></tr></table>"
        );
        if !self.warnings.is_empty() {
            s.push_str(r#"<ul class="warn">"#);
            for w in &self.warnings {
                let _ = write!(s, "<li>{}</li>", escape(w));
            }
            s.push_str("</ul>");
        }
        for sec in &self.sections {
            let class = if sec.id == "track" {
                r#" class="strip""#
            } else {
                ""
            };
            let _ = write!(
                s,
                r#"<section id="{}"{class}><h2>{}</h2>{}</section>"#,
                escape(&sec.id),
                escape(&sec.title),
                sec.html
            );
        }
        s.push_str("\n</body></html>\n");
        s
    }

    /// Writes the page (to a temporary name, then renamed).
    pub fn write(&self, path: &Path) -> Result<()> {
        crate::io::atomic::write_bytes(path, self.html().as_bytes())
    }
}
