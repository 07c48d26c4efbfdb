//! An emulated Hokuyo for tests and `fleetloc emulate-scip`: a TCP server on 127.0.0.1 (or any
//! bind address) and [`ScipEmulator::serve_on`] for any byte stream (a pseudo-terminal), all on
//! one [`Sensor`], with faults to inject: dropped connections, a stalled stream, corrupt
//! checksums, garbage, a timer reset, the adjust mode left on, a reboot into SCIP 1.1.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::sync::watch;
use tokio::time::Instant;

pub use super::sensor::{EmulatorOptions, ScanRecord};
use super::sensor::{Sensor, Stream};
use crate::sync::lock;

/// What the emulator did, for tests and the command line's summary.
#[derive(Debug, Clone, PartialEq)]
pub struct EmuState {
    pub connections: u32,
    pub commands: Vec<String>,
    pub scans_sent: u64,
    pub laser_on: bool,
    pub adjust: bool,
    pub scip11: bool,
}

struct Inner {
    sensor: Mutex<Sensor>,
    /// Bumped when a fault is injected, so that every connection looks.
    poke: watch::Sender<u64>,
}

/// The emulated sensor and its server.
pub struct ScipEmulator {
    addr: Option<SocketAddr>,
    inner: Arc<Inner>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl ScipEmulator {
    /// A sensor without a listener: connections come through [`ScipEmulator::serve_on`].
    /// Needs a tokio runtime (its clock).
    pub fn new(options: EmulatorOptions) -> ScipEmulator {
        let inner = Arc::new(Inner {
            sensor: Mutex::new(Sensor::new(options, Instant::now())),
            poke: watch::channel(0).0,
        });
        ScipEmulator { addr: None, inner, task: None }
    }

    /// Listens on 127.0.0.1 (a free port).
    pub async fn start(options: EmulatorOptions) -> std::io::Result<ScipEmulator> {
        Self::start_on("127.0.0.1:0", options).await
    }

    /// Listens on `bind` (e.g. `127.0.0.1:10940`, the sensors' port).
    pub async fn start_on(bind: &str, options: EmulatorOptions) -> std::io::Result<ScipEmulator> {
        let listener = tokio::net::TcpListener::bind(bind).await?;
        let mut emu = Self::new(options);
        emu.addr = Some(listener.local_addr()?);
        let inner = emu.inner.clone();
        emu.task = Some(tokio::spawn(async move {
            while let Ok((stream, _)) = listener.accept().await {
                let _ = stream.set_nodelay(true);
                lock(&inner.sensor).connections += 1;
                tokio::spawn(serve(stream, inner.clone()));
            }
        }));
        Ok(emu)
    }

    /// Serves one more connection on any byte stream, on the same sensor.
    pub fn serve_on<S: AsyncRead + AsyncWrite + Unpin + Send + 'static>(&self, stream: S) {
        lock(&self.inner.sensor).connections += 1;
        tokio::spawn(serve(stream, self.inner.clone()));
    }

    /// `tcp://host:port` (empty without a listener).
    pub fn address(&self) -> String {
        self.addr.map(|a| format!("tcp://{a}")).unwrap_or_default()
    }

    pub fn state(&self) -> EmuState {
        let s = lock(&self.inner.sensor);
        EmuState {
            connections: s.connections,
            commands: s.commands.clone(),
            scans_sent: s.scans_sent,
            laser_on: s.laser_on,
            adjust: s.adjust,
            scip11: s.scip11,
        }
    }

    /// Every scan sent (the latest 200 000), oldest first.
    pub fn scans(&self) -> Vec<ScanRecord> {
        lock(&self.inner.sensor).scans.iter().copied().collect()
    }

    /// The timer's reading at `t`.
    pub fn timer_ms(&self, t: Instant) -> u32 {
        lock(&self.inner.sensor).timer_ms(t)
    }

    /// When scan `n` starts (scan 0 at the emulator's creation), and the scan period.
    pub fn step0(&self, n: u64) -> Instant {
        lock(&self.inner.sensor).step0(n)
    }

    pub fn period(&self) -> Duration {
        lock(&self.inner.sensor).period()
    }

    fn fault(&self, f: impl FnOnce(&mut Sensor)) {
        f(&mut lock(&self.inner.sensor));
        self.inner.poke.send_modify(|n| *n += 1);
    }

    /// Closes every open connection now.
    pub fn drop_connections(&self) {
        self.fault(|s| s.drop_generation += 1);
    }

    /// Stops (or resumes) sending scans; the connections stay open and answer commands.
    pub fn set_stalled(&self, stalled: bool) {
        self.fault(|s| s.stalled = stalled);
    }

    /// The next `n` scans go out with a wrong checksum on their last data line.
    pub fn corrupt_next_scans(&self, n: u32) {
        self.fault(|s| s.corrupt_scans += n);
    }

    /// The next `n` scans answered with status `0M` (sensor unstable), as a UST-10LX may.
    pub fn unstable_next_scans(&self, n: u32) {
        self.fault(|s| s.unstable_scans += n);
    }

    /// A burst of junk bytes (with a lone LF, no `LF LF`) on every connection, glued to the
    /// message that follows it.
    pub fn send_garbage(&self) {
        self.fault(|s| s.garbage += 1);
    }

    /// The timer back to 0 as if another host had sent RS.
    pub fn reset_timer(&self) {
        self.fault(|s| s.reset_timer(Instant::now()));
    }

    /// The adjust mode (TM0) on, as a host that died mid-sync leaves it.
    pub fn enter_adjust_mode(&self) {
        self.fault(|s| s.adjust = true);
    }

    /// A power cycle: connections dropped, laser off, timer at 0, and SCIP 1.1 if `scip11`.
    pub fn power_cycle(&self, scip11: bool) {
        self.fault(|s| {
            s.drop_generation += 1;
            (s.laser_on, s.adjust, s.scip11) = (false, false, scip11);
            s.reset_timer(Instant::now());
        });
    }
}

impl Drop for ScipEmulator {
    fn drop(&mut self) {
        if let Some(t) = &self.task {
            t.abort();
        }
        // Connections end too.
        self.drop_connections();
    }
}

const GARBAGE: &[u8] = b"\x00\xff#?MD\x1b[0m99b\nzz\x7f\x80garbage";

async fn serve<S: AsyncRead + AsyncWrite + Unpin>(mut stream: S, inner: Arc<Inner>) {
    let mut poke = inner.poke.subscribe();
    let generation = lock(&inner.sensor).drop_generation;
    let mut scanning: Option<Stream> = None;
    let mut input = Vec::new();
    let mut buf = [0u8; 1024];
    let mut opened = false;
    loop {
        let due = scanning.as_ref().map(|s| lock(&inner.sensor).send_at(s));
        let out = tokio::select! {
            n = stream.read(&mut buf) => {
                let n = match n {
                    Ok(0) => break,
                    Ok(n) => n,
                    // A pseudo-terminal's master reads EIO while nothing holds the other end open.
                    Err(e) if e.raw_os_error() == Some(5) && !opened => {
                        tokio::time::sleep(Duration::from_millis(10)).await;
                        continue;
                    }
                    Err(_) => break,
                };
                opened = true;
                input.extend_from_slice(&buf[..n]);
                let mut out = Vec::new();
                // Lines end with LF, CR or CRLF (the empty line between CR and LF is ignored).
                while let Some(end) = input.iter().position(|b| *b == b'\n' || *b == b'\r') {
                    let line: Vec<u8> = input.drain(..=end).collect();
                    if let Some((_, text)) = line.split_last().filter(|(_, t)| !t.is_empty()) {
                        out.extend(lock(&inner.sensor).handle(text, Instant::now(), &mut scanning));
                    }
                }
                out
            }
            _ = tokio::time::sleep_until(due.unwrap_or_else(Instant::now)), if due.is_some() => {
                let mut s = lock(&inner.sensor);
                let mut out = Vec::new();
                if s.garbage > 0 {
                    s.garbage -= 1;
                    out.extend_from_slice(GARBAGE);
                }
                out.extend(s.next_scan(&mut scanning));
                out
            }
            changed = poke.changed() => {
                if changed.is_err() || lock(&inner.sensor).drop_generation != generation {
                    break;
                }
                // Garbage while not streaming goes out at once.
                let mut s = lock(&inner.sensor);
                if scanning.is_none() && s.garbage > 0 {
                    s.garbage -= 1;
                    GARBAGE.to_vec()
                } else {
                    Vec::new()
                }
            }
        };
        if !out.is_empty() && stream.write_all(&out).await.is_err() {
            break;
        }
    }
    // Back to idle, as on a TCP disconnect.
    if scanning.is_some() {
        lock(&inner.sensor).laser_on = false;
    }
}

/// `fleetloc emulate-scip`: serves on `bind` until `stop` completes, then says what it did.
pub async fn serve_until(
    bind: &str,
    options: EmulatorOptions,
    stop: impl Future<Output = ()>,
    on_ready: impl FnOnce(&str),
) -> std::io::Result<EmuState> {
    let emu = ScipEmulator::start_on(bind, options).await?;
    on_ready(&emu.address());
    stop.await;
    Ok(emu.state())
}
