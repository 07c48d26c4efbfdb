//! The hardware a scenario names, each device as one comparable key: what the API's allowlist
//! (`[api] devices`, `media_dirs`) is checked against before a mission from a request may open
//! anything. Pure: it reads addresses, not the file system.

use std::fmt;

use super::Config;

/// The device names of `[robots.devices]`, in the order a scenario lists them.
pub const DEVICE_NAMES: [&str; 6] = ["odometer", "gyro", "laser", "camera", "ptz", "sonar"];

/// A device as an allowlist compares it: a serial port is one device whatever its baud rate,
/// camera index N is `/dev/videoN`, and a host is compared without regard to case.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Device {
    /// `tcp://host:port` or `udp://host:port`.
    Net { scheme: &'static str, host: String, port: u16 },
    /// A serial port's path (`serial:///dev/ttyUSB0?baud=9600` → `/dev/ttyUSB0`).
    Serial(String),
    /// A device node: a camera (`/dev/video0`, or its index `0`).
    Node(String),
    /// A stream URL (`rtsp://…`, `http://…`), as written.
    Url(String),
    /// A file or an image sequence (`frames/%04d.png`): allowed by the directory it is in.
    File(String),
}

impl Device {
    /// Reads an address in any of the forms the drivers take; `None` if it is none of them.
    pub fn parse(address: &str) -> Option<Device> {
        let a = address.trim();
        for scheme in ["tcp", "udp"] {
            if let Some(rest) = a.strip_prefix(scheme).and_then(|r| r.strip_prefix("://")) {
                let (host, port) = rest.rsplit_once(':')?;
                let port = port.parse().ok()?;
                return (!host.is_empty()).then(|| Device::Net {
                    scheme,
                    host: host.to_ascii_lowercase(),
                    port,
                });
            }
        }
        if a.starts_with("serial://") {
            return super::parse_serial_address(a).map(|(path, _)| Device::Serial(path));
        }
        if !a.is_empty() && a.bytes().all(|b| b.is_ascii_digit()) {
            return a.parse::<u32>().ok().map(|n| Device::Node(format!("/dev/video{n}")));
        }
        if a.starts_with("/dev/") {
            return Some(Device::Node(a.to_owned()));
        }
        if a.contains("://") {
            return Some(Device::Url(a.to_owned()));
        }
        (!a.is_empty() && !a.starts_with('-')).then(|| Device::File(a.to_owned()))
    }
}

impl fmt::Display for Device {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Device::Net { scheme, host, port } => write!(f, "{scheme}://{host}:{port}"),
            Device::Serial(path) => write!(f, "serial://{path}"),
            Device::Node(path) | Device::Url(path) | Device::File(path) => f.write_str(path),
        }
    }
}

/// One device a scenario names: where (the field, as validation names fields) and what.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceUse {
    pub field: String,
    pub address: String,
    /// `None` for an address no driver takes (validation reports those).
    pub device: Option<Device>,
}

impl Config {
    /// Every device the scenario would open beyond the simulator: each robot's ARCOS base and
    /// the addresses of its `[robots.devices]`.
    pub fn devices(&self) -> Vec<DeviceUse> {
        let mut out = Vec::new();
        for (i, r) in self.robots.iter().enumerate() {
            if let Some(a) = &r.arcos {
                out.push(DeviceUse {
                    field: format!("robots[{i}].arcos.address"),
                    address: a.address.clone(),
                    device: Device::parse(&a.address),
                });
            }
            for name in DEVICE_NAMES {
                let Some(address) = r.devices.get(name).and_then(|d| d.address.as_ref()) else { continue };
                out.push(DeviceUse {
                    field: format!("robots[{i}].devices.{name}.address"),
                    address: address.clone(),
                    device: Device::parse(address),
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_form_of_address_reads_as_the_device_it_names() {
        let net = |scheme, host: &str, port| Some(Device::Net { scheme, host: host.to_owned(), port });
        assert_eq!(Device::parse("tcp://Robot-1.local:8101"), net("tcp", "robot-1.local", 8101));
        assert_eq!(Device::parse(" udp://192.168.0.100:52381 "), net("udp", "192.168.0.100", 52381));
        assert_eq!(Device::parse("tcp://[::1]:8101"), net("tcp", "[::1]", 8101));
        // The same port at another baud rate is the same device.
        assert_eq!(
            Device::parse("serial:///dev/ttyUSB0?baud=9600"),
            Some(Device::Serial("/dev/ttyUSB0".into()))
        );
        assert_eq!(Device::parse("serial:///dev/ttyUSB0"), Device::parse("serial:///dev/ttyUSB0?baud=38400"));
        assert_eq!(Device::parse("0"), Some(Device::Node("/dev/video0".into())));
        assert_eq!(Device::parse("02"), Some(Device::Node("/dev/video2".into())));
        assert_eq!(Device::parse("/dev/video1"), Some(Device::Node("/dev/video1".into())));
        assert_eq!(Device::parse("rtsp://cam/stream"), Some(Device::Url("rtsp://cam/stream".into())));
        assert_eq!(Device::parse("footage/run1.mp4"), Some(Device::File("footage/run1.mp4".into())));
        for bad in [
            "tcp://:8101",
            "tcp://host",
            "tcp://host:99999",
            "serial://",
            "serial:///dev/x?speed=1",
            "",
            "-i",
        ] {
            assert_eq!(Device::parse(bad), None, "{bad:?}");
        }
        assert_eq!(
            Device::parse("serial:///dev/ttyS0?baud=9600").unwrap().to_string(),
            "serial:///dev/ttyS0"
        );
        assert_eq!(Device::parse("3").unwrap().to_string(), "/dev/video3");
    }

    #[test]
    fn a_scenario_lists_its_arcos_bases_and_device_addresses_with_their_fields() {
        let text = include_str!("../../config/arcos-example.toml");
        let config: Config = toml::from_str(text).unwrap();
        let uses = config.devices();
        let arcos: Vec<_> = uses.iter().filter(|u| u.field.ends_with(".arcos.address")).collect();
        assert_eq!(arcos.len(), config.robots.iter().filter(|r| r.arcos.is_some()).count());
        assert!(!arcos.is_empty());
        let (i, r) = config.robots.iter().enumerate().find(|(_, r)| r.arcos.is_some()).unwrap();
        assert_eq!(arcos[0].field, format!("robots[{i}].arcos.address"));
        assert_eq!(arcos[0].device, Device::parse(&r.arcos.as_ref().unwrap().address));
        // The paper's scenario is all simulated: nothing to open.
        let paper: Config = toml::from_str(include_str!("../../config/paper.toml")).unwrap();
        assert_eq!(paper.devices(), []);
    }
}
