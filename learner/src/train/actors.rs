//! The actor processes a learner launches itself (`--actor-bin`): spawned with their log
//! files, restarted with a back-off when one dies, stopped at the end of the run; with
//! remote actors, the bridge process (`actor bridge`) is one more such child.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::error::TrainError;

/// Actor processes launched by the learner; a dead one is restarted with a back-off,
/// all are killed when dropped.
pub(super) struct Actors {
    bin: PathBuf,
    run_dir: PathBuf,
    run_id: String,
    slots: Vec<Slot>,
    /// Restarts done so far.
    pub(super) restarts: u64,
    max_restarts: u64,
}

/// Where the remote actors join: the bridge the learner starts for them.
#[derive(Debug, Clone)]
pub struct RemoteActors {
    /// How many of the run's actors are remote: the last ones by id.
    pub count: usize,
    /// zenoh endpoint the bridge listens on, `tcp/<address>:<port>`.
    pub listen: String,
    /// On a resume: the transition index the learner expects next from each actor (a
    /// remote actor replays only when replaying gets it there).
    pub next_index: Vec<u64>,
}

/// What a child process is.
enum Role {
    /// Local actor `i`.
    Actor(usize),
    /// The bridge for the actors from this id on, listening at the endpoint.
    Bridge { first_remote: usize, listen: String, next_index: String },
}

struct Slot {
    role: Role,
    child: Option<Child>,
    log: PathBuf,
    /// Consecutive failures, for the back-off.
    failures: u32,
    restart_at: Option<Instant>,
}

impl Actors {
    /// Starts `n` actors, each logging to `run_dir/actor-<i>.log`, the last `remote.count`
    /// of them through a bridge (`run_dir/bridge.log`) instead; `replay_until` as for
    /// [`Self::start`].
    pub(super) fn spawn(
        bin: &Path,
        run_dir: &Path,
        run_id: &str,
        n: usize,
        max_restarts: u64,
        replay_until: u64,
        remote: Option<&RemoteActors>,
    ) -> Result<Actors, TrainError> {
        let mut a = Actors {
            bin: bin.to_owned(),
            run_dir: run_dir.to_owned(),
            run_id: run_id.to_owned(),
            slots: Vec::with_capacity(n),
            restarts: 0,
            max_restarts,
        };
        let local = n - remote.map_or(0, |r| r.count.min(n));
        for i in 0..local {
            let log = run_dir.join(format!("actor-{i}.log"));
            a.slots.push(Slot { role: Role::Actor(i), child: None, log, failures: 0, restart_at: None });
            a.start(i, replay_until)?;
        }
        if let Some(r) = remote.filter(|_| local < n) {
            let log = run_dir.join("bridge.log");
            let next_index = r.next_index.iter().map(u64::to_string).collect::<Vec<_>>().join(",");
            let role = Role::Bridge { first_remote: local, listen: r.listen.clone(), next_index };
            a.slots.push(Slot { role, child: None, log, failures: 0, restart_at: None });
            a.start(local, replay_until)?;
        }
        Ok(a)
    }

    /// Starts actor `i`; `replay_until` > 0 makes it replay the weights log first (resume).
    fn start(&mut self, i: usize, replay_until: u64) -> Result<(), TrainError> {
        let slot = &mut self.slots[i];
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&slot.log)
            .map_err(|source| TrainError::Io { what: "open", path: slot.log.clone(), source })?;
        let err = log.try_clone().map_err(|source| TrainError::Io { what: "open", path: slot.log.clone(), source })?;
        let mut c = Command::new(&self.bin);
        match &slot.role {
            Role::Actor(id) => c
                .arg("run")
                .arg("--run-dir")
                .arg(&self.run_dir)
                .arg("--run-id")
                .arg(&self.run_id)
                .arg("--actor-id")
                .arg(id.to_string()),
            Role::Bridge { first_remote, listen, next_index } => {
                c.arg("bridge").arg("--run-dir").arg(&self.run_dir).arg("--run-id").arg(&self.run_id);
                c.arg("--listen").arg(listen).arg("--first-remote").arg(first_remote.to_string());
                if !next_index.is_empty() {
                    c.arg(format!("--resume-next-index={next_index}"));
                }
                &mut c
            }
        };
        let child = c
            .arg("--replay-until")
            .arg(replay_until.to_string())
            .arg("--exit-with-parent")
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .spawn()
            .map_err(|source| TrainError::Io { what: "spawn actor", path: self.bin.clone(), source })?;
        slot.child = Some(child);
        slot.restart_at = None;
        Ok(())
    }

    /// Notices dead actors and restarts them after a back-off (0.2 s doubling to 5 s).
    /// Fails when more than `max_restarts` restarts were needed.
    pub(super) fn check(&mut self) -> Result<(), TrainError> {
        for i in 0..self.slots.len() {
            let slot = &mut self.slots[i];
            if let Some(c) = slot.child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                slot.child = None;
                slot.failures += 1;
                let backoff =
                    Duration::from_millis(200u64 << slot.failures.min(5).saturating_sub(1)).min(Duration::from_secs(5));
                slot.restart_at = Some(Instant::now() + backoff);
                let who = match slot.role {
                    Role::Actor(id) => format!("actor {id}"),
                    Role::Bridge { .. } => "the remote actors' bridge".to_owned(),
                };
                tracing::warn!(target: "learner::train", "{who} exited ({status}); restarting in {backoff:?}");
                if self.restarts >= self.max_restarts {
                    return Err(TrainError::ActorExited {
                        actor: i,
                        status: format!("{status}, after {} restarts", self.restarts),
                        log: slot.log.display().to_string(),
                    });
                }
            }
            if slot.child.is_none() && slot.restart_at.is_some_and(|t| Instant::now() >= t) {
                self.restarts += 1;
                // A restarted actor starts fresh: a new incarnation, no replay.
                self.start(i, 0)?;
            }
        }
        Ok(())
    }

    /// An actor delivered a share: its back-off starts over.
    pub(super) fn delivered(&mut self, i: usize) {
        let serves = |r: &Role| match *r {
            Role::Actor(id) => id == i,
            Role::Bridge { first_remote, .. } => i >= first_remote,
        };
        if let Some(s) = self.slots.iter_mut().find(|s| serves(&s.role)) {
            s.failures = 0;
        }
    }

    /// Waits up to `grace` for every actor to exit, then kills the rest.
    pub(super) fn finish(&mut self, grace: Duration) {
        let start = Instant::now();
        for slot in &mut self.slots {
            let Some(c) = slot.child.as_mut() else { continue };
            while start.elapsed() < grace {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
            slot.child = None;
        }
    }
}

impl Drop for Actors {
    fn drop(&mut self) {
        for c in self.slots.iter_mut().filter_map(|s| s.child.as_mut()) {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
