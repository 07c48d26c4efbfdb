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

#[test]
fn eval_generated_keeps_each_scenario_next_to_its_report_and_exits_by_its_verdict() {
    let dir = std::env::temp_dir().join(format!("fleetloc-eval-generated-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.to_str().unwrap();
    let run = fleetloc(&[
        "eval",
        "--generated",
        "2",
        "--seed",
        "21",
        "--members",
        "1",
        "--duration-s",
        "8",
        "--out",
        out,
    ]);
    let (stdout, stderr) = (text(&run.stdout), text(&run.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let runs = report["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2, "{report}");
    for (run, seed) in runs.iter().zip([21, 22]) {
        assert_eq!(run["seed"], seed);
        // The scenario that ran is the generator's for that seed (with the run's length), and its
        // mission report is beside it.
        let file = dir.join(run["scenario_file"].as_str().unwrap());
        let mut expected = generate(seed, &GenerateOptions { members: Some(1), noise_scale: None }).unwrap();
        expected.scenario.duration_s = 8.0;
        assert_eq!(Config::load(&file).unwrap(), expected);
        let mission: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("generated-{seed}.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(mission["robots"].as_array().unwrap().len(), 2, "{mission}");
        assert_eq!(run["robots"].as_array().unwrap().len(), 2, "{run}");
    }
    // The verdict decides the exit status; the table names every robot.
    let met = runs
        .iter()
        .filter(|r| {
            r["failure"].is_null()
                && r["robots"].as_array().unwrap().iter().all(|x| x["misses"].as_array().unwrap().is_empty())
        })
        .count();
    assert!(stdout.contains(&format!("{met} of 2 generated scenarios met every target")), "{stdout}");
    let expected_code = if met == 2 { 0 } else { i32::from(fleetloc::cli::EXIT_SHORT_OF_RESULT) };
    assert_eq!(run.status.code(), Some(expected_code), "{stdout}\n{stderr}");
    let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
    assert_eq!(md.matches("| 21 | 1 |").count(), 2, "{md}");
    assert!(md.contains(&format!("{met} of 2 met every target")), "{md}");
    // Arguments that belong to the paper's evaluation are refused with --generated.
    let both = fleetloc(&["eval", "--generated", "2", "--runs", "3", "--out", out]);
    assert_eq!(both.status.code(), Some(2), "{}", text(&both.stderr));
}

/// Generated scenarios through a whole mission (a handful, short): whatever the estimator makes
/// of a group it was not tuned for, the mission completes and every robot is reported honestly;
/// and the leader, which validation guarantees can sight both landmarks from its start, fixes
/// itself from them on any geometry.
#[tokio::test(start_paused = true)]
async fn generated_scenarios_run_to_an_honest_report_and_the_leader_fixes_itself() {
    use fleetloc::actors::mission::MissionRequest;
    use fleetloc::actors::supervisor::run_mission;
    for seed in [5, 6, 7] {
        let mut config = generate(seed, &GenerateOptions { members: Some(2), noise_scale: None }).unwrap();
        config.scenario.duration_s = 15.0;
        let ids: Vec<String> = config.robots.iter().map(|r| r.id.clone()).collect();
        let report = run_mission(MissionRequest::new(config, 1.0)).await.unwrap();
        eprintln!("{}", fleetloc::cli::summarize(&report));
        let mut reported: Vec<String> = report.robots.iter().map(|r| r.id.clone()).collect();
        reported.sort();
        let mut ids = ids;
        ids.sort();
        assert_eq!(reported, ids, "seed {seed}");
        for r in &report.robots {
            if r.localized {
                let ar = r.ar.as_ref().expect("a localized robot has errors");
                assert!(ar.samples > 0 && ar.rmse_m.is_finite(), "seed {seed}: {r:?}");
                assert!(r.not_localized_because.is_none());
            } else {
                assert!(r.ar.is_none() && r.br.is_none(), "seed {seed}: {r:?}");
                assert!(!r.not_localized_because.as_deref().unwrap_or("").is_empty(), "seed {seed}: {r:?}");
            }
        }
        let leader = report.robots.iter().find(|r| r.role == "leader").unwrap();
        assert!(leader.localized, "seed {seed}: {:?}", leader.not_localized_because);
        let init = leader.init_error_m.unwrap();
        assert!(init < 0.020, "seed {seed}: leader's initialization error {:.1} mm", init * 1e3);
    }
}
