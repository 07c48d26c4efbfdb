//! What a user may change of a scenario when starting a mission (the command line's `--duration-s`,
//! `--seed`, `--time-scale`, and the same fields of `POST /api/missions`): one type, validated the
//! same way for both.

use super::Config;

/// The longest mission that may be asked for (a day).
pub const MAX_DURATION_S: f64 = 86_400.0;
/// The fastest a served mission (one the dashboard follows) may run against real time. It was 100:
/// on a 2-core machine, dev build, the twelve-member `large` scenario at 99× made the API stop
/// answering (at 30× its drivers already look silent and are restarted).
pub const MAX_SERVED_TIME_SCALE: f64 = 20.0;
/// The fastest a headless mission may run at a fixed factor (beyond, use `max`).
pub const MAX_TIME_SCALE: f64 = 10_000.0;
/// The slowest any mission may run: a hundredth of real time (slower, a second of the mission's
/// would take minutes, and a replay's wait overflows a timer).
pub const MIN_TIME_SCALE: f64 = 0.01;

/// How fast simulated time runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeScale {
    /// Sim seconds per wall-clock second.
    Factor(f64),
    /// As fast as the machine allows (tokio's paused clock).
    Max,
}

impl TimeScale {
    /// Sim seconds per tokio second: at `max`, 1 of tokio's paused clock (which jumps ahead
    /// whenever every task waits).
    pub fn factor(self) -> f64 {
        match self {
            TimeScale::Factor(f) => f,
            TimeScale::Max => 1.0,
        }
    }
}

impl From<f64> for TimeScale {
    fn from(f: f64) -> Self {
        TimeScale::Factor(f)
    }
}

/// `max`, or the factor (what `--time-scale` takes).
impl std::fmt::Display for TimeScale {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TimeScale::Factor(x) => write!(f, "{x}"),
            TimeScale::Max => f.write_str("max"),
        }
    }
}

impl std::str::FromStr for TimeScale {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "max" {
            return Ok(TimeScale::Max);
        }
        s.parse::<f64>()
            .map(TimeScale::Factor)
            .map_err(|_| format!("takes a factor of real time or `max`, not {s:?}"))
    }
}

/// A field of the overrides that cannot be used, and what to give instead.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} {message}")]
pub struct OverrideError {
    /// The field's name as the API spells it (`duration_s`, `time_scale`).
    pub field: &'static str,
    pub message: String,
}

/// Changes to a scenario for one mission.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Overrides {
    pub duration_s: Option<f64>,
    pub seed: Option<u64>,
    pub time_scale: Option<TimeScale>,
}

impl Overrides {
    /// Checks every field; `served` missions (followed on the dashboard) run at most
    /// [`MAX_SERVED_TIME_SCALE`] times real time and never at `max`.
    pub fn check(&self, served: bool) -> Result<(), OverrideError> {
        if let Some(d) = self.duration_s {
            if !(d > 0.0 && d <= MAX_DURATION_S) {
                return Err(OverrideError {
                    field: "duration_s",
                    message: format!("must be in (0, {MAX_DURATION_S}] seconds, got {d}"),
                });
            }
        }
        let limit = if served { MAX_SERVED_TIME_SCALE } else { MAX_TIME_SCALE };
        match self.time_scale {
            Some(TimeScale::Factor(f)) if !(f >= MIN_TIME_SCALE && f <= limit) => Err(OverrideError {
                field: "time_scale",
                message: format!("must be in [{MIN_TIME_SCALE}, {limit}], got {f}"),
            }),
            Some(TimeScale::Max) if served => Err(OverrideError {
                field: "time_scale",
                message: "max runs faster than a dashboard can follow: give a factor (or run headless)"
                    .into(),
            }),
            _ => Ok(()),
        }
    }

    /// The scenario with the duration and seed applied (the time scale is the mission's, not the
    /// scenario's).
    pub fn apply(&self, mut config: Config) -> Config {
        if let Some(d) = self.duration_s {
            config.scenario.duration_s = d;
        }
        if let Some(s) = self.seed {
            config.scenario.seed = s;
        }
        config
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bad_value_names_its_field() {
        let bad = |o: Overrides, served: bool| o.check(served).unwrap_err().field;
        assert_eq!(bad(Overrides { duration_s: Some(-1.0), ..Default::default() }, false), "duration_s");
        assert_eq!(bad(Overrides { duration_s: Some(f64::NAN), ..Default::default() }, false), "duration_s");
        assert_eq!(bad(Overrides { duration_s: Some(1e6), ..Default::default() }, false), "duration_s");
        let scale = |f| Overrides { time_scale: Some(TimeScale::Factor(f)), ..Default::default() };
        assert_eq!(bad(scale(0.0), false), "time_scale");
        assert_eq!(bad(scale(21.0), true), "time_scale");
        assert!(scale(20.0).check(true).is_ok());
        assert!(scale(200.0).check(false).is_ok());
        assert_eq!(bad(scale(1e9), false), "time_scale");
        let max = Overrides { time_scale: Some(TimeScale::Max), ..Default::default() };
        assert_eq!(bad(max, true), "time_scale");
        assert!(max.check(false).is_ok());
    }

    #[test]
    fn applies_duration_and_seed() {
        let c = Config::embedded_default().unwrap();
        let o = Overrides { duration_s: Some(12.5), seed: Some(9), time_scale: None };
        let d = o.apply(c.clone());
        assert_eq!((d.scenario.duration_s, d.scenario.seed), (12.5, 9));
        assert_eq!(Overrides::default().apply(c.clone()).scenario.seed, c.scenario.seed);
        assert_eq!("max".parse::<TimeScale>(), Ok(TimeScale::Max));
        assert_eq!("2.5".parse::<TimeScale>(), Ok(TimeScale::Factor(2.5)));
        assert!("fast".parse::<TimeScale>().is_err());
    }
}
