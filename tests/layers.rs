//! The direction of the arrows (`docs/architecture.md`): every `crate::` path in `src/`, outside
//! a file's unit tests, names a module on a lower layer than the file's own. A new import that
//! runs sideways or up fails here with the file and the two modules.

use std::path::Path;

/// Layers from the top, as the diagram in `docs/architecture.md` draws them.
const LAYERS: &[&[&str]] = &[
    &["main"],
    &["cli"],
    &["demo"],
    &["track"],
    &["scan", "rig", "detect", "synth", "export", "eval"],
    &["models"],
    &["decimate"],
    &["render"],
    &["live"],
    &["io"],
    &["body"],
    &["geom", "mesh"],
    &["error", "bail_input"],
];

fn depth(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// Module names a source text refers to as `crate::name` or inside `crate::{a, b::c}`.
fn referenced(text: &str) -> Vec<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = Vec::new();
    for (i, _) in text.match_indices("crate::") {
        let rest = &text[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            let inner = &group[..group.find('}').unwrap_or(group.len())];
            let mut depth_braces = 0;
            let mut start = true;
            for (j, c) in inner.char_indices() {
                match c {
                    '{' => depth_braces += 1,
                    '}' => depth_braces -= 1,
                    ',' if depth_braces == 0 => start = true,
                    c if c.is_whitespace() => {}
                    _ if start => {
                        out.push(ident(&inner[j..]));
                        start = false;
                    }
                    _ => {}
                }
            }
        } else {
            out.push(ident(rest));
        }
    }
    out
}

fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            walk(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn every_import_runs_down_the_layers() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    walk(&src, &mut files);
    assert!(files.len() > 100, "{} source files", files.len());
    let mut wrong = Vec::new();
    for file in &files {
        let rel = file.strip_prefix(&src).unwrap();
        if rel.file_name().is_some_and(|n| n == "tests.rs") || rel == Path::new("lib.rs") {
            continue;
        }
        let first = rel
            .components()
            .next()
            .unwrap()
            .as_os_str()
            .to_string_lossy();
        let own = first.trim_end_matches(".rs").to_string();
        let Some(own_depth) = depth(&own) else {
            panic!(
                "{}: module {own} is on no layer of this test",
                rel.display()
            );
        };
        let text = std::fs::read_to_string(file).unwrap();
        let body = &text[..text.find("#[cfg(test)]").unwrap_or(text.len())];
        for name in referenced(body) {
            if name == own {
                continue;
            }
            match depth(&name) {
                Some(d) if d > own_depth => {}
                Some(_) => wrong.push(format!("{}: {own} -> {name}", rel.display())),
                None => wrong.push(format!("{}: crate::{name} is on no layer", rel.display())),
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports against the layers:\n{}",
        wrong.join("\n")
    );
}

#[test]
fn the_reference_scan_finds_grouped_imports() {
    let names = referenced(
        "use crate::{io::depth, geom::{Intrinsics, plane}};\nlet x = crate::mesh::Mesh;",
    );
    assert_eq!(names, ["io", "geom", "mesh"]);
}
