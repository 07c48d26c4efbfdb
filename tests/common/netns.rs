//! A group on networks of its own: the leader and each member in a network namespace created for
//! the test, joined as computers on one WiFi would be — a bridge in the leader's namespace and a
//! veth pair to each member's. Every address (10.201.0.0/24) exists only inside those namespaces;
//! nothing of the machine's own network is touched, and dropping the group deletes them all.

use std::path::Path;
use std::process::Command;

/// The subnet's prefix: the leader is `.1`, member `i` (from 0) is `.(i + 2)`.
const SUBNET: &str = "10.201.0";

pub struct NetGroup {
    pub leader: String,
    pub members: Vec<String>,
}

/// Runs `ip ARGS`, its stderr the error.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip").args(args).output().map_err(|e| format!("ip {args:?}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// Why this machine cannot make network namespaces (not root, no `ip`, a sandbox without
/// them): the test that needs them is skipped, saying so. Any other failure fails it.
#[derive(Debug)]
pub struct Unavailable(pub String);

impl NetGroup {
    /// Namespaces `fl<tag>-leader` and `fl<tag>-m<i>` for `members` members, linked and up, the
    /// tag this process's id and the time (so no two runs share a name, even with a pid reused).
    pub fn create(members: usize) -> Result<NetGroup, Unavailable> {
        let nanos =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
        let tag = format!("{}-{nanos:x}", std::process::id());
        let leader = format!("fl{tag}-leader");
        if let Err(e) = ip(&["netns", "add", &leader]) {
            let cannot = ["Operation not permitted", "Permission denied", "No such file"];
            assert!(cannot.iter().any(|c| e.contains(c)), "creating a network namespace: {e}");
            return Err(Unavailable(e));
        }
        // Noted as made as each is made, so that a failure part-way deletes just what exists.
        let mut made = NetGroup { leader, members: Vec::new() };
        let l = made.leader.clone();
        let setup = |args: &[&str]| ip(args).unwrap_or_else(|e| panic!("setting up the namespaces: {e}"));
        setup(&["-n", &l, "link", "set", "lo", "up"]);
        setup(&["-n", &l, "link", "add", "br0", "type", "bridge"]);
        setup(&["-n", &l, "addr", "add", &format!("{SUBNET}.1/24"), "dev", "br0"]);
        setup(&["-n", &l, "link", "set", "br0", "up"]);
        for i in 0..members {
            let m = format!("fl{tag}-m{i}");
            setup(&["netns", "add", &m]);
            made.members.push(m.clone());
            let (port, peer) = (format!("to-m{i}"), format!("m{i}"));
            setup(&["-n", &l, "link", "add", &port, "type", "veth", "peer", "name", &peer, "netns", &m]);
            setup(&["-n", &l, "link", "set", &port, "master", "br0", "up"]);
            setup(&["-n", &m, "link", "set", "lo", "up"]);
            setup(&["-n", &m, "addr", "add", &format!("{SUBNET}.{}/24", i + 2), "dev", &peer]);
            setup(&["-n", &m, "link", "set", &peer, "up"]);
        }
        Ok(made)
    }

    /// The leader's address, as its members reach it.
    pub fn leader_ip(&self) -> String {
        format!("{SUBNET}.1")
    }

    /// `program` to be run inside namespace `ns`.
    pub fn command(ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c
    }

    /// Cuts member `i`'s link (its veth end at the bridge down), or restores it: a partition of
    /// the network itself, which neither end is told of.
    pub fn cut(&self, i: usize, cut: bool) {
        let state = if cut { "down" } else { "up" };
        ip(&["-n", &self.leader, "link", "set", &format!("to-m{i}"), state]).unwrap();
    }

    /// The TCP connections established in namespace `ns` (`ss`'s lines).
    pub fn connections(ns: &str) -> String {
        let out =
            Command::new("ip").args(["netns", "exec", ns, "ss", "-tnH", "state", "established"]).output();
        out.map(|o| String::from_utf8_lossy(&o.stdout).into_owned()).unwrap_or_default()
    }
}

impl Drop for NetGroup {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth ends in it, and their peers with them.
        for ns in self.members.iter().chain(std::iter::once(&self.leader)) {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}
