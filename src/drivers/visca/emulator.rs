//! A VISCA camera for tests and `fleetloc emulate-visca`: one emulated [`Camera`] served over any
//! byte stream (a pseudo-terminal stands for the RS-232 cable) and over VISCA-over-IP on UDP, with
//! a transit delay each way and faults on request: drop the next replies, stop answering, send
//! garbage, refuse commands.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::time::Instant;

use super::camera::{Camera, CameraStats};
use super::codec::{reply_header, CameraError, Frame, Framer, TERMINATOR};
use super::ip::{Datagram, PayloadType, ERROR_MESSAGE, ERROR_SEQUENCE, RESET};
use super::models::ViscaModel;
use crate::sync::lock;

#[derive(Debug, Clone)]
pub struct EmulatorOptions {
    pub model: ViscaModel,
    /// Each way: a request is handled this long after it arrives, and its replies leave this long
    /// after that (so a position is read halfway between a request's sending and its reply).
    pub transit_delay: Duration,
    /// How often the mechanics are advanced and completions sent.
    pub tick: Duration,
}

impl EmulatorOptions {
    pub fn new(model: ViscaModel) -> Self {
        Self { model, transit_delay: Duration::ZERO, tick: Duration::from_millis(5) }
    }
}

/// What the emulator has seen and done, for tests.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub pan_code: i16,
    pub tilt_code: i16,
    pub pan_deg: f64,
    pub moving: bool,
    pub camera: CameraStats,
    /// Every well-formed packet received (serial and IP payloads), oldest first (the latest 4096).
    pub requests: Vec<Vec<u8>>,
    pub connections: u32,
    pub resets: u64,
    /// Datagrams whose sequence number repeated the last one (answered `0F 01`, not executed).
    pub repeated_seqs: u64,
    pub bad_datagrams: u64,
    pub replies_dropped: u64,
    /// Where the last datagram came from (the driver's socket).
    pub udp_peer: Option<SocketAddr>,
    /// Sequence numbers of the VISCA datagrams received, in order (the latest 4096).
    pub seqs: Vec<u32>,
}

#[derive(Debug)]
struct EmuState {
    camera: Camera,
    requests: Vec<Vec<u8>>,
    connections: u32,
    next_origin: u64,
    last_seq: Option<u32>,
    resets: u64,
    repeated_seqs: u64,
    bad_datagrams: u64,
    replies_dropped: u64,
    udp_peer: Option<SocketAddr>,
    seqs: Vec<u32>,
    drop_replies: u32,
    drop_acks: u32,
    silent: bool,
    garbage_serial: bool,
    garbage_udp: bool,
}

impl EmuState {
    /// Whether the reply `packet` is to be sent (not while dropping replies or silent).
    fn let_through(&mut self, packet: &[u8]) -> bool {
        if self.silent {
            return false;
        }
        if self.drop_acks > 0 && packet.get(1).is_some_and(|b| b & 0xF0 == 0x40) {
            self.drop_acks -= 1;
            self.replies_dropped += 1;
            return false;
        }
        if self.drop_replies > 0 {
            self.drop_replies -= 1;
            self.replies_dropped += 1;
            return false;
        }
        true
    }

    fn log(&mut self, packet: &[u8]) {
        if self.requests.len() >= 4096 {
            self.requests.remove(0);
        }
        self.requests.push(packet.to_vec());
    }

    fn origin(&mut self) -> u64 {
        self.connections += 1;
        self.next_origin += 1;
        self.next_origin
    }
}

/// The emulator: a camera and the tasks serving it. Dropping it stops them.
pub struct ViscaEmulator {
    options: EmulatorOptions,
    state: Arc<Mutex<EmuState>>,
    tasks: Mutex<Vec<tokio::task::JoinHandle<()>>>,
}

/// Where `fleetloc emulate-visca` serves.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `udp://127.0.0.1:52381` or `127.0.0.1:52381`.
    Udp(String),
    /// A new pseudo-terminal; the driver opens its other end.
    SerialPty,
}

impl ViscaEmulator {
    pub fn new(options: EmulatorOptions) -> ViscaEmulator {
        let camera = Camera::new(options.model, Instant::now());
        let state = EmuState {
            camera,
            requests: Vec::new(),
            connections: 0,
            next_origin: 0,
            last_seq: None,
            resets: 0,
            repeated_seqs: 0,
            bad_datagrams: 0,
            replies_dropped: 0,
            udp_peer: None,
            seqs: Vec::new(),
            drop_replies: 0,
            drop_acks: 0,
            silent: false,
            garbage_serial: false,
            garbage_udp: false,
        };
        ViscaEmulator { options, state: Arc::new(Mutex::new(state)), tasks: Mutex::new(Vec::new()) }
    }

    /// Serves the serial protocol on a byte stream (one end of a pty pair, an in-memory pipe).
    pub fn serve_on<S: AsyncRead + AsyncWrite + Unpin + Send + 'static>(&self, stream: S) {
        let origin = lock(&self.state).origin();
        let task = tokio::spawn(serve_stream(stream, self.state.clone(), self.options.clone(), origin));
        lock(&self.tasks).push(task);
    }

    /// Serves the serial protocol on a new pseudo-terminal and returns the path a driver opens.
    pub fn serve_pty(&self) -> std::io::Result<String> {
        use tokio_serial::SerialPort;
        let (camera_end, host_end) = tokio_serial::SerialStream::pair().map_err(std::io::Error::other)?;
        let path = host_end.name().ok_or_else(|| std::io::Error::other("the pty has no name"))?;
        drop(host_end);
        self.serve_on(camera_end);
        Ok(path)
    }

    /// Serves VISCA over IP on a UDP socket bound to `bind` (`127.0.0.1:0` for a free port).
    pub async fn bind_udp(&self, bind: &str) -> std::io::Result<SocketAddr> {
        let socket = tokio::net::UdpSocket::bind(bind).await?;
        let addr = socket.local_addr()?;
        let origin = lock(&self.state).origin();
        let task = tokio::spawn(serve_udp(socket, self.state.clone(), self.options.clone(), origin));
        lock(&self.tasks).push(task);
        Ok(addr)
    }

    /// Starts serving at `endpoint` and returns the address a driver connects to
    /// (`udp://…` or `serial:///dev/pts/N?baud=9600`).
    pub async fn open(&self, endpoint: &Endpoint) -> std::io::Result<String> {
        match endpoint {
            Endpoint::Udp(bind) => {
                let addr = self.bind_udp(bind.strip_prefix("udp://").unwrap_or(bind)).await?;
                Ok(format!("udp://{addr}"))
            }
            Endpoint::SerialPty => Ok(format!("serial://{}?baud=9600", self.serve_pty()?)),
        }
    }

    pub fn model(&self) -> ViscaModel {
        self.options.model
    }

    pub fn snapshot(&self) -> Snapshot {
        let mut s = lock(&self.state);
        let (pan_code, tilt_code) = s.camera.position(Instant::now());
        Snapshot {
            pan_code,
            tilt_code,
            pan_deg: self.options.model.pan().deg(pan_code),
            moving: s.camera.moving(),
            camera: s.camera.stats.clone(),
            requests: s.requests.clone(),
            connections: s.connections,
            resets: s.resets,
            repeated_seqs: s.repeated_seqs,
            bad_datagrams: s.bad_datagrams,
            replies_dropped: s.replies_dropped,
            udp_peer: s.udp_peer,
            seqs: s.seqs.clone(),
        }
    }

    /// The next `n` replies (of any kind, on any transport) are not sent; their requests run.
    pub fn drop_replies(&self, n: u32) {
        lock(&self.state).drop_replies = n;
    }

    /// The next `n` ACKs are not sent (their commands run, and complete).
    pub fn drop_acks(&self, n: u32) {
        lock(&self.state).drop_acks = n;
    }

    /// Stop answering (and executing) anything, or start again.
    pub fn set_silent(&self, silent: bool) {
        lock(&self.state).silent = silent;
    }

    /// Junk on every transport at the next tick: stray bytes and an over-long run on serial,
    /// malformed datagrams and a reply with a sequence number nobody sent over IP.
    pub fn send_garbage(&self) {
        let mut s = lock(&self.state);
        (s.garbage_serial, s.garbage_udp) = (true, true);
    }

    /// Answer the next `n` motion commands with `error` (e.g. `41`, not executable).
    pub fn refuse_next(&self, n: u32, error: CameraError) {
        lock(&self.state).camera.refuse_next(n, error);
    }
}

impl Drop for ViscaEmulator {
    fn drop(&mut self) {
        for t in lock(&self.tasks).drain(..) {
            t.abort();
        }
    }
}

/// Bytes of a serial garbage burst: a short packet, a reply of an unknown kind, a run too long.
fn serial_garbage() -> Vec<u8> {
    let mut junk = vec![0x00, 0x12, 0xFF, 0x90, 0x99, 0xFF];
    junk.extend([0x90; 20]);
    junk.push(TERMINATOR);
    junk
}

async fn serve_stream<S: AsyncRead + AsyncWrite + Unpin>(
    mut stream: S,
    state: Arc<Mutex<EmuState>>,
    options: EmulatorOptions,
    origin: u64,
) {
    let mut framer = Framer::default();
    let mut buf = [0u8; 256];
    let mut tick = tokio::time::interval(options.tick);
    loop {
        tokio::select! {
            n = stream.read(&mut buf) => {
                let n = match n {
                    Ok(0) => return,
                    Ok(n) => n,
                    // A pseudo-terminal's master reads EIO while nothing holds the other end open:
                    // the cable is unplugged, and a driver may plug it in again.
                    Err(e) if e.raw_os_error() == Some(5) => {
                        tokio::time::sleep(Duration::from_millis(10)).await;
                        continue;
                    }
                    Err(_) => return,
                };
                framer.push(&buf[..n]);
                while let Some(frame) = framer.next_frame() {
                    if !options.transit_delay.is_zero() {
                        tokio::time::sleep(options.transit_delay).await;
                    }
                    let replies = {
                        let mut s = lock(&state);
                        match frame {
                            _ if s.silent => Vec::new(),
                            Frame::Packet(p) => {
                                s.log(&p);
                                s.camera.handle(&p, origin, None, Instant::now())
                            }
                            Frame::TooLong(_) => vec![s.camera.error(0, CameraError::Length)],
                            Frame::TooShort(_) => Vec::new(),
                        }
                    };
                    if !replies.is_empty() && !options.transit_delay.is_zero() {
                        tokio::time::sleep(options.transit_delay).await;
                    }
                    for r in replies {
                        let send = lock(&state).let_through(&r);
                        if send && stream.write_all(&r).await.is_err() {
                            return;
                        }
                    }
                }
            }
            _ = tick.tick() => {
                let (done, garbage) = {
                    let mut s = lock(&state);
                    s.camera.advance(Instant::now());
                    let done = s.camera.take_done(origin);
                    let done: Vec<Vec<u8>> = done.into_iter().map(|d| d.1).filter(|r| s.let_through(r)).collect();
                    (done, std::mem::take(&mut s.garbage_serial))
                };
                if garbage && stream.write_all(&serial_garbage()).await.is_err() {
                    return;
                }
                for r in done {
                    if stream.write_all(&r).await.is_err() {
                        return;
                    }
                }
            }
        }
    }
}

/// The datagrams answering one received datagram.
fn handle_datagram(s: &mut EmuState, bytes: &[u8], origin: u64) -> Vec<Datagram> {
    let seq_of = |b: &[u8]| b.get(4..8).map_or(0, |q| u32::from_be_bytes([q[0], q[1], q[2], q[3]]));
    let abnormal = |seq| vec![Datagram::new(PayloadType::Control, seq, ERROR_MESSAGE)];
    let Ok(d) = Datagram::decode(bytes) else {
        s.bad_datagrams += 1;
        return abnormal(seq_of(bytes));
    };
    match d.kind {
        PayloadType::Control if d.payload == RESET => {
            s.resets += 1;
            s.last_seq = None;
            vec![Datagram::new(PayloadType::ControlReply, d.seq, RESET)]
        }
        PayloadType::Command | PayloadType::Inquiry | PayloadType::DeviceSetting => {
            // A repeated number is a retransmission of something already done: say so, do not
            // do it again. (Seq 0 is tolerated as the "constant zero" some controllers send.)
            if d.seq != 0 && s.last_seq == Some(d.seq) {
                s.repeated_seqs += 1;
                return vec![Datagram::new(PayloadType::Control, d.seq, ERROR_SEQUENCE)];
            }
            s.last_seq = Some(d.seq);
            if s.seqs.len() >= 4096 {
                s.seqs.remove(0);
            }
            s.seqs.push(d.seq);
            s.log(&d.payload);
            let replies = s.camera.handle(&d.payload, origin, Some(d.seq), Instant::now());
            replies.into_iter().map(|r| Datagram::new(PayloadType::Reply, d.seq, r)).collect()
        }
        _ => {
            s.bad_datagrams += 1;
            abnormal(d.seq)
        }
    }
}

fn udp_garbage(camera: u8) -> Vec<Vec<u8>> {
    let stale = Datagram::new(PayloadType::Reply, 0xDEAD_BEEF, vec![reply_header(camera), 0x41, TERMINATOR]);
    vec![vec![1, 2, 3], vec![0x07, 0x77, 0, 1, 0, 0, 0, 1, 0xFF], stale.encode().unwrap_or_default()]
}

async fn serve_udp(
    socket: tokio::net::UdpSocket,
    state: Arc<Mutex<EmuState>>,
    options: EmulatorOptions,
    origin: u64,
) {
    let mut buf = [0u8; 2048];
    let mut tick = tokio::time::interval(options.tick);
    let mut peer: Option<SocketAddr> = None;
    loop {
        tokio::select! {
            r = socket.recv_from(&mut buf) => {
                let Ok((n, from)) = r else { continue };
                peer = Some(from);
                lock(&state).udp_peer = Some(from);
                if !options.transit_delay.is_zero() {
                    tokio::time::sleep(options.transit_delay).await;
                }
                let replies = {
                    let mut s = lock(&state);
                    if s.silent { Vec::new() } else { handle_datagram(&mut s, &buf[..n], origin) }
                };
                if !replies.is_empty() && !options.transit_delay.is_zero() {
                    tokio::time::sleep(options.transit_delay).await;
                }
                for r in replies {
                    let send = lock(&state).let_through(&r.payload);
                    if let (true, Ok(bytes)) = (send, r.encode()) {
                        let _ = socket.send_to(&bytes, from).await;
                    }
                }
            }
            _ = tick.tick() => {
                let (done, garbage) = {
                    let mut s = lock(&state);
                    s.camera.advance(Instant::now());
                    let done = s.camera.take_done(origin);
                    let done: Vec<Datagram> = done
                        .into_iter()
                        .filter(|(_, r)| s.let_through(r))
                        .map(|(job, r)| Datagram::new(PayloadType::Reply, job.seq.unwrap_or(0), r))
                        .collect();
                    let garbage = std::mem::take(&mut s.garbage_udp).then(|| udp_garbage(s.camera.address));
                    (done, garbage)
                };
                let Some(to) = peer else { continue };
                for bytes in garbage.into_iter().flatten() {
                    let _ = socket.send_to(&bytes, to).await;
                }
                for d in done {
                    if let Ok(bytes) = d.encode() {
                        let _ = socket.send_to(&bytes, to).await;
                    }
                }
            }
        }
    }
}
