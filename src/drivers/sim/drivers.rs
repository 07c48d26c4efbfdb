//! The device traits in front of the simulated world: each driver advances the shared world to the
//! clock's "now" and takes its own samples. Because the world generates samples at fixed times from
//! per-sensor random streams, which driver triggers the advance does not change any sample.

use std::sync::{Arc, Mutex, MutexGuard};

use super::render::render;
use super::world::SimWorld;
use crate::drivers::clock::Clock;
use crate::drivers::{
    CameraFrame, DriverError, GyroSample, LaserSample, OdometerSample, PanSample, Ptz, SonarSample, Source,
};

/// The world shared by all simulated drivers, and the clock that says how far it has run.
#[derive(Debug, Clone)]
pub struct SimHandle {
    world: Arc<Mutex<SimWorld>>,
    clock: Arc<dyn Clock>,
}

impl SimHandle {
    pub fn new(world: SimWorld, clock: Arc<dyn Clock>) -> Self {
        Self { world: Arc::new(Mutex::new(world)), clock }
    }

    /// The world, advanced to now. A panic in another driver while it held the lock leaves the
    /// world consistent (steps are applied whole), so a poisoned lock is taken over.
    pub fn lock(&self) -> MutexGuard<'_, SimWorld> {
        let mut w = crate::sync::lock(&self.world);
        w.advance_to(self.clock.now_ns());
        w
    }

    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.clock
    }

    fn robot(&self, id: &str) -> Result<usize, DriverError> {
        self.lock().robot_index(id).ok_or_else(|| DriverError::Fault(format!("no simulated robot {id:?}")))
    }

    pub fn odometer(&self, robot_id: &str) -> Result<SimSource<OdometerSample>, DriverError> {
        Ok(SimSource { sim: self.clone(), robot: self.robot(robot_id)?, take: SimWorld::take_odometer })
    }

    pub fn gyro(&self, robot_id: &str) -> Result<SimSource<GyroSample>, DriverError> {
        Ok(SimSource { sim: self.clone(), robot: self.robot(robot_id)?, take: SimWorld::take_gyro })
    }

    pub fn laser(&self, robot_id: &str) -> Result<SimSource<LaserSample>, DriverError> {
        Ok(SimSource { sim: self.clone(), robot: self.robot(robot_id)?, take: SimWorld::take_laser })
    }

    pub fn sonar(&self, robot_id: &str) -> Result<SimSource<SonarSample>, DriverError> {
        Ok(SimSource { sim: self.clone(), robot: self.robot(robot_id)?, take: SimWorld::take_sonar })
    }

    pub fn ptz(&self, robot_id: &str) -> Result<SimSource<PanSample>, DriverError> {
        Ok(SimSource { sim: self.clone(), robot: self.robot(robot_id)?, take: SimWorld::take_pan })
    }

    pub fn camera(&self, robot_id: &str) -> Result<SimCamera, DriverError> {
        Ok(SimCamera { sim: self.clone(), robot: self.robot(robot_id)?, skipped: 0, reported: 0 })
    }
}

/// A simulated sensor of one robot.
pub struct SimSource<T> {
    sim: SimHandle,
    robot: usize,
    take: fn(&mut SimWorld, usize) -> Vec<T>,
}

impl<T: Send> Source<T> for SimSource<T> {
    fn poll(&mut self) -> Result<Vec<T>, DriverError> {
        Ok((self.take)(&mut self.sim.lock(), self.robot))
    }
}

impl Ptz for SimSource<PanSample> {
    fn command_pan(&mut self, pan_rad: f64) -> Result<(), DriverError> {
        if !pan_rad.is_finite() {
            return Err(DriverError::Fault(format!("pan command {pan_rad} is not a finite angle")));
        }
        self.sim.lock().command_pan(self.robot, pan_rad);
        Ok(())
    }
}

/// The simulated camera: frames are captured by the world at their times and rendered here, on the
/// caller's thread and outside the world's lock (callers run it off the actor threads).
///
/// Like a real camera's driver it hands over only the newest frame: when polls fall behind the
/// frame rate (an overloaded machine) the older ones are skipped, not rendered and queued — that
/// would take longer with every poll and hold a megabyte per frame, without bound.
pub struct SimCamera {
    sim: SimHandle,
    robot: usize,
    /// Frames skipped so far, and how many of them a notice has told of.
    skipped: u64,
    reported: u64,
}

impl Source<CameraFrame> for SimCamera {
    fn poll(&mut self) -> Result<Vec<CameraFrame>, DriverError> {
        let mut requests = self.sim.lock().take_frames(self.robot);
        let Some(newest) = requests.pop() else { return Ok(Vec::new()) };
        self.skipped += requests.len() as u64;
        let image = render(&newest.scene).map_err(|e| DriverError::Fault(format!("render: {e}")))?;
        Ok(vec![CameraFrame { stamp_ns: newest.stamp_ns, image }])
    }

    /// A notice when skipping starts and each time the count doubles (not one per frame).
    fn notices(&mut self) -> Vec<String> {
        let due = self.skipped > 0 && (self.reported == 0 || self.skipped >= 2 * self.reported);
        if !due {
            return Vec::new();
        }
        self.reported = self.skipped;
        vec![format!(
            "{} frames skipped: polled slower than the frame rate (an overloaded machine)",
            self.skipped
        )]
    }
}
