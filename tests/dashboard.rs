//! End to end in a real browser: the `fleetloc` binary serves the dashboard on loopback; headless
//! Chromium (Debian's `chromium`, driven through `chromedriver`, both installed by
//! `scripts/setup.sh`) loads it, enters the token, starts a mission from the form, sees the robots
//! move on the map, stops the mission, replays its recording and a recorded dataset (MRCLAM), and
//! saves a screenshot. And the binary's rule for reads:
//! open on loopback, the token needed when it listens beyond this machine.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::key::Key;
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
const TOKEN: &str = "dashboard-test-token-42";

/// Kills a child process when the test ends, however it ends.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Starts the binary idle on a free port and returns it with its base URL.
/// The paper scenario with `media` as the server's one media directory (datasets may be replayed
/// from it).
fn config_with_media(media: &std::path::Path) -> std::path::PathBuf {
    let paper = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml")).unwrap();
    let with_media =
        paper.replacen("[api]\n", &format!("[api]\nmedia_dirs = [{:?}]\n", media.display().to_string()), 1);
    assert_ne!(with_media, paper, "config/paper.toml has an [api] table");
    let path = std::env::temp_dir().join(format!("fleetloc-dashboard-{}.toml", std::process::id()));
    std::fs::write(&path, with_media).unwrap();
    path
}

/// A mission store of its own for each server a test starts (never the user's, nor another's).
fn fresh_db() -> std::path::PathBuf {
    static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
    let path = std::env::temp_dir().join(format!("fleetloc-dashboard-{}-{n}.db", std::process::id()));
    let _ = std::fs::remove_file(&path);
    path
}

/// Starts the binary idle on `bind` and returns it with the base URL it prints.
fn start_fleetloc_on(bind: &str) -> (Killed, String) {
    start_fleetloc_with(bind, &[])
}

/// [`start_fleetloc_on`], with more arguments to `fleetloc run`.
fn start_fleetloc_with(bind: &str, more: &[&std::ffi::OsStr]) -> (Killed, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fleetloc"))
        .args(["run", "--bind", bind, "--idle", "--db"])
        .arg(fresh_db())
        .args(more)
        .env("FLEETLOC_TOKEN", TOKEN)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("the fleetloc binary starts");
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    let url = loop {
        let line = lines.next().expect("fleetloc printed its address").unwrap();
        if let Some(rest) = line.strip_prefix("dashboard and API on ") {
            break rest.split_whitespace().next().unwrap().trim_end_matches('/').to_owned();
        }
    };
    // Keep draining stdout so that the server never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (Killed(child), url)
}

fn start_chromedriver() -> (Killed, u16) {
    for path in [CHROMIUM, CHROMEDRIVER] {
        assert!(
            std::path::Path::new(path).exists(),
            "{path} is missing: install Debian's chromium and chromium-driver (bash scripts/setup.sh does)"
        );
    }
    let port = free_port();
    let child = Command::new(CHROMEDRIVER)
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver starts");
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "chromedriver did not listen on {port}");
        std::thread::sleep(Duration::from_millis(50));
    }
    (Killed(child), port)
}

async fn browser(driver_port: u16, profile: &std::path::Path) -> Client {
    let mut caps = serde_json::Map::new();
    caps.insert("browserName".into(), json!("chrome"));
    caps.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": CHROMIUM,
            "args": [
                "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--disable-quic",
                "--no-first-run", "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--window-size=1600,1000",
                format!("--user-data-dir={}", profile.display()),
            ]
        }),
    );
    let connector = hyper_util::client::legacy::connect::HttpConnector::new();
    ClientBuilder::new(connector)
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{driver_port}"))
        .await
        .expect("a chromium session")
}

/// Polls a JavaScript expression until `done` accepts its value.
async fn wait_for(c: &Client, what: &str, script: &str, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let v = c.execute(script, vec![]).await.unwrap();
        if done(&v) {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}; last value {v}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_starts_watches_and_stops_a_mission_in_chromium() {
    let dataset = fleetloc::drivers::recorded::mrclam::locate_dataset6(std::path::Path::new(env!(
        "CARGO_MANIFEST_DIR"
    )))
    .unwrap_or_else(|tried| panic!("MRCLAM Dataset 6 not found in {tried:?}: set FLEETLOC_MRCLAM_DIR"));
    let dataset = std::fs::canonicalize(dataset).unwrap();
    let config = config_with_media(dataset.parent().unwrap());
    let (_server, url) = start_fleetloc_with("127.0.0.1:0", &["--config".as_ref(), config.as_os_str()]);
    let (_driver, driver_port) = start_chromedriver();
    let profile = std::env::temp_dir().join(format!("fleetloc-chromium-{}", std::process::id()));
    let c = browser(driver_port, &profile).await;

    c.goto(&format!("{url}/")).await.unwrap();
    assert_eq!(c.title().await.unwrap(), "fleetloc — fleet localization");
    wait_for(&c, "the stream", "return document.body.dataset.connection", |v| v == "up").await;
    wait_for(&c, "the scenario list", "return document.querySelectorAll('#scenario option').length", |v| {
        v.as_u64() >= Some(3)
    })
    .await;

    // Without the token the start is refused and says why.
    c.find(Locator::Id("start")).await.unwrap().click().await.unwrap();
    let refusal = wait_for(&c, "the refusal", "return document.getElementById('message').textContent", |v| {
        v.as_str().is_some_and(|s| s.contains("refused"))
    })
    .await;
    assert!(refusal.as_str().unwrap().contains("Bearer"), "{refusal}");
    assert_eq!(c.execute("return document.body.dataset.missionState", vec![]).await.unwrap(), "none");

    // With the token, at 3× real time.
    let token = c.find(Locator::Id("token")).await.unwrap();
    token.send_keys(TOKEN).await.unwrap();
    token.send_keys(&char::from(Key::Tab).to_string()).await.unwrap();
    let scale = c.find(Locator::Id("time-scale")).await.unwrap();
    scale.clear().await.unwrap();
    scale.send_keys("3").await.unwrap();
    c.find(Locator::Id("record")).await.unwrap().click().await.unwrap();
    c.find(Locator::Id("start")).await.unwrap().click().await.unwrap();
    wait_for(&c, "the mission to run", "return document.body.dataset.missionState", |v| v == "running").await;

    // Every robot is drawn, and they move.
    let drawn = "return Object.fromEntries(Object.entries(window.fleetloc.drawn))";
    let before =
        wait_for(&c, "four robots on the map", drawn, |v| v.as_object().is_some_and(|o| o.len() == 4)).await;
    let frames_before = c.execute("return window.fleetloc.frames", vec![]).await.unwrap().as_u64().unwrap();
    // Each robot moves 0.3 m on the map (at 0.4 m/s and 3× real time, a quarter of a second; the
    // deadline is wait_for's 60 s), and the map is redrawn meanwhile.
    let moved = |after: &Value| -> Vec<(String, f64)> {
        ["leader", "amigo-1", "amigo-2", "amigo-3"]
            .into_iter()
            .map(|id| {
                let (b, a) = (&before[id], &after[id]);
                let d = match (a[0].as_f64(), a[1].as_f64()) {
                    (Some(x), Some(y)) => (x - b[0].as_f64().unwrap()).hypot(y - b[1].as_f64().unwrap()),
                    _ => 0.0,
                };
                (id.to_owned(), d)
            })
            .collect()
    };
    let after = wait_for(&c, "every robot to move 0.3 m on the map", drawn, |v| {
        moved(v).iter().all(|(_, d)| *d > 0.3)
    })
    .await;
    eprintln!("moved: {:?}", moved(&after));
    wait_for(&c, "the map to be redrawn", "return window.fleetloc.frames", |v| {
        v.as_u64().is_some_and(|n| n > frames_before)
    })
    .await;
    // The table lists the robots with their quality; the health table lists drivers.
    wait_for(
        &c,
        "robot rows",
        "return document.querySelectorAll('#robots tbody tr[data-robot]').length",
        |v| v == 4,
    )
    .await;
    wait_for(
        &c,
        "localized robots",
        "return [...document.querySelectorAll('#robots tbody td[class^=q-]')].map(td => td.textContent)",
        |v| v.as_array().is_some_and(|a| a.len() == 4 && a.iter().all(|q| q == "good" || q == "degraded")),
    )
    .await;
    wait_for(
        &c,
        "driver health",
        "return document.querySelector('#health tr[data-source=\"leader/laser\"]') !== null",
        |v| v == true,
    )
    .await;

    // Opened mid-mission, the page loads what it missed: the error plot and trails from the start.
    wait_for(&c, "15 s of mission", "return window.fleetloc.mission.elapsed_s", |v| v.as_f64() > Some(15.0))
        .await;
    c.refresh().await.unwrap();
    wait_for(&c, "the stream again", "return document.body.dataset.connection", |v| v == "up").await;
    let history = "const r = window.fleetloc.robots.get('leader'); \
                   return r ? [r.errors.length, r.errors.length ? r.errors[0][0] : null, r.trail.length] : null";
    let loaded = wait_for(&c, "the mission's history", history, |v| v[0].as_u64() > Some(40)).await;
    assert!(loaded[1].as_f64().unwrap() < 10.0, "the error plot starts near the mission's start: {loaded}");
    assert!(loaded[2].as_u64().unwrap() > 20, "the trail too: {loaded}");
    // Alerts, as the API keeps them, newest first.
    let alerts = "return fetch('/api/health').then(r => r.json()).then(h => \
                  [Math.min(h.alerts.length, 100), document.querySelectorAll('#alerts li[data-kind]').length])";
    wait_for(&c, "the alerts listed", alerts, |v| v[0] == v[1]).await;
    // The latency of an observation's way, stage by stage, the member's and the stream's included
    // (this page's stream has been written to for 15 s).
    let latency = "return [...document.querySelectorAll('#latency tr[data-stage]')].map(tr => \
                   [tr.dataset.stage, parseFloat(tr.cells[1].textContent), parseInt(tr.cells[4].textContent)])";
    let stages =
        wait_for(&c, "the latency table", latency, |v| v.as_array().is_some_and(|a| a.len() == 7)).await;
    for row in stages.as_array().unwrap() {
        assert!(row[1].as_f64().is_some_and(|p50| p50 >= 0.0) && row[2].as_u64() > Some(0), "{stages}");
    }

    let png = c.screenshot().await.unwrap();
    assert!(png.starts_with(b"\x89PNG") && png.len() > 20_000, "a real screenshot ({} bytes)", png.len());
    let shot = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard.png");
    std::fs::write(&shot, &png).unwrap();
    println!("screenshot: {}", shot.display());

    c.find(Locator::Id("stop")).await.unwrap().click().await.unwrap();
    wait_for(&c, "the mission to end", "return document.body.dataset.missionState", |v| v == "done").await;
    assert_eq!(
        c.execute("return document.getElementById('start').disabled", vec![]).await.unwrap(),
        false,
        "a new mission can be started"
    );

    // The mission was recorded: it is listed with a replay, which runs as a mission of its own.
    let replay = "return document.querySelector('#missions button[data-replay=\"1\"]') !== null";
    wait_for(&c, "the replay button", replay, |v| v == true).await;
    c.find(Locator::Css("#missions button[data-replay=\"1\"]")).await.unwrap().click().await.unwrap();
    wait_for(&c, "the replay to run", "return document.body.dataset.missionId", |v| v == "2").await;
    wait_for(&c, "the replay to run", "return document.body.dataset.missionState", |v| v == "running").await;
    let scenario = c.execute("return window.fleetloc.mission.scenario", vec![]).await.unwrap();
    assert_eq!(scenario, "paper (replay of mission 1)");
    // An ended mission is opened and shown until the operator follows the latest again.
    c.find(Locator::Css("#missions button[data-open=\"1\"]")).await.unwrap().click().await.unwrap();
    wait_for(&c, "mission 1 shown", "return document.body.dataset.missionId", |v| v == "1").await;
    wait_for(&c, "its history", history, |v| v[0].as_u64() > Some(40)).await;
    // Its robots as it left them, not the replay's live ones.
    let qualities =
        "return [...document.querySelectorAll('#robots tbody td[class^=q-]')].map(td => td.textContent)";
    wait_for(&c, "mission 1's robots, ended", qualities, |v| {
        v.as_array().is_some_and(|a| a.len() == 4 && a.iter().all(|q| q == "ended"))
    })
    .await;
    // What each fused, from its report, still there after the missions list's refreshes (2 s).
    tokio::time::sleep(Duration::from_secs(5)).await;
    let fused =
        "return [...document.querySelectorAll('#robots tbody tr')].map(tr => tr.cells[8].textContent)";
    let counts = c.execute(fused, vec![]).await.unwrap();
    assert!(
        counts.as_array().is_some_and(
            |a| a.len() == 4 && a.iter().all(|n| n.as_str().is_some_and(|n| n.parse::<u64>().is_ok()))
        ),
        "{counts}"
    );
    c.find(Locator::Id("follow")).await.unwrap().click().await.unwrap();
    wait_for(&c, "the replay shown again", "return document.body.dataset.missionId", |v| v == "2").await;
    wait_for(&c, "the live robots again", qualities, |v| {
        v.as_array().is_some_and(|a| a.len() == 4 && a.iter().all(|q| q != "ended"))
    })
    .await;
    // (it ends where the recording does: mission 1 was stopped)
    wait_for(&c, "the replay to end", "return document.body.dataset.missionState", |v| v == "done").await;

    // A recorded dataset replayed as a mission: 20 s of MRCLAM Dataset 6 at 20× its pace, its
    // five robots on the map with the dataset's 15 landmarks and their errors against its truth.
    let field = c.find(Locator::Id("dataset")).await.unwrap();
    field.send_keys(&dataset.display().to_string()).await.unwrap();
    c.find(Locator::Id("window")).await.unwrap().send_keys("20").await.unwrap();
    let scale = c.find(Locator::Id("time-scale")).await.unwrap();
    scale.clear().await.unwrap();
    scale.send_keys("20").await.unwrap();
    c.find(Locator::Id("replay-dataset")).await.unwrap().click().await.unwrap();
    wait_for(&c, "the dataset replay", "return document.body.dataset.missionId", |v| v == "3").await;
    let scenario =
        "return document.querySelector('#missions tr[data-mission=\"3\"] td:nth-child(2)').textContent";
    wait_for(&c, "the dataset replay listed", scenario, |v| v == "MRCLAM Dataset6 (colo)").await;
    let landmarks = "return state.map ? state.map.landmarks.length : 0";
    wait_for(&c, "the dataset's landmarks", landmarks, |v| v == 15).await;
    let errors =
        "return [...document.querySelectorAll('#robots tbody tr')].map(r => r.children[6].textContent)";
    let shown = wait_for(&c, "the replayed robots' errors", errors, |v| {
        v.as_array().is_some_and(|a| {
            a.len() == 5 && a.iter().all(|e| e.as_str().is_some_and(|e| e.parse::<f64>().is_ok()))
        })
    })
    .await;
    for e in shown.as_array().unwrap() {
        let mm: f64 = e.as_str().unwrap().parse().unwrap();
        assert!(mm < 1000.0, "a replayed robot {mm} mm from the dataset's truth: {shown}");
    }
    wait_for(&c, "the dataset replay to end", "return document.body.dataset.missionState", |v| v == "done")
        .await;
    c.close().await.unwrap();
    let _ = std::fs::remove_dir_all(&profile);
}

/// The HTTP status of `GET path` on `127.0.0.1:port`, with `token` as a bearer token if given.
fn status_of(port: u16, path: &str, token: Option<&str>) -> u16 {
    use std::io::{Read, Write};
    let mut socket = std::net::TcpStream::connect(("127.0.0.1", port)).unwrap();
    socket.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let auth = token.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default();
    write!(socket, "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}Connection: close\r\n\r\n").unwrap();
    let mut reply = String::new();
    socket.read_to_string(&mut reply).unwrap();
    let line = reply.lines().next().unwrap_or_default().to_owned();
    line.split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("GET {path}: {line:?}"))
}

fn port_of(url: &str) -> u16 {
    url.rsplit(':').next().unwrap().parse().unwrap()
}

#[test]
fn reads_are_open_on_loopback_and_need_a_token_beyond_it() {
    let (_on_loopback, url) = start_fleetloc_on("127.0.0.1:0");
    let port = port_of(&url);
    assert_eq!(status_of(port, "/api/fleet", None), 200);
    assert_eq!(status_of(port, "/metrics", None), 200);

    // 0.0.0.0 is every interface, loopback among them: this test reaches it through 127.0.0.1.
    let (_everywhere, url) = start_fleetloc_on("0.0.0.0:0");
    assert!(url.starts_with("http://0.0.0.0:"), "{url}");
    let port = port_of(&url);
    for path in ["/api/fleet", "/api/missions", "/api/health", "/metrics", "/api/scenarios"] {
        assert_eq!(status_of(port, path, None), 401, "{path}");
        assert_eq!(status_of(port, path, Some("wrong-token-0123456789")), 401, "{path}");
        assert_eq!(status_of(port, path, Some(TOKEN)), 200, "{path}");
    }
    // The stream takes the token in the query: past the check, a plain GET is told to upgrade.
    assert_eq!(status_of(port, "/api/stream", None), 401);
    assert_eq!(status_of(port, "/api/stream?token=wrong-token-0123456789", None), 401);
    assert_eq!(status_of(port, &format!("/api/stream?token={TOKEN}"), None), 426);
    // The page itself loads: it asks for the token before it reads anything.
    assert_eq!(status_of(port, "/", None), 200);
}
