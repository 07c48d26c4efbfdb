//! A group as four processes on loopback: the leader (`fleetloc run`) and three members
//! (`fleetloc member`) over zenoh, the paper's scenario at real time. Every robot meets its target;
//! a member killed (SIGKILL) and restarted mid-run is known gone, rejoins, is initialized again
//! from the leader's observation and is back under its target within 10 s; SIGTERM stops a
//! member cleanly; a follower of the group on zenoh hears its telemetry; the group runs with each
//! process in a network namespace of its own. And a member that cannot run says why.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// One group at a time: each is four real-time processes rendering the leader's camera, and
/// three at once on two cores would test the machine, not the group.
static ONE_GROUP: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_group() -> std::sync::MutexGuard<'static, ()> {
    ONE_GROUP.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

const MEMBER_TARGET_M: f64 = 0.040;
const LEADER_TARGET_M: f64 = 0.020;

/// The paper's scenario with every member on zenoh, the leader on `port` of loopback.
fn scenario(dir: &Path, port: u16, duration_s: f64) -> PathBuf {
    scenario_at(dir, &format!("tcp/127.0.0.1:{port}"), duration_s)
}

/// The paper's scenario with every member on zenoh, the leader at `endpoint`.
fn scenario_at(dir: &Path, endpoint: &str, duration_s: f64) -> PathBuf {
    let paper = fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml")).unwrap();
    assert!(paper.contains("duration_s = 120.0") && paper.contains("role = \"member\""));
    let text = paper
        .replace("role = \"member\"", "role = \"member\"\nlink = \"zenoh\"")
        .replace("duration_s = 120.0", &format!("duration_s = {duration_s}"))
        .replacen(
            "[[robots]]",
            &format!(
                "[zenoh]\ngroup = \"test-{}\"\nleader = \"{endpoint}\"\n\n[[robots]]",
                std::process::id()
            ),
            1,
        );
    let path = dir.join("group.toml");
    fs::write(&path, text).unwrap();
    path
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A child process killed when dropped, its output in `dir/NAME.log`.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(dir: &Path, name: &str, args: &[&str]) -> Proc {
    spawn_in(None, dir, name, args)
}

/// [`spawn`], in network namespace `ns` when one is named.
fn spawn_in(ns: Option<&str>, dir: &Path, name: &str, args: &[&str]) -> Proc {
    let bin = Path::new(env!("CARGO_BIN_EXE_fleetloc"));
    let mut command = match ns {
        Some(ns) => common::netns::NetGroup::command(ns, bin),
        None => Command::new(bin),
    };
    let log = fs::File::create(dir.join(format!("{name}.log"))).unwrap();
    let child = command
        .args(args)
        .env("RUST_LOG", "info,zenoh=error")
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()
        .expect("the fleetloc binary starts");
    Proc(child)
}

fn member(dir: &Path, config: &Path, id: &str, log: &str) -> Proc {
    spawn(dir, log, &["member", "--config", config.to_str().unwrap(), "--id", id])
}

/// Its worst AR deviation from `from_s` (mission time) on, and how many points that is.
fn worst_from(report: &Value, id: &str, from_s: f64) -> (f64, usize) {
    let after: Vec<f64> = robot(report, id)["points"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["t_s"].as_f64().unwrap() >= from_s)
        .map(|p| p["ar_deviation_m"].as_f64().unwrap())
        .collect();
    (after.iter().copied().fold(0.0, f64::max), after.len())
}

fn sigterm(p: &Proc) {
    let status = Command::new("kill").args(["-TERM", &p.0.id().to_string()]).status().unwrap();
    assert!(status.success());
}

fn log(dir: &Path, name: &str) -> String {
    fs::read_to_string(dir.join(format!("{name}.log"))).unwrap()
}

/// A leader process (`fleetloc run --headless`) writing its report next to its log.
struct Leader {
    proc: Proc,
    dir: PathBuf,
    name: String,
}

impl Leader {
    fn start(dir: &Path, config: &Path, name: &str) -> Leader {
        Leader::start_in(None, dir, config, name)
    }

    /// [`Leader::start`], in network namespace `ns` when one is named.
    fn start_in(ns: Option<&str>, dir: &Path, config: &Path, name: &str) -> Leader {
        let report = dir.join(format!("{name}.json"));
        let args =
            ["run", "--config", config.to_str().unwrap(), "--headless", "--report", report.to_str().unwrap()];
        Leader { proc: spawn_in(ns, dir, name, &args), dir: dir.to_owned(), name: name.to_owned() }
    }

    /// Its report once the run has ended, the leader held to its target.
    fn report(mut self) -> Value {
        let status = self.proc.0.wait().unwrap();
        assert!(status.success(), "the {} run failed:\n{}", self.name, log(&self.dir, &self.name));
        let path = self.dir.join(format!("{}.json", self.name));
        let report: Value = serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap();
        let rmse = robot(&report, "leader")["ar"]["rmse_m"].as_f64().unwrap();
        assert!(rmse <= LEADER_TARGET_M, "{}: the leader's AR RMSE {rmse} m", self.name);
        report
    }
}

/// What a follower of the group's telemetry on zenoh heard: events by key, the mission's states
/// in order, and what its feed refused.
#[derive(Debug, Default)]
struct Heard {
    keys: std::collections::BTreeMap<String, u64>,
    missions: Vec<String>,
    notices: Vec<String>,
}

/// A follower of the group's telemetry on zenoh (as a second dashboard would be), in a thread of
/// its own with its own session.
struct Follower {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<Heard>,
}

impl Follower {
    fn start(config: &Path, port: u16) -> Follower {
        use fleetloc::drivers::net::{Net, NetConfig, TelemetryFeed};
        let group = fleetloc::config::Config::load(config).unwrap().zenoh.unwrap().group;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stopped = stop.clone();
        let thread = std::thread::spawn(move || {
            let rt =
                tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
            rt.block_on(async {
                let connect = vec![format!("tcp/127.0.0.1:{port}")];
                let net = Net::open(&NetConfig { group, listen: vec![], connect }).await.unwrap();
                let feed = TelemetryFeed::open(&net).await.unwrap();
                let mut heard = Heard::default();
                loop {
                    let done = stopped.load(std::sync::atomic::Ordering::SeqCst);
                    for (key, event) in feed.take() {
                        *heard.keys.entry(key).or_default() += 1;
                        if event["type"] == "mission" {
                            heard.missions.push(event["state"].as_str().unwrap_or("?").to_owned());
                        }
                    }
                    heard.notices.extend(feed.notices());
                    if done {
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                let _ = net.session.close().await;
                heard
            })
        });
        Follower { stop, thread }
    }

    fn heard(self) -> Heard {
        std::thread::sleep(Duration::from_millis(300));
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        self.thread.join().unwrap()
    }
}

fn robot<'a>(report: &'a Value, id: &str) -> &'a Value {
    report["robots"].as_array().unwrap().iter().find(|r| r["id"] == id).unwrap()
}

#[test]
fn a_group_of_four_processes_meets_its_targets_and_a_restarted_member_rejoins() {
    let _one = one_group();
    let dir = common::temp_dir("zenoh-group");
    let port = free_port();
    let config = scenario(&dir, port, 45.0);
    // The members first: they wait for the leader's world; a follower of its telemetry, too.
    let mut members: Vec<Proc> =
        ["amigo-1", "amigo-2", "amigo-3"].iter().map(|id| member(&dir, &config, id, id)).collect();
    let follower = Follower::start(&config, port);
    std::thread::sleep(Duration::from_millis(500));
    let leader = Leader::start(&dir, &config, "leader");
    let start = Instant::now();

    // amigo-2's process dies mid-run (no goodbye) and is started again 3 s later.
    std::thread::sleep(Duration::from_secs(15));
    members[1].0.kill().unwrap();
    members[1].0.wait().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let restarted_at_s = start.elapsed().as_secs_f64();
    members[1] = member(&dir, &config, "amigo-2", "amigo-2-again");

    let report = leader.report();
    let log = |name: &str| log(&dir, name);
    for id in ["amigo-1", "amigo-3"] {
        let r = robot(&report, id);
        let rmse = r["ar"]["rmse_m"].as_f64().unwrap_or(f64::INFINITY);
        assert!(rmse <= MEMBER_TARGET_M, "{id}: AR RMSE {rmse} m over zenoh\n{}", log(id));
        assert!(r["observations"]["fused"].as_u64().unwrap() > 50, "{id}'s agent reports what it fused: {r}");
        let init = r["init_error_m"].as_f64().unwrap();
        assert!(init <= 0.010, "{id}: initialized {init} m off");
    }

    // The members' part of their observations' way, timed across processes: zenoh on loopback,
    // the agent's polling, its clock estimate of the leader's (real clocks, synced over zenoh).
    let latency = &report["latency"];
    eprintln!("latency over zenoh: {latency}");
    let taken = &latency["observation_to_member"];
    assert!(taken["count"].as_u64() > Some(100), "{latency}");
    assert!(taken["p50_ms"].as_f64().is_some_and(|p50| p50 > 0.0 && p50 < 50.0), "{latency}");
    assert!(latency["member_to_published"]["count"].as_u64() > Some(100), "{latency}");

    // The leader knew amigo-2 was gone and back; back under target within 10 s of its restart.
    let leader_log = log("leader");
    assert!(leader_log.contains("amigo-2's agent is gone"), "{leader_log}");
    assert!(leader_log.contains("amigo-2's agent is back"), "{leader_log}");
    assert!(leader_log.contains("amigo-2's agent started again"), "a new boot: {leader_log}");
    assert!(held_for(&leader_log, "amigo-2"), "the group held for it: {leader_log}");
    let (worst, n) = worst_from(&report, "amigo-2", restarted_at_s + 10.0);
    assert!(n >= 5, "amigo-2 scored after its restart: {n} points");
    assert!(
        worst <= MEMBER_TARGET_M,
        "amigo-2 from 10 s after its restart: worst {worst} m\n{}",
        log("amigo-2-again")
    );
    assert!(log("amigo-2-again").contains("following the leader's world"));

    // The follower heard the telemetry the dashboard streams: every robot's poses and status,
    // health, and the mission to its end.
    let heard = follower.heard();
    let group = format!("fleetloc/test-{}/telemetry", std::process::id());
    for id in ["leader", "amigo-1", "amigo-2", "amigo-3"] {
        for kind in ["pose", "status"] {
            let n = heard.keys.get(&format!("{group}/{id}/{kind}")).copied().unwrap_or(0);
            assert!(n > 20, "{id}'s {kind} events on zenoh: {n} ({:?})", heard.keys);
        }
    }
    assert!(heard.keys.keys().any(|k| k.ends_with("/health")), "health on zenoh: {:?}", heard.keys);
    assert_eq!(heard.missions.last().map(String::as_str), Some("done"), "{:?}", heard.missions);
    assert!(heard.missions.contains(&"running".to_owned()), "{:?}", heard.missions);
    assert!(heard.notices.is_empty(), "the feed refused: {:?}", heard.notices);

    // The members saw their leader go; SIGTERM ends each cleanly.
    std::thread::sleep(Duration::from_millis(1500));
    for m in &members {
        sigterm(m);
    }
    for (m, name) in members.iter_mut().zip(["amigo-1", "amigo-2-again", "amigo-3"]) {
        let status = m.0.wait().unwrap();
        let out = log(name);
        assert!(status.success(), "{name} on SIGTERM: {status}\n{out}");
        assert!(out.contains("the leader is gone") && out.contains("stopped (SIGTERM)"), "{name}:\n{out}");
    }
}

/// Whether the leader's pilot stopped `id` (and so held the group) because its reported estimate
/// went stale.
fn held_for(leader_log: &str, id: &str) -> bool {
    leader_log.lines().any(|l| l.contains(&format!("robot={id}")) && l.contains("stopped: its estimate is"))
}

#[test]
fn over_a_degraded_link_the_targets_hold_and_after_a_5_s_partition_the_members_recover() {
    let _one = one_group();
    use common::relay::{Degradation, Relay};
    let dir = common::temp_dir("zenoh-degraded");
    let port = free_port();
    let config = scenario(&dir, port, 45.0);
    let c = config.to_str().unwrap();
    // 40 ± 20 ms each way; 5 % of chunks lost, each a 200 ms retransmission stall.
    let how = Degradation {
        delay: Duration::from_millis(40),
        jitter: Duration::from_millis(20),
        loss: 0.05,
        rto: Duration::from_millis(200),
    };
    let ids = ["amigo-1", "amigo-2", "amigo-3"];
    let relays: Vec<Relay> =
        (0..3).map(|i| Relay::start(([127, 0, 0, 1], port).into(), how, 11 + i)).collect();
    let _members: Vec<Proc> = ids
        .iter()
        .zip(&relays)
        .map(|(id, r)| {
            // The link through the relay; the simulated sensors straight from the leader's world.
            let (link, sensors) = (format!("tcp/127.0.0.1:{}", r.port), format!("tcp/127.0.0.1:{port}"));
            let args = ["member", "--config", c, "--id", id, "--connect", &link, "--sim-connect", &sensors];
            spawn(&dir, id, &args)
        })
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    let leader = Leader::start(&dir, &config, "leader");
    let start = Instant::now();

    std::thread::sleep(Duration::from_secs(15));
    relays.iter().for_each(|r| r.partition(true));
    std::thread::sleep(Duration::from_secs(5));
    relays.iter().for_each(|r| r.partition(false));
    let healed_at_s = start.elapsed().as_secs_f64();

    let report = leader.report();
    let log = |name: &str| log(&dir, name);
    let leader_log = log("leader");
    for id in ids {
        assert!(held_for(&leader_log, id), "the group held for {id} during the partition: {leader_log}");
        let rmse = robot(&report, id)["ar"]["rmse_m"].as_f64().unwrap_or(f64::INFINITY);
        assert!(rmse <= MEMBER_TARGET_M, "{id}: AR RMSE {rmse} m over the degraded link");
        // Both ends knew of the partition: the member dead-reckoned on its own, flagged so.
        assert!(leader_log.contains(&format!("{id}'s agent is gone")), "{id}: {leader_log}");
        assert!(leader_log.contains(&format!("{id}'s agent is back")), "{id}: {leader_log}");
        assert!(!leader_log.contains(&format!("{id}'s agent started again")), "a partition is no restart");
        let own = log(id);
        assert!(own.contains("the leader is gone: dead-reckoning"), "{id}: {own}");
        // It flagged itself uncorrected (before the partition, or for it) and was corrected again
        // after a stretch of at least the partition's 5 s.
        assert!(own.contains("uncorrected: no observation fused for 2."), "{id} flagged itself: {own}");
        let stretches: Vec<f64> = own
            .lines()
            .filter_map(|l| l.split("corrected again after ").nth(1)?.split(' ').next()?.parse().ok())
            .collect();
        assert!(stretches.iter().any(|&s| s >= 5.0), "{id}: uncorrected stretches {stretches:?}\n{own}");
        let (worst, n) = worst_from(&report, id, healed_at_s + 10.0);
        assert!(n >= 5, "{id} scored after the partition: {n} points");
        assert!(worst <= MEMBER_TARGET_M, "{id} from 10 s after the partition: worst {worst} m");
    }
}

#[test]
fn members_start_over_with_a_restarted_leader() {
    let _one = one_group();
    let dir = common::temp_dir("zenoh-leader-restart");
    let config = scenario(&dir, free_port(), 12.0);
    let ids = ["amigo-1", "amigo-2", "amigo-3"];
    let members: Vec<Proc> = ids.iter().map(|id| member(&dir, &config, id, id)).collect();
    std::thread::sleep(Duration::from_millis(500));
    let log = |name: &str| log(&dir, name);
    // The first leader is killed (SIGKILL) mid-run and a second one started at once: a new world
    // the members must follow, while their agents of the old one still talk to the new leader.
    let mut first = Leader::start(&dir, &config, "first");
    std::thread::sleep(Duration::from_secs(8));
    first.proc.0.kill().unwrap();
    first.proc.0.wait().unwrap();
    let report = Leader::start(&dir, &config, "second").report();
    for id in ids {
        let rmse = robot(&report, id)["ar"]["rmse_m"].as_f64().unwrap_or(f64::INFINITY);
        assert!(rmse <= MEMBER_TARGET_M, "second leader, {id}: AR RMSE {rmse} m\n{}", log(id));
        let init = robot(&report, id)["init_error_m"].as_f64().unwrap();
        assert!(init <= 0.010, "{id}: initialized {init} m off by the second leader");
    }
    for (id, m) in ids.iter().zip(&members) {
        let out = log(id);
        assert_eq!(out.matches("this member starts over").count(), 1, "{id}:\n{out}");
        assert!(out.contains("the leader is gone"), "{id}:\n{out}");
        sigterm(m);
    }
}

/// The group with each process in a network namespace of its own (veth pairs to a bridge in the
/// leader's namespace; addresses only inside them): the members reach their leader at its address
/// on that network, as robots' own computers would, and the targets hold. One member's link goes
/// down for 5 s (its simulated sensors with it): both ends find out by the lease, the member is
/// stopped and flags itself uncorrected, and after the link is back it reconnects and is under
/// its target again within 10 s.
#[test]
fn a_group_on_networks_of_its_own_meets_its_targets() {
    let _one = one_group();
    let net = match common::netns::NetGroup::create(3) {
        Ok(net) => net,
        Err(common::netns::Unavailable(why)) => {
            eprintln!("SKIPPED: this machine cannot create network namespaces ({why})");
            return;
        }
    };
    let dir = common::temp_dir("zenoh-netns");
    let leader_at = format!("{}:7447", net.leader_ip());
    let config = scenario_at(&dir, &format!("tcp/{leader_at}"), 40.0);
    let c = config.to_str().unwrap();
    let ids = ["amigo-1", "amigo-2", "amigo-3"];
    let members: Vec<Proc> = ids
        .iter()
        .zip(&net.members)
        .map(|(id, ns)| spawn_in(Some(ns), &dir, id, &["member", "--config", c, "--id", id]))
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    let leader = Leader::start_in(Some(&net.leader), &dir, &config, "leader");
    let start = Instant::now();
    // Mid-run, each member's namespace holds its connection to the leader's address: the group's
    // traffic crosses the veth links.
    std::thread::sleep(Duration::from_secs(10));
    for (id, ns) in ids.iter().zip(&net.members) {
        let connections = common::netns::NetGroup::connections(ns);
        assert!(connections.contains(&leader_at), "{id}'s connections: {connections:?}");
    }
    std::thread::sleep(Duration::from_secs(2));
    net.cut(1, true);
    std::thread::sleep(Duration::from_secs(5));
    net.cut(1, false);
    let healed_at_s = start.elapsed().as_secs_f64();

    let report = leader.report();
    for id in ["amigo-1", "amigo-3"] {
        let rmse = robot(&report, id)["ar"]["rmse_m"].as_f64().unwrap_or(f64::INFINITY);
        assert!(rmse <= MEMBER_TARGET_M, "{id}: AR RMSE {rmse} m on its own network\n{}", log(&dir, id));
    }
    for id in ids {
        let init = robot(&report, id)["init_error_m"].as_f64().unwrap();
        assert!(init <= 0.010, "{id}: initialized {init} m off");
    }
    let (leader_log, own) = (log(&dir, "leader"), log(&dir, "amigo-2"));
    assert!(leader_log.contains("amigo-2's agent is gone"), "{leader_log}");
    assert!(held_for(&leader_log, "amigo-2"), "the group held for amigo-2: {leader_log}");
    assert!(own.contains("uncorrected: no observation fused for 2."), "amigo-2 flagged itself: {own}");
    // Its first estimates after the cut were made before it (its odometry crossed the cut link):
    // the pilot does not let it drive on them — its next word on amigo-2 after the agent is back
    // is a stop (for the σ the missed odometry gives), not "driving".
    let back = leader_log.find("amigo-2's agent is back").unwrap();
    let next = leader_log[back..].lines().find(|l| l.contains("safety robot=amigo-2"));
    assert!(next.is_some_and(|l| l.contains("stopped:")), "after the cut: {next:?}\n{leader_log}");
    let (worst, n) = worst_from(&report, "amigo-2", healed_at_s + 10.0);
    assert!(n >= 5, "amigo-2 scored after its link came back: {n} points");
    assert!(worst <= MEMBER_TARGET_M, "amigo-2 from 10 s after its link came back: worst {worst} m\n{own}");
    for m in &members {
        sigterm(m);
    }
}

#[test]
fn a_member_that_cannot_run_says_why() {
    let dir = common::temp_dir("zenoh-member-refused");
    let config = scenario(&dir, free_port(), 10.0);
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_fleetloc")).args(args).output().unwrap();
        assert!(!out.status.success(), "{args:?} ran");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let c = config.to_str().unwrap();
    let err = run(&["member", "--config", c, "--id", "amigo-9"]);
    assert!(err.contains("no member \"amigo-9\"") && err.contains("amigo-1, amigo-2, amigo-3"), "{err}");
    let err = run(&["member", "--config", c, "--id", "amigo-1", "--connect", "127.0.0.1:7447"]);
    assert!(err.contains("tcp/host:port"), "{err}");
    let paper = concat!(env!("CARGO_MANIFEST_DIR"), "/config/paper.toml");
    let err = run(&["member", "--config", paper, "--id", "amigo-1"]);
    assert!(err.contains("link = \"sim\"") && err.contains("link = \"zenoh\""), "{err}");
    let err = run(&["run", "--config", c, "--headless", "--time-scale", "max"]);
    assert!(err.contains("real time"), "{err}");
}
