//! The committed sweep CSVs (`summary.csv`, `curves.csv` of each figure and preset) as
//! typed rows, read with the `csv` crate (quoted fields may hold commas); every malformed
//! field is an error naming the file, the line and the column.

use std::path::{Path, PathBuf};

/// Why the report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file could not be read or written.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// A CSV field is missing or not a number.
    #[error("{path} line {line}, column `{column}`: {problem}")]
    Field {
        /// The file.
        path: PathBuf,
        /// 1-based line (the header is line 1).
        line: usize,
        /// Column name.
        column: String,
        /// What is wrong.
        problem: String,
    },
    /// A run of a figure did not run as its preset says (a faithful verdict from a row
    /// that did not run the authors' experiment).
    #[error("{0}")]
    NotAsPreset(Box<NotAsPreset>),
    /// The committed page differs from what the CSVs give (`--check`).
    #[error("{path} is not what `learner report` makes from the committed CSVs; rerun `make results`")]
    Stale {
        /// The page.
        path: PathBuf,
    },
}

/// A runs-CSV row whose experiment is not its preset's.
#[derive(Debug, thiserror::Error)]
#[error(
    "{path} line {line}: `{column}` = {value:?}, but preset `{preset}` runs `{column}` = {expected:?}; \
     its verdicts would not be the preset's"
)]
pub struct NotAsPreset {
    /// The runs CSV.
    pub path: PathBuf,
    /// 1-based line.
    pub line: usize,
    /// The column.
    pub column: String,
    /// What the row has.
    pub value: String,
    /// The preset.
    pub preset: String,
    /// What the preset runs.
    pub expected: String,
}

/// A CSV file with a header line.
pub struct Table {
    path: PathBuf,
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl Table {
    /// Reads `path`; `None` when it does not exist (that figure or preset was not run).
    pub fn read(path: &Path) -> Result<Option<Table>, ReportError> {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(ReportError::Io { what: "read", path: path.to_owned(), source }),
        };
        let unreadable = |e: csv::Error| ReportError::Io { what: "read", path: path.to_owned(), source: e.into() };
        let mut r = csv::ReaderBuilder::new().flexible(true).from_reader(text.as_bytes());
        let header = r.headers().map_err(unreadable)?.iter().map(str::to_owned).collect();
        let mut rows = Vec::new();
        for row in r.records() {
            let row: Vec<String> = row.map_err(unreadable)?.iter().map(str::to_owned).collect();
            // A line of blanks is no row (the reader skips empty lines itself).
            if !(row.len() == 1 && row[0].trim().is_empty()) {
                rows.push(row);
            }
        }
        Ok(Some(Table { path: path.to_owned(), header, rows }))
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of data rows.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether there are no data rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    fn field(&self, row: usize, column: &str) -> Result<&str, ReportError> {
        let err = |problem: &str| ReportError::Field {
            path: self.path.clone(),
            line: row + 2,
            column: column.to_owned(),
            problem: problem.to_owned(),
        };
        let j = self.header.iter().position(|h| h == column).ok_or_else(|| err("no such column"))?;
        self.rows[row].get(j).map(String::as_str).ok_or_else(|| err("the row has too few fields"))
    }

    /// Text of a field.
    pub fn text(&self, row: usize, column: &str) -> Result<String, ReportError> {
        self.field(row, column).map(str::to_owned)
    }

    /// A field as a number (`NaN` is allowed: a cell without a value).
    pub fn num(&self, row: usize, column: &str) -> Result<f64, ReportError> {
        let s = self.field(row, column)?;
        s.trim().parse::<f64>().map_err(|e| ReportError::Field {
            path: self.path.clone(),
            line: row + 2,
            column: column.to_owned(),
            problem: format!("{s:?} is not a number ({e})"),
        })
    }

    /// Whether the table has a column.
    pub fn has(&self, column: &str) -> bool {
        self.header.iter().any(|h| h == column)
    }
}

/// A value with its standard error over seeds, and what Welch's degrees of freedom need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Est {
    /// Mean.
    pub mean: f64,
    /// Standard error.
    pub se: f64,
    /// Σ over the cell means in it of (c²·se²)² / (n − 1), c its coefficient: the
    /// Welch–Satterthwaite denominator, so that df = se⁴ / `dfw` (NaN when unknown).
    pub dfw: f64,
}

impl Est {
    /// A cell's mean over `n` seeds with standard error `se`.
    pub fn of_cell(mean: f64, se: f64, n: usize) -> Est {
        let dfw = if n >= 2 { se.powi(4) / (n - 1) as f64 } else { f64::NAN };
        Est { mean, se, dfw }
    }

    /// The mean of `xs` with its standard error (sample sd/√n), as a cell of `xs.len()` seeds.
    pub fn of_sample(xs: &[f64]) -> Est {
        let n = xs.len();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0);
        Est::of_cell(mean, (var / n as f64).sqrt(), n)
    }

    /// A value with a standard error but no degrees of freedom (no test).
    pub fn plain(mean: f64, se: f64) -> Est {
        Est { mean, se, dfw: f64::NAN }
    }

    /// `self − other`, standard errors combined as independent.
    pub fn minus(self, other: Est) -> Est {
        Est { mean: self.mean - other.mean, se: self.se.hypot(other.se), dfw: self.dfw + other.dfw }
    }

    /// Difference over its standard error (Welch's t).
    pub fn z(self) -> f64 {
        self.mean / self.se
    }

    /// The mean of independent estimates (standard error √Σse² / n).
    pub fn pooled(xs: &[Est]) -> Est {
        let n = xs.len() as f64;
        Est {
            mean: xs.iter().map(|x| x.mean).sum::<f64>() / n,
            se: xs.iter().map(|x| x.se * x.se).sum::<f64>().sqrt() / n,
            dfw: xs.iter().map(|x| x.dfw).sum::<f64>() / n.powi(4),
        }
    }

    /// Welch–Satterthwaite degrees of freedom.
    pub fn df(self) -> f64 {
        self.se.powi(4) / self.dfw
    }

    /// Two-sided p of Welch's test that the value is 0.
    pub fn p(self) -> f64 {
        super::stats::t_two_sided_p(self.z(), self.df())
    }

    /// The 95 % interval `(low, high)`.
    pub fn ci95(self) -> (f64, f64) {
        let t = super::stats::t_critical(0.05, self.df());
        (self.mean - t * self.se, self.mean + t * self.se)
    }

    /// Decided below 0 at [`super::stats::ALPHA`] (two-sided).
    pub fn below(self) -> bool {
        self.mean < 0.0 && self.p() < super::stats::ALPHA
    }

    /// Decided above 0 at [`super::stats::ALPHA`] (two-sided).
    pub fn above(self) -> bool {
        self.mean > 0.0 && self.p() < super::stats::ALPHA
    }
}

/// One cell of a figure's `summary.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct CellRow {
    /// Cell key.
    pub key: String,
    /// δt in ms.
    pub dt: f64,
    /// Scheme name.
    pub scheme: String,
    /// b at δt0.
    pub batch_size: usize,
    /// Batch time δt·b_δt in seconds.
    pub batch_time_s: f64,
    /// Runs (seeds) that finished and entered the means.
    pub seeds: usize,
    /// Overall average return, the mean over every episode of the run.
    pub overall: Est,
    /// Overall average return as the area under the curve over physics steps, when written.
    pub overall_auc: Option<Est>,
    /// Final return (the last 10 % of the budget).
    pub final_return: Est,
}

/// The cells of a `summary.csv`.
pub fn cells(t: &Table) -> Result<Vec<CellRow>, ReportError> {
    (0..t.len())
        .map(|i| {
            let n = t.num(i, "runs")? as usize;
            let est =
                |m: &str, s: &str| -> Result<Est, ReportError> { Ok(Est::of_cell(t.num(i, m)?, t.num(i, s)?, n)) };
            Ok(CellRow {
                key: t.text(i, "cell")?,
                dt: t.num(i, "cycle_time_ms")?,
                scheme: t.text(i, "scheme")?,
                batch_size: t.num(i, "batch_size")? as usize,
                batch_time_s: t.num(i, "batch_time_s")?,
                seeds: t.num(i, "runs")? as usize,
                overall: est("overall_average_return_mean", "overall_average_return_se")?,
                overall_auc: if t.has("overall_average_return_auc_mean") {
                    Some(est("overall_average_return_auc_mean", "overall_average_return_auc_se")?)
                } else {
                    None
                },
                final_return: est("final_return_mean", "final_return_se")?,
            })
        })
        .collect()
}

/// The point of a cell's learning curve (`curves.csv`) nearest to `physics_steps`.
pub fn curve_at(t: &Table, cell: &str, physics_steps: f64) -> Result<Option<(f64, Est)>, ReportError> {
    let mut best: Option<(f64, Est)> = None;
    for i in 0..t.len() {
        if t.text(i, "cell")? != cell {
            continue;
        }
        let x = t.num(i, "physics_steps")?;
        let e = Est::plain(t.num(i, "episodic_return_mean")?, t.num(i, "episodic_return_se")?);
        if best.is_none_or(|(bx, _)| (x - physics_steps).abs() < (bx - physics_steps).abs()) {
            best = Some((x, e));
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differences_and_pooling_by_hand() {
        let a = Est::of_cell(5.0, 3.0, 5);
        let b = Est::of_cell(1.0, 4.0, 3);
        let d = a.minus(b);
        assert_eq!((d.mean, d.se, d.z()), (4.0, 5.0, 0.8));
        // Welch–Satterthwaite: 25² / (81/4 + 256/2) = 625 / 148.25.
        assert!((d.df() - 625.0 / 148.25).abs() < 1e-12);
        let p = Est::pooled(&[Est::of_cell(1.0, 3.0, 5), Est::of_cell(3.0, 4.0, 5)]);
        assert_eq!((p.mean, p.se), (2.0, 2.5));
        // Coefficients ½: se² = (9 + 16)/4, dfw = (81/16 + 256/16)/4.
        assert!((p.df() - (6.25f64 * 6.25) / ((81.0 + 256.0) / 16.0 / 4.0)).abs() < 1e-9);
    }

    #[test]
    fn a_damaged_field_names_file_line_and_column() {
        let dir = std::env::temp_dir().join(format!("dtppo-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join("s.csv");
        std::fs::write(&p, "cell,seeds\nc1,5\nc2,five\n").expect("write");
        let t = Table::read(&p).expect("readable").expect("exists");
        assert_eq!(t.num(0, "seeds").expect("number"), 5.0);
        let e = t.num(1, "seeds").expect_err("not a number").to_string();
        assert!(e.contains("s.csv") && e.contains("line 3") && e.contains("`seeds`") && e.contains("five"), "{e}");
        let e = t.num(0, "episodes").expect_err("no column").to_string();
        assert!(e.contains("`episodes`") && e.contains("no such column"), "{e}");
        assert!(Table::read(&dir.join("absent.csv")).expect("absent is fine").is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_quoted_field_with_commas_is_one_field() {
        let dir = std::env::temp_dir().join(format!("dtppo-report-q-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join("q.csv");
        std::fs::write(&p, "claim,quantity,value\n1,\"δt 2 − δt 16, T 32 s\",-1.5\n\n").expect("write");
        let t = Table::read(&p).expect("readable").expect("exists");
        assert_eq!(t.len(), 1);
        assert_eq!(t.text(0, "quantity").expect("text"), "δt 2 − δt 16, T 32 s");
        assert_eq!(t.num(0, "value").expect("number"), -1.5);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn curve_point_nearest_to_the_asked_steps() {
        let dir = std::env::temp_dir().join(format!("dtppo-report-c-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join("c.csv");
        std::fs::write(
            &p,
            "cell,physics_steps,episodic_return_mean,episodic_return_se\na,900000,1,0.1\na,1020000,2,0.2\nb,1000000,9,0.9\n",
        )
        .expect("write");
        let t = Table::read(&p).expect("readable").expect("exists");
        let (x, e) = curve_at(&t, "a", 1e6).expect("parses").expect("cell a has points");
        assert_eq!((x, e.mean), (1_020_000.0, 2.0));
        assert!(curve_at(&t, "z", 1e6).expect("parses").is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
