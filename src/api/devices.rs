//! Which hardware a mission started through the API may open: the process decides, not the
//! request. Simulated devices are always allowed; a device named by an inline scenario must be
//! in the server's `[api] devices` or named by the `--config` scenario itself; a video file or an
//! image sequence must lie under one of `[api] media_dirs`, resolved on the file system (no
//! `..`, no symlink out). Everything is checked before the mission starts, so a refused request
//! opens nothing.

use std::collections::BTreeSet;
use std::path::{Component, Path, PathBuf};

use crate::config::devices::{Device, DeviceUse};
use crate::config::{ApiConfig, Config};

/// What the server allows, fixed when it starts.
#[derive(Debug, Clone, Default)]
pub struct DevicePolicy {
    allowed: BTreeSet<Device>,
    /// Canonical (symlinks resolved) directories.
    media_dirs: Vec<PathBuf>,
}

/// A device the policy refuses, and why, for a 422 naming the field.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    pub field: String,
    pub device: String,
    /// `tcp`, `udp`, `serial`, `camera`, `url`, `file` or `unreadable`: the `/metrics` label.
    pub kind: &'static str,
    pub message: String,
}

impl DevicePolicy {
    /// The server's allowlist plus the devices of its own (`--config`) scenario. A media
    /// directory that does not exist is an error: the operator meant one.
    pub fn new(api: &ApiConfig, own: Option<&Config>) -> anyhow::Result<Self> {
        let mut allowed: BTreeSet<Device> = api.devices.iter().filter_map(|d| Device::parse(d)).collect();
        if let Some(own) = own {
            allowed.extend(own.devices().into_iter().filter_map(|u| u.device));
        }
        let media_dirs = api
            .media_dirs
            .iter()
            .map(|d| {
                std::fs::canonicalize(d)
                    .map_err(|e| anyhow::anyhow!("api.media_dirs: {}: {e}", d.display()))
                    .and_then(|c| {
                        anyhow::ensure!(c.is_dir(), "api.media_dirs: {} is not a directory", d.display());
                        Ok(c)
                    })
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(Self { allowed, media_dirs })
    }

    /// The first device of `scenario` that is not allowed (every one is looked at in order).
    pub fn check(&self, scenario: &Config) -> Result<(), Refusal> {
        scenario.devices().iter().try_for_each(|u| self.check_one(u))
    }

    fn check_one(&self, u: &DeviceUse) -> Result<(), Refusal> {
        let refuse = |kind, message: String| {
            Err(Refusal { field: format!("scenario.{}", u.field), device: u.address.clone(), kind, message })
        };
        let Some(device) = &u.device else {
            return refuse("unreadable", format!("{:?} is not an address any driver takes", u.address));
        };
        if let Device::File(path) = device {
            return match self.file_allowed(Path::new(path)) {
                Ok(()) => Ok(()),
                Err(why) => refuse("file", format!("{path:?} {why}")),
            };
        }
        if self.allowed.contains(device) {
            return Ok(());
        }
        let kind = match device {
            Device::Net { scheme, .. } => scheme,
            Device::Serial(_) => "serial",
            Device::Node(_) => "camera",
            Device::Url(_) => "url",
            Device::File(_) => "file",
        };
        refuse(
            kind,
            format!(
                "{device} is not allowed for missions started through the API: the server's operator can \
                 add it to `[api] devices` of the scenario `fleetloc run --config` is given"
            ),
        )
    }

    /// A file or image sequence under a media directory, symlinks resolved. For a sequence
    /// (`frames/%04d.png`) its directory is checked, and every symlink in it.
    fn file_allowed(&self, path: &Path) -> Result<(), String> {
        let pattern = path.to_string_lossy().contains('%');
        let target = if pattern { path.parent().unwrap_or(Path::new(".")) } else { path };
        self.resolve(target, pattern).map(|_| ())
    }

    /// A recorded dataset's directory (an MRCLAM dataset) under a media directory, resolved:
    /// every symlink in it must stay inside too.
    pub fn dataset_dir(&self, path: &Path) -> Result<PathBuf, String> {
        let dir = self.resolve(path, true)?;
        if !dir.is_dir() {
            return Err("is not a directory".to_owned());
        }
        Ok(dir)
    }

    /// `target` resolved, if under a media directory (and, with `entries`, every symlink in it).
    fn resolve(&self, target: &Path, entries: bool) -> Result<PathBuf, String> {
        if self.media_dirs.is_empty() {
            return Err("is on the file system, and the server allows no files: its operator can list \
                        directories in `[api] media_dirs`"
                .to_owned());
        }
        if target.components().any(|c| c == Component::ParentDir) {
            return Err("must not contain `..`".to_owned());
        }
        let inside = |p: &Path| self.media_dirs.iter().any(|d| p.starts_with(d));
        let dirs = || self.media_dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ");
        let target = if target.as_os_str().is_empty() { Path::new(".") } else { target };
        let resolved = std::fs::canonicalize(target).map_err(|e| format!("cannot be opened: {e}"))?;
        if !inside(&resolved) {
            return Err(format!("is outside the directories the server allows ({})", dirs()));
        }
        if entries {
            let listed = std::fs::read_dir(&resolved).map_err(|e| format!("cannot be listed: {e}"))?;
            for entry in listed.flatten() {
                let is_link = entry.file_type().is_ok_and(|t| t.is_symlink());
                if is_link && !std::fs::canonicalize(entry.path()).is_ok_and(|p| inside(&p)) {
                    return Err(format!(
                        "is in a directory with a link out of the allowed ones ({})",
                        entry.path().display()
                    ));
                }
            }
        }
        Ok(resolved)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn api(devices: &[&str], media_dirs: &[&Path]) -> ApiConfig {
        ApiConfig {
            devices: devices.iter().map(|d| (*d).to_owned()).collect(),
            media_dirs: media_dirs.iter().map(|d| d.to_path_buf()).collect(),
            ..ApiConfig::default()
        }
    }

    fn file(p: &Path) -> DeviceUse {
        let address = p.display().to_string();
        DeviceUse {
            field: "robots[0].devices.camera.address".into(),
            device: Device::parse(&address),
            address,
        }
    }

    #[test]
    fn files_only_under_the_media_directories_and_never_through_a_link_out() {
        let root = std::env::temp_dir().join(format!("fleetloc-media-{}", std::process::id()));
        let media = root.join("media");
        let outside = root.join("outside");
        std::fs::create_dir_all(media.join("frames")).unwrap();
        std::fs::create_dir_all(&outside).unwrap();
        std::fs::write(media.join("run.mp4"), b"x").unwrap();
        std::fs::write(outside.join("secret.mp4"), b"x").unwrap();
        std::os::unix::fs::symlink(outside.join("secret.mp4"), media.join("link.mp4")).unwrap();
        std::os::unix::fs::symlink(outside.join("secret.mp4"), media.join("frames/0002.png")).unwrap();
        std::fs::create_dir_all(media.join("clean")).unwrap();
        let policy = DevicePolicy::new(&api(&[], &[&media]), None).unwrap();
        assert_eq!(policy.check_one(&file(&media.join("run.mp4"))), Ok(()));
        assert_eq!(policy.check_one(&file(&media.join("clean/%04d.png"))), Ok(()));
        for (path, why) in [
            (media.join("../outside/secret.mp4"), "`..`"),
            (outside.join("secret.mp4"), "outside"),
            (media.join("link.mp4"), "outside"),
            (media.join("frames/%04d.png"), "a link out"),
            (media.join("missing.mp4"), "cannot be opened"),
        ] {
            let r = policy.check_one(&file(&path)).unwrap_err();
            assert!(r.message.contains(why) && r.kind == "file", "{path:?}: {}", r.message);
            assert_eq!(r.field, "scenario.robots[0].devices.camera.address");
        }
        // No media directory: no file at all.
        let none = DevicePolicy::new(&api(&[], &[]), None).unwrap();
        assert!(none.check_one(&file(&media.join("run.mp4"))).unwrap_err().message.contains("media_dirs"));
        assert!(DevicePolicy::new(&api(&[], &[&root.join("nope")]), None).is_err());
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn devices_by_the_allowlist_or_the_servers_own_scenario() {
        let own =
            Config::from_toml_str(include_str!("../../config/arcos-example.toml"), "arcos-example").unwrap();
        let own_arcos = own.devices()[0].clone();
        let use_of = |address: &str| DeviceUse {
            field: "robots[1].arcos.address".into(),
            address: address.into(),
            device: Device::parse(address),
        };
        let policy =
            DevicePolicy::new(&api(&["serial:///dev/ttyUSB0", "tcp://Robot-2:8101"], &[]), Some(&own))
                .unwrap();
        assert_eq!(policy.check_one(&own_arcos), Ok(()));
        assert_eq!(policy.check_one(&use_of("serial:///dev/ttyUSB0?baud=38400")), Ok(()));
        assert_eq!(policy.check_one(&use_of("tcp://robot-2:8101")), Ok(()));
        for (address, kind) in [
            ("tcp://robot-2:8102", "tcp"),
            ("serial:///dev/ttyUSB1", "serial"),
            ("/dev/video0", "camera"),
            ("rtsp://cam/stream", "url"),
            ("tcp://nowhere", "unreadable"),
        ] {
            let r = policy.check_one(&use_of(address)).unwrap_err();
            assert_eq!(
                (r.kind, r.field.as_str(), r.device.as_str()),
                (kind, "scenario.robots[1].arcos.address", address)
            );
        }
        // Without the server's scenario its devices are not allowed.
        let bare = DevicePolicy::new(&api(&[], &[]), None).unwrap();
        assert_eq!(bare.check_one(&own_arcos).unwrap_err().kind, "tcp");
    }
}
