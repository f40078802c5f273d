//! Actors on other hosts: a remote actor (`actor run --connect`) and the bridge on the
//! learner's host (`actor bridge`, started by `learner run --remote-actors`) talk over zenoh
//! (TCP); the bridge puts every share into a loaned iceoryx2 sample like a local actor, so
//! the learner's intake is the one code path, and takes the weights back out.
//!
//! Everything is a zenoh query under `dtppo/<run-id>/`, answered by the bridge: `join` (the
//! run's config, where to start), `weights` (a long poll for weights newer than a version),
//! `rollout` (one share, answered once it is in shared memory). A query the bridge does not
//! answer in time is asked again, so a cut link loses nothing, and the bridge forwards a
//! share it has already forwarded only once. Why zenoh itself and not iceoryx2's tunnel:
//! ARCHITECTURE.md.

pub mod bridge;
pub mod client;
pub mod codec;

use std::time::Duration;

/// Port the bridge listens on unless told otherwise.
pub const DEFAULT_PORT: u16 = 7447;

/// How long a remote actor waits for the bridge to answer a share before asking again.
pub const SHARE_TIMEOUT: Duration = Duration::from_secs(5);
/// How long the bridge holds a weights query when it has nothing newer (a long poll).
pub const WEIGHTS_HOLD: Duration = Duration::from_millis(500);
/// How long a remote actor waits for any answer to a weights or join query.
pub const QUERY_TIMEOUT: Duration = Duration::from_secs(2);
/// Pause before asking again when the bridge did not answer (the link is down or the
/// learner gone): bounds the retry rate.
pub const RETRY_PAUSE: Duration = Duration::from_millis(200);

/// Why the remote side stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    /// The actor side of the run (config, environment, sent log, iceoryx2) failed.
    #[error(transparent)]
    Actor(#[from] crate::run::ActorError),
    /// zenoh could not be set up.
    #[error("zenoh {what}: {message}")]
    Zenoh {
        /// What was being done.
        what: &'static str,
        /// What zenoh said.
        message: String,
    },
    /// The bridge refused this actor.
    #[error("the bridge refused this actor: {0}")]
    Refused(String),
    /// A file of the run folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// A bad flag value.
    #[error("{0}")]
    Usage(String),
}

fn zenoh_err(what: &'static str) -> impl FnOnce(zenoh::Error) -> RemoteError {
    move |e| RemoteError::Zenoh { what, message: e.to_string() }
}

/// The key expressions of run `run_id` (or, with `"*"`, of every run: the bridge listens
/// there to refuse peers of other runs by name).
#[derive(Debug, Clone)]
pub struct Keys {
    /// `join` queries.
    pub join: String,
    /// `weights` queries.
    pub weights: String,
    /// `rollout` queries.
    pub rollout: String,
}

impl Keys {
    /// The keys under `dtppo/<run_id>/`.
    pub fn new(run_id: &str) -> Keys {
        Keys {
            join: format!("dtppo/{run_id}/join"),
            weights: format!("dtppo/{run_id}/weights"),
            rollout: format!("dtppo/{run_id}/rollout"),
        }
    }

    /// The run id a key of [`Keys::new`] names.
    pub fn run_of(key: &str) -> Option<&str> {
        key.strip_prefix("dtppo/")?.split('/').next()
    }
}

/// A zenoh config that contacts nobody by itself: peer mode, no multicast scouting, no
/// gossip; `listen` and `connect` are the only endpoints.
fn config(listen: &[&str], connect: &[&str]) -> Result<zenoh::Config, RemoteError> {
    let list = |v: &[&str]| serde_json::to_string(v).expect("a list of strings should serialise");
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: &str| {
        c.insert_json5(key, value).map_err(|e| RemoteError::Usage(format!("zenoh setting {key} = {value}: {e}")))
    };
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    set(&mut c, "listen/endpoints", &list(listen))?;
    set(&mut c, "connect/endpoints", &list(connect))?;
    // Keep trying to reach the bridge in the background (zenoh reconnects a lost link to a
    // configured endpoint by itself); the actor's own loops decide when to give up.
    set(&mut c, "connect/exit_on_failure", "false")?;
    set(&mut c, "connect/timeout_ms", "-1")?;
    // A link silent for 3 s closes the session (both sides log it); the default 10 s would
    // hide a cut of a few seconds inside TCP retransmissions.
    set(&mut c, "transport/link/tx/lease", "3000")?;
    Ok(c)
}

/// A zenoh session that reaches the bridge at `endpoint` (and keeps reaching it after the
/// link drops), as every remote actor opens it.
pub fn open_session(endpoint: &str) -> Result<zenoh::Session, RemoteError> {
    use zenoh::Wait;
    check_endpoint(endpoint)?;
    zenoh::open(config(&[], &[endpoint])?).wait().map_err(zenoh_err("open"))
}

/// Checks an endpoint flag: `tcp/<host>:<port>`.
pub fn check_endpoint(e: &str) -> Result<(), RemoteError> {
    let ok = e
        .strip_prefix("tcp/")
        .and_then(|a| a.rsplit_once(':'))
        .is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok());
    if ok {
        Ok(())
    } else {
        Err(RemoteError::Usage(format!(
            "invalid endpoint {e:?}: allowed tcp/<host>:<port>, e.g. tcp/10.0.0.5:{DEFAULT_PORT}"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_name_their_run_and_endpoints_are_checked() {
        let k = Keys::new("run-1");
        assert_eq!(Keys::run_of(&k.rollout), Some("run-1"));
        assert_eq!(Keys::run_of("other/x"), None);
        assert!(check_endpoint("tcp/10.213.0.1:7447").is_ok());
        for bad in ["10.0.0.1:7447", "tcp/10.0.0.1", "udp/1.2.3.4:5", "tcp/:7447", "tcp/h:99999"] {
            assert!(check_endpoint(bad).is_err(), "{bad}");
        }
        assert!(config(&["tcp/127.0.0.1:0"], &[]).is_ok());
    }
}
