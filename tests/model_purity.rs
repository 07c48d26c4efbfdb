//! Keeps `src/model` pure (DESIGN.md): no runtime, actor, HTTP or vision crates, no I/O, no clock
//! reads, and no reaching up into the layers above it. The sources are parsed (syn), so grouped,
//! renamed, relative and glob imports and paths written out in code are all seen; a plain-text scan
//! stays beside it for what syn leaves as tokens (macro bodies).
#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

mod common;

use std::fs;
use std::path::Path;

use syn::visit::Visit;

/// Paths the model must not name (a crate, or a module and everything in it), after `self`,
/// `super` and `crate` are resolved against the file's module.
const FORBIDDEN_PATHS: &[&str] = &[
    "tokio",
    "ractor",
    "axum",
    "opencv",
    "tower",
    "hyper",
    "std::fs",
    "std::net",
    "std::io",
    "std::thread",
    "std::time",
    "std::process",
    "std::env",
    "crate::actors",
    "crate::drivers",
    "crate::api",
    "crate::vision",
    "crate::eval",
    "crate::config",
];

/// Names that read a clock wherever they come from.
const FORBIDDEN_NAMES: &[&str] = &["SystemTime", "Instant"];

const FORBIDDEN_MACROS: &[&str] = &["println", "eprintln", "print", "eprint", "dbg"];

/// What the plain-text scan looks for (in code, not comments): the forbidden paths as written,
/// the clock reads and the print macros, from the lists above (one place to add to).
fn forbidden_text() -> Vec<String> {
    let paths = FORBIDDEN_PATHS.iter().map(|p| (*p).to_owned());
    let clocks =
        FORBIDDEN_NAMES
            .iter()
            .map(|n| if *n == "Instant" { "Instant::now".to_owned() } else { (*n).to_owned() });
    let macros = FORBIDDEN_MACROS.iter().filter(|m| m.ends_with("println")).map(|m| format!("{m}!"));
    paths.chain(clocks).chain(macros).collect()
}

/// Walks a parsed file, resolving every path it names against the module it is in.
struct Checker {
    /// The module being walked, from `crate`.
    module: Vec<String>,
    offences: Vec<String>,
}

impl Checker {
    /// `segments` made absolute: `self`/`super`/`crate` against the current module; a path that
    /// starts elsewhere names a crate (or an item in scope, which is harmless to check too).
    fn resolve(&self, segments: &[String]) -> Vec<String> {
        let mut out = Vec::new();
        let mut rest = segments;
        match segments.first().map(String::as_str) {
            Some("crate") => {
                out.push("crate".to_owned());
                rest = &segments[1..];
            }
            Some("self") | Some("super") => {
                out = self.module.clone();
                while let Some(first) = rest.first().map(String::as_str) {
                    match first {
                        "self" => rest = &rest[1..],
                        "super" => {
                            out.pop();
                            rest = &rest[1..];
                        }
                        _ => break,
                    }
                }
            }
            _ => {}
        }
        out.extend(rest.iter().cloned());
        out
    }

    /// Checks one path; `glob` when it ends in `::*` (everything below it comes into scope).
    fn check(&mut self, segments: &[String], glob: bool) {
        let full = self.resolve(segments);
        let joined = full.join("::");
        for forbidden in FORBIDDEN_PATHS {
            let names_it = joined == *forbidden || joined.starts_with(&format!("{forbidden}::"));
            let glob_over_it = glob && (forbidden.starts_with(&format!("{joined}::")) || joined.is_empty());
            if names_it || glob_over_it {
                let star = if glob { "::*" } else { "" };
                self.offences.push(format!("`{joined}{star}` ({forbidden})"));
            }
        }
        if let Some(name) = full.iter().find(|s| FORBIDDEN_NAMES.contains(&s.as_str())) {
            self.offences.push(format!("`{joined}` ({name})"));
        }
    }

    /// Every path a use-tree brings in, with `prefix` before it.
    fn use_tree(&mut self, prefix: &mut Vec<String>, tree: &syn::UseTree) {
        match tree {
            syn::UseTree::Path(p) => {
                prefix.push(p.ident.to_string());
                self.use_tree(prefix, &p.tree);
                prefix.pop();
            }
            syn::UseTree::Name(syn::UseName { ident })
            | syn::UseTree::Rename(syn::UseRename { ident, .. }) => {
                // `use std::io::{self}` names `std::io`.
                let named = *ident != "self";
                if named {
                    prefix.push(ident.to_string());
                }
                let path = prefix.clone();
                self.check(&path, false);
                if named {
                    prefix.pop();
                }
            }
            syn::UseTree::Glob(_) => {
                let path = prefix.clone();
                self.check(&path, true);
            }
            syn::UseTree::Group(g) => {
                for t in &g.items {
                    self.use_tree(prefix, t);
                }
            }
        }
    }
}

impl<'ast> Visit<'ast> for Checker {
    fn visit_item_use(&mut self, u: &'ast syn::ItemUse) {
        self.use_tree(&mut Vec::new(), &u.tree);
    }

    fn visit_item_extern_crate(&mut self, e: &'ast syn::ItemExternCrate) {
        self.check(&[e.ident.to_string()], false);
    }

    fn visit_item_mod(&mut self, m: &'ast syn::ItemMod) {
        self.module.push(m.ident.to_string());
        syn::visit::visit_item_mod(self, m);
        self.module.pop();
    }

    fn visit_path(&mut self, p: &'ast syn::Path) {
        let segments: Vec<String> = p.segments.iter().map(|s| s.ident.to_string()).collect();
        self.check(&segments, false);
        syn::visit::visit_path(self, p);
    }

    fn visit_macro(&mut self, m: &'ast syn::Macro) {
        if let Some(name) = m.path.get_ident().map(|i| i.to_string()) {
            if FORBIDDEN_MACROS.contains(&name.as_str()) {
                self.offences.push(format!("`{name}!`"));
            }
        }
        syn::visit::visit_macro(self, m);
    }
}

/// What `source`, the file of module `module` (e.g. `["crate", "model", "pose"]`), names that the
/// model must not.
fn offences(source: &str, module: &[&str]) -> Vec<String> {
    let file = syn::parse_file(source).unwrap_or_else(|e| panic!("does not parse: {e}"));
    let mut checker =
        Checker { module: module.iter().map(|s| (*s).to_owned()).collect(), offences: Vec::new() };
    checker.visit_file(&file);
    checker.offences
}

/// The module path of a file under `src/`.
fn module_of(src: &Path, file: &Path) -> Vec<String> {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut module = vec!["crate".to_owned()];
    module.extend(rel.iter().map(|c| c.to_string_lossy().into_owned()));
    if module.last().is_some_and(|m| m == "mod") {
        module.pop();
    }
    module
}

#[test]
fn model_imports_nothing_it_must_not() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    common::rust_files(&src.join("model"), &mut files);
    assert!(files.len() >= 10, "expected the model's files, found {files:?}");
    let mut found = Vec::new();
    let text_words = forbidden_text();
    for file in &files {
        let text = fs::read_to_string(file).unwrap();
        let module = module_of(&src, file);
        let module: Vec<&str> = module.iter().map(String::as_str).collect();
        for o in offences(&text, &module) {
            found.push(format!("{}: {o}", file.display()));
        }
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for word in &text_words {
                if code.contains(word) {
                    found.push(format!("{}:{}: `{}` in: {}", file.display(), n + 1, word, line.trim()));
                }
            }
        }
    }
    assert!(found.is_empty(), "src/model must stay pure:\n{}", found.join("\n"));
}

#[test]
fn the_checker_sees_grouped_renamed_relative_and_written_out_paths() {
    let model = ["crate", "model", "pose"];
    let count = |src: &str| offences(src, &model).len();
    // The import the plain-text scan let through, and its relatives.
    assert_eq!(
        offences("use std::{fs, time};", &model).len(),
        2,
        "{:?}",
        offences("use std::{fs, time};", &model)
    );
    assert_eq!(count("use std::{io::{self, Read}, collections::BTreeMap};"), 2); // std::io, std::io::Read
    assert_eq!(count("use std::{\n    net as n,\n};"), 1);
    assert_eq!(count("use ::tokio::sync::mpsc;"), 1);
    assert_eq!(count("use std::*;"), 7, "a glob over std brings in every forbidden std module");
    assert_eq!(count("use crate::{model::angle, config::Config};"), 1);
    assert_eq!(count("use super::super::actors::Thing;"), 1, "super::super from model::pose is the crate");
    assert_eq!(count("mod tests { use super::super::super::drivers::X; }"), 1);
    assert_eq!(count("fn f() { let _ = std::fs::read(\"x\"); }"), 1);
    assert_eq!(count("fn f() -> Option<std::time::Duration> { None }"), 1);
    assert_eq!(count("fn f() { let t = Instant::now(); }"), 1);
    assert_eq!(count("fn f() { println!(\"x\"); }"), 1);
    assert_eq!(count("extern crate opencv;"), 1);
    // And what the model may use.
    let clean = "use super::angle::wrap_angle;\nuse super::*;\nuse crate::model::belief::Belief;\n\
                 use std::{collections::BTreeMap, f64::consts::PI};\nuse nalgebra::{Matrix3, Vector3};\n\
                 fn f() -> Result<(), std::fmt::Error> { let _ = core::f64::EPSILON; Ok(()) }";
    assert_eq!(offences(clean, &model), Vec::<String>::new());
}
