//! The one live progress line on stderr (redrawn on a terminal, every 5 s otherwise).

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use common::config::Protocol;

use crate::metrics::MetricsRow;

/// The one live progress line.
pub(super) struct Progress {
    tty: bool,
    enabled: bool,
    total_updates: u64,
    protocol: Protocol,
    last_print: Option<Instant>,
}

impl Progress {
    pub(super) fn new(enabled: bool, total_updates: u64, protocol: Protocol) -> Self {
        Progress { tty: std::io::stderr().is_terminal(), enabled, total_updates, protocol, last_print: None }
    }

    /// Prints `row` when the line is due (every 200 ms on a terminal, 5 s otherwise, and at the end).
    pub(super) fn show(&mut self, row: &MetricsRow, budget: u64) {
        if !self.enabled {
            return;
        }
        let every = if self.tty { Duration::from_millis(200) } else { Duration::from_secs(5) };
        let due = self.last_print.is_none_or(|t| t.elapsed() >= every)
            || row.update == self.total_updates
            || row.physics_steps >= budget;
        if !due {
            return;
        }
        self.last_print = Some(Instant::now());
        let left = budget.saturating_sub(row.physics_steps) as f64;
        let eta = if row.sps > 0.0 { left / row.sps } else { 0.0 };
        // Under the paper protocol the update count is only bounded ahead of time.
        let of = match self.protocol {
            Protocol::ExactBatch => format!("{}", self.total_updates),
            Protocol::Paper => format!("≤{}", self.total_updates),
        };
        let line = format!(
            "update {}/{of} | physics steps {} | {:.0} steps/s | return {:.2} | policy v{} | {} | ETA {:.0}s",
            row.update,
            row.physics_steps,
            row.sps,
            row.episodic_return,
            row.policy_version,
            self.protocol.name(),
            eta
        );
        let mut err = std::io::stderr().lock();
        if self.tty {
            let _ = write!(err, "\r\x1b[2K{line}");
        } else {
            let _ = writeln!(err, "{line}");
        }
        let _ = err.flush();
    }

    /// Ends the line on a terminal.
    pub(super) fn finish(&self) {
        if self.enabled && self.tty {
            let _ = writeln!(std::io::stderr());
        }
    }
}
