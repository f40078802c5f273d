//! TensorBoard event files: the record framing (length and data, each with a masked
//! CRC-32C), the few `Event` protobuf fields a scalar needs, a writer that puts every
//! event on disk as one whole record the moment it is written, and a reader that keeps
//! every whole record and stops at the first torn or damaged one. `metrics.rs` decides
//! what goes in (the `metrics.csv` columns, the physics step as the step).
//!
//! Encoded by hand, not with `prost` and `crc32c`: an event needs five protobuf fields and
//! a table-driven CRC, which is less code than the build scripts, derive macros and
//! generated types those crates would add to the learner's build.

use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The first event of every file (`Event.file_version`), the format TensorBoard expects.
pub const FILE_VERSION: &str = "brain.Event:2";

/// What makes a file an event file to TensorBoard: a name containing it.
pub const MARK: &str = "tfevents";

/// The CRC-32C (Castagnoli) table of the reflected polynomial 0x82F63B78.
const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 == 1 { (c >> 1) ^ 0x82f6_3b78 } else { c >> 1 };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// CRC-32C of `bytes` (initial value and final XOR all ones, as in iSCSI and TFRecord).
pub fn crc32c(bytes: &[u8]) -> u32 {
    !bytes.iter().fold(!0u32, |c, &b| CRC_TABLE[((c ^ u32::from(b)) & 0xff) as usize] ^ (c >> 8))
}

/// TFRecord's masked CRC: the CRC rotated right by 15 bits plus a constant, so that a CRC
/// stored in the data it covers does not check itself.
pub fn masked_crc(bytes: &[u8]) -> u32 {
    crc32c(bytes).rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Appends one record: u64 little-endian length, masked CRC of those 8 bytes, the data,
/// masked CRC of the data.
pub fn put_record(out: &mut Vec<u8>, data: &[u8]) {
    let len = (data.len() as u64).to_le_bytes();
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
}

/// One event: the file-version event that opens a file, or a step's scalars.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Seconds since the Unix epoch when it was written (`Event.wall_time`, field 1).
    pub wall_time: f64,
    /// The x axis (`Event.step`, field 2).
    pub step: i64,
    /// `Event.file_version` (field 3): [`FILE_VERSION`] in a file's first event.
    pub file_version: Option<String>,
    /// `Event.summary` (field 5): per value its tag (field 1) and `simple_value` (field 2).
    pub scalars: Vec<(String, f32)>,
}

// Protobuf wire types.
const VARINT: u8 = 0;
const FIXED64: u8 = 1;
const BYTES: u8 = 2;
const FIXED32: u8 = 5;

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u8, wire_type: u8) {
    out.push((field << 3) | wire_type);
}

fn put_bytes(out: &mut Vec<u8>, field: u8, bytes: &[u8]) {
    put_key(out, field, BYTES);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// One decoded protobuf field.
enum Field<'a> {
    Varint(u64),
    Fixed64([u8; 8]),
    Bytes(&'a [u8]),
    Fixed32([u8; 4]),
}

fn take<'a>(b: &'a [u8], at: &mut usize, n: usize) -> Option<&'a [u8]> {
    let s = b.get(*at..at.checked_add(n)?)?;
    *at += n;
    Some(s)
}

fn varint(b: &[u8], at: &mut usize) -> Option<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let byte = *b.get(*at)?;
        *at += 1;
        v |= u64::from(byte & 0x7f) << shift;
        if byte < 0x80 {
            return Some(v);
        }
    }
    None
}

/// The fields of one message in order; `None` when it is not well-formed protobuf.
fn fields(b: &[u8]) -> Option<Vec<(u64, Field<'_>)>> {
    let mut at = 0;
    let mut out = Vec::new();
    while at < b.len() {
        let key = varint(b, &mut at)?;
        let field = match (key & 7) as u8 {
            VARINT => Field::Varint(varint(b, &mut at)?),
            FIXED64 => Field::Fixed64(take(b, &mut at, 8)?.try_into().ok()?),
            BYTES => {
                let n = usize::try_from(varint(b, &mut at)?).ok()?;
                Field::Bytes(take(b, &mut at, n)?)
            }
            FIXED32 => Field::Fixed32(take(b, &mut at, 4)?.try_into().ok()?),
            _ => return None,
        };
        out.push((key >> 3, field));
    }
    Some(out)
}

impl Event {
    /// The event that opens a file.
    pub fn file_version(wall_time: f64) -> Event {
        Event { wall_time, step: 0, file_version: Some(FILE_VERSION.to_owned()), scalars: Vec::new() }
    }

    /// A step's scalars.
    pub fn scalars(wall_time: f64, step: i64, scalars: Vec<(String, f32)>) -> Event {
        Event { wall_time, step, file_version: None, scalars }
    }

    /// The `Event` message's bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(16 + 32 * self.scalars.len());
        put_key(&mut out, 1, FIXED64);
        out.extend_from_slice(&self.wall_time.to_le_bytes());
        put_key(&mut out, 2, VARINT);
        put_varint(&mut out, self.step as u64);
        if let Some(v) = &self.file_version {
            put_bytes(&mut out, 3, v.as_bytes());
        }
        if !self.scalars.is_empty() {
            let mut summary = Vec::new();
            let mut value = Vec::new();
            for (tag, x) in &self.scalars {
                value.clear();
                put_bytes(&mut value, 1, tag.as_bytes());
                put_key(&mut value, 2, FIXED32);
                value.extend_from_slice(&x.to_le_bytes());
                put_bytes(&mut summary, 1, &value);
            }
            put_bytes(&mut out, 5, &summary);
        }
        out
    }

    /// Reads an `Event` message (fields other than those above are skipped, and values
    /// other than `simple_value`); `None` when it is not well-formed.
    pub fn decode(data: &[u8]) -> Option<Event> {
        let mut e = Event { wall_time: 0.0, step: 0, file_version: None, scalars: Vec::new() };
        for (number, field) in fields(data)? {
            match (number, field) {
                (1, Field::Fixed64(b)) => e.wall_time = f64::from_le_bytes(b),
                (2, Field::Varint(v)) => e.step = v as i64,
                (3, Field::Bytes(b)) => e.file_version = Some(String::from_utf8(b.to_vec()).ok()?),
                (5, Field::Bytes(summary)) => {
                    for (n, value) in fields(summary)? {
                        let (1, Field::Bytes(value)) = (n, value) else { continue };
                        let (mut tag, mut x) = (None, None);
                        for (n, f) in fields(value)? {
                            match (n, f) {
                                (1, Field::Bytes(b)) => tag = Some(String::from_utf8(b.to_vec()).ok()?),
                                (2, Field::Fixed32(b)) => x = Some(f32::from_le_bytes(b)),
                                _ => {}
                            }
                        }
                        if let (Some(tag), Some(x)) = (tag, x) {
                            e.scalars.push((tag, x));
                        }
                    }
                }
                _ => {}
            }
        }
        Some(e)
    }
}

/// What [`read`] found in an event file's bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct Contents {
    /// The event of every whole record, in order.
    pub events: Vec<Event>,
    /// Bytes those records take; what follows (if anything) is a torn or damaged record.
    pub intact_len: usize,
}

/// Every whole record of an event file, up to the first that is cut short, fails a CRC or
/// does not decode: what a learner killed mid-write leaves readable.
pub fn read(bytes: &[u8]) -> Contents {
    let mut at = 0;
    let mut events = Vec::new();
    let record = |at: &mut usize| -> Option<Event> {
        let len = take(bytes, at, 8)?;
        let crc = take(bytes, at, 4)?;
        if masked_crc(len).to_le_bytes() != crc {
            return None;
        }
        let n = usize::try_from(u64::from_le_bytes(len.try_into().ok()?)).ok()?;
        let data = take(bytes, at, n)?;
        let crc = take(bytes, at, 4)?;
        if masked_crc(data).to_le_bytes() != crc {
            return None;
        }
        Event::decode(data)
    };
    loop {
        let mut next = at;
        match record(&mut next) {
            Some(e) => {
                events.push(e);
                at = next;
            }
            None => return Contents { events, intact_len: at },
        }
    }
}

/// [`read`] of a file.
pub fn read_file(path: &Path) -> std::io::Result<Contents> {
    Ok(read(&std::fs::read(path)?))
}

/// The event files of folder `dir` (names containing [`MARK`]), sorted by name, the order
/// TensorBoard reads them in; none when the folder does not exist.
pub fn event_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e),
    };
    let mut files = Vec::new();
    for e in entries {
        let e = e?;
        if e.file_name().to_string_lossy().contains(MARK) && e.file_type()?.is_file() {
            files.push(e.path());
        }
    }
    files.sort();
    Ok(files)
}

/// The wall time of each step's scalars in the whole records of `dir`'s event files (the
/// first one seen where a step appears twice).
pub fn wall_times(dir: &Path) -> std::io::Result<HashMap<i64, f64>> {
    let mut out = HashMap::new();
    for f in event_files(dir)? {
        for e in read_file(&f)?.events.into_iter().filter(|e| !e.scalars.is_empty()) {
            out.entry(e.step).or_insert(e.wall_time);
        }
    }
    Ok(out)
}

/// Seconds since the Unix epoch now.
pub fn now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// An event file being written: each event reaches the file as one `write` of its whole
/// record, so a killed writer leaves whole records and at most one torn one after them.
pub struct EventWriter {
    file: File,
    path: PathBuf,
}

impl EventWriter {
    /// Makes the only event file of folder `dir` (created if missing), holding the
    /// file-version event and then `events`, and opens it for appending: the new file
    /// (`events.out.tfevents.<unix s>.<host>.<pid>`) is written atomically, then the
    /// folder's other event files are removed, so no step is in two files once it returns.
    pub fn replace_folder(dir: &Path, host: &str, events: &[Event]) -> std::io::Result<EventWriter> {
        std::fs::create_dir_all(dir)?;
        let old = event_files(dir)?;
        let wall = now();
        let path = dir.join(format!("events.out.{MARK}.{}.{host}.{}", wall as u64, std::process::id()));
        let mut bytes = Vec::new();
        put_record(&mut bytes, &Event::file_version(wall).encode());
        for e in events {
            put_record(&mut bytes, &e.encode());
        }
        common::atomic::write_bytes_atomic(&path, &bytes)?;
        for f in old.iter().filter(|f| **f != path) {
            std::fs::remove_file(f)?;
        }
        let file = std::fs::OpenOptions::new().append(true).open(&path)?;
        Ok(EventWriter { file, path })
    }

    /// Appends one event as a whole record, in one `write` (no buffering in this process).
    pub fn append(&mut self, e: &Event) -> std::io::Result<()> {
        let mut record = Vec::new();
        put_record(&mut record, &e.encode());
        self.file.write_all(&record)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("dtppo-tb-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn crc32c_and_its_mask_match_the_published_check_values() {
        // The CRC-32C check value of "123456789" (RFC 3720's polynomial).
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c(b""), 0);
        // 32 zero bytes: RFC 3720 B.4's first example.
        assert_eq!(crc32c(&[0u8; 32]), 0x8a91_36aa);
        // ((0xe3069283 >> 15) | (0xe3069283 << 17)) + 0xa282ead8, worked out by hand.
        assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
    }

    #[test]
    fn an_event_encodes_the_documented_fields_and_decodes_back() {
        let e = Event::scalars(1.5, 300, vec![("charts/SPS".into(), 2.5), ("losses/approx_kl".into(), f32::NAN)]);
        let bytes = e.encode();
        // wall_time: field 1, fixed64; step: field 2, varint 300 = ac 02.
        assert_eq!(&bytes[..9], &[&[0x09u8][..], &1.5f64.to_le_bytes()].concat()[..]);
        assert_eq!(&bytes[9..12], &[0x10, 0xac, 0x02]);
        // summary: field 5, length-delimited; its first value: field 1, then tag field 1.
        assert_eq!(bytes[12], 0x2a);
        let back = Event::decode(&bytes).expect("decodes");
        assert_eq!((back.wall_time, back.step, back.file_version.clone()), (1.5, 300, None));
        assert_eq!(back.scalars[0], ("charts/SPS".to_owned(), 2.5));
        assert!(back.scalars[1].1.is_nan() && back.scalars[1].0 == "losses/approx_kl");
        let v = Event::decode(&Event::file_version(2.0).encode()).expect("decodes");
        assert_eq!(v.file_version.as_deref(), Some(FILE_VERSION));
        assert!(Event::decode(&[0x0a, 0x05, 0x01]).is_none(), "a field longer than the message");
    }

    #[test]
    fn a_file_cut_anywhere_reads_every_whole_record_before_the_cut() {
        let events: Vec<Event> =
            (1..=4).map(|i| Event::scalars(f64::from(i), i64::from(i) * 100, vec![("x".into(), i as f32)])).collect();
        let mut bytes = Vec::new();
        let mut ends = Vec::new();
        for e in &events {
            put_record(&mut bytes, &e.encode());
            ends.push(bytes.len());
        }
        for cut in 0..=bytes.len() {
            let whole = ends.iter().filter(|&&end| end <= cut).count();
            let c = read(&bytes[..cut]);
            assert_eq!(c.events, events[..whole], "cut at {cut}");
            assert_eq!(c.intact_len, if whole == 0 { 0 } else { ends[whole - 1] });
        }
        // A flipped bit in a record's data ends the read before that record.
        let mut bad = bytes.clone();
        bad[ends[1] + 14] ^= 1;
        assert_eq!(read(&bad).events, events[..2]);
    }

    #[test]
    fn replace_folder_leaves_one_file_that_starts_with_the_version_and_appends_whole_records() {
        let dir = scratch("replace");
        std::fs::create_dir_all(&dir).expect("scratch");
        std::fs::write(dir.join("events.out.tfevents.1.old.1"), b"stale").expect("stale file");
        std::fs::write(dir.join("notes.txt"), b"kept").expect("other file");
        let kept = [Event::scalars(10.0, 5, vec![("a".into(), 1.0)])];
        let mut w = EventWriter::replace_folder(&dir, "host", &kept).expect("replaced");
        w.append(&Event::scalars(11.0, 9, vec![("a".into(), 2.0)])).expect("append");
        let files = event_files(&dir).expect("list");
        assert_eq!(files, vec![w.path().to_owned()], "the stale event file is gone, the new one alone");
        assert!(dir.join("notes.txt").is_file(), "files that are not event files stay");
        let c = read_file(w.path()).expect("read");
        assert_eq!(c.events.len(), 3);
        assert_eq!(c.events[0].file_version.as_deref(), Some(FILE_VERSION));
        assert_eq!(c.events[1..].iter().map(|e| e.step).collect::<Vec<_>>(), [5, 9]);
        assert_eq!(c.intact_len as u64, std::fs::metadata(w.path()).expect("size").len());
        assert_eq!(wall_times(&dir).expect("wall times"), HashMap::from([(5, 10.0), (9, 11.0)]));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
