//! `fleetloc run --headless` as a job: a robot that was never localized is not reported with
//! errors of zero. Its errors are null, the table says "not localized" and why, and the command
//! exits with `EXIT_SHORT_OF_RESULT` (4). A mission that runs and localizes every robot exits 0.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::process::Command;

use common::temp_dir;

use fleetloc::cli::EXIT_SHORT_OF_RESULT;

fn run_headless(config: &std::path::Path, report: &std::path::Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["run", "--headless", "--time-scale", "max", "--duration-s", "3", "--config"])
        .arg(config)
        .arg("--report")
        .arg(report)
        .output()
        .unwrap()
}

#[test]
fn members_behind_a_dead_radio_are_reported_not_localized_and_the_run_fails() {
    let dir = temp_dir("headless");
    let paper = include_str!("../config/paper.toml");
    // The radio loses all but one message in a thousand: the leader's fixes never reach the
    // members' agents, and no pose comes back.
    assert!(paper.contains("loss = 0.02\n"));
    let config = dir.join("dead-radio.toml");
    std::fs::write(&config, paper.replace("loss = 0.02\n", "loss = 0.999\n")).unwrap();
    let report_path = dir.join("report.json");
    let run = run_headless(&config, &report_path);
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(i32::from(EXIT_SHORT_OF_RESULT)), "{stdout}\n{stderr}");
    assert!(stderr.contains("never localized: amigo-1, amigo-2, amigo-3"), "{stderr}");
    for id in ["amigo-1", "amigo-2", "amigo-3"] {
        // (the summary table follows its header; the scenario's description above names robots too)
        let table = stdout.split("AR rmse mm").nth(1).expect("the summary table");
        let row = table.lines().find(|l| l.trim_start().starts_with(id)).expect("a row per robot");
        assert!(row.contains("not localized"), "{row}");
        assert!(
            stdout.contains(&format!("{id} was never localized: fixed"))
                && stdout.contains("its agent reported no pose"),
            "{stdout}"
        );
    }
    // The report is written all the same, with nulls where there is nothing to score.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();
    for r in report["robots"].as_array().unwrap() {
        let leader = r["id"] == "leader";
        assert_eq!(r["localized"], leader, "{r}");
        assert_eq!(r["ar"].is_null(), !leader, "{r}");
        assert_eq!(r["br"].is_null(), !leader, "{r}");
        if !leader {
            assert!(r["init_error_m"].is_null() && r["ar_error_trend_m_per_m"].is_null(), "{r}");
            assert!(r["sightings"]["used"].as_u64().unwrap() > 0, "the leader did see it: {r}");
        }
    }
    // The leader localized itself from both landmarks, and the report says how often.
    assert!(report["landmarks"]["A"]["used"].as_u64().unwrap() > 0, "{}", report["landmarks"]);
    assert!(report["landmarks"]["B"]["used"].as_u64().unwrap() > 0, "{}", report["landmarks"]);

    // The same scenario with its radio working: every robot localized, exit 0.
    let run = run_headless(&dir.join("missing.toml"), &report_path);
    assert_eq!(run.status.code(), Some(1), "no such file: a plain error, not a result");
    std::fs::write(dir.join("paper.toml"), paper).unwrap();
    let run = run_headless(&dir.join("paper.toml"), &report_path);
    assert!(
        run.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
}
