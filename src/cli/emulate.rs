//! `fleetloc emulate-arcos`, `emulate-scip` and `emulate-visca`: the devices' emulators served
//! until Ctrl-C, for trying the drivers (and fleetloc) without hardware.

use anyhow::Context;

/// `fleetloc emulate-visca`: an emulated VISCA camera until Ctrl-C.
pub fn emulate_visca(bind: &str, serial_pty: bool, model: &str) -> anyhow::Result<()> {
    use crate::drivers::visca::emulator::{EmulatorOptions, Endpoint, ViscaEmulator};
    let model = crate::drivers::visca::ViscaModel::named(model)
        .ok_or_else(|| anyhow::anyhow!("--model must be evi-d30, evi-d70 or evi-d100, not {model:?}"))?;
    let endpoint = if serial_pty { Endpoint::SerialPty } else { Endpoint::Udp(bind.to_owned()) };
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        let emu = ViscaEmulator::new(EmulatorOptions::new(model));
        let address = emu.open(&endpoint).await.with_context(|| format!("serving on {endpoint:?}"))?;
        println!("emulated {model} at {address} (Ctrl-C to stop)");
        tokio::signal::ctrl_c().await?;
        let s = emu.snapshot();
        println!(
            "{} motion command(s), {} inquiries; pan at {:.1}° (VISCA sign, right positive)",
            s.camera.motion_commands, s.camera.inquiries, s.pan_deg
        );
        Ok(())
    })
}

/// `fleetloc emulate-arcos`: emulated robots until Ctrl-C — one of `platform` on `bind`, `robots`
/// of them side by side on `bind`'s port and the ports after it (1 m apart in a row), or the
/// robots on ARCOS of the scenario `config` in its world.
pub fn emulate_arcos(
    bind: &str,
    platform: &str,
    robots: Option<usize>,
    config: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use crate::drivers::arcos::emulator::{Emulator, EmulatorOptions};
    let fleet = match config {
        Some(path) => {
            let scenario = crate::config::Config::load(path)?;
            crate::drivers::arcos::fleet::fleet_of(&scenario, robots)?
        }
        None => {
            let known = crate::config::ArcosPlatform::named(platform);
            let params = crate::drivers::arcos::sip::PlatformParams::named(&known).ok_or_else(|| {
                anyhow::anyhow!("--platform must be amigo, amigo-sh, p3at or p3at-sh, not {platform:?}")
            })?;
            let (host, port) = bind
                .rsplit_once(':')
                .and_then(|(h, p)| Some((h, p.parse::<u16>().ok()?)))
                .ok_or_else(|| anyhow::anyhow!("--bind must be host:port, not {bind:?}"))?;
            let n = robots.unwrap_or(1).max(1);
            (0..n)
                .map(|i| {
                    let port =
                        port.checked_add(i as u16).ok_or_else(|| anyhow::anyhow!("ports past 65535"))?;
                    let options = EmulatorOptions {
                        platform: params.clone(),
                        subclass: platform.to_owned(),
                        start: (0.0, 1000.0 * i as f64, 0.0),
                        ..EmulatorOptions::amigo()
                    };
                    Ok((format!("{host}:{port}"), options))
                })
                .collect::<anyhow::Result<Vec<_>>>()?
        }
    };
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        let names: Vec<(String, String)> =
            fleet.iter().map(|(_, o)| (o.name.clone(), o.subclass.clone())).collect();
        let emulators = Emulator::start_fleet(fleet).await.context("listening")?;
        for (emu, (name, subclass)) in emulators.iter().zip(&names) {
            println!("emulated {subclass} {name} on {}", emu.address());
        }
        println!("(Ctrl-C to stop)");
        tokio::signal::ctrl_c().await?;
        for (emu, (name, _)) in emulators.iter().zip(&names) {
            let s = emu.state();
            println!(
                "{name}: {} connection(s), {} SIPs sent, {} commands received",
                s.connections,
                s.sips_sent,
                s.commands.len()
            );
        }
        Ok(())
    })
}

/// `fleetloc emulate-scip`: an emulated laser scanner until Ctrl-C.
pub fn emulate_scip(bind: &str, model: &str) -> anyhow::Result<()> {
    use crate::drivers::scip::{emulator, EmulatorOptions, ScipModel};
    let known = ScipModel::named(model)
        .ok_or_else(|| anyhow::anyhow!("--model must be {}, not {model:?}", ScipModel::NAMES))?;
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        let stop = async {
            let _ = tokio::signal::ctrl_c().await;
        };
        let ready = |address: &str| println!("emulated {model} on {address} (Ctrl-C to stop)");
        let s = emulator::serve_until(bind, EmulatorOptions::new(known), stop, ready)
            .await
            .with_context(|| format!("listening on {bind}"))?;
        println!(
            "{} connection(s), {} scans sent, {} commands received",
            s.connections,
            s.scans_sent,
            s.commands.len()
        );
        Ok(())
    })
}
