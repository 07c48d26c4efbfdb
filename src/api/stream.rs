//! `GET /api/stream`: the live WebSocket stream.
//!
//! One fan-out task turns each telemetry event into JSON once; every client has a reader that
//! filters those frames into its outbox and a writer that drains the outbox into the socket. A
//! slow client never slows the fleet: in its outbox a newer pose or status of a robot replaces the
//! older one not yet sent (latest wins), and other events beyond [`OUTBOX_CAPACITY`] push out the
//! oldest. Both are counted in `/metrics`.
//!
//! Query (all optional): `robots=a,b` (default all), `types=pose,status,health,mission,observation`
//! (default all), `rate_hz=N` (at most N batches per second; default as they come), `token=` (when
//! reads need a token). A client may send the same fields later as a JSON text message,
//! `{"robots": [...], "types": [...], "rate_hz": N}`, to change its subscription.

use std::collections::{BTreeSet, VecDeque};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::extract::ws::{Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{RawQuery, State};
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use tokio::sync::{broadcast, Notify};

use super::auth::{form_pairs, CanRead};
use super::error::ApiError;
use super::ApiState;
use crate::actors::telemetry::{Published, TelemetryEvent};
use crate::sync::lock;

/// Frames buffered between the fan-out and each client's reader.
pub const FANOUT_CAPACITY: usize = 4096;
/// Events other than poses and statuses a client may have waiting before the oldest are dropped.
pub const OUTBOX_CAPACITY: usize = 1024;
pub const MAX_RATE_HZ: f64 = 1000.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EventType {
    Pose,
    Status,
    Health,
    Mission,
    Observation,
}

impl EventType {
    const ALL: [EventType; 5] =
        [EventType::Pose, EventType::Status, EventType::Health, EventType::Mission, EventType::Observation];

    fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == s)
    }

    fn name(self) -> &'static str {
        match self {
            EventType::Pose => "pose",
            EventType::Status => "status",
            EventType::Health => "health",
            EventType::Mission => "mission",
            EventType::Observation => "observation",
        }
    }

    /// Only the latest of these matters to a client.
    fn conflates(self) -> bool {
        matches!(self, EventType::Pose | EventType::Status)
    }
}

/// A telemetry event, serialized once for every client.
#[derive(Debug)]
pub struct Frame {
    pub kind: EventType,
    /// The robot it is about (for health, the robot part of the source name), if any.
    pub robot: Option<String>,
    /// When the hub broadcast the event.
    pub at: Instant,
    pub json: Utf8Bytes,
}

impl Frame {
    fn of(p: &Published) -> Option<Frame> {
        let kind = EventType::parse(p.event.type_name())?;
        let json = serde_json::to_string(&p.event).ok()?;
        Some(Frame { kind, robot: p.event.robot().map(str::to_owned), at: p.at, json: json.into() })
    }
}

/// What a client asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct Subscription {
    /// `None`: every robot.
    pub robots: Option<BTreeSet<String>>,
    pub types: BTreeSet<EventType>,
    pub rate_hz: Option<f64>,
}

impl Default for Subscription {
    fn default() -> Self {
        Self { robots: None, types: EventType::ALL.into_iter().collect(), rate_hz: None }
    }
}

/// `a,b,c` with every item there (`a,,b`, `a,` and an empty value are refused).
fn strict_list(name: &str, value: &str, what: &str) -> Result<Vec<String>, ApiError> {
    let items: Vec<String> = value.split(',').map(str::to_owned).collect();
    if items.iter().any(|i| i.is_empty() || i.trim() != i) {
        return Err(ApiError::invalid(name, format!("must be {what} separated by commas, got {value:?}")));
    }
    Ok(items)
}

impl Subscription {
    fn accepts(&self, f: &Frame) -> bool {
        self.types.contains(&f.kind)
            && match (&self.robots, &f.robot) {
                (Some(set), Some(r)) => set.contains(r),
                _ => true,
            }
    }

    /// From the query string.
    pub fn from_query(query: &str) -> Result<Self, ApiError> {
        let mut sub = Subscription::default();
        for (k, v) in form_pairs(query) {
            match k.as_str() {
                // In a URL every item is named, exactly as the OpenAPI document's pattern says.
                "robots" => sub.set_robots(strict_list(&k, &v, "robot ids")?)?,
                "types" => sub.set_types(strict_list(&k, &v, "event types")?)?,
                "rate_hz" => {
                    sub.set_rate(v.parse().map_err(|_| ApiError::invalid("rate_hz", "must be a number"))?)?
                }
                "token" => {}
                other => {
                    return Err(ApiError::invalid(
                        other,
                        "unknown parameter; the stream takes robots, types, rate_hz and token",
                    ))
                }
            }
        }
        Ok(sub)
    }

    fn set_robots(&mut self, ids: Vec<String>) -> Result<(), ApiError> {
        let ids: BTreeSet<String> =
            ids.into_iter().map(|s| s.trim().to_owned()).filter(|s| !s.is_empty()).collect();
        if !ids.iter().all(|id| crate::config::valid_id(id)) {
            return Err(ApiError::invalid("robots", "robot ids are up to 64 letters, digits, - and _"));
        }
        self.robots = (!ids.is_empty()).then_some(ids);
        Ok(())
    }

    fn set_types(&mut self, names: Vec<String>) -> Result<(), ApiError> {
        let mut types = BTreeSet::new();
        for n in names.iter().map(|s| s.trim()).filter(|s| !s.is_empty()) {
            types.insert(EventType::parse(n).ok_or_else(|| {
                ApiError::invalid(
                    "types",
                    format!("unknown type {n:?}; the types are pose, status, health, mission, observation"),
                )
            })?);
        }
        if types.is_empty() {
            return Err(ApiError::invalid("types", "name at least one type"));
        }
        self.types = types;
        Ok(())
    }

    fn set_rate(&mut self, hz: f64) -> Result<(), ApiError> {
        if !(hz > 0.0 && hz <= MAX_RATE_HZ) {
            return Err(ApiError::invalid("rate_hz", format!("must be in (0, {MAX_RATE_HZ}]")));
        }
        self.rate_hz = Some(hz);
        Ok(())
    }

    /// Applies a client's JSON message.
    fn update(&mut self, text: &str) -> Result<(), ApiError> {
        #[derive(Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Change {
            robots: Option<Vec<String>>,
            types: Option<Vec<String>>,
            rate_hz: Option<f64>,
        }
        let change: Change = super::extract::parse_json(text.as_bytes())?;
        let mut next = self.clone();
        if let Some(r) = change.robots {
            next.set_robots(r)?;
        }
        if let Some(t) = change.types {
            next.set_types(t)?;
        }
        if let Some(hz) = change.rate_hz {
            next.set_rate(hz)?;
        }
        *self = next;
        Ok(())
    }
}

/// Frames waiting for one client's socket.
#[derive(Debug, Default)]
struct Outbox {
    frames: VecDeque<Arc<Frame>>,
    min_gap: Option<Duration>,
    closed: bool,
}

impl Outbox {
    /// Queues a frame; returns how many frames it superseded or pushed out (0 or 1).
    fn push(&mut self, f: Arc<Frame>) -> (u64, u64) {
        if f.kind.conflates() {
            if let Some(old) = self.frames.iter_mut().find(|o| o.kind == f.kind && o.robot == f.robot) {
                *old = f;
                return (1, 0);
            }
        }
        let mut dropped = 0;
        if self.frames.len() >= OUTBOX_CAPACITY {
            self.frames.pop_front();
            dropped = 1;
        }
        self.frames.push_back(f);
        (0, dropped)
    }
}

/// Serializes every telemetry event once and hands it to the clients.
pub async fn fan_out(mut events: broadcast::Receiver<Published>, state: ApiState) {
    loop {
        match events.recv().await {
            Ok(p) => {
                if let Some(f) = Frame::of(&p) {
                    // No client connected is not an error.
                    let _ = state.frames().send(Arc::new(f));
                }
            }
            Err(broadcast::error::RecvError::Lagged(n)) => {
                state.metrics().ws_frames_dropped.fetch_add(n, Ordering::Relaxed);
            }
            Err(broadcast::error::RecvError::Closed) => return,
        }
    }
}

pub async fn upgrade(
    _: CanRead,
    State(state): State<ApiState>,
    RawQuery(query): RawQuery,
    headers: axum::http::HeaderMap,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let sub = Subscription::from_query(query.as_deref().unwrap_or(""))?;
    // A plain GET is told to upgrade (426); an attempt at an upgrade that gets it wrong, what.
    let attempt = headers.contains_key(axum::http::header::UPGRADE)
        || headers.contains_key(axum::http::header::SEC_WEBSOCKET_KEY);
    let ws = ws.map_err(|e| {
        use axum::http::StatusCode;
        let status = if attempt { StatusCode::BAD_REQUEST } else { StatusCode::UPGRADE_REQUIRED };
        ApiError::new(status, format!("/api/stream is a WebSocket; connect with a WebSocket client ({e})"))
    })?;
    // (axum takes any key; RFC 6455 §4.2.1 asks for 16 bytes in base64)
    let key = headers.get(axum::http::header::SEC_WEBSOCKET_KEY).map(|k| k.as_bytes());
    if !key.is_some_and(is_websocket_key) {
        return Err(ApiError::new(
            axum::http::StatusCode::BAD_REQUEST,
            "Sec-WebSocket-Key must be 16 random bytes in base64 (RFC 6455 §4.1): 22 characters and ==",
        ));
    }
    Ok(ws.max_message_size(64 * 1024).on_upgrade(move |socket| client(socket, sub, state)))
}

/// 16 bytes in base64: 22 characters of its alphabet, then `==`.
fn is_websocket_key(key: &[u8]) -> bool {
    key.len() == 24
        && key.ends_with(b"==")
        && key[..22].iter().all(|c| c.is_ascii_alphanumeric() || *c == b'+' || *c == b'/')
}

/// Decrements the client gauge however the client ends.
struct ClientGauge(ApiState);

impl Drop for ClientGauge {
    fn drop(&mut self) {
        self.0.metrics().ws_clients.fetch_sub(1, Ordering::Relaxed);
    }
}

async fn client(socket: WebSocket, mut sub: Subscription, state: ApiState) {
    state.metrics().ws_clients.fetch_add(1, Ordering::Relaxed);
    let _gauge = ClientGauge(state.clone());
    let mut frames = state.frames().subscribe();
    let (sink, mut source) = socket.split();
    let outbox = Arc::new(Mutex::new(Outbox {
        min_gap: sub.rate_hz.map(|hz| Duration::from_secs_f64(1.0 / hz)),
        ..Outbox::default()
    }));
    let wake = Arc::new(Notify::new());
    // A new client sees the current state at once, not only what changes from now on.
    if let Ok(snap) = state.snapshot().await {
        let now = Instant::now();
        let events = snap
            .poses
            .into_values()
            .map(TelemetryEvent::Pose)
            .chain(snap.status.into_values().map(TelemetryEvent::Status));
        let mut ob = lock(&outbox);
        for event in events {
            if let Some(f) = Frame::of(&Published { at: now, event }).filter(|f| sub.accepts(f)) {
                ob.push(Arc::new(f));
            }
        }
        wake.notify_one();
    }
    let mut writer = tokio::spawn(write(sink, outbox.clone(), wake.clone(), state.clone()));
    loop {
        tokio::select! {
            r = frames.recv() => match r {
                Ok(f) if sub.accepts(&f) => {
                    let (superseded, dropped) = lock(&outbox).push(f);
                    let m = state.metrics();
                    m.ws_frames_superseded.fetch_add(superseded, Ordering::Relaxed);
                    m.ws_frames_dropped.fetch_add(dropped, Ordering::Relaxed);
                    wake.notify_one();
                }
                Ok(_) => {}
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    state.metrics().ws_frames_dropped.fetch_add(n, Ordering::Relaxed);
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            m = source.next() => match m {
                Some(Ok(Message::Text(text))) => {
                    let reply = match sub.update(&text) {
                        Ok(()) => serde_json::json!({"type": "subscribed", "robots": sub.robots, "types": sub.types.iter().map(|t| t.name()).collect::<Vec<_>>(), "rate_hz": sub.rate_hz}),
                        Err(e) => serde_json::json!({"type": "error", "error": e.error, "field": e.field}),
                    };
                    let mut ob = lock(&outbox);
                    ob.min_gap = sub.rate_hz.map(|hz| Duration::from_secs_f64(1.0 / hz));
                    let f = Frame { kind: EventType::Mission, robot: None, at: Instant::now(), json: reply.to_string().into() };
                    ob.frames.push_back(Arc::new(f));
                    wake.notify_one();
                }
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {}
            },
            _ = &mut writer => return,
        }
    }
    lock(&outbox).closed = true;
    wake.notify_one();
    // Let the writer send what is queued and close, but not forever.
    if tokio::time::timeout(Duration::from_secs(1), &mut writer).await.is_err() {
        writer.abort();
    }
}

async fn write(
    mut sink: futures_util::stream::SplitSink<WebSocket, Message>,
    outbox: Arc<Mutex<Outbox>>,
    wake: Arc<Notify>,
    state: ApiState,
) {
    // tokio's clock, not std's: the throttle sleeps on tokio's timer, and on a paused clock (tests,
    // `--time-scale max`) a wall-clock instant is no point of tokio's time at all.
    let mut last_batch: Option<tokio::time::Instant> = None;
    loop {
        wake.notified().await;
        let gap = lock(&outbox).min_gap;
        if let (Some(gap), Some(last)) = (gap, last_batch) {
            tokio::time::sleep_until(last + gap).await;
        }
        let (batch, closed) = {
            let mut ob = lock(&outbox);
            (std::mem::take(&mut ob.frames), ob.closed)
        };
        let n = batch.len() as u64;
        for f in &batch {
            if sink.feed(Message::Text(f.json.clone())).await.is_err() {
                return;
            }
        }
        if sink.flush().await.is_err() {
            return;
        }
        let m = state.metrics();
        m.ws_frames_sent.fetch_add(n, Ordering::Relaxed);
        {
            let mut latency = lock(&m.stream_latency);
            for f in &batch {
                latency.record(f.at.elapsed().as_nanos().try_into().unwrap_or(i64::MAX));
            }
        }
        last_batch = Some(tokio::time::Instant::now());
        if closed {
            let _ = sink.close().await;
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(kind: EventType, robot: &str, json: &str) -> Arc<Frame> {
        Arc::new(Frame { kind, robot: Some(robot.into()), at: Instant::now(), json: json.to_owned().into() })
    }

    #[test]
    fn a_newer_pose_replaces_the_queued_one_and_other_events_queue() {
        let mut ob = Outbox::default();
        assert_eq!(ob.push(frame(EventType::Pose, "a", "a1")), (0, 0));
        assert_eq!(ob.push(frame(EventType::Pose, "b", "b1")), (0, 0));
        assert_eq!(ob.push(frame(EventType::Health, "a", "h1")), (0, 0));
        assert_eq!(ob.push(frame(EventType::Pose, "a", "a2")), (1, 0));
        assert_eq!(ob.push(frame(EventType::Health, "a", "h2")), (0, 0));
        let order: Vec<&str> = ob.frames.iter().map(|f| f.json.as_str()).collect();
        assert_eq!(order, ["a2", "b1", "h1", "h2"]);
    }

    #[test]
    fn a_full_outbox_pushes_out_its_oldest_event() {
        let mut ob = Outbox::default();
        for i in 0..OUTBOX_CAPACITY {
            ob.push(frame(EventType::Observation, "a", &i.to_string()));
        }
        assert_eq!(ob.push(frame(EventType::Observation, "a", "new")), (0, 1));
        assert_eq!(ob.frames.len(), OUTBOX_CAPACITY);
        assert_eq!(ob.frames.front().map(|f| f.json.as_str()), Some("1"));
        assert_eq!(ob.frames.back().map(|f| f.json.as_str()), Some("new"));
    }

    #[test]
    fn a_websocket_key_is_16_bytes_in_base64() {
        assert!(is_websocket_key(b"dGhlIHNhbXBsZSBub25jZQ=="), "RFC 6455's example");
        assert!(
            is_websocket_key(b"AAAAAAAAAAAAAAAAAAAA+/==") && is_websocket_key(b"zzzzzzzzzzzzzzzzzzzz99==")
        );
        for bad in [
            &b""[..],
            b"dGhlIHNhbXBsZSBub25jZQ",
            b"dGhlIHNhbXBsZSBub25jZQ=",
            b"dGhlIHNhbXBsZSBub25jZQ===",
            b"dGhlIHNhbXBsZSBub25j-Q==",
            b"dGhlIHNhbXBsZSBub25jZQ=A",
        ] {
            assert!(!is_websocket_key(bad), "{:?}", String::from_utf8_lossy(bad));
        }
    }

    #[test]
    fn subscriptions_parse_and_filter() {
        let sub = Subscription::from_query("robots=leader,amigo-1&types=pose,mission&rate_hz=5").unwrap();
        assert_eq!(sub.rate_hz, Some(5.0));
        assert!(sub.accepts(&frame(EventType::Pose, "leader", "")));
        assert!(!sub.accepts(&frame(EventType::Pose, "amigo-2", "")));
        assert!(!sub.accepts(&frame(EventType::Health, "leader", "")));
        let mission = Frame { kind: EventType::Mission, robot: None, at: Instant::now(), json: "".into() };
        assert!(sub.accepts(&mission), "mission events are about no robot and pass a robot filter");
        assert_eq!(Subscription::from_query("").unwrap(), Subscription::default());
        for (bad, field) in [
            ("rate_hz=0", "rate_hz"),
            ("rate_hz=fast", "rate_hz"),
            ("rate_hz=NaN", "rate_hz"),
            ("types=pose,poses", "types"),
            ("types=", "types"),
            // In a URL every item is named, as the OpenAPI document's pattern says.
            ("types=pose,", "types"),
            ("types=pose,%20status", "types"),
            ("robots=", "robots"),
            ("robots=leader,,amigo-1", "robots"),
            ("robots=leader%0a", "robots"),
            ("robots=a.b", "robots"),
            ("robot=leader", "robot"),
        ] {
            let e = Subscription::from_query(bad).unwrap_err();
            assert_eq!(e.field.as_deref(), Some(field), "{bad}: {e:?}");
            assert_eq!(e.status, axum::http::StatusCode::UNPROCESSABLE_ENTITY);
        }
    }

    #[test]
    fn a_bad_update_leaves_the_subscription_as_it_was() {
        let mut sub = Subscription::from_query("robots=leader").unwrap();
        let before = sub.clone();
        assert!(sub.update(r#"{"robots": ["amigo-1"], "types": ["nope"]}"#).is_err());
        assert_eq!(sub, before);
        assert!(sub.update(r#"{"colour": "red"}"#).is_err());
        assert!(sub.update("not json").is_err());
        sub.update(r#"{"robots": ["amigo-1"], "rate_hz": 2}"#).unwrap();
        assert_eq!(sub.robots, Some(BTreeSet::from(["amigo-1".to_owned()])));
        assert_eq!(sub.rate_hz, Some(2.0));
    }
}
