//! The RTDE wire codec (protocol version 2): package framing, every package both sides
//! send, field types and recipes. Pure bytes in, bytes out — no sockets — so the client,
//! the emulator, the tests and the fuzz target all share one parser.
//!
//! Every package is a big-endian `uint16 size` (header included) + `uint8 type` + payload.
//! The same type byte means different payloads by direction (a 'V' request carries the
//! asked version, a 'V' reply the verdict), hence [`Request`] (client → controller) and
//! [`Reply`] (controller → client). Data packages are decoded against the [`Recipe`] the
//! setup reply announced.
//!
//! - [`frame`]: the header, type bytes, errors and reading a package from a stream.
//! - [`field`]: field types and values, and the [`Recipe`] of a data package.
//! - [`package`]: every [`Request`] and [`Reply`], encoded and decoded.

pub mod field;
pub mod frame;
pub mod package;

pub use field::{DataPackage, FieldType, Recipe, Value};
pub use frame::{
    HEADER_LEN, MAX_PACKAGE_LEN, MAX_TEXT_LEN, PROTOCOL_VERSION, ReadError, RtdeError, kind, read_package, split,
};
pub use package::{Reply, Request, Slot, TextMessage};

/// Feeds arbitrary bytes through every decoder; used by the fuzz target and the stable
/// mutation test. Returns how many decoders accepted the input. Any decoded package is
/// re-encoded and decoded again, and must come back byte-identical.
pub fn exercise(bytes: &[u8]) -> usize {
    let mut ok = 0;
    if let Ok(req) = Request::decode(bytes) {
        ok += 1;
        let again = req.encode().expect("a decoded request should re-encode");
        assert_eq!(again, bytes, "request round trip");
    }
    if let Ok(rep) = Reply::decode(bytes) {
        ok += 1;
        let again = rep.encode().expect("a decoded reply should re-encode");
        assert_eq!(again, bytes, "reply round trip");
    }
    // The first byte picks a recipe of up to 8 field types from the next bytes.
    if let Some((&n, rest)) = bytes.split_first() {
        let n = usize::from(n % 9).min(rest.len());
        let types: Vec<FieldType> = rest[..n].iter().map(|b| FieldType::ALL[usize::from(*b) % 10]).collect();
        let recipe = Recipe { id: 1, types };
        let data = DataPackage { recipe_id: 1, fields: rest[n..].to_vec() };
        if let Ok(values) = recipe.decode(&data) {
            ok += 1;
            let again = recipe.encode(&values).expect("decoded values should re-encode");
            assert_eq!(again.fields, data.fields, "data round trip");
        }
    }
    let mut stream = bytes;
    while let Ok(p) = read_package(&mut stream) {
        ok += usize::from(split(&p).is_ok());
    }
    ok
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_value(t: FieldType, seed: u32) -> Value {
        let f = f64::from(seed) * 0.37 - 1.5;
        match t {
            FieldType::Bool => Value::Bool(seed % 2 == 1),
            FieldType::Uint8 => Value::Uint8(seed as u8),
            FieldType::Uint32 => Value::Uint32(seed.wrapping_mul(2_654_435_761)),
            FieldType::Uint64 => Value::Uint64(u64::from(seed) << 40 | 7),
            FieldType::Int32 => Value::Int32(-(seed as i32) * 1000),
            FieldType::Double => Value::Double(f),
            FieldType::Vector3d => Value::Vector3d([f, -f, f * 2.0]),
            FieldType::Vector6d => Value::Vector6d([f, 1.0, -2.5, f64::MAX, f64::MIN_POSITIVE, -0.0]),
            FieldType::Vector6Int32 => Value::Vector6Int32([i32::MIN, -1, 0, 1, i32::MAX, seed as i32]),
            FieldType::Vector6Uint32 => Value::Vector6Uint32([0, 1, u32::MAX, seed, 5, 6]),
        }
    }

    fn all_requests() -> Vec<Request> {
        vec![
            Request::ProtocolVersion(2),
            Request::ControllerVersion,
            Request::Text(TextMessage { message: "hello".into(), source: "dtppo".into(), level: TextMessage::INFO }),
            Request::Text(TextMessage { message: String::new(), source: String::new(), level: 0 }),
            Request::SetupOutputs { frequency: 125.0, names: vec!["timestamp".into(), "actual_q".into()] },
            Request::SetupInputs { names: vec!["input_int_register_24".into()] },
            Request::Start,
            Request::Pause,
            Request::Data(DataPackage { recipe_id: 3, fields: vec![1, 2, 3] }),
            Request::Data(DataPackage { recipe_id: 3, fields: vec![] }),
        ]
    }

    fn all_replies() -> Vec<Reply> {
        vec![
            Reply::ProtocolVersion { accepted: true },
            Reply::ProtocolVersion { accepted: false },
            Reply::ControllerVersion { major: 5, minor: 11, bugfix: 3, build: 123_456 },
            Reply::Text(TextMessage { message: "protective stop".into(), source: "Controller".into(), level: 1 }),
            Reply::SetupOutputs { recipe_id: 1, slots: vec![Slot::Type(FieldType::Double), Slot::NotFound] },
            Reply::SetupInputs { recipe_id: 2, slots: vec![Slot::Type(FieldType::Int32), Slot::InUse] },
            Reply::Start { accepted: true },
            Reply::Pause { accepted: false },
            Reply::Data(DataPackage { recipe_id: 1, fields: vec![0; 48] }),
        ]
    }

    #[test]
    fn every_request_and_reply_round_trips() {
        for p in all_requests() {
            let bytes = p.encode().expect("encodes");
            assert_eq!(usize::from(u16::from_be_bytes([bytes[0], bytes[1]])), bytes.len());
            assert_eq!(Request::decode(&bytes).expect("decodes"), p);
            assert!(exercise(&bytes) >= 1);
        }
        for p in all_replies() {
            let bytes = p.encode().expect("encodes");
            assert_eq!(Reply::decode(&bytes).expect("decodes"), p);
        }
    }

    #[test]
    fn every_field_type_round_trips_in_a_recipe() {
        let types: Vec<FieldType> = FieldType::ALL.iter().chain(FieldType::ALL.iter().rev()).copied().collect();
        let recipe = Recipe { id: 7, types: types.clone() };
        let values: Vec<Value> = types.iter().enumerate().map(|(i, &t)| sample_value(t, i as u32 + 1)).collect();
        let d = recipe.encode(&values).expect("encodes");
        assert_eq!(d.fields.len(), recipe.fields_len());
        let back = recipe.decode(&d).expect("decodes");
        assert_eq!(back, values);
        // Through a whole package too.
        let bytes = Reply::Data(d.clone()).encode().expect("frames");
        let Reply::Data(d2) = Reply::decode(&bytes).expect("decodes") else { panic!("a data package") };
        assert_eq!(recipe.decode(&d2).expect("decodes"), values);
        for t in FieldType::ALL {
            assert_eq!(FieldType::from_name(t.name()), Some(t));
            let mut out = Vec::new();
            Value::zero(t).write(&mut out);
            assert_eq!(out.len(), t.size(), "{t:?}");
        }
    }

    #[test]
    fn big_endian_layout_matches_the_protocol() {
        let bytes = Request::ProtocolVersion(2).encode().expect("encodes");
        assert_eq!(bytes, vec![0, 5, b'V', 0, 2]);
        let bytes = Request::SetupInputs { names: vec!["a".into(), "b".into()] }.encode().expect("encodes");
        assert_eq!(bytes, vec![0, 6, b'I', b'a', b',', b'b']);
        let r = Recipe { id: 9, types: vec![FieldType::Int32, FieldType::Double] };
        let d = r.encode(&[Value::Int32(-2), Value::Double(1.0)]).expect("encodes");
        assert_eq!(d.fields, vec![0xff, 0xff, 0xff, 0xfe, 0x3f, 0xf0, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn malformed_packages_are_errors() {
        // Short packet: fewer bytes than a header.
        assert!(matches!(Request::decode(&[0, 3]), Err(RtdeError::Short { .. })));
        assert!(matches!(Reply::decode(&[]), Err(RtdeError::Short { .. })));
        // Wrong size field: larger, smaller than the header, or smaller than the bytes.
        assert!(matches!(Request::decode(&[0, 9, b'S']), Err(RtdeError::SizeMismatch { declared: 9, actual: 3 })));
        assert!(matches!(Request::decode(&[0, 2, b'S']), Err(RtdeError::SizeMismatch { .. })));
        assert!(matches!(Request::decode(&[0, 3, b'S', 0]), Err(RtdeError::SizeMismatch { .. })));
        // Unknown type.
        assert_eq!(Request::decode(&[0, 3, b'X']), Err(RtdeError::UnknownType(b'X')));
        // A payload too short for its fields.
        assert!(matches!(Request::decode(&[0, 4, b'V', 2]), Err(RtdeError::Short { .. })));
        assert!(matches!(Reply::decode(&[0, 7, b'v', 0, 0, 0, 5]), Err(RtdeError::Short { .. })));
        // Trailing bytes.
        assert!(matches!(Reply::decode(&[0, 5, b'S', 1, 1]), Err(RtdeError::Trailing { .. })));
        // Truncated recipe: an unknown (cut) type name and an empty list.
        let mut p = vec![0, 0, b'O', 1];
        p.extend_from_slice(b"DOUBLE,VECTOR6");
        p[1] = p.len() as u8;
        assert_eq!(Reply::decode(&p), Err(RtdeError::UnknownFieldType("VECTOR6".into())));
        assert!(matches!(Reply::decode(&[0, 4, b'I', 1]), Err(RtdeError::EmptyRecipe(_))));
        // A data package shorter or longer than its recipe.
        let r = Recipe { id: 1, types: vec![FieldType::Vector6d, FieldType::Int32] };
        let short = DataPackage { recipe_id: 1, fields: vec![0; 50] };
        assert!(matches!(r.decode(&short), Err(RtdeError::Short { what: "INT32", .. })));
        let long = DataPackage { recipe_id: 1, fields: vec![0; 53] };
        assert!(matches!(r.decode(&long), Err(RtdeError::Trailing { extra: 1, .. })));
        assert!(matches!(
            r.decode(&DataPackage { recipe_id: 2, fields: vec![0; 52] }),
            Err(RtdeError::RecipeId { .. })
        ));
        // Oversize text: a length byte past the end, and text too long to encode.
        assert!(matches!(Reply::decode(&[0, 6, b'M', 200, b'a', b'b']), Err(RtdeError::Short { .. })));
        let long_text = TextMessage { message: "x".repeat(256), source: String::new(), level: 3 };
        assert!(matches!(Request::Text(long_text).encode(), Err(RtdeError::TooLong { len: 256, .. })));
        let huge = Request::SetupInputs { names: vec!["n".repeat(70_000)] };
        assert!(matches!(huge.encode(), Err(RtdeError::TooLong { what: "package", .. })));
        // Not UTF-8.
        assert!(matches!(Request::decode(&[0, 4, b'I', 0xff]), Err(RtdeError::NotText { .. })));
        // Wrong values for a recipe.
        assert!(matches!(r.encode(&[Value::Int32(1)]), Err(RtdeError::FieldCount { .. })));
        assert!(matches!(r.encode(&[Value::Int32(1), Value::Int32(1)]), Err(RtdeError::ValueType { index: 0, .. })));
    }

    #[test]
    fn streams_are_framed_by_the_size_field() {
        let mut bytes = Request::Start.encode().expect("encodes");
        bytes.extend(Request::ProtocolVersion(2).encode().expect("encodes"));
        let mut s = bytes.as_slice();
        assert_eq!(Request::decode(&read_package(&mut s).expect("first")).expect("ok"), Request::Start);
        assert_eq!(Request::decode(&read_package(&mut s).expect("second")).expect("ok"), Request::ProtocolVersion(2));
        assert!(matches!(read_package(&mut s), Err(ReadError::Io(_))));
        let mut bad: &[u8] = &[0, 1, b'S'];
        assert!(matches!(read_package(&mut bad), Err(ReadError::Rtde(RtdeError::SizeMismatch { .. }))));
        let mut bad: &[u8] = &[0, 9, b'Z', 0, 0, 0, 0, 0, 0];
        assert!(matches!(read_package(&mut bad), Err(ReadError::Rtde(RtdeError::UnknownType(b'Z')))));
    }

    /// The stable stand-in for `cargo fuzz`: random and mutated packages through every
    /// decoder; `exercise` panics on any round-trip mismatch, and the decoders must never
    /// panic on their own.
    #[test]
    fn random_and_mutated_bytes_never_panic() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
        let mut seeds: Vec<Vec<u8>> = all_requests().iter().map(|p| p.encode().expect("encodes")).collect();
        seeds.extend(all_replies().iter().map(|p| p.encode().expect("encodes")));
        let mut accepted = 0;
        for i in 0..200_000 {
            let mut bytes = if i % 4 == 0 {
                let n = rng.random_range(0..64);
                (0..n).map(|_| rng.random()).collect()
            } else {
                seeds[rng.random_range(0..seeds.len())].clone()
            };
            for _ in 0..rng.random_range(1..4) {
                match rng.random_range(0..5) {
                    0 if !bytes.is_empty() => {
                        let j = rng.random_range(0..bytes.len());
                        bytes[j] = rng.random();
                    }
                    1 if !bytes.is_empty() => {
                        bytes.truncate(rng.random_range(0..bytes.len()));
                    }
                    2 => bytes.push(rng.random()),
                    3 if bytes.len() >= 2 => {
                        // Keep the size field consistent so decoding goes past the header.
                        let n = bytes.len() as u16;
                        bytes[..2].copy_from_slice(&n.to_be_bytes());
                    }
                    _ => {}
                }
            }
            accepted += exercise(&bytes);
        }
        assert!(accepted > 10_000, "mutations should still reach the payload decoders ({accepted})");
    }
}
