//! Peak resident memory of a process tree, read from outside: while a child runs, its
//! descendants are found through `/proc/<pid>/stat` (the parent pid) and each one's
//! `VmHWM` (the kernel's high-water mark of its resident set) is read from
//! `/proc/<pid>/status`, every few milliseconds until the child exits. `VmHWM` only grows,
//! so the last reading of a process is its peak up to that moment; growth in the last
//! interval before it exits is missed.

use std::collections::BTreeMap;
use std::process::{Child, ExitStatus};
use std::time::Duration;

/// The peak resident memory of one process of the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Peak {
    /// `comm`: the executable's name (at most 15 bytes).
    pub name: String,
    /// Peak resident set, bytes.
    pub bytes: u64,
}

/// Parent pid and name from the text of `/proc/<pid>/stat` (`pid (comm) state ppid …`;
/// comm may hold spaces and parentheses, so the last `)` ends it).
pub fn parse_stat(text: &str) -> Option<(u32, String)> {
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    let name = text.get(open + 1..close)?.to_owned();
    let mut rest = text.get(close + 1..)?.split_whitespace();
    let _state = rest.next()?;
    Some((rest.next()?.parse().ok()?, name))
}

/// `VmHWM` in bytes from the text of `/proc/<pid>/status` (given in kB there).
pub fn parse_hwm(text: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.trim_start_matches("VmHWM:").trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb * 1024)
}

/// The largest peak among the processes of `peaks` named `name`.
pub fn largest(peaks: &BTreeMap<u32, Peak>, name: &str) -> Option<u64> {
    peaks.values().filter(|p| p.name == name).map(|p| p.bytes).max()
}

/// `root` and every process descending from it now.
fn tree(root: u32) -> Vec<(u32, String)> {
    let mut parent: BTreeMap<u32, (u32, String)> = BTreeMap::new();
    if let Ok(dir) = std::fs::read_dir("/proc") {
        for e in dir.flatten() {
            let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
            if let Some(p) = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok().as_deref().and_then(parse_stat) {
                parent.insert(pid, p);
            }
        }
    }
    let mut out: Vec<(u32, String)> = Vec::new();
    let mut frontier = vec![root];
    while let Some(p) = frontier.pop() {
        if let Some((_, name)) = parent.get(&p) {
            out.push((p, name.clone()));
        }
        frontier.extend(parent.iter().filter(|(_, (pp, _))| *pp == p).map(|(c, _)| *c));
    }
    out
}

/// Waits for `child`, reading the peak resident memory of it and of its descendants every
/// `every`; returns its exit status and each process's peak by pid.
pub fn wait_with_peaks(child: &mut Child, every: Duration) -> std::io::Result<(ExitStatus, BTreeMap<u32, Peak>)> {
    let mut peaks: BTreeMap<u32, Peak> = BTreeMap::new();
    loop {
        for (pid, name) in tree(child.id()) {
            let hwm = std::fs::read_to_string(format!("/proc/{pid}/status")).ok().as_deref().and_then(parse_hwm);
            if let Some(bytes) = hwm {
                // A process that execs keeps its pid and takes the new program's name.
                let e = peaks.entry(pid).or_insert(Peak { name: String::new(), bytes: 0 });
                e.name = name;
                e.bytes = e.bytes.max(bytes);
            }
        }
        if let Some(status) = child.try_wait()? {
            return Ok((status, peaks));
        }
        std::thread::sleep(every);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_and_status_lines_parse() {
        assert_eq!(parse_stat("4242 (actor) S 4200 4242 1 0"), Some((4200, "actor".into())));
        // A name with a space and a parenthesis: the last ')' ends it.
        assert_eq!(parse_stat("7 (a b) c) R 1 7"), Some((1, "a b) c".into())));
        assert_eq!(parse_stat("garbage"), None);
        assert_eq!(parse_hwm("Name:\tx\nVmPeak:\t 900 kB\nVmHWM:\t    1536 kB\n"), Some(1536 * 1024));
        assert_eq!(parse_hwm("Name:\tx\n"), None);
        let peaks = BTreeMap::from([
            (1, Peak { name: "actor".into(), bytes: 5 }),
            (2, Peak { name: "actor".into(), bytes: 9 }),
            (3, Peak { name: "learner".into(), bytes: 7 }),
        ]);
        assert_eq!((largest(&peaks, "actor"), largest(&peaks, "sh")), (Some(9), None));
    }

    #[test]
    fn a_child_that_grows_is_seen_at_its_peak_and_so_is_its_own_child() {
        // A shell that starts a child holding ~64 MiB resident for a moment: the child's peak
        // is seen, and it is counted as the child's, not the shell's.
        let script = "python3 -c 'import time; b = bytearray(64 << 20); b[::4096] = b\"x\" * len(b[::4096]); time.sleep(2)'; sleep 0.1";
        let mut child = std::process::Command::new("sh").args(["-c", script]).spawn().expect("sh starts");
        let (status, peaks) = wait_with_peaks(&mut child, Duration::from_millis(10)).expect("waits");
        assert!(status.success());
        let py = peaks.values().filter(|p| p.name.starts_with("python")).map(|p| p.bytes).max();
        assert!(py.is_some_and(|b| b >= 64 << 20), "python's peak: {peaks:?}");
        let sh = peaks.get(&child.id()).expect("the shell itself is read");
        assert!(sh.bytes < 32 << 20, "the shell's own peak: {sh:?}");
    }
}
