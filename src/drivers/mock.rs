//! Mock drivers for tests of the parts around drivers: scripted sample sequences with fault
//! injection (errors, panics, stalls, NaN/∞ values, out-of-order or duplicated stamps, corrupt
//! frames), chosen in code or config.

use std::collections::BTreeSet;

use opencv::core::{Mat, Scalar, CV_16UC1};
use serde::{Deserialize, Serialize};

use super::{
    CameraFrame, DriverError, GyroSample, LaserSample, OdometerSample, PanSample, Ptz, SonarSample, Source,
};

/// How a mock driver fails, counted in samples delivered before the fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Fault {
    #[default]
    None,
    /// Every poll after `after` samples returns an error.
    ErrorAfter { after: usize },
    /// The poll after `after` samples panics.
    PanicAfter { after: usize },
    /// After `after` samples, polls return nothing, forever.
    StallAfter { after: usize },
}

/// Sample-level corruptions, by index in the script.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Corruptions {
    /// Samples whose values become NaN.
    #[serde(default)]
    pub nan: BTreeSet<usize>,
    /// Samples whose values become +∞.
    #[serde(default)]
    pub infinite: BTreeSet<usize>,
    /// Samples stamped before their predecessor.
    #[serde(default)]
    pub out_of_order: BTreeSet<usize>,
    /// Samples delivered twice.
    #[serde(default)]
    pub duplicated: BTreeSet<usize>,
    /// Frames replaced by garbage (empty or of the wrong pixel type); for cameras only.
    #[serde(default)]
    pub corrupt: BTreeSet<usize>,
}

/// What a sample type needs so that a mock can corrupt it.
pub trait MockSample: Clone + Send {
    fn stamp_ns(&self) -> i64;
    fn set_stamp_ns(&mut self, ns: i64);
    /// Replace every value by `v` (NaN or ∞).
    fn poison(&mut self, v: f64);
    /// Turn into garbage the consumer must reject; by default the same as NaN values.
    fn corrupt(&mut self) {
        self.poison(f64::NAN);
    }
}

/// A scripted driver: yields `per_poll` samples per call from a fixed list, with faults.
pub struct MockSource<T> {
    script: Vec<T>,
    next: usize,
    delivered: usize,
    per_poll: usize,
    fault: Fault,
    corruptions: Corruptions,
    /// Pan commands received (for the PTZ mock).
    pub commands: Vec<f64>,
}

impl<T: MockSample> MockSource<T> {
    pub fn new(script: Vec<T>) -> Self {
        Self {
            script,
            next: 0,
            delivered: 0,
            per_poll: 1,
            fault: Fault::None,
            corruptions: Corruptions::default(),
            commands: Vec::new(),
        }
    }

    pub fn per_poll(mut self, n: usize) -> Self {
        self.per_poll = n.max(1);
        self
    }

    pub fn with_fault(mut self, fault: Fault) -> Self {
        self.fault = fault;
        self
    }

    pub fn with_corruptions(mut self, corruptions: Corruptions) -> Self {
        self.corruptions = corruptions;
        self
    }

    /// Samples handed out so far (duplicates counted).
    pub fn delivered(&self) -> usize {
        self.delivered
    }

    fn prepare(&self, i: usize) -> T {
        let mut s = self.script[i].clone();
        let c = &self.corruptions;
        if c.nan.contains(&i) {
            s.poison(f64::NAN);
        }
        if c.infinite.contains(&i) {
            s.poison(f64::INFINITY);
        }
        if c.out_of_order.contains(&i) && i > 0 {
            let before = self.script[i - 1].stamp_ns();
            s.set_stamp_ns(before - 1);
        }
        if c.corrupt.contains(&i) {
            s.corrupt();
        }
        s
    }
}

impl<T: MockSample> Source<T> for MockSource<T> {
    fn poll(&mut self) -> Result<Vec<T>, DriverError> {
        let mut out = Vec::new();
        for _ in 0..self.per_poll {
            match self.fault {
                Fault::ErrorAfter { after } if self.next >= after => {
                    return Err(DriverError::Fault(format!("mock error after {after} samples")));
                }
                Fault::PanicAfter { after } if self.next >= after => {
                    panic!("mock driver panics after {after} samples (injected)");
                }
                Fault::StallAfter { after } if self.next >= after => break,
                _ => {}
            }
            if self.next >= self.script.len() {
                break;
            }
            let s = self.prepare(self.next);
            if self.corruptions.duplicated.contains(&self.next) {
                out.push(s.clone());
                self.delivered += 1;
            }
            out.push(s);
            self.delivered += 1;
            self.next += 1;
        }
        Ok(out)
    }
}

impl Ptz for MockSource<PanSample> {
    fn command_pan(&mut self, pan_rad: f64) -> Result<(), DriverError> {
        self.commands.push(pan_rad);
        Ok(())
    }
}

impl MockSample for OdometerSample {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
    fn set_stamp_ns(&mut self, ns: i64) {
        self.stamp_ns = ns;
    }
    fn poison(&mut self, v: f64) {
        self.left_mps = v;
        self.right_mps = v;
    }
}

impl MockSample for GyroSample {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
    fn set_stamp_ns(&mut self, ns: i64) {
        self.stamp_ns = ns;
    }
    fn poison(&mut self, v: f64) {
        self.yaw_rate_rad_s = v;
    }
}

impl MockSample for PanSample {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
    fn set_stamp_ns(&mut self, ns: i64) {
        self.stamp_ns = ns;
    }
    fn poison(&mut self, v: f64) {
        self.pan_rad = v;
    }
}

impl MockSample for LaserSample {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
    fn set_stamp_ns(&mut self, ns: i64) {
        self.stamp_ns = ns;
    }
    fn poison(&mut self, v: f64) {
        self.scan.ranges_m.iter_mut().for_each(|r| *r = Some(v));
    }
    fn corrupt(&mut self) {
        self.scan.ranges_m.truncate(self.scan.ranges_m.len() / 2);
    }
}

impl MockSample for SonarSample {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
    fn set_stamp_ns(&mut self, ns: i64) {
        self.stamp_ns = ns;
    }
    fn poison(&mut self, v: f64) {
        self.readings.iter_mut().for_each(|r| *r = super::SonarReading::Echo(v));
    }
}

impl MockSample for CameraFrame {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
    fn set_stamp_ns(&mut self, ns: i64) {
        self.stamp_ns = ns;
    }
    /// A frame has no values to poison: NaN and ∞ turn it into garbage as well.
    fn poison(&mut self, _: f64) {
        self.corrupt();
    }
    /// Alternates between an empty frame and a 16-bit single-channel one (wrong type).
    fn corrupt(&mut self) {
        self.image = if self.stamp_ns % 2 == 0 {
            Mat::default()
        } else {
            Mat::new_rows_cols_with_default(8, 8, CV_16UC1, Scalar::all(1.0)).unwrap_or_default()
        };
    }
}

/// Wraps a real driver and makes it panic every `period_ns` of clock time: the failure drill of
/// the actor runtime (`fleetloc run --inject-panic leader/laser:10`).
pub struct PanicEvery<T> {
    pub inner: Box<dyn Source<T>>,
    pub clock: std::sync::Arc<dyn crate::drivers::clock::Clock>,
    pub period_ns: i64,
    /// When this instance panics; a restarted driver gets the next slot.
    pub next_panic_ns: i64,
}

impl<T: Send> Source<T> for PanicEvery<T> {
    fn poll(&mut self) -> Result<Vec<T>, DriverError> {
        if self.clock.now_ns() >= self.next_panic_ns {
            panic!("injected driver panic (every {} s)", self.period_ns as f64 * 1e-9);
        }
        self.inner.poll()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::prelude::*;

    fn odo(n: usize) -> Vec<OdometerSample> {
        (0..n).map(|i| OdometerSample { stamp_ns: i as i64 * 100, left_mps: 0.1, right_mps: 0.2 }).collect()
    }

    fn drain<T: MockSample>(m: &mut MockSource<T>, polls: usize) -> Vec<T> {
        (0..polls).flat_map(|_| m.poll().unwrap()).collect()
    }

    #[test]
    fn scripted_samples_in_order() {
        let mut m = MockSource::new(odo(5)).per_poll(2);
        assert_eq!(m.poll().unwrap().len(), 2);
        assert_eq!(drain(&mut m, 5).len(), 3);
        assert_eq!(m.delivered(), 5);
    }

    #[test]
    fn error_after_n() {
        let mut m = MockSource::new(odo(10)).with_fault(Fault::ErrorAfter { after: 3 });
        assert_eq!(drain(&mut m, 3).len(), 3);
        assert!(matches!(m.poll(), Err(DriverError::Fault(_))));
        assert!(m.poll().is_err(), "keeps failing");
    }

    #[test]
    fn panic_after_n() {
        let mut m = MockSource::new(odo(10)).with_fault(Fault::PanicAfter { after: 2 });
        drain(&mut m, 2);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| m.poll()));
        assert!(r.is_err());
    }

    #[test]
    fn stall_after_n() {
        let mut m = MockSource::new(odo(10)).with_fault(Fault::StallAfter { after: 4 });
        assert_eq!(drain(&mut m, 100).len(), 4);
    }

    #[test]
    fn value_and_stamp_corruptions() {
        let corruptions = Corruptions {
            nan: [1].into(),
            infinite: [2].into(),
            out_of_order: [3].into(),
            duplicated: [4].into(),
            ..Default::default()
        };
        let mut m = MockSource::new(odo(6)).with_corruptions(corruptions);
        let got = drain(&mut m, 10);
        assert_eq!(got.len(), 7);
        assert!(got[1].left_mps.is_nan());
        assert!(got[2].right_mps.is_infinite());
        assert!(got[3].stamp_ns < got[2].stamp_ns);
        assert_eq!(got[4], got[5], "duplicated");
    }

    #[test]
    fn corrupt_frames_and_scans() {
        let frame = |i: i64| CameraFrame {
            stamp_ns: i,
            image: Mat::new_rows_cols_with_default(4, 4, opencv::core::CV_8UC3, Scalar::all(0.0)).unwrap(),
        };
        let mut m = MockSource::new(vec![frame(0), frame(1), frame(2)])
            .with_corruptions(Corruptions { corrupt: [0, 1].into(), ..Default::default() });
        let got = drain(&mut m, 3);
        assert!(got[0].image.empty());
        assert_eq!(got[1].image.typ(), CV_16UC1);
        assert_eq!(got[2].image.typ(), opencv::core::CV_8UC3);
        let scan = LaserSample {
            stamp_ns: 0,
            scan: crate::model::laser::LaserScan { ranges_m: vec![Some(1.0); 529] },
        };
        let mut l = MockSource::new(vec![scan])
            .with_corruptions(Corruptions { corrupt: [0].into(), ..Default::default() });
        assert_eq!(l.poll().unwrap()[0].scan.ranges_m.len(), 264);
    }

    #[test]
    fn faults_parse_from_config() {
        let f: Fault = toml::from_str("kind = \"panic_after\"\nafter = 3").unwrap();
        assert_eq!(f, Fault::PanicAfter { after: 3 });
        assert!(toml::from_str::<Fault>("kind = \"explode\"").is_err());
    }
}
