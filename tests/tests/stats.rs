//! The statistics of `learner report` (Welch's t with Welch–Satterthwaite df, its 95 %
//! interval, Holm's correction, Mann–Whitney's rank test) against `scipy.stats` on the
//! committed CSVs: every pair of cells of a figure (one Holm family per figure), pooled
//! contrasts of two pairs, and the rank test between neighbouring cells' per-run values.
//! scipy is installed into a virtual environment under `target/` on first use (CI
//! included); the test never skips.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use dtppo_tests::{repo_root, run_bounded};
use learner::report::stats::{holm, mann_whitney_p};
use learner::report::table::{CellRow, Est, Table, cells};

const LIMIT: Duration = Duration::from_secs(900);
const SCIPY: &str = "scipy==1.17.1";

/// The Python of `target/stats-venv` with scipy, made when missing.
fn scipy_python() -> PathBuf {
    dtppo_tests::python_venv("stats-venv", &[SCIPY], "import scipy; assert scipy.__version__ == '1.17.1'")
}

fn row(out: &mut String, name: &str, family: &str, parts: &[(&CellRow, f64)], e: Est, holm_p: f64) {
    let join = |f: &dyn Fn(&CellRow, f64) -> String| parts.iter().map(|(c, k)| f(c, *k)).collect::<Vec<_>>().join(";");
    let (lo, hi) = e.ci95();
    let _ = writeln!(
        out,
        "{name},{family},{},{},{},{},{},{},{},{lo},{hi},{holm_p}",
        join(&|c, _| format!("{}", c.overall.mean)),
        join(&|c, _| format!("{}", c.overall.se)),
        join(&|c, _| format!("{}", c.seeds)),
        join(&|_, k| format!("{k:?}")),
        e.z(),
        e.df(),
        e.p()
    );
}

#[test]
fn welch_intervals_and_holm_match_scipy_on_the_committed_figures() {
    let figures = repo_root().join("docs").join("figures");
    let mut out = String::from("name,family,means,ses,ns,coef,t,df,p,ci_low,ci_high,holm_p\n");
    let mut files = 0;
    for entry in std::fs::read_dir(&figures).expect("docs/figures") {
        let path = entry.expect("entry").path();
        let Some(stem) = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix("-summary.csv")) else {
            continue;
        };
        let t = Table::read(&path).expect("readable").expect("exists");
        let cs: Vec<CellRow> = cells(&t).expect("cells").into_iter().filter(|c| c.seeds >= 2).collect();
        files += 1;
        let mut pairs = Vec::new();
        for (i, a) in cs.iter().enumerate() {
            for b in &cs[i + 1..] {
                pairs.push((a, b, a.overall.minus(b.overall)));
            }
        }
        let adj = holm(&pairs.iter().map(|p| p.2.p()).collect::<Vec<_>>());
        for ((a, b, e), h) in pairs.iter().zip(&adj) {
            row(&mut out, &format!("{stem}: {} − {}", a.key, b.key), stem, &[(a, 1.0), (b, -1.0)], *e, *h);
        }
        for w in pairs.windows(2).step_by(7) {
            let e = Est::pooled(&[w[0].2, w[1].2]);
            let parts = [(w[0].0, 0.5), (w[0].1, -0.5), (w[1].0, 0.5), (w[1].1, -0.5)];
            row(&mut out, &format!("{stem}: pooled {} and {}", w[0].0.key, w[1].0.key), "", &parts, e, f64::NAN);
        }
    }
    assert!(files >= 10, "only {files} summary CSVs in docs/figures");
    // The rank test on the per-run values of every runs CSV: each cell against the next.
    let mut ranks = String::from("name,a,b,p\n");
    for entry in std::fs::read_dir(&figures).expect("docs/figures") {
        let path = entry.expect("entry").path();
        let Some(stem) = path.file_name().and_then(|n| n.to_str()).and_then(|n| n.strip_suffix("-runs.csv")) else {
            continue;
        };
        let t = Table::read(&path).expect("readable").expect("exists");
        let mut by_cell: Vec<(String, Vec<f64>)> = Vec::new();
        for r in 0..t.len() {
            let (cell, v) = (t.text(r, "cell").expect("cell"), t.num(r, "overall_average_return").expect("value"));
            if t.num(r, "finished").expect("finished") != 1.0 || v.is_nan() {
                continue;
            }
            match by_cell.iter_mut().find(|(c, _)| *c == cell) {
                Some((_, xs)) => xs.push(v),
                None => by_cell.push((cell, vec![v])),
            }
        }
        for w in by_cell.windows(2) {
            let join = |v: &[f64]| v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(";");
            let p = mann_whitney_p(&w[0].1, &w[1].1);
            let _ = writeln!(ranks, "{stem}: {} against {},{},{},{p:?}", w[0].0, w[1].0, join(&w[0].1), join(&w[1].1));
        }
    }
    let input = std::env::temp_dir().join(format!("dtppo-stats-{}.csv", std::process::id()));
    let rank_input = std::env::temp_dir().join(format!("dtppo-ranks-{}.csv", std::process::id()));
    std::fs::write(&input, &out).expect("write contrasts");
    std::fs::write(&rank_input, &ranks).expect("write rank tests");
    let mut c = Command::new(scipy_python());
    c.arg(repo_root().join("tests").join("stats").join("check.py")).arg(&input).arg(&rank_input);
    let res = run_bounded(c, LIMIT);
    let stdout = String::from_utf8_lossy(&res.stdout);
    let _ = std::fs::remove_file(&input);
    let _ = std::fs::remove_file(&rank_input);
    assert!(res.status.success(), "scipy disagrees:\n{stdout}\n{}", String::from_utf8_lossy(&res.stderr));
    let rows = out.lines().count() - 1 + ranks.lines().count() - 1;
    assert!(ranks.lines().count() > 100, "rank tests: {}", ranks.lines().count());
    assert!(stdout.trim_end().ends_with(&format!("ok {rows}")), "{stdout}");
}
