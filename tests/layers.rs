//! Keeps the layers of DESIGN.md in one direction: a module of `src/` refers only to modules below
//! it (`model`, `sync` ← `vision`, `report` ← `config` ← `drivers` ← `actors` ← `eval`, `store` ←
//! `api` ← `cli`). Every `crate::…` path counts — `use` lines, grouped `use crate::{a, b}` trees and paths
//! inside code — except in comments and in `#[cfg(test)]` items (a unit test may use a fixture from
//! any layer, e.g. vision's tests draw frames with the simulator's renderer).
#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

mod common;

use std::collections::BTreeSet;
use std::fs;
use std::path::Path;

/// Each top-level module's rank: it may refer to modules of a lower rank only.
const RANKS: &[(&str, u32)] = &[
    ("model", 0),
    ("sync", 0),
    ("vision", 1),
    ("report", 1),
    ("config", 2),
    ("drivers", 3),
    ("actors", 4),
    ("eval", 5),
    ("store", 5),
    ("api", 6),
    ("cli", 7),
];

fn rank(module: &str) -> Option<u32> {
    RANKS.iter().find(|(m, _)| *m == module).map(|(_, r)| *r)
}

/// The text without comments and without `#[cfg(test)]` items (attribute through the item's
/// closing brace, or its `;`).
fn product_code(text: &str) -> String {
    let no_comments: String =
        text.lines().map(|l| l.split("//").next().unwrap_or("")).collect::<Vec<_>>().join("\n");
    let mut out = String::new();
    let mut rest = no_comments.as_str();
    while let Some(at) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..at]);
        let item = &rest[at..];
        let (brace, semi) = (item.find('{'), item.find(';'));
        let end = match (brace, semi) {
            (Some(b), Some(s)) if s < b => s + 1,
            (Some(b), _) => {
                let mut depth = 0usize;
                let mut end = item.len();
                for (i, c) in item[b..].char_indices() {
                    match c {
                        '{' => depth += 1,
                        '}' => {
                            depth -= 1;
                            if depth == 0 {
                                end = b + i + 1;
                                break;
                            }
                        }
                        _ => {}
                    }
                }
                end
            }
            (None, Some(s)) => s + 1,
            (None, None) => item.len(),
        };
        rest = &item[end..];
    }
    out.push_str(rest);
    out
}

/// The top-level modules a piece of code refers to through `crate::` (and, in a top-level
/// module's own files, through `super::`, which is the crate root there).
fn referenced(code: &str, super_is_crate: bool) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    let mut prefixes = vec!["crate::"];
    if super_is_crate {
        prefixes.push("super::");
    }
    for prefix in prefixes {
        for (at, _) in code.match_indices(prefix) {
            let before = code[..at].chars().next_back();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                continue;
            }
            let after = &code[at + prefix.len()..];
            if let Some(group) = after.strip_prefix('{') {
                // `crate::{a::b, c}`: the first segment of each top-level entry.
                let mut depth = 0usize;
                let mut entry_start = true;
                for part in group.split_inclusive(['{', '}', ',']) {
                    if depth == 0 && entry_start {
                        let name: String = part
                            .trim_start()
                            .chars()
                            .take_while(|c| c.is_alphanumeric() || *c == '_')
                            .collect();
                        if !name.is_empty() {
                            found.insert(name);
                        }
                    }
                    match part.chars().last() {
                        Some('{') => {
                            depth += 1;
                            entry_start = false;
                        }
                        Some('}') if depth == 0 => break,
                        Some('}') => depth -= 1,
                        Some(',') => entry_start = depth == 0,
                        _ => entry_start = false,
                    }
                }
            } else {
                let name: String = after.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                if !name.is_empty() {
                    found.insert(name);
                }
            }
        }
    }
    found
}

#[test]
fn the_reader_finds_what_a_file_refers_to() {
    let code = product_code(
        "use crate::{actors::x, model::{a, b}, report};\n\
         // use crate::api::nothing;\n\
         fn f() { crate::eval::go(); supercrate::x(); }\n\
         #[cfg(test)]\nmod tests { use crate::cli::y; fn g() { if true { } } }\n\
         #[cfg(test)]\nmod more;\n\
         use crate::drivers::Z;",
    );
    let found: Vec<String> = referenced(&code, false).into_iter().collect();
    assert_eq!(found, ["actors", "drivers", "eval", "model", "report"]);
    assert_eq!(referenced("use super::model::x;", true).into_iter().collect::<Vec<_>>(), ["model"]);
    assert!(referenced("use super::model::x;", false).is_empty());
}

#[test]
fn every_module_refers_only_to_the_layers_below_it() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    common::rust_files(&src, &mut files);
    let mut offences = Vec::new();
    let mut checked = 0;
    for file in &files {
        let relative = file.strip_prefix(&src).unwrap();
        let parts: Vec<&str> = relative.iter().map(|p| p.to_str().unwrap()).collect();
        // A module's unit tests in files of their own.
        if parts.last() == Some(&"tests.rs") || matches!(parts.as_slice(), ["lib.rs"] | ["main.rs"]) {
            continue;
        }
        let module = parts[0].trim_end_matches(".rs");
        let own = rank(module).unwrap_or_else(|| panic!("{module} has no rank in RANKS: give it one"));
        let super_is_crate = parts.len() == 1 || (parts.len() == 2 && parts[1] == "mod.rs");
        let code = product_code(&fs::read_to_string(file).unwrap());
        checked += 1;
        for other in referenced(&code, super_is_crate) {
            if other == module {
                continue;
            }
            match rank(&other) {
                Some(r) if r < own => {}
                Some(_) => offences.push(format!("{}: {module} refers to {other}", relative.display())),
                None => {}
            }
        }
    }
    assert!(checked > 50, "expected the crate's files, checked {checked}");
    assert!(offences.is_empty(), "modules reaching up or sideways:\n{}", offences.join("\n"));
}

#[test]
fn a_file_over_600_lines_says_why_in_its_module_doc() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    common::rust_files(&src, &mut files);
    let mut unexplained = Vec::new();
    for file in &files {
        let text = fs::read_to_string(file).unwrap();
        let doc: Vec<&str> = text.lines().take_while(|l| l.starts_with("//!")).collect();
        // The reason names the length, e.g. "(Over 600 lines with its unit tests …)".
        if text.lines().count() > 600 && !doc.iter().any(|l| l.contains("lines")) {
            unexplained.push(format!("{} ({} lines)", file.display(), text.lines().count()));
        }
    }
    assert!(
        unexplained.is_empty(),
        "split these files or say in their module doc why not:\n{}",
        unexplained.join("\n")
    );
}
