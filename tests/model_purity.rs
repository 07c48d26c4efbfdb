//! Keeps `src/model` pure (DESIGN.md): no runtime, actor, HTTP or vision crates, no I/O, no clock
//! reads, and no reaching up into the layers above it.
#![allow(clippy::unwrap_used)] // test helpers outside #[test] fns

mod common;

use std::fs;
use std::path::Path;

const FORBIDDEN: &[&str] = &[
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
    "SystemTime",
    "Instant::now",
    "crate::actors",
    "crate::drivers",
    "crate::api",
    "crate::vision",
    "crate::eval",
    "crate::config",
    "println!",
    "eprintln!",
];

#[test]
fn model_imports_nothing_it_must_not() {
    let mut files = Vec::new();
    common::rust_files(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src/model"), &mut files);
    assert!(files.len() >= 10, "expected the model's files, found {files:?}");
    let mut offences = Vec::new();
    for file in &files {
        let text = fs::read_to_string(file).unwrap();
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for word in FORBIDDEN {
                if code.contains(word) {
                    offences.push(format!("{}:{}: `{}` in: {}", file.display(), n + 1, word, line.trim()));
                }
            }
        }
    }
    assert!(offences.is_empty(), "src/model must stay pure:\n{}", offences.join("\n"));
}
