//! Where members' agents run: in the leader's process over the simulated link (the default), or
//! on their own computers over zenoh (`link = "zenoh"` and a `[zenoh]` section).

use serde::{Deserialize, Serialize};

use super::validate::Problem;
use super::{Config, Role};

/// How a member's agent and the leader talk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MemberLink {
    /// In the leader's process, over the simulated ad-hoc link of `[link]`.
    #[default]
    Sim,
    /// In its own process (`fleetloc member`), over zenoh.
    Zenoh,
}

impl MemberLink {
    pub fn is_sim(&self) -> bool {
        *self == MemberLink::Sim
    }
}

/// The group's zenoh network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohConfig {
    /// The group's name: the second chunk of every key (`fleetloc/<group>/…`).
    pub group: String,
    /// The leader's endpoint (`tcp/host:port`): `fleetloc run` listens on it and `fleetloc member`
    /// connects to it (a member can be given other endpoints with `--connect`: a relay, a router).
    pub leader: String,
}

/// Whether `e` is an endpoint this build can use: `tcp/host:port`.
pub fn valid_endpoint(e: &str) -> bool {
    e.strip_prefix("tcp/")
        .and_then(|rest| rest.rsplit_once(':'))
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok_and(|p| p > 0))
}

pub(super) fn check(config: &Config) -> Vec<Problem> {
    let mut out = Vec::new();
    let mut report = |field: String, message: String| out.push(Problem { field, message });
    if let Some(z) = &config.zenoh {
        if !super::validate::valid_id(&z.group) {
            report(
                "zenoh.group".into(),
                format!("{:?} must be letters, digits, '-' and '_' (it is part of every key)", z.group),
            );
        }
        if !valid_endpoint(&z.leader) {
            report(
                "zenoh.leader".into(),
                format!("must be tcp/host:port such as tcp/192.168.1.10:7447, got {:?}", z.leader),
            );
        }
    }
    for (i, r) in config.robots.iter().enumerate() {
        if r.link.is_sim() {
            continue;
        }
        let field = format!("robots[{i}].link");
        if r.role == Role::Leader {
            report(field, "the leader has no link to itself: remove `link` from the leader".into());
        } else if config.zenoh.is_none() {
            report(
                field,
                "is zenoh, but there is no [zenoh] section: add `[zenoh]` with `group` and `leader`".into(),
            );
        } else if r.arcos.is_some() {
            report(
                field,
                "a member on zenoh with an ARCOS base is not supported yet (the leader's simulated world \
                 takes an ARCOS robot's pose from its own connection to it): use link = \"sim\""
                    .into(),
            );
        }
    }
    out
}
