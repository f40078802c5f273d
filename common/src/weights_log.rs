//! The weights log: every policy version a run published, appended to
//! `weights.log` in the run folder. A resumed run's actors replay their shares with
//! these exact weights to rebuild their environment and random-number state bit for
//! bit, so a resumed run continues exactly as the uninterrupted one would have.
//!
//! Record layout (little endian): magic `u32` = `0x5754_4c31` ("WTL1"), version `u64`,
//! length `u32`, `length` × `f32`, FNV-1a `u64` over the version, length and data bytes.
//! A torn or corrupt tail record ends the log; nothing before it is affected.

use std::fs::{File, OpenOptions};
use std::io::{self, BufReader, Read, Write};
use std::path::{Path, PathBuf};

use crate::hash::fnv1a;

const MAGIC: u32 = 0x5754_4c31;

/// Appends weight versions to a log file.
pub struct WeightsLogWriter {
    file: File,
    path: PathBuf,
    /// Bytes the file must hold: its length at open plus every record appended since.
    expected_len: u64,
}

impl WeightsLogWriter {
    /// Opens `path` for appending (created when missing).
    pub fn open(path: &Path) -> io::Result<Self> {
        let file = OpenOptions::new().create(true).append(true).open(path)?;
        let expected_len = file.metadata()?.len();
        Ok(WeightsLogWriter { file, path: path.to_owned(), expected_len })
    }

    /// Appends one version.
    pub fn append(&mut self, version: u64, weights: &[f32]) -> io::Result<()> {
        let mut body = Vec::with_capacity(12 + 4 * weights.len());
        body.extend_from_slice(&version.to_le_bytes());
        body.extend_from_slice(&(weights.len() as u32).to_le_bytes());
        for w in weights {
            body.extend_from_slice(&w.to_le_bytes());
        }
        let mut rec = Vec::with_capacity(body.len() + 12);
        rec.extend_from_slice(&MAGIC.to_le_bytes());
        rec.extend_from_slice(&body);
        rec.extend_from_slice(&fnv1a(&body).to_le_bytes());
        self.file.write_all(&rec)?;
        self.expected_len += rec.len() as u64;
        Ok(())
    }

    /// Forces every appended record to disk and checks that the file still holds them all
    /// (its length is what this writer appended). The learner calls it before each
    /// checkpoint, so a checkpoint never refers to weights that a crash or another process
    /// could have taken from the log; a resume replays exactly these records.
    pub fn sync(&mut self) -> io::Result<()> {
        self.file.sync_data()?;
        let len = self.file.metadata()?.len();
        if len != self.expected_len {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!(
                    "{} holds {len} bytes, but {} were written to it: the log was changed behind the learner's back",
                    self.path.display(),
                    self.expected_len
                ),
            ));
        }
        Ok(())
    }
}

/// One record read back.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsRecord {
    /// Policy version.
    pub version: u64,
    /// Flat weights.
    pub weights: Vec<f32>,
    /// Byte offset just past this record.
    pub end: u64,
}

/// Reads every intact record in order, stopping at the first torn or corrupt one.
pub fn read_all(path: &Path) -> io::Result<Vec<WeightsRecord>> {
    let mut r = BufReader::new(File::open(path)?);
    let mut out = Vec::new();
    let mut offset = 0u64;
    loop {
        let mut head = [0u8; 16];
        if r.read_exact(&mut head).is_err() {
            break;
        }
        let magic = u32::from_le_bytes([head[0], head[1], head[2], head[3]]);
        let version = u64::from_le_bytes(head[4..12].try_into().expect("8 bytes"));
        let len = u32::from_le_bytes(head[12..16].try_into().expect("4 bytes")) as usize;
        if magic != MAGIC || len > 1 << 24 {
            break;
        }
        let mut data = vec![0u8; 4 * len + 8];
        if r.read_exact(&mut data).is_err() {
            break;
        }
        let (payload, sum) = data.split_at(4 * len);
        let mut body = Vec::with_capacity(12 + payload.len());
        body.extend_from_slice(&head[4..16]);
        body.extend_from_slice(payload);
        if fnv1a(&body) != u64::from_le_bytes(sum.try_into().expect("8 bytes")) {
            break;
        }
        offset += 16 + data.len() as u64;
        let weights = payload.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect();
        out.push(WeightsRecord { version, weights, end: offset });
    }
    Ok(out)
}

/// Cuts the log after the record of `version` (used when resuming from a checkpoint that
/// is older than the log's tail). Returns the records kept.
pub fn truncate_after(path: &Path, version: u64) -> io::Result<usize> {
    let records = read_all(path)?;
    let keep: Vec<&WeightsRecord> = records.iter().take_while(|r| r.version <= version).collect();
    let end = keep.last().map_or(0, |r| r.end);
    OpenOptions::new().write(true).open(path)?.set_len(end)?;
    Ok(keep.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("dtppo-wlog-{name}-{}", std::process::id()))
    }

    #[test]
    fn round_trip_truncate_and_torn_tail() {
        let p = tmp("rt");
        let _ = std::fs::remove_file(&p);
        let mut w = WeightsLogWriter::open(&p).expect("open");
        for v in 1..=4u64 {
            w.append(v, &[v as f32, -0.5, f32::MIN_POSITIVE]).expect("append");
        }
        drop(w);
        let r = read_all(&p).expect("read");
        assert_eq!(r.iter().map(|r| r.version).collect::<Vec<_>>(), vec![1, 2, 3, 4]);
        assert_eq!(r[2].weights, vec![3.0, -0.5, f32::MIN_POSITIVE]);
        // A torn last record is ignored.
        let len = std::fs::metadata(&p).expect("meta").len();
        OpenOptions::new().write(true).open(&p).expect("open").set_len(len - 5).expect("cut");
        assert_eq!(read_all(&p).expect("read").len(), 3);
        // A flipped byte ends the log at the damaged record.
        let mut bytes = std::fs::read(&p).expect("bytes");
        bytes[r[1].end as usize + 20] ^= 0xff;
        std::fs::write(&p, &bytes).expect("write");
        assert_eq!(read_all(&p).expect("read").len(), 2);
        assert_eq!(truncate_after(&p, 1).expect("truncate"), 1);
        assert_eq!(read_all(&p).expect("read").len(), 1);
        let _ = std::fs::remove_file(&p);
    }

    #[test]
    fn sync_refuses_a_log_that_lost_or_gained_bytes_behind_the_writer() {
        let p = tmp("sync");
        let _ = std::fs::remove_file(&p);
        let mut w = WeightsLogWriter::open(&p).expect("open");
        w.append(1, &[1.0, 2.0]).expect("append");
        w.sync().expect("an intact log syncs");
        // Reopening continues from the file's length.
        drop(w);
        let mut w = WeightsLogWriter::open(&p).expect("reopen");
        w.append(2, &[3.0, 4.0]).expect("append");
        w.sync().expect("an intact log syncs after reopening");
        assert_eq!(read_all(&p).expect("read").len(), 2);
        // Cut behind the writer's back: the next sync says so, naming the file and lengths.
        let len = std::fs::metadata(&p).expect("meta").len();
        OpenOptions::new().write(true).open(&p).expect("open").set_len(len - 3).expect("cut");
        let err = w.sync().expect_err("a shortened log");
        let msg = err.to_string();
        assert!(msg.contains(&p.display().to_string()) && msg.contains(&format!("{}", len - 3)), "{msg}");
        // Bytes appended by someone else are refused too.
        let mut w = WeightsLogWriter::open(&p).expect("reopen");
        OpenOptions::new().append(true).open(&p).expect("open").write_all(b"junk").expect("write");
        assert!(w.sync().is_err(), "a log with foreign bytes");
        let _ = std::fs::remove_file(&p);
    }
}
