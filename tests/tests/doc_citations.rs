//! Every `docs/<page>.md, "Title"` citation in the code, configs, scripts and
//! docs names a heading that exists in that page, so that renaming a
//! section cannot silently break the places that point at it.
//!
//! A citation is `docs/<page>.md` followed by a comma and a quoted title;
//! between them, and inside a title that wraps, the comment markers of the
//! citing file (`//`, `///`, `//!`, `#`) and line breaks are whitespace. A
//! title matches a heading (`#`, `##`, … at the start of a line) when both
//! are equal after dropping backticks and collapsing whitespace, or when the
//! title is the heading's text before its first " (" or ": "; a bold
//! run-in title at the start of a paragraph or list item counts as a
//! heading.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Files that may cite the docs: sources, configs, scripts and the docs
/// themselves (build outputs, run folders and git internals left out).
fn citing_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if p.is_dir() {
            if !matches!(
                name.as_str(),
                "target" | "runs" | ".git" | ".libtorch" | "build"
            ) {
                citing_files(&p, out);
            }
        } else if matches!(
            p.extension().and_then(|x| x.to_str()),
            Some("rs" | "toml" | "py" | "sh" | "md")
        ) {
            out.push(p);
        }
    }
}

fn normalise(s: &str) -> String {
    s.replace('`', "")
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

/// Removes comment markers that follow a line break, so that a wrapped
/// citation reads as one line.
fn unwrap_comments(s: &str) -> String {
    let mut out = String::new();
    for (i, line) in s.split('\n').enumerate() {
        if i > 0 {
            out.push(' ');
        }
        let t = line.trim_start();
        let t = ["//!", "///", "//", "#"]
            .iter()
            .find_map(|m| t.strip_prefix(m))
            .unwrap_or(t);
        out.push_str(t);
    }
    out
}

/// `(page, title, line)` for each citation in `text`.
fn citations(text: &str) -> Vec<(String, String, usize)> {
    let mut found = Vec::new();
    let bytes = text.as_bytes();
    let mut from = 0;
    while let Some(off) = text[from..].find("docs/") {
        let start = from + off;
        from = start + 5;
        let rest = &text[from..];
        let Some(md) = rest.find(".md") else { break };
        let page = &rest[..md];
        if page.is_empty()
            || !page
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'/')
        {
            continue;
        }
        let mut i = from + md + 3;
        if bytes.get(i) != Some(&b',') {
            continue;
        }
        i += 1;
        // whitespace and comment markers up to the opening quote
        let gap_end = text[i..]
            .find(|c: char| !(c.is_whitespace() || c == '/' || c == '!' || c == '#' || c == '\\'))
            .map(|k| i + k);
        let Some(q) = gap_end else { continue };
        if bytes[q] != b'"' || text[i..q].matches('\n').count() > 1 {
            continue;
        }
        let Some(close) = text[q + 1..].find('"') else {
            continue;
        };
        // a citation inside a quoted string: `\"Title\"`
        let raw = text[q + 1..q + 1 + close].trim_end_matches('\\');
        if raw.matches('\n').count() > 2 {
            continue;
        }
        let line = text[..start].matches('\n').count() + 1;
        found.push((
            format!("docs/{page}.md"),
            normalise(&unwrap_comments(raw)),
            line,
        ));
    }
    found
}

/// A heading's title and the short forms a citation may use: the title
/// before its parenthesis or colon ("Options (`DataConfig`, TOML)" is cited
/// as "Options", "Closed loop: `bkd sim eval …`" as "Closed loop").
fn insert_title(out: &mut BTreeSet<String>, title: &str) {
    let full = normalise(title);
    for cut in [" (", ": "] {
        if let Some(k) = full.find(cut) {
            out.insert(full[..k].to_string());
        }
    }
    out.insert(full);
}

fn headings(page: &Path) -> Option<BTreeSet<String>> {
    let text = std::fs::read_to_string(page).ok()?;
    let mut in_code = false;
    let mut out = BTreeSet::new();
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_code = !in_code;
        }
        if !in_code && line.starts_with('#') {
            insert_title(&mut out, line.trim_start_matches('#'));
        } else if !in_code {
            // a bold run-in title, "**Camera resolution.** The cameras …" or
            // "- **Lights**: one per …", is cited like a heading
            let t = line.trim_start().trim_start_matches("- ");
            if let Some(rest) = t.strip_prefix("**")
                && let Some(end) = rest.find("**")
            {
                let title = rest[..end].trim_end_matches(['.', ':']);
                insert_title(&mut out, title);
            }
        }
    }
    Some(out)
}

#[test]
fn every_section_citation_names_an_existing_heading() {
    let root = root();
    let mut files = Vec::new();
    for d in [
        "crates", "tests", "xtask", "scripts", "configs", "agents", "docs", "models",
    ] {
        citing_files(&root.join(d), &mut files);
    }
    files.push(root.join("README.md"));
    let mut pages: BTreeMap<String, Option<BTreeSet<String>>> = BTreeMap::new();
    let mut checked = 0;
    let mut broken = Vec::new();
    for f in &files {
        // this file's own examples are not citations
        if f.ends_with("tests/tests/doc_citations.rs") {
            continue;
        }
        let Ok(text) = std::fs::read_to_string(f) else {
            continue;
        };
        for (page, title, line) in citations(&text) {
            let heads = pages
                .entry(page.clone())
                .or_insert_with(|| headings(&root.join(&page)));
            checked += 1;
            let rel = f.strip_prefix(&root).unwrap_or(f).display().to_string();
            match heads {
                None => broken.push(format!("{rel}:{line}: {page} does not exist")),
                Some(h) if !h.contains(&title) => {
                    broken.push(format!("{rel}:{line}: {page} has no heading \"{title}\""))
                }
                Some(_) => {}
            }
        }
    }
    // the scan found the citations it exists for (there are dozens)
    assert!(
        checked >= 40,
        "only {checked} citations found: the scanner is broken"
    );
    assert!(
        broken.is_empty(),
        "{} of {checked} section citations are broken:\n{}",
        broken.len(),
        broken.join("\n")
    );
}

#[test]
fn the_scanner_reads_wrapped_and_commented_citations() {
    let text = "see docs/a.md, \"One\" and\n/// (docs/b-c.md,\n/// \"Two words\n/// wrapped\")\n# docs/x.md \"not a citation\"\nsource = \"(docs/e.md, \\\"Esc\\\")\"";
    let c = citations(text);
    assert_eq!(
        c,
        vec![
            ("docs/a.md".into(), "One".into(), 1),
            ("docs/b-c.md".into(), "Two words wrapped".into(), 2),
            ("docs/e.md".into(), "Esc".into(), 6),
        ]
    );
    assert_eq!(normalise(" `bkd eval`  compare "), "bkd eval compare");
}
