//! TensorBoard event files of real runs, read back by the `tensorboard` package from PyPI
//! (`tests/tensorboard/check.py`, installed into a virtual environment under `target/` on
//! first use; the tests never skip) and by the learner's own reader: every `metrics.csv`
//! value at its physics step, a torn last record costing only that record, and a resumed
//! run giving each step once.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use dtppo_tests::{Csv, Scratch, repo_root, run_bounded};
use learner::tensorboard::{self, Contents, Event};

use crate::learner_run;

const LIMIT: Duration = Duration::from_secs(600);
const TENSORBOARD: &str = "tensorboard==2.21.0";

/// The Python of `target/tensorboard-venv` with the `tensorboard` package, made when missing.
fn tensorboard_python() -> PathBuf {
    dtppo_tests::python_venv(
        "tensorboard-venv",
        &[TENSORBOARD],
        "import importlib.metadata as m, numpy; \
         from tensorboard.backend.event_processing import event_multiplexer, event_file_loader; \
         assert m.version('tensorboard') == '2.21.0'",
    )
}

/// `check.py` over `logdir` as `tensorboard --logdir` would read it: every run folder
/// under it shows, each metrics.csv value at its step once. Returns its `ok …` line.
pub fn check(logdir: &Path) -> String {
    let mut c = Command::new(tensorboard_python());
    c.arg(repo_root().join("tests").join("tensorboard").join("check.py")).arg(logdir);
    let out = run_bounded(c, LIMIT);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "TensorBoard reads {} otherwise:\n{stdout}\n{}",
        logdir.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let last = stdout.lines().last().unwrap_or_default().to_owned();
    assert!(last.starts_with("ok "), "{stdout}");
    last
}

/// The run's only event file, read with the learner's reader, checked to be whole.
fn only_event_file(run_dir: &Path) -> (PathBuf, Contents) {
    let files = tensorboard::event_files(&run_dir.join("tb")).expect("tb/ readable");
    assert_eq!(files.len(), 1, "one event file: {files:?}");
    let c = tensorboard::read_file(&files[0]).expect("readable");
    let len = std::fs::metadata(&files[0]).expect("size").len();
    assert_eq!(c.intact_len as u64, len, "every record of {} is whole", files[0].display());
    (files[0].clone(), c)
}

/// The scalar events of a file's contents must be the rows of `metrics`, in order: step
/// = physics_steps, each column a tag whose value is the f32 of the CSV field.
fn assert_events_are_rows(events: &[Event], metrics: &Csv) {
    assert_eq!(events.len(), metrics.rows.len(), "one event per metrics.csv row");
    for (i, (e, row)) in events.iter().zip(&metrics.rows).enumerate() {
        assert_eq!(e.step.to_string(), metrics.field(i, "physics_steps"), "row {i}'s step");
        assert_eq!(e.scalars.len(), metrics.header.len(), "row {i}: a value per column");
        for ((tag, x), (col, field)) in e.scalars.iter().zip(metrics.header.iter().zip(row)) {
            let want = field.parse::<f64>().expect("numeric field") as f32;
            assert_eq!(tag, col);
            assert!(x.to_bits() == want.to_bits() || (x.is_nan() && want.is_nan()), "row {i} {col}: {x} vs {want}");
        }
    }
}

#[test]
fn event_files_hold_every_metrics_value_at_its_physics_step_and_a_torn_tail_loses_only_its_record() {
    let s = Scratch::new("tb");
    let out = run_bounded(learner_run(&s, &["--total-physics-steps", "160000", "--seed", "3"]), LIMIT);
    assert!(out.status.success(), "run failed: {}", String::from_utf8_lossy(&out.stderr));
    let metrics = Csv::read(&s.run_dir().join("metrics.csv"));
    let n = metrics.rows.len();
    assert!(n >= 5, "{n} rows");
    let line = check(&s.runs_dir);
    assert!(line.starts_with(&format!("ok 1 runs {n} rows ")), "{line}");

    // Our reader: the file version first, then one event per row.
    let (file, c) = only_event_file(&s.run_dir());
    assert_eq!(c.events[0].file_version.as_deref(), Some(tensorboard::FILE_VERSION));
    assert_events_are_rows(&c.events[1..], &metrics);

    // Torn copies: the last record cut 3 bytes short (into its data CRC) and cut halfway.
    // Both readers must give every row but the last; the torn record's row is left out of
    // the copied metrics.csv, which check.py compares with.
    let bytes = std::fs::read(&file).expect("read");
    let last_start = {
        let mut whole = Vec::new();
        for e in &c.events[..c.events.len() - 1] {
            tensorboard::put_record(&mut whole, &e.encode());
        }
        whole.len()
    };
    let text = std::fs::read_to_string(s.run_dir().join("metrics.csv")).expect("metrics.csv");
    let without_last: String = text.lines().take(n).map(|l| format!("{l}\n")).collect();
    let torn = s.runs_dir.join("torn");
    for (name, cut) in [("crc", bytes.len() - 3), ("half", last_start + (bytes.len() - last_start) / 2)] {
        let d = torn.join(name);
        std::fs::create_dir_all(d.join("tb")).expect("torn copy");
        std::fs::write(d.join("metrics.csv"), &without_last).expect("metrics copy");
        let f = d.join("tb").join(file.file_name().expect("name"));
        std::fs::write(&f, &bytes[..cut]).expect("torn file");
        let t = tensorboard::read_file(&f).expect("readable");
        assert_eq!(t.events, c.events[..c.events.len() - 1], "{name}: every whole record before the cut");
        assert_eq!(t.intact_len, last_start, "{name}");
    }
    let line = check(&torn);
    assert!(line.starts_with(&format!("ok 2 runs {} rows ", 2 * (n - 1))), "{line}");
}

#[test]
fn a_resumed_run_gives_each_step_once_in_its_event_files() {
    let budget = ["--total-physics-steps", "320000", "--seed", "4", "--checkpoint-every", "2"];
    let s = Scratch::new("tb-resume");
    let states = crate::kill_after_updates(&s, &budget, 7, LIMIT);
    // The newest checkpoint goes, so the resume starts at least two updates before the
    // killed learner's last event: those steps are written again after the resume.
    assert!(states.len() >= 2, "two checkpoints kept: {states:?}");
    std::fs::remove_file(states.last().expect("newest")).expect("remove the newest checkpoint");
    let resume_from = learner::resume::load(&states[states.len() - 2]).expect("intact").update;
    let (_, killed) = only_event_file(&s.run_dir());
    let killed: Vec<&Event> = killed.events.iter().filter(|e| !e.scalars.is_empty()).collect();
    assert!(killed.len() as u64 > resume_from, "{} events, resuming after update {resume_from}", killed.len());

    let mut r = Command::new(crate::LEARNER);
    r.current_dir(repo_root())
        .args(["run", "--quiet", "--actor-timeout-s", "60", "--actor-bin", crate::ACTOR, "--resume"])
        .arg(s.run_dir());
    let out = run_bounded(r, LIMIT);
    assert!(out.status.success(), "resume failed: {}", String::from_utf8_lossy(&out.stderr));

    let metrics = Csv::read(&s.run_dir().join("metrics.csv"));
    let line = check(&s.runs_dir);
    assert!(line.starts_with(&format!("ok 1 runs {} rows ", metrics.rows.len())), "{line}");
    let (_, c) = only_event_file(&s.run_dir());
    assert_events_are_rows(&c.events[1..], &metrics);
    // The rows kept from the killed run keep their wall times; the rewritten ones are new.
    for (old, new) in killed.iter().zip(&c.events[1..]).take(resume_from as usize) {
        assert_eq!((old.step, old.wall_time.to_bits()), (new.step, new.wall_time.to_bits()));
    }
    let redone = &c.events[1 + resume_from as usize];
    assert!(redone.wall_time > killed[resume_from as usize].wall_time, "update {} was written again", resume_from + 1);
}
