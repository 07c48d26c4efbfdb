//! Each device's driver run under the supervisor and wired to the actor that consumes its samples
//! (or, for a member on its own computer, published to it).

use std::sync::Arc;

use super::*;
use crate::actors::recorder::{recorded, DeviceTopic, Recordable};

/// Runs one device's driver, feeding the actor that consumes its kind of sample: a robot's own
/// estimator (odometer, gyro), the fusion actor (laser), the detector (camera, PTZ), or a member's
/// agent (odometer, gyro, sonar).
pub(super) async fn wire_device(
    graph: &FleetGraph,
    device: &DeviceSpec,
    providers: &Providers,
    pan_command: &PanCommand,
    ctx: &GraphContext,
) -> Result<(), GraphError> {
    let id = device.robot.id.as_str();
    let name = format!("{id}/{}", device.kind);
    let Some(provided) = providers
        .provide(&device.robot, device.kind)
        .map_err(|error| GraphError::Provider { name, error })?
    else {
        return Ok(());
    };
    let rate_hz = provided.rate_hz.unwrap_or(device.rate_hz);
    let backlog = |part| graph.backlogs.get(&SourceId::new(id, part)).cloned().unwrap_or_default();
    let (robot, agent) = (graph.robots.get(id), graph.agents.get(id));
    let remote = graph.remote_samples.get(&(id.to_owned(), device.kind));
    let topic = DeviceTopic::of(&device.robot, device.kind);
    let run = DriverRun { ctx, robot: id, kind: device.kind, rate_hz, topic };
    match provided.factory {
        AnyFactory::Odometer(make) => {
            let sink = robot
                .map(|r| sink_to(r, &backlog(SourcePart::Robot), RobotMsg::Odometer))
                .or_else(|| agent.map(|a| sink_to(a, &backlog(SourcePart::Agent), AgentMsg::Odometer)))
                .or_else(|| remote.map(publishing));
            run.feeding(make, sink).await
        }
        AnyFactory::Gyro(make) => {
            let sink = robot
                .map(|r| sink_to(r, &backlog(SourcePart::Robot), RobotMsg::Gyro))
                .or_else(|| agent.map(|a| sink_to(a, &backlog(SourcePart::Agent), AgentMsg::Gyro)))
                .or_else(|| remote.map(publishing));
            run.feeding(make, sink).await
        }
        AnyFactory::Sonar(make) => {
            let sink = agent
                .map(|a| sink_to(a, &backlog(SourcePart::Agent), AgentMsg::Sonar))
                .or_else(|| remote.map(publishing));
            run.feeding(make, sink).await
        }
        AnyFactory::Laser(make) => {
            let sink =
                graph.fusion.as_ref().map(|f| sink_to(f, &backlog(SourcePart::Fusion), FusionMsg::Laser));
            run.feeding(make, sink).await
        }
        AnyFactory::Camera(make) => {
            let sink = graph
                .detector
                .as_ref()
                .map(|d| sink_to(d, &backlog(SourcePart::Detector), DetectorMsg::Frames));
            run.feeding(make, sink).await
        }
        AnyFactory::Ptz(make) => {
            // The gaze's wanted pan reaches every driver the supervisor starts for the unit.
            let command = pan_command.clone();
            let commanded: DriverFactory<_> = Arc::new(move || {
                Ok(Box::new(CommandedPtz { inner: make()?, command: command.clone() }) as Box<dyn Source<_>>)
            });
            let sink =
                graph.detector.as_ref().map(|d| sink_to(d, &backlog(SourcePart::Detector), DetectorMsg::Pan));
            run.feeding(commanded, sink).await
        }
    }
}

/// A sink that publishes its samples for a member on its own computer.
fn publishing<T: serde::Serialize + Send + 'static>(publisher: &SamplePublisher) -> Sink<T> {
    let publisher = publisher.clone();
    Arc::new(move |samples: Vec<T>| publisher.publish(samples))
}

/// One device's driver about to be run.
struct DriverRun<'a> {
    ctx: &'a GraphContext,
    robot: &'a str,
    kind: DriverKind,
    rate_hz: f64,
    topic: DeviceTopic,
}

impl DriverRun<'_> {
    /// Runs the driver feeding `sink` (recording its samples first, if the mission is recorded);
    /// without a consumer (a laser on a robot with no fusion, say) the device is left off.
    async fn feeding<T: Recordable>(
        &self,
        make: DriverFactory<T>,
        sink: Option<Sink<T>>,
    ) -> Result<(), GraphError> {
        match sink {
            Some(sink) => {
                let sink = recorded(sink, self.ctx.recorder.as_ref(), self.topic.clone(), &self.ctx.timebase);
                self.ctx.spawn_driver(self.robot, self.kind, self.rate_hz, make, sink).await
            }
            None => Ok(()),
        }
    }
}
