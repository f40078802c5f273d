//! The local backend (`--jobs N`): the pending jobs as `learner run` child processes on up
//! to N workers on this machine, a failed run retried once, progress with an ETA.

use std::collections::VecDeque;
use std::io::{IsTerminal, Write};
use std::sync::atomic::Ordering;
use std::sync::{Mutex, mpsc};
use std::time::{Duration, Instant};

use super::{Backend, JobFile, JobOutcome, Launched, STOP, run_job};
use crate::sweep::cost::{fmt_duration, jobs_speedup};
use crate::sweep::error::SweepError;

/// The local backend: `jobs` runs at a time on this machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Local {
    /// Runs at a time.
    pub jobs: usize,
}

impl Backend for Local {
    fn estimate(&self, pending_s: f64, all_s: f64) -> String {
        let jobs = self.jobs;
        format!(
            "estimated {} at --jobs {jobs} ({} at --jobs 1, {} for all runs)",
            fmt_duration(pending_s / jobs_speedup(jobs)),
            fmt_duration(pending_s),
            fmt_duration(all_s)
        )
    }

    fn preview(&self, _jf: &JobFile, _left: &[f64]) {}

    fn launch(&self, jf: &JobFile, pending: &[usize], done_before: usize) -> Result<Launched, SweepError> {
        let r = run(jf, pending, self.jobs, done_before);
        let mut failed = r.failed;
        failed.extend(r.claimed.iter().map(|id| format!("{id} (being run by another process)")));
        Ok(Launched { ran: Some(r.ran), failed, watched: true, ..Launched::default() })
    }
}

/// What the local backend did.
#[derive(Debug, Clone, Default)]
pub struct LocalReport {
    /// Runs it finished.
    pub ran: usize,
    /// Runs that failed twice (run ids).
    pub failed: Vec<String>,
    /// Runs another process was running (skipped; their claim was held).
    pub claimed: Vec<String>,
}

enum Event {
    Started,
    Finished { i: usize, outcome: Result<JobOutcome, String>, retry: bool, secs: f64 },
}

/// Runs jobs `pending` of `jf` on `jobs` workers; `done_before` counts for the progress lines.
pub fn run(jf: &JobFile, pending: &[usize], jobs: usize, done_before: usize) -> LocalReport {
    let jobs = jobs.max(1);
    let total = jf.jobs.len();
    let est_pending: f64 = pending.iter().map(|&i| jf.jobs[i].estimate_s).sum();
    let queue: Mutex<VecDeque<(usize, u32)>> = Mutex::new(pending.iter().map(|&i| (i, 1)).collect());
    let (tx, rx) = mpsc::channel::<Event>();
    let start = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let mut report = LocalReport::default();
    std::thread::scope(|s| {
        for _ in 0..jobs.min(pending.len()) {
            let tx = tx.clone();
            let queue = &queue;
            s.spawn(move || worker(queue, jf, &tx));
        }
        drop(tx);
        let (mut done_est, mut running) = (0.0, 0usize);
        // Observed seconds per estimated second so far, times the estimate of what is left.
        let eta = |done_est: f64| {
            let left = est_pending - done_est;
            if done_est > 0.0 { start.elapsed().as_secs_f64() * left / done_est } else { left / jobs_speedup(jobs) }
        };
        loop {
            match rx.recv_timeout(Duration::from_secs(1)) {
                Ok(Event::Started) => running += 1,
                Ok(Event::Finished { i, outcome, retry, secs }) => {
                    running = running.saturating_sub(1);
                    let id = &jf.jobs[i].run_id;
                    if !retry {
                        done_est += jf.jobs[i].estimate_s;
                        match &outcome {
                            Ok(JobOutcome::Claimed(_)) => report.claimed.push(id.clone()),
                            Ok(_) => report.ran += 1,
                            Err(_) => report.failed.push(id.clone()),
                        }
                    }
                    let status = match (&outcome, retry) {
                        (Ok(JobOutcome::Finished(overall)), _) => {
                            format!("ok in {secs:.1}s (overall average return {overall})")
                        }
                        (Ok(JobOutcome::AlreadyDone), _) => "already done".to_owned(),
                        (Ok(JobOutcome::Claimed(h)), _) => format!("skipped: being run by {h}"),
                        (Err(m), true) => format!("FAILED, will retry once in {secs:.1}s: {m}"),
                        (Err(m), false) => format!("FAILED twice, giving up in {secs:.1}s: {m}"),
                    };
                    if tty {
                        eprint!("\r\x1b[K");
                    }
                    eprintln!(
                        "{}/{total} done{}, ETA {}: {id} {status}",
                        done_before + report.ran,
                        if report.failed.is_empty() {
                            String::new()
                        } else {
                            format!(", {} failed", report.failed.len())
                        },
                        fmt_duration(eta(done_est)),
                    );
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            if tty && running > 0 {
                eprint!(
                    "\r\x1b[K{}/{total} done, {running} running, {} elapsed, ETA {}",
                    done_before + report.ran,
                    fmt_duration(start.elapsed().as_secs_f64()),
                    fmt_duration(eta(done_est))
                );
                let _ = std::io::stderr().flush();
            }
        }
        if tty {
            eprint!("\r\x1b[K");
        }
    });
    report
}

fn worker(queue: &Mutex<VecDeque<(usize, u32)>>, jf: &JobFile, tx: &mpsc::Sender<Event>) {
    loop {
        if STOP.load(Ordering::SeqCst) {
            return;
        }
        let Some((i, attempt)) = queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front() else { return };
        let _ = tx.send(Event::Started);
        let t = Instant::now();
        let outcome = run_job(jf, i, "local", &STOP);
        let secs = t.elapsed().as_secs_f64();
        let retry = outcome.is_err() && attempt == 1 && !STOP.load(Ordering::SeqCst);
        if retry {
            queue.lock().unwrap_or_else(|e| e.into_inner()).push_back((i, 2));
        }
        let _ = tx.send(Event::Finished { i, outcome, retry, secs });
    }
}
