//! The one way the project writes a whole file: to a temporary file beside it, fsync, rename
//! over the old one, then fsync the folder, so a reader (or a restart after a crash) sees the
//! old file or the whole new one, never a torn mix.

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: a reader sees the old file or the whole new one.
///
/// The temporary file is `path` with the extension `tmp.<pid>`, so two processes writing
/// the same file never share one.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension(format!("tmp.{}", std::process::id()));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    if let Some(dir) = path.parent() {
        // Make the rename itself durable.
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_whole_file_and_leaves_no_temporary_behind() {
        let dir = std::env::temp_dir().join(format!("dtppo-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch");
        let p = dir.join("f.json");
        write_bytes_atomic(&p, b"a longer first version").expect("write");
        write_bytes_atomic(&p, b"second").expect("write");
        assert_eq!(std::fs::read(&p).expect("read"), b"second");
        let names: Vec<_> = std::fs::read_dir(&dir).expect("ls").flatten().map(|e| e.file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("f.json")]);
        assert!(write_bytes_atomic(&dir.join("missing").join("f"), b"x").is_err(), "a missing folder is an error");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
