//! The connection task behind [`super::ViscaPtz`]: opens the camera (serial: AddressSet, IF_Clear,
//! CAM_VersionInq; IP: RESET, then sequence numbers from 1), then sends the latest wanted target
//! and asks for the position at the poll interval.
//!
//! One request is outstanding at a time: a command waits for its ACK (or error), an inquiry for
//! its reply, before anything else is sent, so every answer can be attributed (§3). A target that
//! arrives meanwhile replaces the one waiting; it goes out after the ACK, into the camera's other
//! socket, and waits while both sockets execute. Over IP a request with no answer is sent again
//! with the same sequence number and the answer read by the sheet's table (§8).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;
use tokio::time::Instant;

use super::client::{Shared, ViscaConfig, ViscaError, QUEUE};
use super::codec::{self, CameraError, Reply, ReplyDecoder};
use super::models::is_sony_vendor;
use super::wire::{Incoming, Transport, Wire};
use crate::drivers::clock::Clock;
use crate::drivers::PanSample;
use crate::sync::lock;

/// What a request is, for telling its answer from other traffic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Reset,
    /// AddressSet or IF_Clear to every camera: answered by the broadcast coming back.
    Broadcast,
    Command,
    Inquiry,
}

/// The answer to a request.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Answer {
    Ack {
        socket: u8,
    },
    /// A completion without an ACK: the ACK was lost and a retransmission met the finished command.
    Done,
    Data(Vec<u8>),
    Error {
        socket: u8,
        error: CameraError,
    },
    Broadcast(Reply),
    /// `0F 01`: the request had been served already (its reply was lost).
    Served,
    /// `0F 02`: the camera could not read the datagram.
    Unreadable,
    ResetAck,
}

/// A command the camera ACKed and has not completed: in socket `socket` (serial), or by sequence
/// number (IP, where the socket may be unknown when the ACK was lost).
#[derive(Debug, Clone, Copy)]
struct Executing {
    socket: Option<u8>,
    seq: Option<u32>,
    /// A completion this late is not coming (lost over UDP): forget the command.
    give_up_at: Instant,
}

struct Session {
    config: ViscaConfig,
    clock: Arc<dyn Clock>,
    shared: Arc<Mutex<Shared>>,
    wire: Wire,
    executing: Vec<Executing>,
    sent_target: Option<i16>,
    last_pan: Option<i16>,
    /// After "buffer full", motion waits until then (or a completion).
    motion_blocked_until: Option<Instant>,
    readdress: bool,
}

/// Runs the connection until it fails or the driver is dropped.
pub(super) async fn run(
    config: ViscaConfig,
    clock: Arc<dyn Clock>,
    shared: Arc<Mutex<Shared>>,
    mut target: watch::Receiver<Option<i16>>,
    stream: Option<Box<dyn Transport>>,
) -> Result<(), ViscaError> {
    let wire = match stream {
        Some(stream) => Wire::Serial { stream, decoder: ReplyDecoder::default() },
        None => Wire::open(&config).await?,
    };
    let mut s = Session {
        config,
        clock,
        shared,
        wire,
        executing: Vec::new(),
        sent_target: None,
        last_pan: None,
        motion_blocked_until: None,
        readdress: false,
    };
    s.open().await?;
    let interval = s.config.poll_interval;
    let mut next_poll = Instant::now();
    loop {
        let now = Instant::now();
        s.forget_lost_completions(now);
        if s.motion_blocked_until.is_some_and(|t| now >= t) {
            s.motion_blocked_until = None; // a past instant would wake the wait below at once
        }
        if s.readdress {
            s.readdress = false;
            s.address_ring().await?;
        }
        let wanted = *target.borrow_and_update();
        if let Some(pan) = wanted.filter(|p| Some(*p) != s.sent_target) {
            if s.may_move(now) {
                s.move_to(pan).await?;
                continue;
            }
        }
        if now >= next_poll {
            s.inquire_position().await?;
            next_poll += interval;
            if next_poll < Instant::now() {
                next_poll = Instant::now() + interval; // fell behind: no burst to catch up
            }
            continue;
        }
        let wake = [Some(next_poll), s.motion_blocked_until, s.executing.iter().map(|e| e.give_up_at).min()]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(next_poll);
        let name = s.config.address.clone();
        tokio::select! {
            _ = tokio::time::sleep_until(wake) => {}
            changed = target.changed() => {
                if changed.is_err() {
                    return Ok(()); // the driver is gone
                }
            }
            incoming = s.wire.recv(&name, &s.shared) => {
                let incoming = incoming?;
                s.unsolicited(incoming);
            }
        }
    }
}

impl Session {
    fn name(&self) -> String {
        self.config.address.clone()
    }

    fn notice(&self, text: String) {
        lock(&self.shared).notice(text);
    }

    fn stats<R>(&self, f: impl FnOnce(&mut super::client::SessionStats) -> R) -> R {
        f(&mut lock(&self.shared).status.stats)
    }

    async fn open(&mut self) -> Result<(), ViscaError> {
        let camera = self.camera();
        if self.wire.is_ip() {
            let name = self.name();
            self.wire.send_reset(&name).await?;
            self.await_answer(Kind::Reset, None, "RESET").await?;
        } else {
            self.address_ring().await?;
        }
        let (answer, ..) = self.request(&codec::version_inq(camera), Kind::Inquiry, "CAM_VersionInq").await?;
        let version = match &answer {
            Answer::Data(d) => codec::parse_version(d),
            _ => None,
        };
        let Some(v) = version else {
            self.notice(format!("{}: CAM_VersionInq answered {answer:?}", self.name()));
            return Ok(());
        };
        tracing::info!(
            camera = %self.config.address,
            vendor = format!("{:04X}", v.vendor),
            model = format!("{:04X}", v.model),
            rom = format!("{:04X}", v.rom),
            sockets = v.max_socket,
            "VISCA camera open"
        );
        let expected = self.config.model.model_id();
        if !is_sony_vendor(v.vendor) || expected.is_some_and(|m| m != v.model) {
            self.notice(format!(
                "{}: the camera reports vendor {:04X} model {:04X}, not a Sony {}{}",
                self.name(),
                v.vendor,
                v.model,
                self.config.model,
                expected.map_or(String::new(), |m| format!(" ({m:04X})")),
            ));
        }
        lock(&self.shared).status.version = Some(v);
        Ok(())
    }

    /// AddressSet and IF_Clear, both broadcast (serial only).
    async fn address_ring(&mut self) -> Result<(), ViscaError> {
        let (answer, ..) = self.request(&codec::address_set(), Kind::Broadcast, "AddressSet").await?;
        let cameras = match answer {
            Answer::Broadcast(Reply::AddressSet { next }) => next.saturating_sub(1),
            _ => 0,
        };
        lock(&self.shared).status.cameras_on_ring = Some(cameras);
        if self.config.camera > cameras {
            return Err(ViscaError::NoCamera(self.name(), self.config.camera, cameras));
        }
        self.request(&codec::if_clear_broadcast(), Kind::Broadcast, "IF_Clear").await?;
        self.executing.clear();
        Ok(())
    }

    fn camera(&self) -> u8 {
        if self.wire.is_ip() {
            1
        } else {
            self.config.camera
        }
    }

    fn may_move(&self, now: Instant) -> bool {
        self.executing.len() < 2 && self.motion_blocked_until.is_none_or(|t| now >= t)
    }

    fn forget_lost_completions(&mut self, now: Instant) {
        let lost = self.executing.iter().filter(|e| now >= e.give_up_at).count();
        if lost > 0 {
            self.executing.retain(|e| now < e.give_up_at);
            self.notice(format!("{}: {lost} motion command(s) never reported completion", self.name()));
        }
    }

    /// Sends `packet` and waits for its answer: `(answer, sent_ns, received_ns)` in the robot's
    /// clock (sent_ns of the transmission that was answered).
    async fn request(
        &mut self,
        packet: &[u8],
        kind: Kind,
        what: &str,
    ) -> Result<(Answer, i64, i64), ViscaError> {
        let name = self.name();
        let sent_ns = self.clock.now_ns();
        let seq = self.wire.send(packet, &name).await?;
        self.stats(|s| s.requests += 1);
        self.await_answer(kind, seq, what)
            .await
            .map(|(a, sent, received)| (a, sent.unwrap_or(sent_ns), received))
    }

    /// Waits for the answer to the request just sent, retransmitting it over IP on a timeout.
    /// Returns the answer, the time of the retransmission it answered (if any) and its receipt.
    async fn await_answer(
        &mut self,
        kind: Kind,
        seq: Option<u32>,
        what: &str,
    ) -> Result<(Answer, Option<i64>, i64), ViscaError> {
        let name = self.name();
        let mut resent_ns = None;
        let mut tries = 1;
        loop {
            let deadline = Instant::now() + self.config.reply_timeout;
            while let Ok(incoming) =
                tokio::time::timeout_at(deadline, self.wire.recv(&name, &self.shared)).await
            {
                let received_ns = self.clock.now_ns();
                if let Some(answer) = self.answer(kind, seq, incoming?) {
                    return Ok((answer, resent_ns, received_ns));
                }
            }
            if !self.wire.is_ip() || tries > self.config.retries {
                return Err(ViscaError::Timeout(name, what.to_owned(), tries));
            }
            tries += 1;
            self.stats(|s| s.retransmits += 1);
            self.notice(format!(
                "{name}: no answer to {what}{} in {} ms: sent again",
                seq.map_or(String::new(), |q| format!(" (seq {q})")),
                self.config.reply_timeout.as_millis()
            ));
            resent_ns = Some(self.clock.now_ns());
            self.wire.resend(&name).await?;
        }
    }

    /// The answer to the outstanding request, if `incoming` is it; anything else is handled as
    /// unsolicited.
    fn answer(&mut self, kind: Kind, seq: Option<u32>, incoming: Incoming) -> Option<Answer> {
        match (&incoming, kind) {
            (Incoming::ResetAck, Kind::Reset) => return Some(Answer::ResetAck),
            (Incoming::SequenceError { seq: s }, Kind::Command | Kind::Inquiry)
                if Some(*s) == seq || *s == 0 =>
            {
                self.stats(|st| st.sequence_errors += 1);
                return Some(Answer::Served);
            }
            (Incoming::MessageError { seq: s }, _) if Some(*s) == seq || *s == 0 => {
                return Some(Answer::Unreadable)
            }
            (Incoming::Reply { seq: s, reply }, _) if *s == seq => {
                let answer = match (reply, kind) {
                    (Reply::AddressSet { .. } | Reply::IfClear, Kind::Broadcast) => {
                        Some(Answer::Broadcast(reply.clone()))
                    }
                    (Reply::Ack { socket }, Kind::Command) => Some(Answer::Ack { socket: *socket }),
                    (Reply::Completion { socket: 0, data }, Kind::Inquiry) => {
                        Some(Answer::Data(data.clone()))
                    }
                    // Over IP the sequence number says it is ours: a completion with no ACK before.
                    (Reply::Completion { socket, .. }, Kind::Command) if seq.is_some() && *socket != 0 => {
                        Some(Answer::Done)
                    }
                    // On a serial line an error naming a busy socket while an inquiry waits is that
                    // command's (e.g. cancelled), not the inquiry's.
                    (Reply::Error { socket, .. }, Kind::Inquiry)
                        if seq.is_none()
                            && *socket != 0
                            && self.executing.iter().any(|e| e.socket == Some(*socket)) =>
                    {
                        None
                    }
                    (Reply::Error { socket, error }, Kind::Command | Kind::Inquiry) => {
                        self.stats(|st| st.camera_errors += 1);
                        Some(Answer::Error { socket: *socket, error: *error })
                    }
                    _ => None,
                };
                if answer.is_some() {
                    return answer;
                }
            }
            _ => {}
        }
        self.unsolicited(incoming);
        None
    }

    /// Traffic that answers nothing outstanding: completions, errors of executing commands, a
    /// network change; the rest is stale.
    fn unsolicited(&mut self, incoming: Incoming) {
        let stale = match incoming {
            Incoming::Reply { seq, reply: Reply::Completion { socket, .. } } if socket != 0 => {
                !self.complete(socket, seq)
            }
            Incoming::Reply { seq, reply: Reply::Error { socket, error } } if socket != 0 => {
                let known = self.complete(socket, seq);
                if known {
                    self.stats(|s| s.camera_errors += 1);
                    self.notice(format!("{}: motion command in socket {socket}: {error}", self.name()));
                }
                !known
            }
            Incoming::Reply { reply: Reply::NetworkChange, .. } if !self.wire.is_ip() => {
                self.notice(format!("{}: network change: addressing the ring again", self.name()));
                self.readdress = true;
                false
            }
            _ => true,
        };
        if stale {
            self.stats(|s| s.stale_replies += 1);
        }
    }

    /// Ends the executing command that `socket` / `seq` names; false if there was none.
    fn complete(&mut self, socket: u8, seq: Option<u32>) -> bool {
        let at = match seq {
            Some(q) => self.executing.iter().position(|e| e.seq == Some(q)),
            None => self.executing.iter().position(|e| e.socket == Some(socket)),
        };
        let Some(at) = at else { return false };
        self.executing.remove(at);
        self.motion_blocked_until = None;
        self.stats(|s| s.completions += 1);
        true
    }

    async fn move_to(&mut self, pan: i16) -> Result<(), ViscaError> {
        let (vv, ww, _) = self.config.speeds();
        let tilt = self.config.tilt_code();
        let packet = codec::absolute_position(self.camera(), vv, ww, pan, tilt);
        let name = self.name();
        let seq_before = match &self.wire {
            Wire::Ip { seq, .. } => Some(seq.wrapping_add(1)),
            Wire::Serial { .. } => None,
        };
        self.stats(|s| s.motion_commands += 1);
        let (answer, ..) = self.request(&packet, Kind::Command, "AbsolutePosition").await?;
        // Long enough for the move (from the last position read) plus slack for the tilt.
        let axis = self.config.model.pan();
        let rate = self.config.model.pan_speed_deg_s(vv) * axis.units_per_deg();
        let distance = (pan as f64 - self.last_pan.unwrap_or(0) as f64).abs() + (axis.max_code as f64 * 0.25);
        let give_up_at = Instant::now() + Duration::from_secs_f64(distance / rate.max(1.0) * 2.0 + 2.0);
        match answer {
            Answer::Ack { socket } => {
                self.executing.push(Executing { socket: Some(socket), seq: seq_before, give_up_at });
            }
            Answer::Served => {
                // Executed already (its ACK was lost); its completion still carries the number.
                self.executing.push(Executing { socket: None, seq: seq_before, give_up_at });
            }
            Answer::Done => {}
            Answer::Unreadable => {
                return Err(ViscaError::Protocol(name, format!("{packet:02X?}"), "0F 02".into()))
            }
            Answer::Error { error, .. } => match error {
                CameraError::Syntax | CameraError::Length => {
                    return Err(ViscaError::Protocol(name, format!("{packet:02X?}"), error.to_string()));
                }
                CameraError::BufferFull => {
                    self.notice(format!("{name}: AbsolutePosition refused: {error}"));
                    self.motion_blocked_until = Some(Instant::now() + self.config.poll_interval);
                    return Ok(()); // tried again after a completion or a poll interval
                }
                _ => self.notice(format!("{name}: AbsolutePosition to pan code {pan} refused: {error}")),
            },
            other => self.notice(format!("{name}: AbsolutePosition answered {other:?}")),
        }
        self.sent_target = Some(pan);
        let mut shared = lock(&self.shared);
        shared.status.target_code = Some(pan);
        (shared.status.pan_speed, shared.status.tilt_speed) = (vv, ww);
        Ok(())
    }

    async fn inquire_position(&mut self) -> Result<(), ViscaError> {
        let packet = codec::pan_tilt_pos_inq(self.camera());
        let name = self.name();
        let (answer, sent_ns, received_ns) = self.request(&packet, Kind::Inquiry, "Pan-tiltPosInq").await?;
        match answer {
            Answer::Data(d) => match codec::parse_position(&d) {
                Some((pan, _tilt)) => {
                    self.last_pan = Some(pan);
                    // The camera read its position between our send and its reply: the midpoint.
                    let stamp_ns = sent_ns + (received_ns - sent_ns) / 2 - self.config.latency_ns;
                    let mut s = lock(&self.shared);
                    s.samples.push_back(PanSample { stamp_ns, pan_rad: self.config.pan_rad(pan) });
                    while s.samples.len() > QUEUE {
                        s.samples.pop_front();
                    }
                    s.status.pan_code = Some(pan);
                    s.status.stats.samples += 1;
                }
                None => {
                    self.stats(|s| s.bad_input += 1);
                    self.notice(format!("{name}: position reply {d:02X?} does not decode"));
                }
            },
            Answer::Served => {
                self.notice(format!("{name}: a position reply was lost (the camera had answered)"))
            }
            Answer::Error { error: e @ (CameraError::Syntax | CameraError::Length), .. } => {
                return Err(ViscaError::Protocol(name, format!("{packet:02X?}"), e.to_string()));
            }
            Answer::Unreadable => {
                return Err(ViscaError::Protocol(name, format!("{packet:02X?}"), "0F 02".into()))
            }
            Answer::Error { error, .. } => self.notice(format!("{name}: Pan-tiltPosInq refused: {error}")),
            other => self.notice(format!("{name}: Pan-tiltPosInq answered {other:?}")),
        }
        Ok(())
    }
}
