//! Two hosts on this machine: two network namespaces joined by a veth pair, with private
//! test addresses (10.213.n.1 and 10.213.n.2) that exist only inside them, so nothing else
//! on the network is ever contacted. Names are unique per test process and instance; the
//! namespaces (and with them the veth pair) are deleted on drop, and those a killed test
//! process left are deleted by the next one.

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// Runs `ip` with `args`; panics with what it said when it fails.
fn ip(args: &[&str]) {
    let out =
        Command::new("ip").args(args).stdin(Stdio::null()).output().unwrap_or_else(|e| panic!("cannot run ip: {e}"));
    assert!(
        out.status.success(),
        "`ip {}` failed: {} (the cross-host tests create network namespaces: they need root, or CAP_NET_ADMIN and CAP_SYS_ADMIN)",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
}

/// Makes sure `ip` (iproute2) is there, installing it with apt-get when it is not; panics
/// saying what to install when it cannot (the tests that need it never skip).
pub fn ensure_ip() {
    let has_ip =
        || Command::new("ip").arg("-V").stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success());
    if has_ip() {
        return;
    }
    let apt = |args: &[&str]| {
        Command::new("apt-get").args(args).env("DEBIAN_FRONTEND", "noninteractive").stdin(Stdio::null()).output()
    };
    let _ = apt(&["update", "-qq"]);
    let out = apt(&["install", "-y", "-qq", "iproute2"]);
    assert!(
        has_ip(),
        "the cross-host tests need `ip` (Debian package iproute2) and could not install it with apt-get: {}",
        out.map(|o| String::from_utf8_lossy(&o.stderr).into_owned()).unwrap_or_else(|e| e.to_string())
    );
}

/// Deletes the namespaces of test processes that are gone (`dtppo-<pid>-…`).
fn remove_stale() {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else { return };
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let name = line.split_whitespace().next().unwrap_or("");
        let pid = name.strip_prefix("dtppo-").and_then(|r| r.split('-').next()).and_then(|p| p.parse::<u32>().ok());
        if let Some(pid) = pid
            && !Path::new(&format!("/proc/{pid}")).exists()
        {
            let _ = Command::new("ip").args(["netns", "del", name]).status();
        }
    }
}

/// A learner host and an actor host joined by one link.
pub struct TwoHosts {
    /// The learner host's namespace.
    pub learner_ns: String,
    /// The actor host's namespace.
    pub actor_ns: String,
    /// The learner host's address on the link.
    pub learner_ip: String,
    /// The actor host's end of the link (in `actor_ns`).
    pub actor_if: String,
}

impl TwoHosts {
    /// Two fresh hosts named after `test`; panics (with why) when namespaces cannot be made.
    pub fn new(test: &str) -> TwoHosts {
        ensure_ip();
        remove_stale();
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let tag = format!("{pid}-{n}");
        let h = TwoHosts {
            learner_ns: format!("dtppo-{tag}-{test}-l"),
            actor_ns: format!("dtppo-{tag}-{test}-a"),
            learner_ip: format!("10.213.{}.1", n % 250),
            actor_if: format!("da{pid}x{n}"),
        };
        let learner_if = format!("dl{pid}x{n}");
        let actor_ip = format!("10.213.{}.2/24", n % 250);
        ip(&["netns", "add", &h.learner_ns]);
        ip(&["netns", "add", &h.actor_ns]);
        ip(&["link", "add", &learner_if, "type", "veth", "peer", "name", &h.actor_if]);
        ip(&["link", "set", &learner_if, "netns", &h.learner_ns]);
        ip(&["link", "set", &h.actor_if, "netns", &h.actor_ns]);
        ip(&["-n", &h.learner_ns, "addr", "add", &format!("{}/24", h.learner_ip), "dev", &learner_if]);
        ip(&["-n", &h.actor_ns, "addr", "add", &actor_ip, "dev", &h.actor_if]);
        for (ns, dev) in [(&h.learner_ns, &learner_if), (&h.actor_ns, &h.actor_if)] {
            ip(&["-n", ns, "link", "set", dev, "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        h
    }

    /// `program` run on the learner host.
    pub fn on_learner_host(&self, program: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.learner_ns, program]);
        c
    }

    /// `program` run on the actor host.
    pub fn on_actor_host(&self, program: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.actor_ns, program]);
        c
    }

    /// The bridge's endpoint on the learner host.
    pub fn endpoint(&self, port: u16) -> String {
        format!("tcp/{}:{port}", self.learner_ip)
    }

    /// Cuts (`false`) or restores (`true`) the link, from the actor host's side.
    pub fn link(&self, up: bool) {
        ip(&["-n", &self.actor_ns, "link", "set", &self.actor_if, if up { "up" } else { "down" }]);
    }

    /// Bytes the actor host's end of the link sent and received so far.
    pub fn link_bytes(&self) -> (u64, u64) {
        let read = |what: &str| {
            let out = Command::new("ip")
                .args([
                    "netns",
                    "exec",
                    &self.actor_ns,
                    "cat",
                    &format!("/sys/class/net/{}/statistics/{what}_bytes", self.actor_if),
                ])
                .output()
                .expect("cat runs");
            String::from_utf8_lossy(&out.stdout).trim().parse::<u64>().unwrap_or(0)
        };
        (read("tx"), read("rx"))
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for ns in [&self.learner_ns, &self.actor_ns] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// Copies the sent logs a remote host's run folder holds into the learner's run folder, as
/// an operator does before auditing a run across hosts (docs/hosts.md). Returns how many.
pub fn collect_sent(remote_run_dir: &Path, learner_run_dir: &Path) -> usize {
    let to = learner_run_dir.join("sent");
    std::fs::create_dir_all(&to).expect("sent/ should be creatable");
    let mut n = 0;
    for e in std::fs::read_dir(remote_run_dir.join("sent")).expect("the remote host's sent/ should exist").flatten() {
        std::fs::copy(e.path(), to.join(e.file_name())).expect("a sent log should copy");
        n += 1;
    }
    n
}
