//! The `fleetloc` binary as a service: SIGTERM stops it as Ctrl-C does (summary printed, report
//! written, the documented exit status), its output through a pipe has no colour codes, JSON logs
//! parse, `--version` is the crate's; and its mission store across restarts: missions, reports and
//! tracks served by the next process, a mission the process died in shown as interrupted, ids
//! going on, a file it cannot use refused at start.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

use common::{temp_dir, PATIENCE};

const TOKEN: &str = "service-test-token-0123456789";

/// A running `fleetloc`, its standard output collected line by line; killed when dropped.
struct Fleetloc {
    child: Child,
    lines: Arc<Mutex<Vec<String>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Fleetloc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start(args: &[&str], db: &Path) -> Fleetloc {
    let child = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(args)
        .arg("--db")
        .arg(db)
        .env("FLEETLOC_TOKEN", TOKEN)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("the fleetloc binary starts");
    Fleetloc::watch(child)
}

impl Fleetloc {
    fn watch(mut child: Child) -> Self {
        let lines = Arc::new(Mutex::new(Vec::new()));
        let (out, sink) = (child.stdout.take().unwrap(), lines.clone());
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        Fleetloc { child, lines, reader: Some(reader) }
    }

    /// Waits for a line of standard output starting with `prefix` and returns it.
    fn line(&self, prefix: &str) -> String {
        let deadline = Instant::now() + PATIENCE * 3;
        loop {
            if let Some(l) = self.lines.lock().unwrap().iter().find(|l| l.starts_with(prefix)) {
                return l.clone();
            }
            assert!(Instant::now() < deadline, "no line {prefix:?} in {:?}", self.lines.lock().unwrap());
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn url(&self) -> String {
        let line = self.line("dashboard and API on ");
        line["dashboard and API on ".len()..]
            .split_whitespace()
            .next()
            .unwrap()
            .trim_end_matches('/')
            .to_owned()
    }

    fn signal(&self, name: &str) {
        let status = Command::new("kill").arg(format!("-{name}")).arg(self.child.id().to_string()).status();
        assert!(status.unwrap().success(), "kill -{name}");
    }

    /// Waits for the process to exit (it must, by itself) and returns its status and output.
    fn exit(mut self) -> (Option<i32>, String) {
        let deadline = Instant::now() + PATIENCE * 3;
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(Instant::now() < deadline, "fleetloc did not exit: {:?}", self.lines.lock().unwrap());
            std::thread::sleep(Duration::from_millis(20));
        };
        // The pipe closed with the process: the reader has every line once it ends.
        if let Some(reader) = self.reader.take() {
            reader.join().unwrap();
        }
        let out = self.lines.lock().unwrap().join("\n");
        (status.code(), out)
    }
}

/// `GET url` over a plain socket: (status, body).
fn get(url: &str) -> (u16, String) {
    let rest = url.strip_prefix("http://").unwrap();
    let (host, path) = rest.split_at(rest.find('/').unwrap_or(rest.len()));
    let mut s = std::net::TcpStream::connect(host).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    (head.split_whitespace().nth(1).unwrap().parse().unwrap(), body.to_owned())
}

fn get_json(url: &str) -> Value {
    let (status, body) = get(url);
    assert_eq!(status, 200, "{url}: {body}");
    serde_json::from_str(&body).unwrap()
}

/// Waits until mission `id`'s state is `state`.
fn wait_state(url: &str, id: u64, state: &str) {
    let deadline = Instant::now() + PATIENCE * 3;
    loop {
        let m = get_json(&format!("{url}/api/missions/{id}"));
        if m["state"] == state {
            return;
        }
        assert!(Instant::now() < deadline, "mission {id} never {state}: {}", m["state"]);
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sigterm_stops_the_mission_writes_the_report_and_the_next_process_serves_it() {
    let dir = temp_dir("service-sigterm");
    let (db, report_path) = (dir.join("missions.db"), dir.join("report.json"));
    let args = ["run", "--bind", "127.0.0.1:0", "--duration-s", "600", "--time-scale", "5", "--report"];
    let server = start(&[&args[..], &[report_path.to_str().unwrap()]].concat(), &db);
    let url = server.url();
    assert!(server.line("missions kept in").contains("(0 earlier; the next is mission 1)"));
    server.line("mission 1 started");
    wait_state(&url, 1, "running");
    server.signal("TERM");
    let (code, out) = server.exit();
    // A server asked to stop has done its job: 0, with the summary and the report as on Ctrl-C.
    assert_eq!(code, Some(0), "{out}");
    assert!(out.contains("stopping (SIGTERM)") && out.contains("AR rmse mm"), "{out}");
    assert!(out.contains(&format!("report written to {}", report_path.display())), "{out}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();
    assert_eq!(report["robots"].as_array().unwrap().len(), 4);
    let ran = report["duration_s"].as_f64().unwrap();
    assert!(ran < 600.0, "stopped early, it reports what it ran: {ran} s");

    // A second process on the same store: a short mission of its own, with the next id. (Slow
    // enough for a debug build's detector on a loaded machine to see the landmarks: at 20× it
    // once ended with no robot localized.)
    let second = start(
        &["run", "--bind", "127.0.0.1:0", "--duration-s", "4", "--time-scale", "2", "--exit-when-done"],
        &db,
    );
    assert!(second.line("missions kept in").contains("(1 earlier; the next is mission 2)"));
    second.line("mission 2 started");
    let (code, out) = second.exit();
    assert_eq!(code, Some(0), "{out}");

    // A third serves both, their reports and their tracks.
    let third = start(&["run", "--bind", "127.0.0.1:0", "--idle"], &db);
    let url = third.url();
    let listed = get_json(&format!("{url}/api/missions"));
    let states: Vec<(u64, &str, bool)> = listed
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["id"].as_u64().unwrap(), m["state"].as_str().unwrap(), m["stop_requested"] == true))
        .collect();
    assert_eq!(states, [(1, "done", true), (2, "done", false)]);
    let first = get_json(&format!("{url}/api/missions/1"));
    assert_eq!(first["report"], report, "the stored report is the one written at the stop");
    assert!(first["map"]["landmarks"].as_array().is_some_and(|l| l.len() == 2), "{}", first["map"]);
    for id in [1, 2] {
        let tracks = get_json(&format!("{url}/api/missions/{id}/tracks"));
        assert_eq!(tracks["mission_id"], id);
        let robots = tracks["robots"].as_array().unwrap();
        let ids: Vec<&str> = robots.iter().map(|r| r["id"].as_str().unwrap()).collect();
        assert_eq!(ids, ["amigo-1", "amigo-2", "amigo-3", "leader"], "mission {id}");
        for r in robots {
            let samples = r["samples"].as_array().unwrap();
            assert!(!samples.is_empty(), "mission {id}: {}", r["id"]);
            let s = &samples[samples.len() - 1];
            assert!(s["truth"].as_array().is_some_and(|t| t.len() == 3), "{s}");
            assert!(s["ar"][0].is_f64() && s["ar_sigma"][0].as_f64().unwrap() > 0.0, "{s}");
            let t: Vec<f64> = samples.iter().map(|s| s["t_s"].as_f64().unwrap()).collect();
            assert!(t.windows(2).all(|w| w[0] < w[1]), "oldest first");
        }
    }
    assert_eq!(get(&format!("{url}/api/missions/3/tracks")).0, 404);
    // Listed by page: the newest only; a limit that is no count is refused, saying what to send.
    let newest = get_json(&format!("{url}/api/missions?limit=1"));
    assert_eq!(
        newest.as_array().map(|a| a.iter().map(|m| m["id"].clone()).collect::<Vec<_>>()),
        Some(vec![2.into()])
    );
    let (status, body) = get(&format!("{url}/api/missions?limit=0"));
    assert!(status == 422 && body.contains("from 1 to"), "{status} {body}");
    third.signal("INT");
    assert_eq!(third.exit().0, Some(0));

    // A fourth told to keep one finished mission: the older one goes at its start.
    let scenario = dir.join("keep-one.toml");
    let paper = include_str!("../config/paper.toml");
    std::fs::write(&scenario, paper.replace("[api]\n", "[api]\nkeep_missions = 1\n")).unwrap();
    let fourth =
        start(&["run", "--bind", "127.0.0.1:0", "--idle", "--config", scenario.to_str().unwrap()], &db);
    assert!(fourth.line("  keeping the newest").contains("newest 1 finished missions"));
    let url = fourth.url();
    let ids: Vec<u64> = get_json(&format!("{url}/api/missions"))
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [2]);
    assert_eq!(get(&format!("{url}/api/missions/1")).0, 404);
    fourth.signal("INT");
    assert_eq!(fourth.exit().0, Some(0));
}

/// `fleetloc run --idle` on the store `db`, expected to refuse it at its start (status 1): what it
/// said on stderr.
fn refused_at_start(db: &std::path::Path) -> String {
    let run = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["run", "--idle", "--bind", "127.0.0.1:0", "--db"])
        .arg(db)
        .env("FLEETLOC_TOKEN", TOKEN)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    stderr
}

#[test]
fn a_mission_the_process_died_in_is_interrupted_and_a_store_in_use_is_refused() {
    let dir = temp_dir("service-killed");
    let db = dir.join("missions.db");
    let server = start(&["run", "--bind", "127.0.0.1:0", "--duration-s", "600", "--time-scale", "5"], &db);
    let url = server.url();
    wait_state(&url, 1, "running");
    // A second fleetloc on the same store is refused at its start, naming the file.
    let stderr = refused_at_start(&db);
    assert!(
        stderr.contains(&db.display().to_string()) && stderr.contains("in use by another process"),
        "{stderr}"
    );
    server.signal("KILL");
    let _ = server.exit();

    let next = start(&["run", "--bind", "127.0.0.1:0", "--idle"], &db);
    let url = next.url();
    assert!(next.line("  1 of them were running").contains("interrupted"));
    let listed = get_json(&format!("{url}/api/missions"));
    assert_eq!(listed[0]["state"], "interrupted", "{listed}");
    assert_eq!(listed[0]["live"], Value::Null);
    assert!(listed[0]["error"].as_str().unwrap().contains("fleetloc stopped while the mission was"));
    let tracks = get_json(&format!("{url}/api/missions/1/tracks"));
    assert_eq!(tracks["robots"], serde_json::json!([]), "its tracks died with it");
    // Stopping it again is harmless.
    next.signal("TERM");
    assert_eq!(next.exit().0, Some(0));

    // A file that is not a store, at start: a clear error, status 1.
    let garbage = dir.join("notes.db");
    std::fs::write(&garbage, "not a database\n".repeat(200)).unwrap();
    let stderr = refused_at_start(&garbage);
    assert!(stderr.contains("is not a fleetloc mission store") && stderr.contains("notes.db"), "{stderr}");
}

/// On a fresh machine (a home without `~/.local/share`), the default store's directory is made,
/// private to the user, and the server serves.
#[test]
fn the_default_store_is_made_where_a_fresh_home_has_no_data_directory() {
    let home = temp_dir("service-fresh-home");
    let child = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["run", "--idle", "--bind", "127.0.0.1:0"])
        .env("HOME", &home)
        .env_remove("XDG_DATA_HOME")
        .env("FLEETLOC_TOKEN", TOKEN)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let server = Fleetloc::watch(child);
    let url = server.url();
    assert_eq!(get_json(&format!("{url}/api/missions")), serde_json::json!([]));
    let dir = home.join(".local/share/fleetloc");
    assert!(dir.join("missions.db").is_file(), "{}", dir.display());
    use std::os::unix::fs::PermissionsExt;
    assert_eq!(std::fs::metadata(&dir).unwrap().permissions().mode() & 0o777, 0o700);
    server.signal("TERM");
    assert_eq!(server.exit().0, Some(0));
}

#[test]
fn a_headless_job_cut_short_by_sigterm_reports_and_exits_143() {
    let dir = temp_dir("service-headless");
    let report_path = dir.join("report.json");
    let child = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["run", "--headless", "--duration-s", "600", "--report"])
        .arg(&report_path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let server = Fleetloc::watch(child);
    server.line("mission running");
    server.signal("TERM");
    let (code, out) = server.exit();
    assert_eq!(code, Some(i32::from(fleetloc::cli::StopSignal::Terminate.exit_code())), "{out}");
    assert_eq!(code, Some(143));
    assert!(out.contains("stopping (SIGTERM)") && out.contains("AR rmse mm"), "{out}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();
    assert_eq!(report["robots"].as_array().unwrap().len(), 4);
}

fn headless_run(extra: &[&str]) -> (String, String) {
    let run = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(extra)
        .args(["run", "--headless", "--time-scale", "max", "--duration-s", "2"])
        .env("RUST_LOG", "fleetloc=debug")
        .output()
        .unwrap();
    let (out, err) = (String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    assert!(run.status.success(), "{out}\n{err}");
    (out.into_owned(), err.into_owned())
}

#[test]
fn output_through_a_pipe_is_plain_and_json_logs_parse() {
    let (out, err) = headless_run(&[]);
    assert!(!err.trim().is_empty(), "the run logs something at debug");
    assert!(!out.contains("\x1b[") && !err.contains("\x1b["), "colour codes in\n{out}\n{err}");

    let (out, err) = headless_run(&["--log-format", "json"]);
    assert!(!out.contains("\x1b["), "{out}");
    let mut lines = 0;
    for line in err.lines().filter(|l| !l.trim().is_empty()) {
        let v: Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"));
        assert!(v["timestamp"].is_string() && v["level"].is_string(), "{v}");
        assert!(v["fields"]["message"].is_string(), "{v}");
        lines += 1;
    }
    assert!(lines > 0, "no log lines");
}

#[test]
fn version_is_the_crates() {
    let run = Command::new(env!("CARGO_BIN_EXE_fleetloc")).arg("--version").output().unwrap();
    assert!(run.status.success());
    assert_eq!(
        String::from_utf8_lossy(&run.stdout).trim(),
        format!("fleetloc {}", env!("CARGO_PKG_VERSION"))
    );
}
