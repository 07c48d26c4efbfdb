//! The link between the leader and a member agent: a trait, and the simulated 802.11b ad-hoc link
//! with latency, symmetric jitter, loss and reordering (§IV.B), driven by a clock.

use std::collections::BinaryHeap;
use std::sync::{Arc, Mutex};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::clock::{local_time, Clock};
use crate::sync::lock;

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LinkError {
    #[error("the other end of the link is gone")]
    Closed,
}

/// A message as it arrived: the receiver's clock reading at arrival (what a network stack's
/// receive timestamp gives), then the message.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<M> {
    pub arrived_ns: i64,
    pub msg: M,
}

/// The other end's presence, as far as this end knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Peer {
    /// Not heard of yet (or, on a link that cannot tell, always).
    Unknown,
    Alive,
    Gone,
}

/// One end of a bidirectional message link.
pub trait LinkEndpoint<Out, In>: Send {
    fn send(&mut self, msg: Out) -> Result<(), LinkError>;
    /// Messages that have arrived, in arrival order, stamped with their arrival time.
    fn poll(&mut self) -> Vec<Received<In>>;
    /// This end's own clock (the one arrival stamps are in).
    fn now_ns(&self) -> i64;
    /// Whether the other end is there (a network link's liveliness; a simulated one cannot tell).
    fn peer(&self) -> Peer {
        Peer::Unknown
    }
    /// How many times the other end has gone so far: a restart between two looks at
    /// [`LinkEndpoint::peer`] (gone and back already) still counts.
    fn departures(&self) -> u64 {
        0
    }
    /// Problems since the last call that lost no link (messages refused, by reason): the holder
    /// reports each as a health warning.
    fn notices(&mut self) -> Vec<String> {
        Vec::new()
    }
}

/// Latency, jitter, loss and reordering of a simulated link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkParams {
    pub latency_mean_ns: i64,
    /// Half-width of the uniform jitter around the mean (the same both ways: symmetric).
    pub jitter_ns: i64,
    pub loss: f64,
    pub reorder: f64,
}

impl LinkParams {
    pub fn from_config(c: &crate::config::LinkConfig) -> Self {
        Self {
            latency_mean_ns: (c.latency_mean_ms * 1e6) as i64,
            jitter_ns: (c.latency_jitter_ms * 1e6) as i64,
            loss: c.loss,
            reorder: c.reorder,
        }
    }

    /// A perfect link (no delay, no loss), for tests.
    pub fn ideal() -> Self {
        Self { latency_mean_ns: 0, jitter_ns: 0, loss: 0.0, reorder: 0.0 }
    }
}

struct InFlight<M> {
    arrive_ns: i64,
    seq: u64,
    msg: M,
}

impl<M> PartialEq for InFlight<M> {
    fn eq(&self, other: &Self) -> bool {
        (self.arrive_ns, self.seq) == (other.arrive_ns, other.seq)
    }
}
impl<M> Eq for InFlight<M> {}
impl<M> PartialOrd for InFlight<M> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl<M> Ord for InFlight<M> {
    // Min-heap on (arrival, seq).
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (other.arrive_ns, other.seq).cmp(&(self.arrive_ns, self.seq))
    }
}

struct Direction<M> {
    queue: BinaryHeap<InFlight<M>>,
    rng: ChaCha8Rng,
    seq: u64,
    stats: LinkStats,
    receiver_alive: bool,
}

impl<M> Direction<M> {
    fn new(seed: u64) -> Self {
        Self {
            queue: BinaryHeap::new(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            seq: 0,
            stats: LinkStats::default(),
            receiver_alive: true,
        }
    }

    fn push(&mut self, params: &LinkParams, now_ns: i64, msg: M) {
        self.stats.sent += 1;
        if self.rng.gen::<f64>() < params.loss {
            self.stats.lost += 1;
            return;
        }
        let jitter =
            if params.jitter_ns > 0 { self.rng.gen_range(-params.jitter_ns..=params.jitter_ns) } else { 0 };
        let mut delay = (params.latency_mean_ns + jitter).max(0);
        if self.rng.gen::<f64>() < params.reorder {
            // Held back long enough for the next messages to overtake it.
            delay += 2 * (params.latency_mean_ns + params.jitter_ns).max(1_000_000);
        }
        self.seq += 1;
        self.queue.push(InFlight { arrive_ns: now_ns + delay, seq: self.seq, msg });
    }

    fn pop_due(&mut self, now_ns: i64) -> Vec<(i64, M)> {
        let mut out = Vec::new();
        while self.queue.peek().is_some_and(|m| m.arrive_ns <= now_ns) {
            if let Some(m) = self.queue.pop() {
                out.push((m.arrive_ns, m.msg));
            }
        }
        out
    }
}

/// Counters of one direction of a simulated link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStats {
    pub sent: u64,
    pub lost: u64,
}

/// One end of a simulated link: sends `Out`, receives `In`. Messages are scheduled on the shared
/// simulation clock; this end stamps arrivals in its own robot's clock (offset and drift).
pub struct SimEndpoint<Out, In> {
    tx: Arc<Mutex<Direction<Out>>>,
    rx: Arc<Mutex<Direction<In>>>,
    params: LinkParams,
    clock: Arc<dyn Clock>,
    local_offset_ns: i64,
    local_drift_ppm: f64,
}

/// A simulated link between two ends, deterministic from `seed`: `(first end, second end)`.
pub fn sim_link<A, B>(
    params: LinkParams,
    clock: Arc<dyn Clock>,
    seed: u64,
) -> (SimEndpoint<A, B>, SimEndpoint<B, A>) {
    let a_to_b = Arc::new(Mutex::new(Direction::new(seed)));
    let b_to_a = Arc::new(Mutex::new(Direction::new(seed ^ 0x9E37_79B9_7F4A_7C15)));
    (
        SimEndpoint {
            tx: a_to_b.clone(),
            rx: b_to_a.clone(),
            params,
            clock: clock.clone(),
            local_offset_ns: 0,
            local_drift_ppm: 0.0,
        },
        SimEndpoint { tx: b_to_a, rx: a_to_b, params, clock, local_offset_ns: 0, local_drift_ppm: 0.0 },
    )
}

impl<Out, In> SimEndpoint<Out, In> {
    /// This end belongs to a robot whose clock runs at this offset and drift from the sim clock.
    pub fn with_local_clock(mut self, offset_ns: i64, drift_ppm: f64) -> Self {
        self.local_offset_ns = offset_ns;
        self.local_drift_ppm = drift_ppm;
        self
    }

    /// When the next message in flight towards this end arrives (simulation clock), if any.
    pub fn next_arrival_ns(&self) -> Option<i64> {
        lock(&self.rx).queue.peek().map(|m| m.arrive_ns)
    }

    /// Messages sent and lost from this end so far.
    pub fn stats(&self) -> LinkStats {
        lock(&self.tx).stats
    }
}

impl<Out, In> Drop for SimEndpoint<Out, In> {
    fn drop(&mut self) {
        lock(&self.rx).receiver_alive = false;
    }
}

impl<Out: Send, In: Send> LinkEndpoint<Out, In> for SimEndpoint<Out, In> {
    fn send(&mut self, msg: Out) -> Result<(), LinkError> {
        let now = self.clock.now_ns();
        let mut tx = lock(&self.tx);
        if !tx.receiver_alive {
            return Err(LinkError::Closed);
        }
        tx.push(&self.params, now, msg);
        Ok(())
    }

    fn poll(&mut self) -> Vec<Received<In>> {
        let now = self.clock.now_ns();
        let (offset, drift) = (self.local_offset_ns, self.local_drift_ppm);
        lock(&self.rx)
            .pop_due(now)
            .into_iter()
            .map(|(t, msg)| Received { arrived_ns: local_time(t, offset, drift), msg })
            .collect()
    }

    fn now_ns(&self) -> i64 {
        local_time(self.clock.now_ns(), self.local_offset_ns, self.local_drift_ppm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::drivers::clock::ManualClock;

    #[test]
    fn delivers_after_the_latency_and_counts_losses() {
        let clock = Arc::new(ManualClock::new(0));
        let params =
            LinkParams { latency_mean_ns: 15_000_000, jitter_ns: 8_000_000, loss: 0.1, reorder: 0.0 };
        let (mut leader, mut member) = sim_link::<u32, &str>(params, clock.clone(), 1);
        for i in 0..1000 {
            leader.send(i).unwrap();
        }
        clock.set(6_999_999);
        assert!(member.poll().is_empty(), "nothing arrives before mean − jitter");
        assert!(member.next_arrival_ns().unwrap() >= 7_000_000);
        clock.set(23_000_000);
        let got: Vec<u32> = member.poll().into_iter().map(|r| r.msg).collect();
        let lost = leader.stats().lost as usize;
        assert_eq!(got.len() + lost, 1000);
        assert!((60..140).contains(&lost), "about 10 % lost, got {lost}");
        for _ in 0..100 {
            member.send("ack").unwrap();
        }
        clock.advance(23_000_000);
        let acks = leader.poll();
        assert!(acks.iter().all(|a| a.msg == "ack" && a.arrived_ns >= 23_000_000 + 7_000_000));
        assert_eq!(acks.len() as u64, 100 - member.stats().lost);
    }

    #[test]
    fn reordering_and_determinism() {
        let run = |seed| {
            let clock = Arc::new(ManualClock::new(0));
            let params = LinkParams { latency_mean_ns: 10_000_000, jitter_ns: 0, loss: 0.0, reorder: 0.2 };
            let (mut a, mut b) = sim_link::<u32, ()>(params, clock.clone(), seed);
            let mut got = Vec::new();
            for i in 0..200 {
                a.send(i).unwrap();
                clock.advance(5_000_000);
                got.extend(b.poll().into_iter().map(|r| r.msg));
            }
            clock.advance(1_000_000_000);
            got.extend(b.poll().into_iter().map(|r| r.msg));
            got
        };
        let got = run(3);
        assert_eq!(got.len(), 200);
        let inversions = got.windows(2).filter(|w| w[1] < w[0]).count();
        assert!(inversions > 10, "reordering happens: {inversions}");
        assert_eq!(got, run(3));
        assert_ne!(got, run(4));
    }

    #[test]
    fn arrivals_are_stamped_in_the_receivers_clock() {
        let clock = Arc::new(ManualClock::new(0));
        let params = LinkParams { latency_mean_ns: 10_000_000, jitter_ns: 0, loss: 0.0, reorder: 0.0 };
        let (mut leader, member) = sim_link::<u8, u8>(params, clock.clone(), 0);
        let mut member = member.with_local_clock(500_000_000, 0.0);
        leader.send(1).unwrap();
        clock.set(50_000_000);
        assert_eq!(member.poll(), vec![Received { arrived_ns: 510_000_000, msg: 1 }]);
        assert_eq!(member.now_ns(), 550_000_000);
    }

    #[test]
    fn a_dropped_end_closes_the_link() {
        let clock = Arc::new(ManualClock::new(0));
        let (mut a, b) = sim_link::<u8, u8>(LinkParams::ideal(), clock, 0);
        drop(b);
        assert_eq!(a.send(1), Err(LinkError::Closed));
    }
}
