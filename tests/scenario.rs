//! `fleetloc scenario generate` end to end: the binary writes a scenario that `check-config`
//! accepts and that loads equal to the library's; arguments out of range are refused by name.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Output};

use fleetloc::config::generate::{generate, GenerateOptions};
use fleetloc::config::Config;

fn fleetloc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fleetloc")).args(args).output().unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn a_generated_scenario_file_passes_check_config() {
    let dir = std::env::temp_dir().join(format!("fleetloc-scenario-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("gen-3.toml");
    let path = file.to_str().unwrap();
    let made = fleetloc(&["scenario", "generate", "--seed", "3", "--out", path]);
    assert!(made.status.success(), "{}", text(&made.stderr));
    let checked = fleetloc(&["check-config", "--config", path]);
    let stdout = text(&checked.stdout);
    assert!(checked.status.success(), "{stdout}\n{}", text(&checked.stderr));
    assert!(stdout.contains(&format!("{path}: ok")), "{stdout}");
    assert!(stdout.contains("scenario \"generated-3\""), "{stdout}");
    // The file is the library's scenario for that seed, and stdout without --out is the same file.
    let loaded = Config::load(&file).unwrap();
    assert_eq!(loaded, generate(3, &GenerateOptions::default()).unwrap());
    let printed = fleetloc(&["scenario", "generate", "--seed", "3"]);
    assert!(printed.status.success());
    assert_eq!(text(&printed.stdout), std::fs::read_to_string(&file).unwrap());
    // Fixed options are honoured and recorded.
    let fixed = fleetloc(&["scenario", "generate", "--seed", "4", "--members", "5", "--noise-scale", "2"]);
    assert!(fixed.status.success(), "{}", text(&fixed.stderr));
    let config = Config::from_toml_str(&text(&fixed.stdout), "stdout").unwrap();
    assert_eq!(config.members().len(), 5);
    assert!(config.scenario.description.contains("--seed 4 --members 5 --noise-scale 2"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn out_of_range_arguments_are_clear_errors() {
    for (args, expected) in [
        (&["--members", "9"][..], "invalid value '9' for '--members <K>': 9 is not in 1..=8"),
        (&["--members", "0"][..], "0 is not in 1..=8"),
        (&["--noise-scale", "2.5"][..], "2.5 is not between 1 and 2"),
        (&["--noise-scale", "loud"][..], "\"loud\" is not a number"),
    ] {
        let mut all = vec!["scenario", "generate", "--seed", "1"];
        all.extend_from_slice(args);
        let run = fleetloc(&all);
        let stderr = text(&run.stderr);
        assert!(!run.status.success(), "{args:?} accepted");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        assert!(run.stdout.is_empty(), "{args:?} printed a scenario");
    }
    let no_seed = fleetloc(&["scenario", "generate"]);
    assert!(!no_seed.status.success());
    assert!(text(&no_seed.stderr).contains("--seed"), "{}", text(&no_seed.stderr));
}
