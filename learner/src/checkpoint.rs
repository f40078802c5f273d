//! Checkpoints and atomic file writes (temporary file, fsync, rename).

use std::path::Path;

pub use common::policy::PolicyCheckpoint as Checkpoint;

/// Writes `bytes` to `path` atomically: a reader sees the old file or the whole new one.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    common::atomic::write_bytes_atomic(path, bytes)
}

/// Writes a checkpoint as JSON, atomically.
pub fn write_atomic(path: &Path, ckpt: &Checkpoint) -> std::io::Result<()> {
    let json = serde_json::to_vec(ckpt).map_err(std::io::Error::other)?;
    write_bytes_atomic(path, &json)
}

/// Reads a checkpoint.
pub fn read(path: &Path) -> std::io::Result<Checkpoint> {
    Checkpoint::read(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_no_temp_left() {
        let dir = std::env::temp_dir().join(format!("dtppo-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let p = dir.join("c.json");
        let c = Checkpoint {
            task: "reacher".into(),
            obs_dim: 9,
            act_dim: 2,
            version: 3,
            updates: 2,
            policy: vec![0.1, -2.5, 1e-7],
        };
        write_atomic(&p, &c).expect("write");
        assert_eq!(read(&p).expect("read"), c);
        let names: Vec<_> = std::fs::read_dir(&dir).expect("list").map(|e| e.expect("entry").file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
