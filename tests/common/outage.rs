//! A mission's member on the ARCOS emulator, followed through the telemetry hub while it is
//! power-cycled and out of reach, and what must hold of it around that outage.

use std::time::Duration;

use fleetloc::actors::supervisor::SupervisorMsg;
use fleetloc::actors::telemetry::HubMsg;
use fleetloc::drivers::arcos::emulator::Emulator;
use ractor::ActorRef;
use tokio::time::Instant;

/// One look at the member.
pub struct Look {
    pub at: Instant,
    /// Its world pose, as mirrored at the estimate's stamp.
    pub world: [f64; 3],
    pub estimate: [f64; 3],
    /// The longest 1σ axis of its position.
    pub sigma: f64,
    /// The pilot's last word on it (`stopped: …`, `driving: localized`).
    pub said: String,
    pub stamp_ns: i64,
    /// The emulated robot's true position then (the emulator's frame, m).
    pub emulated: [f64; 2],
}

/// The looks, and when the watch started, the robot dropped and it reconnected.
pub struct Watched {
    pub log: Vec<Look>,
    pub start: Instant,
    pub outage_at: Instant,
    pub back_at: Instant,
}

impl Watched {
    /// Seconds from the start of the watch.
    pub fn t(&self, at: Instant) -> f64 {
        (at - self.start).as_secs_f64()
    }

    /// How long after the reconnection the pilot said it drives again.
    pub fn resumed_after(&self) -> Option<Duration> {
        self.log
            .iter()
            .find(|l| l.at > self.back_at && l.said == "driving: localized")
            .map(|l| l.at - self.back_at)
    }

    /// From 0.8 s after the drop until the reconnection, every look found the robot stopped.
    pub fn assert_stopped_while_out_of_reach(&self) {
        let during: Vec<&Look> = self
            .log
            .iter()
            .filter(|l| l.at > self.outage_at + Duration::from_millis(800) && l.at < self.back_at)
            .collect();
        assert!(
            !during.is_empty() && during.iter().all(|l| l.said.starts_with("stopped: ")),
            "{:?}",
            during.iter().map(|l| &l.said).collect::<Vec<_>>()
        );
    }

    /// Held where it was (it stood still: power cycled), and no jump when the new connection's
    /// counters start from zero: around the outage, never faster than the robot's top speed
    /// (0.75 m/s) between looks, give or take 5 cm of the mirror's carrying between SIPs (whose
    /// arrival jitters on a loaded machine).
    pub fn assert_no_jump(&self) {
        let near: Vec<&Look> = self
            .log
            .iter()
            .filter(|l| {
                l.at > self.outage_at - Duration::from_millis(500)
                    && l.at < self.back_at + Duration::from_secs(3)
            })
            .collect();
        for w in near.windows(2) {
            let jump = (w[1].world[0] - w[0].world[0]).hypot(w[1].world[1] - w[0].world[1]);
            let reach = 0.75 * (w[1].stamp_ns - w[0].stamp_ns).max(0) as f64 * 1e-9 + 0.05;
            assert!(
                jump < reach,
                "the world pose jumped {jump:.3} m (> {reach:.3}) at {:.1} s",
                self.t(w[1].at)
            );
        }
    }
}

/// Follows `member` of mission `id` every 100 ms until the mission finishes (or `limit` passes),
/// power-cycling `emu` and keeping it out of reach for `outage` once `after` has passed.
pub async fn watch_outage(
    sup: &ActorRef<SupervisorMsg>,
    hub: &ActorRef<HubMsg>,
    id: u64,
    member: &str,
    emu: &Emulator,
    (after, outage): (Duration, Duration),
    limit: Duration,
) -> Watched {
    let start = Instant::now();
    let (mut outage_at, mut back_at) = (None, None);
    let mut log = Vec::new();
    while start.elapsed() < limit {
        let snap = ractor::call!(hub, HubMsg::Snapshot).unwrap();
        if let Some(p) = snap.poses.get(member) {
            let said = snap
                .health
                .get(&format!("{member}/pilot"))
                .map(|h| h.last_message.clone())
                .unwrap_or_default();
            let e = emu.state();
            log.push(Look {
                at: Instant::now(),
                world: p.truth.unwrap(),
                estimate: [p.x_m, p.y_m, p.heading_rad],
                sigma: (p.cov[0].max(p.cov[4])).sqrt(),
                said,
                stamp_ns: p.stamp_ns,
                emulated: [e.x_mm * 1e-3, e.y_mm * 1e-3],
            });
        }
        if outage_at.is_none() && start.elapsed() > after {
            emu.restart();
            emu.outage(outage);
            outage_at = Some(Instant::now());
        }
        if back_at.is_none() && outage_at.is_some() && emu.state().connections >= 2 {
            back_at = Some(Instant::now());
        }
        if ractor::call!(sup, SupervisorMsg::Mission, id).unwrap().is_some_and(|r| r.state.is_finished()) {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Watched {
        log,
        start,
        outage_at: outage_at.expect("the outage began"),
        back_at: back_at.expect("reconnected"),
    }
}
