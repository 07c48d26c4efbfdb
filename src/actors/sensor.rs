//! One actor per driver: polls it on an interval, hands the samples to their consumer, and fails
//! (so that the supervisor restarts it) when the driver errors, panics, or stops producing
//! samples for longer than its staleness limit. Drivers that do heavy work (the camera renders or
//! decodes frames) are polled on tokio's blocking pool and come back as a message.

use std::sync::Arc;

use ractor::{Actor, ActorCell, ActorProcessingErr, ActorRef};

use super::supervisor::{SpawnError, SpawnFn};
use super::telemetry::{publish, HealthEvent, HealthKind, HubMsg, SourceId, TelemetryEvent};
use super::{tell, ActorResult, Timebase};
use crate::drivers::provider::DriverFactory;
use crate::drivers::{DriverError, Source};

/// Where a sensor's samples go.
pub type Sink<T> = Arc<dyn Fn(Vec<T>) + Send + Sync>;

/// Why a sensor actor gave up (reported to the supervisor as the failure).
#[derive(Debug, thiserror::Error)]
pub enum SensorFailure {
    // (the driver's error is part of the message, not a source: printed once)
    #[error("{name}: driver error: {error}")]
    Driver { name: String, error: DriverError },
    #[error("{name}: no samples for {silent_s:.2} s (limit {limit_s:.2} s)")]
    Stale { name: String, silent_s: f64, limit_s: f64 },
    #[error("{name}: the driver panicked on the blocking pool")]
    Panicked { name: String },
}

/// A sensor actor's start: its settings and the driver it polls.
pub struct SensorArgs<T> {
    pub spec: SensorSpec<T>,
    pub driver: Box<dyn Source<T>>,
}

/// The settings of a supervised sensor actor, less its driver.
pub struct SensorSpec<T> {
    /// e.g. `leader/odometer`.
    pub name: SourceId,
    /// The ractor name of the actor, if it should have one.
    pub actor_name: Option<String>,
    pub poll_every_ns: i64,
    pub stale_after_ns: i64,
    pub timebase: Timebase,
    pub sink: Sink<T>,
    pub blocking: bool,
    pub hub: ActorRef<HubMsg>,
}

// By hand: a derive would ask `T: Clone`, which only the sink's `Arc` needs to be.
impl<T> Clone for SensorSpec<T> {
    fn clone(&self) -> Self {
        Self {
            name: self.name.clone(),
            actor_name: self.actor_name.clone(),
            poll_every_ns: self.poll_every_ns,
            stale_after_ns: self.stale_after_ns,
            timebase: self.timebase.clone(),
            sink: self.sink.clone(),
            blocking: self.blocking,
            hub: self.hub.clone(),
        }
    }
}

/// What the supervisor runs to (re)start a sensor actor: a fresh driver from `make`, the actor
/// linked to the supervisor's cell.
pub fn supervised<T: Send + 'static>(spec: SensorSpec<T>, make: DriverFactory<T>) -> SpawnFn {
    Arc::new(move |supervisor: ActorCell| {
        let (spec, make) = (spec.clone(), make.clone());
        Box::pin(async move {
            let actor_name = spec.actor_name.clone();
            let args = SensorArgs { driver: make().map_err(SpawnError::Driver)?, spec };
            let (actor, _) = Actor::spawn_linked(actor_name, SensorActor::<T>::default(), args, supervisor)
                .await
                .map_err(|e| SpawnError::Actor(e.to_string()))?;
            Ok(actor.get_cell())
        })
    })
}

pub enum SensorMsg<T> {
    Tick,
    /// The driver back from the blocking pool, with its poll's result and notices.
    PollDone(Box<dyn Source<T>>, Result<Vec<T>, DriverError>, Vec<String>),
    PollPanicked,
    HealthTick,
}

pub struct SensorActor<T>(std::marker::PhantomData<fn() -> T>);

impl<T> Default for SensorActor<T> {
    fn default() -> Self {
        Self(std::marker::PhantomData)
    }
}

pub struct SensorState<T> {
    spec: SensorSpec<T>,
    driver: Option<Box<dyn Source<T>>>,
    last_sample_ns: i64,
    samples_since_report: u64,
    last_report_ns: i64,
    timers: Vec<tokio::task::JoinHandle<()>>,
}

impl<T: Send + 'static> SensorState<T> {
    fn deliver(&mut self, samples: Vec<T>) {
        if !samples.is_empty() {
            self.last_sample_ns = self.spec.timebase.now_ns();
            self.samples_since_report += samples.len() as u64;
            (self.spec.sink)(samples);
        }
    }

    fn report_notices(&self, notices: Vec<String>) {
        for message in notices {
            tracing::warn!(source = %self.spec.name, "{message}");
            publish(
                &self.spec.hub,
                TelemetryEvent::Health(HealthEvent {
                    source: self.spec.name.clone(),
                    kind: HealthKind::Warning,
                    message,
                    rate_hz: None,
                    last_sample_age_s: None,
                    backlog: None,
                }),
            );
        }
    }

    fn check_stale(&self) -> Result<(), SensorFailure> {
        let silent = self.spec.timebase.now_ns() - self.last_sample_ns;
        if silent > self.spec.stale_after_ns {
            return Err(SensorFailure::Stale {
                name: self.spec.name.to_string(),
                silent_s: silent as f64 * 1e-9,
                limit_s: self.spec.stale_after_ns as f64 * 1e-9,
            });
        }
        Ok(())
    }
}

impl<T: Send + 'static> Actor for SensorActor<T> {
    type Msg = SensorMsg<T>;
    type State = SensorState<T>;
    type Arguments = SensorArgs<T>;

    async fn pre_start(
        &self,
        myself: ActorRef<Self::Msg>,
        args: SensorArgs<T>,
    ) -> Result<Self::State, ActorProcessingErr> {
        let tb = args.spec.timebase.clone();
        let timers = vec![
            myself.send_interval(tb.real(args.spec.poll_every_ns), || SensorMsg::Tick),
            myself.send_interval(tb.real(1_000_000_000), || SensorMsg::HealthTick),
        ];
        let now = tb.now_ns();
        Ok(SensorState {
            spec: args.spec,
            driver: Some(args.driver),
            last_sample_ns: now,
            samples_since_report: 0,
            last_report_ns: now,
            timers,
        })
    }

    async fn post_stop(&self, _: ActorRef<Self::Msg>, state: &mut Self::State) -> ActorResult {
        state.timers.iter().for_each(|t| t.abort());
        Ok(())
    }

    async fn handle(
        &self,
        myself: ActorRef<Self::Msg>,
        msg: Self::Msg,
        state: &mut Self::State,
    ) -> ActorResult {
        match msg {
            SensorMsg::Tick => {
                state.check_stale()?;
                // While a blocking poll is out, the driver is away: skip this tick.
                let Some(mut driver) = state.driver.take() else { return Ok(()) };
                if state.spec.blocking {
                    let me = myself.clone();
                    tokio::task::spawn_blocking(move || {
                        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                            let r = driver.poll();
                            (r, driver.notices())
                        }));
                        match result {
                            Ok((r, notices)) => {
                                tell(&me, SensorMsg::PollDone(driver, r, notices));
                            }
                            Err(_) => {
                                tell(&me, SensorMsg::PollPanicked);
                            }
                        }
                    });
                } else {
                    let result = driver.poll();
                    state.report_notices(driver.notices());
                    state.driver = Some(driver);
                    let samples = result.map_err(|error| SensorFailure::Driver {
                        name: state.spec.name.to_string(),
                        error,
                    })?;
                    state.deliver(samples);
                }
            }
            SensorMsg::PollDone(driver, result, notices) => {
                state.report_notices(notices);
                state.driver = Some(driver);
                let samples = result
                    .map_err(|error| SensorFailure::Driver { name: state.spec.name.to_string(), error })?;
                state.deliver(samples);
            }
            SensorMsg::PollPanicked => {
                return Err(SensorFailure::Panicked { name: state.spec.name.to_string() }.into())
            }
            SensorMsg::HealthTick => {
                let now = state.spec.timebase.now_ns();
                let span_s = ((now - state.last_report_ns) as f64 * 1e-9).max(1e-9);
                publish(
                    &state.spec.hub,
                    TelemetryEvent::Health(HealthEvent {
                        source: state.spec.name.clone(),
                        kind: HealthKind::Sample,
                        message: String::new(),
                        rate_hz: Some(state.samples_since_report as f64 / span_s),
                        last_sample_age_s: Some((now - state.last_sample_ns) as f64 * 1e-9),
                        backlog: None,
                    }),
                );
                state.samples_since_report = 0;
                state.last_report_ns = now;
            }
        }
        Ok(())
    }
}
