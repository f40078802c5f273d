//! The cost model of a sweep: what a run's wall time depends on, the seconds it is expected
//! to take, the speed-up of parallel jobs and the makespan of a schedule, and durations as
//! the log prints them.

/// What a run's wall time depends on, from its resolved config.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RunCost {
    /// Task (sets the cost of one physics step).
    pub task: common::task::Task,
    /// Physics steps per action, k.
    pub action_repeat: usize,
    /// b_δt.
    pub batch_size: usize,
    /// m_δt.
    pub minibatch_size: usize,
    /// PPO epochs per update.
    pub epochs: usize,
}

/// Seconds a run is expected to take on one job (for the ETA before any run finished and
/// for `--dry-run`). Fitted to Fig. 1's quick runs on the 2-core development machine
/// (2 actors, Reacher, b 2000 / m 50, δt 2–64 ms, within 10 %) and to the learner's
/// per-minibatch cost at m 50 and m 400: start-up, physics (both actors together),
/// one policy evaluation per agent step, a fixed cost per update (assemble, publish) and
/// per minibatch step (Adam, host copies), and one per sample-epoch (forward and backward).
pub fn estimate_s(physics_steps: u64, c: &RunCost) -> f64 {
    use common::task::Task;
    let physics_us = match c.task {
        Task::DoublePendulum => 2.6,
        Task::Reacher | Task::UrReacher2 => 1.9,
        // Pendulum-v1 through the Python actor (one Python call a physics step).
        Task::Gymnasium => 25.0,
    };
    let physics = physics_steps as f64;
    let agent = physics / c.action_repeat.max(1) as f64;
    let updates = (agent / c.batch_size.max(1) as f64).ceil();
    let sample_epochs = agent * c.epochs as f64;
    let minibatch_steps = sample_epochs / c.minibatch_size.max(1) as f64;
    1.0 + 1e-6 * (physics * physics_us + agent * 1.2 + updates * 3000.0 + minibatch_steps * 33.0 + sample_epochs * 0.98)
}

/// Wall-time speed-up of `jobs` runs at a time over one: runs alternate between collecting
/// (actors busy) and updating (learner busy), so two jobs on two cores overlap the phases;
/// measured 1.78× for `--jobs 2` on the 2-core machine. Capped at the cores.
pub fn jobs_speedup(jobs: usize) -> f64 {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let j = jobs.clamp(1, cores.max(1));
    if j == 1 { 1.0 } else { 0.89 * j as f64 }
}

/// Wall time of runs lasting `est` seconds on `slots` workers that each take the longest
/// run left (longest-processing-time first; within 4/3 of the best schedule).
pub fn makespan_s(est: &[f64], slots: usize) -> f64 {
    let mut v: Vec<f64> = est.to_vec();
    v.sort_by(|a, b| b.total_cmp(a));
    let mut load = std::collections::BinaryHeap::new();
    for _ in 0..slots.max(1).min(v.len().max(1)) {
        load.push(std::cmp::Reverse(0u64));
    }
    // Milliseconds as integers: the heap needs a total order.
    for e in v {
        let std::cmp::Reverse(l) = load.pop().unwrap_or(std::cmp::Reverse(0));
        load.push(std::cmp::Reverse(l + (e * 1000.0).round() as u64));
    }
    load.into_iter().map(|std::cmp::Reverse(l)| l).max().unwrap_or(0) as f64 / 1000.0
}

/// `1h02m`, `3m05s`, `12s`.
pub fn fmt_duration(s: f64) -> String {
    if !s.is_finite() {
        return "?".into();
    }
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// The cost model's wall time of `jf`'s jobs on `nodes` × `cores` at `cpus` cores per task
/// (at most `cap` tasks at a time): a line for the log.
pub fn projection(est: &[f64], nodes: usize, cores: usize, cpus: usize, cap: Option<usize>) -> String {
    let per_node = cores / cpus.max(1);
    if nodes * per_node == 0 {
        return format!(
            "{} runs at {cpus} cores per run on {nodes} node(s) × {cores} cores: cannot start (no node has {cpus} cores)",
            est.len()
        );
    }
    let slots = (nodes * per_node).min(cap.unwrap_or(usize::MAX)).max(1);
    // `+ 0.0`: an empty sum is -0.0, which would print as "-0 core-hours".
    let total: f64 = est.iter().sum::<f64>() + 0.0;
    let core_hours = total * cpus as f64 / 3600.0;
    // A small sweep's half core-hour would round to "0".
    let core_hours = if core_hours < 10.0 { format!("{core_hours:.1}") } else { format!("{core_hours:.0}") };
    format!(
        "{} runs, {} of run time; on {nodes} node(s) × {cores} cores at {cpus} cores per run ({slots} at a time): ≈ {} wall, {core_hours} core-hours",
        est.len(),
        fmt_duration(total),
        fmt_duration(makespan_s(est, slots)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::task::Task;

    fn reacher(action_repeat: usize, batch_size: usize, minibatch_size: usize) -> RunCost {
        RunCost { task: Task::Reacher, action_repeat, batch_size, minibatch_size, epochs: 10 }
    }

    #[test]
    fn estimate_counts_the_learner() {
        // Same physics, 8× the agent steps and updates: the learner-bound δt = 2 ms run
        // costs several times the δt = 16 ms one (62.8 s against 12.5 s measured).
        let (dt2, dt16) = (estimate_s(3_000_000, &reacher(1, 2000, 50)), estimate_s(3_000_000, &reacher(8, 2000, 50)));
        assert!(dt2 > 4.0 * dt16, "{dt2} vs {dt16}");
        // Smaller minibatches mean more Adam steps for the same samples.
        assert!(estimate_s(3_000_000, &reacher(1, 2000, 13)) > 1.5 * dt2);
        // More epochs, more time; the pendulum's physics step costs more.
        assert!(estimate_s(3_000_000, &RunCost { epochs: 20, ..reacher(1, 2000, 50) }) > 1.5 * dt2);
        let pendulum = RunCost { task: Task::DoublePendulum, ..reacher(8, 2000, 50) };
        assert!(estimate_s(3_000_000, &pendulum) > dt16);
        assert!(jobs_speedup(1) == 1.0 && jobs_speedup(64) <= 64.0 && jobs_speedup(2) <= 2.0);
    }

    #[test]
    fn projection_of_nothing_left_reads_zero_core_hours() {
        let p = projection(&[], 1, 2, 2, None);
        assert!(p.starts_with("0 runs, 0s of run time") && p.ends_with(" 0.0 core-hours"), "{p}");
        // Two 1800 s runs at 2 cores each on one 2-core node: one at a time, 1 h wall, 2 core-hours.
        let p = projection(&[1800.0, 1800.0], 1, 2, 2, None);
        assert!(p.contains("(1 at a time)") && p.ends_with(" 2.0 core-hours"), "{p}");
        // 864 s at 2 cores is 0.48 core-hours, not "0"; 100 h stays whole.
        assert!(projection(&[864.0], 1, 2, 2, None).ends_with(" 0.5 core-hours"));
        // 3 cores a run on a 2-core node: never "1 at a time".
        let p = projection(&[60.0; 4], 1, 2, 3, None);
        assert!(p.contains("cannot start") && !p.contains("at a time"), "{p}");
        assert!(projection(&[180_000.0], 1, 2, 2, None).ends_with(" 100 core-hours"));
    }
}
