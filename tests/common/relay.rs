//! A TCP relay between two processes on loopback that makes the network worse on purpose (the
//! kernel here has no `netem`): each chunk is delayed by a mean ± a uniform jitter (in order, as
//! TCP delivers), a chunk is "lost" with some probability — on TCP a lost segment is a
//! retransmission, so the stream stalls for a retransmission timeout — and a partition stops
//! everything, both ways, until it is lifted (the connections then time out on their own).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};

/// How the relay degrades the stream.
#[derive(Debug, Clone, Copy)]
pub struct Degradation {
    pub delay: Duration,
    pub jitter: Duration,
    /// Probability that a chunk is lost (the stream stalls for `rto`).
    pub loss: f64,
    pub rto: Duration,
}

pub struct Relay {
    pub port: u16,
    partitioned: Arc<AtomicBool>,
}

impl Relay {
    /// Listens on a free loopback port and relays each connection to `upstream`.
    pub fn start(upstream: SocketAddr, how: Degradation, seed: u64) -> Relay {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let partitioned = Arc::new(AtomicBool::new(false));
        let cut = partitioned.clone();
        thread::spawn(move || {
            for (n, downstream) in listener.incoming().enumerate() {
                let Ok(downstream) = downstream else { continue };
                // While partitioned a new connection goes nowhere, as on a cut network.
                if cut.load(Ordering::SeqCst) {
                    continue;
                }
                let Ok(up) = TcpStream::connect(upstream) else { continue };
                let _ = (downstream.set_nodelay(true), up.set_nodelay(true));
                for (i, (from, to)) in [(&downstream, &up), (&up, &downstream)].into_iter().enumerate() {
                    let (from, to) = (from.try_clone().unwrap(), to.try_clone().unwrap());
                    pump(from, to, how, cut.clone(), seed ^ ((n as u64) << 1 | i as u64));
                }
            }
        });
        Relay { port, partitioned }
    }

    pub fn partition(&self, cut: bool) {
        self.partitioned.store(cut, Ordering::SeqCst);
    }
}

/// One direction: a reader that schedules each chunk's release, a writer that releases it.
fn pump(mut from: TcpStream, mut to: TcpStream, how: Degradation, cut: Arc<AtomicBool>, seed: u64) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    thread::spawn(move || {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut last = Instant::now();
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            let n = match from.read(&mut buf) {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            let jitter = how.jitter.as_secs_f64() * rng.gen_range(-1.0..=1.0);
            let delay = Duration::from_secs_f64((how.delay.as_secs_f64() + jitter).max(0.0));
            let mut release = Instant::now() + delay;
            if rng.gen::<f64>() < how.loss {
                release += how.rto;
            }
            last = last.max(release);
            if tx.send((last, buf[..n].to_vec())).is_err() {
                return;
            }
        }
    });
    thread::spawn(move || {
        for (release, chunk) in rx {
            let now = Instant::now();
            if release > now {
                thread::sleep(release - now);
            }
            while cut.load(Ordering::SeqCst) {
                thread::sleep(Duration::from_millis(10));
            }
            if to.write_all(&chunk).is_err() {
                let _ = to.shutdown(std::net::Shutdown::Both);
                return;
            }
        }
        let _ = to.shutdown(std::net::Shutdown::Both);
    });
}
