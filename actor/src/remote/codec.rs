//! The bytes of every message between a remote actor and the bridge: `common::wire`'s
//! `RolloutHeader`, `Transition` and `WeightsHeader` field by field in little-endian order
//! (the same fields as in shared memory, so the learner reads what the actor wrote), each
//! message behind a four-byte tag. Decoding is bounds-checked: any byte string gives a
//! message or a [`CodecError`], never a panic.

use common::policy::MAX_ACT;
use common::wire::{MAX_OBS, RolloutHeader, Transition, WeightsHeader};

/// Bytes of one encoded [`Transition`] (its shared-memory size: every field, no padding).
pub const TRANSITION_BYTES: usize = 168;
/// Bytes of one encoded [`RolloutHeader`] (its fields; the in-memory struct has no padding either).
pub const ROLLOUT_HEADER_BYTES: usize = 152;
/// Bytes of one encoded [`WeightsHeader`].
pub const WEIGHTS_HEADER_BYTES: usize = 40;

const TAG_JOIN: &[u8; 4] = b"DTJ1";
const TAG_JOINED: &[u8; 4] = b"DTK1";
const TAG_WEIGHTS_QUERY: &[u8; 4] = b"DTQ1";
const TAG_WEIGHTS: &[u8; 4] = b"DTW1";
const TAG_SHARE: &[u8; 4] = b"DTS1";
const TAG_ACK: &[u8; 4] = b"DTA1";

/// A message that could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    /// The message does not start with the expected tag.
    #[error("not a {expected} message (tag {found:?})")]
    Tag {
        /// What was expected.
        expected: &'static str,
        /// The first bytes found.
        found: Vec<u8>,
    },
    /// The message ended early.
    #[error("message cut short: needed {needed} more bytes at offset {at}, {len} in all")]
    Short {
        /// Where reading stopped.
        at: usize,
        /// Bytes still needed.
        needed: usize,
        /// The message's length.
        len: usize,
    },
    /// Bytes follow the end of the message.
    #[error("{0} bytes after the end of the message")]
    Trailing(usize),
    /// A length field does not fit the message.
    #[error("{what} length {value} does not fit the message")]
    Length {
        /// Which length.
        what: &'static str,
        /// Its value.
        value: u64,
    },
    /// A text field is not UTF-8.
    #[error("{0} is not UTF-8")]
    Text(&'static str),
}

/// Appends little-endian fields.
#[derive(Default)]
struct Writer(Vec<u8>);

impl Writer {
    fn tagged(tag: &[u8; 4], capacity: usize) -> Writer {
        let mut v = Vec::with_capacity(capacity + 4);
        v.extend_from_slice(tag);
        Writer(v)
    }
    fn u8(&mut self, x: u8) {
        self.0.push(x);
    }
    fn u32(&mut self, x: u32) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn u64(&mut self, x: u64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn f32s(&mut self, xs: &[f32]) {
        for x in xs {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
    fn f64(&mut self, x: f64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn bytes(&mut self, b: &[u8]) {
        self.u64(b.len() as u64);
        self.0.extend_from_slice(b);
    }
}

/// Reads little-endian fields, bounds-checked.
struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn tagged(buf: &'a [u8], tag: &[u8; 4], expected: &'static str) -> Result<Reader<'a>, CodecError> {
        if buf.get(..4) != Some(tag.as_slice()) {
            return Err(CodecError::Tag { expected, found: buf.iter().take(4).copied().collect() });
        }
        Ok(Reader { buf, at: 4 })
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], CodecError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.buf.len()).ok_or(CodecError::Short {
            at: self.at,
            needed: n,
            len: self.buf.len(),
        })?;
        let s = &self.buf[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn array<const N: usize>(&mut self) -> Result<[u8; N], CodecError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, CodecError> {
        Ok(self.array::<1>()?[0])
    }
    fn u32(&mut self) -> Result<u32, CodecError> {
        Ok(u32::from_le_bytes(self.array()?))
    }
    fn u64(&mut self) -> Result<u64, CodecError> {
        Ok(u64::from_le_bytes(self.array()?))
    }
    fn f32(&mut self) -> Result<f32, CodecError> {
        Ok(f32::from_le_bytes(self.array()?))
    }
    fn f64(&mut self) -> Result<f64, CodecError> {
        Ok(f64::from_le_bytes(self.array()?))
    }
    fn f32_into(&mut self, out: &mut [f32]) -> Result<(), CodecError> {
        for x in out {
            *x = self.f32()?;
        }
        Ok(())
    }
    fn bytes(&mut self, what: &'static str) -> Result<&'a [u8], CodecError> {
        let n = self.u64()?;
        match usize::try_from(n) {
            Ok(k) if k <= self.rest() => self.take(k),
            _ => Err(CodecError::Length { what, value: n }),
        }
    }
    fn rest(&self) -> usize {
        self.buf.len() - self.at
    }
    fn end(&self) -> Result<(), CodecError> {
        match self.rest() {
            0 => Ok(()),
            n => Err(CodecError::Trailing(n)),
        }
    }
}

fn put_transition(w: &mut Writer, t: &Transition) {
    w.f32s(&t.obs);
    w.f32s(&t.action);
    w.f32s(&[t.log_prob, t.reward]);
    w.u32(t.flags);
    w.u32(t.physics_steps);
    w.u64(t.index);
    w.f32s(&t.final_obs);
}

fn get_transition(r: &mut Reader<'_>) -> Result<Transition, CodecError> {
    let mut t = Transition::default();
    r.f32_into(&mut t.obs)?;
    r.f32_into(&mut t.action)?;
    t.log_prob = r.f32()?;
    t.reward = r.f32()?;
    t.flags = r.u32()?;
    t.physics_steps = r.u32()?;
    t.index = r.u64()?;
    r.f32_into(&mut t.final_obs)?;
    Ok(t)
}

fn put_rollout_header(w: &mut Writer, h: &RolloutHeader) {
    w.u32(h.wire_version);
    w.u32(h.actor_id);
    w.u64(h.config_hash);
    w.u64(h.policy_version);
    w.u32(h.len);
    w.u32(h.obs_dim);
    w.u32(h.act_dim);
    w.u32(h.episodes);
    w.f64(h.episode_return_sum);
    w.u64(h.episode_length_sum);
    w.f32s(&h.bootstrap_obs);
    w.u64(h.incarnation);
    w.u64(h.nonfinite_resets);
    w.u64(h.discarded_transitions);
    w.u64(h.discarded_physics_steps);
}

fn get_rollout_header(r: &mut Reader<'_>) -> Result<RolloutHeader, CodecError> {
    let mut h = RolloutHeader {
        wire_version: r.u32()?,
        actor_id: r.u32()?,
        config_hash: r.u64()?,
        policy_version: r.u64()?,
        len: r.u32()?,
        obs_dim: r.u32()?,
        act_dim: r.u32()?,
        episodes: r.u32()?,
        episode_return_sum: r.f64()?,
        episode_length_sum: r.u64()?,
        ..RolloutHeader::default()
    };
    r.f32_into(&mut h.bootstrap_obs)?;
    h.incarnation = r.u64()?;
    h.nonfinite_resets = r.u64()?;
    h.discarded_transitions = r.u64()?;
    h.discarded_physics_steps = r.u64()?;
    Ok(h)
}

fn put_weights_header(w: &mut Writer, h: &WeightsHeader) {
    w.u32(h.wire_version);
    w.u32(h.flags);
    w.u64(h.config_hash);
    w.u64(h.version);
    w.u32(h.task);
    w.u32(h.obs_dim);
    w.u32(h.act_dim);
    w.u32(h.reserved);
}

fn get_weights_header(r: &mut Reader<'_>) -> Result<WeightsHeader, CodecError> {
    Ok(WeightsHeader {
        wire_version: r.u32()?,
        flags: r.u32()?,
        config_hash: r.u64()?,
        version: r.u64()?,
        task: r.u32()?,
        obs_dim: r.u32()?,
        act_dim: r.u32()?,
        reserved: r.u32()?,
    })
}

/// A remote actor asks to join: who it is and what wire it speaks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Join {
    /// `common::wire::WIRE_VERSION` of the actor's build.
    pub wire_version: u32,
    /// The actor id it wants to be.
    pub actor_id: u32,
}

impl Join {
    /// The message's bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::tagged(TAG_JOIN, 8);
        w.u32(self.wire_version);
        w.u32(self.actor_id);
        w.0
    }
    /// Reads a join request.
    pub fn decode(b: &[u8]) -> Result<Join, CodecError> {
        let mut r = Reader::tagged(b, TAG_JOIN, "join")?;
        let j = Join { wire_version: r.u32()?, actor_id: r.u32()? };
        r.end()?;
        Ok(j)
    }
}

/// The bridge's answer to a join: the run's config and where the actor starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Joined {
    /// The bridge process's session (every later message names it).
    pub session: u64,
    /// The run's config hash (the actor checks it resolves the same).
    pub config_hash: u64,
    /// Replay the shares of versions 1..=this from `weights_log` first (a resumed run).
    pub replay_until: u64,
    /// Wait for weights newer than this (the newest version the actor's id already
    /// delivered through this bridge, so a restarted actor never sends a share twice).
    pub after_version: u64,
    /// The run folder's `config.toml`.
    pub config_toml: String,
    /// The run's `weights.log` when `replay_until` > 0 (empty otherwise).
    pub weights_log: Vec<u8>,
}

impl Joined {
    /// The message's bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::tagged(TAG_JOINED, 48 + self.config_toml.len() + self.weights_log.len());
        w.u64(self.session);
        w.u64(self.config_hash);
        w.u64(self.replay_until);
        w.u64(self.after_version);
        w.bytes(self.config_toml.as_bytes());
        w.bytes(&self.weights_log);
        w.0
    }
    /// Reads a join answer.
    pub fn decode(b: &[u8]) -> Result<Joined, CodecError> {
        let mut r = Reader::tagged(b, TAG_JOINED, "joined")?;
        let (session, config_hash, replay_until, after_version) = (r.u64()?, r.u64()?, r.u64()?, r.u64()?);
        let config_toml = std::str::from_utf8(r.bytes("config")?).map_err(|_| CodecError::Text("config"))?.to_owned();
        let weights_log = r.bytes("weights log")?.to_vec();
        r.end()?;
        Ok(Joined { session, config_hash, replay_until, after_version, config_toml, weights_log })
    }
}

/// A remote actor asks for weights newer than `after`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightsQuery {
    /// The bridge session it joined.
    pub session: u64,
    /// The actor id.
    pub actor_id: u32,
    /// The version it has.
    pub after: u64,
}

impl WeightsQuery {
    /// The message's bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::tagged(TAG_WEIGHTS_QUERY, 20);
        w.u64(self.session);
        w.u32(self.actor_id);
        w.u64(self.after);
        w.0
    }
    /// Reads a weights query.
    pub fn decode(b: &[u8]) -> Result<WeightsQuery, CodecError> {
        let mut r = Reader::tagged(b, TAG_WEIGHTS_QUERY, "weights query")?;
        let q = WeightsQuery { session: r.u64()?, actor_id: r.u32()?, after: r.u64()? };
        r.end()?;
        Ok(q)
    }
}

/// A weights broadcast as the learner published it.
pub fn encode_weights(session: u64, h: &WeightsHeader, weights: &[f32]) -> Vec<u8> {
    let mut w = Writer::tagged(TAG_WEIGHTS, 16 + WEIGHTS_HEADER_BYTES + 4 * weights.len());
    w.u64(session);
    put_weights_header(&mut w, h);
    w.u64(weights.len() as u64);
    w.f32s(weights);
    w.0
}

/// Reads a weights broadcast: the bridge session, the header and the flat weights.
pub fn decode_weights(b: &[u8]) -> Result<(u64, WeightsHeader, Vec<f32>), CodecError> {
    let mut r = Reader::tagged(b, TAG_WEIGHTS, "weights")?;
    let session = r.u64()?;
    let h = get_weights_header(&mut r)?;
    let n = r.u64()?;
    if n.checked_mul(4) != Some(r.rest() as u64) {
        return Err(CodecError::Length { what: "weights", value: n });
    }
    let mut weights = vec![0f32; n as usize];
    r.f32_into(&mut weights)?;
    Ok((session, h, weights))
}

/// One share: the bridge session, the header and every transition, as the actor wrote them.
pub fn encode_share(session: u64, h: &RolloutHeader, transitions: &[Transition]) -> Vec<u8> {
    let mut w = Writer::tagged(TAG_SHARE, 16 + ROLLOUT_HEADER_BYTES + TRANSITION_BYTES * transitions.len());
    w.u64(session);
    put_rollout_header(&mut w, h);
    w.u64(transitions.len() as u64);
    for t in transitions {
        put_transition(&mut w, t);
    }
    w.0
}

/// A decoded share's envelope; its transitions are read with [`ShareView::transitions`]
/// straight into their destination (the bridge's loaned sample).
#[derive(Debug)]
pub struct ShareView<'a> {
    /// The bridge session the actor joined.
    pub session: u64,
    /// The share's header.
    pub header: RolloutHeader,
    /// Number of transitions.
    pub len: usize,
    body: &'a [u8],
}

impl<'a> ShareView<'a> {
    /// Reads a share's envelope and checks that the body holds exactly `len` transitions.
    pub fn decode(b: &'a [u8]) -> Result<ShareView<'a>, CodecError> {
        let mut r = Reader::tagged(b, TAG_SHARE, "share")?;
        let session = r.u64()?;
        let header = get_rollout_header(&mut r)?;
        let n = r.u64()?;
        if n.checked_mul(TRANSITION_BYTES as u64) != Some(r.rest() as u64) {
            return Err(CodecError::Length { what: "transitions", value: n });
        }
        Ok(ShareView { session, header, len: n as usize, body: &b[r.at..] })
    }

    /// The transitions in order.
    pub fn transitions(&self) -> impl Iterator<Item = Transition> + 'a {
        let body = self.body;
        body.chunks_exact(TRANSITION_BYTES).map(|c| {
            let mut r = Reader { buf: c, at: 0 };
            get_transition(&mut r).expect("a chunk holds exactly one transition")
        })
    }
}

/// The bridge's answer to a share.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ack {
    /// Put into the learner's shared memory.
    Forwarded,
    /// This share was forwarded before (a retry after a lost answer): not sent again.
    AlreadyForwarded,
    /// The bridge is another session than the one the actor joined: join again.
    Rejoin,
    /// Refused, with why.
    Refused(String),
    /// (To a weights query) nothing newer than the version asked about yet: ask again.
    NoNewer,
}

impl Ack {
    /// The message's bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = Writer::tagged(TAG_ACK, 16);
        match self {
            Ack::Forwarded => w.u8(0),
            Ack::AlreadyForwarded => w.u8(1),
            Ack::Rejoin => w.u8(2),
            Ack::NoNewer => w.u8(4),
            Ack::Refused(why) => {
                w.u8(3);
                w.bytes(why.as_bytes());
            }
        }
        w.0
    }
    /// Reads an answer.
    pub fn decode(b: &[u8]) -> Result<Ack, CodecError> {
        let mut r = Reader::tagged(b, TAG_ACK, "ack")?;
        let a = match r.u8()? {
            0 => Ack::Forwarded,
            1 => Ack::AlreadyForwarded,
            2 => Ack::Rejoin,
            4 => Ack::NoNewer,
            _ => Ack::Refused(String::from_utf8_lossy(r.bytes("reason")?).into_owned()),
        };
        r.end()?;
        Ok(a)
    }
}

const _: () = assert!(TRANSITION_BYTES == 4 * (2 * MAX_OBS + MAX_ACT + 4) + 8);
const _: () = assert!(ROLLOUT_HEADER_BYTES == std::mem::size_of::<RolloutHeader>());
const _: () = assert!(TRANSITION_BYTES == std::mem::size_of::<Transition>());
const _: () = assert!(WEIGHTS_HEADER_BYTES == std::mem::size_of::<WeightsHeader>());

#[cfg(test)]
mod tests {
    use super::*;

    fn transition(i: u64) -> Transition {
        let mut t = Transition { index: i, log_prob: -1.25, reward: 0.5 + i as f32, flags: 2, ..Transition::default() };
        for (k, x) in t.obs.iter_mut().enumerate() {
            *x = k as f32 * 0.1 - i as f32;
        }
        t.action = [0.1, -0.2, f32::MIN_POSITIVE, -0.0];
        t.final_obs[3] = f32::NAN;
        t.physics_steps = 8;
        t
    }

    fn header() -> RolloutHeader {
        RolloutHeader {
            actor_id: 3,
            config_hash: 0xfeed_beef_0123_4567,
            policy_version: 9,
            len: 3,
            obs_dim: 11,
            act_dim: 2,
            episodes: 1,
            episode_return_sum: -3.5,
            episode_length_sum: 1200,
            incarnation: 77,
            nonfinite_resets: 1,
            discarded_transitions: 4,
            discarded_physics_steps: 32,
            ..RolloutHeader::default()
        }
    }

    fn bits(t: &Transition) -> Vec<u32> {
        t.obs.iter().chain(&t.action).chain([&t.log_prob, &t.reward]).chain(&t.final_obs).map(|x| x.to_bits()).collect()
    }

    #[test]
    fn a_share_round_trips_bit_for_bit() {
        let ts: Vec<Transition> = (0..3).map(transition).collect();
        let bytes = encode_share(42, &header(), &ts);
        assert_eq!(bytes.len(), 4 + 8 + ROLLOUT_HEADER_BYTES + 8 + 3 * TRANSITION_BYTES);
        let v = ShareView::decode(&bytes).expect("decodes");
        assert_eq!((v.session, v.len), (42, 3));
        assert_eq!(v.header, header());
        let back: Vec<Transition> = v.transitions().collect();
        for (a, b) in ts.iter().zip(&back) {
            assert_eq!(bits(a), bits(b), "every float keeps its bits, NaN and -0 included");
            assert_eq!((a.flags, a.physics_steps, a.index), (b.flags, b.physics_steps, b.index));
        }
    }

    #[test]
    fn weights_and_control_messages_round_trip() {
        let h = WeightsHeader {
            wire_version: 2,
            flags: 1,
            config_hash: 5,
            version: 7,
            task: 1,
            obs_dim: 11,
            act_dim: 2,
            reserved: 0,
        };
        let w = vec![1.5f32, -0.0, 3.0];
        let (s, h2, w2) = decode_weights(&encode_weights(9, &h, &w)).expect("decodes");
        assert_eq!((s, h2, w2), (9, h, w));
        let j = Joined {
            session: 1,
            config_hash: 2,
            replay_until: 3,
            after_version: 4,
            config_toml: "task = \"reacher\"\n".into(),
            weights_log: vec![1, 2, 3],
        };
        assert_eq!(Joined::decode(&j.encode()), Ok(j));
        let q = WeightsQuery { session: 5, actor_id: 1, after: 8 };
        assert_eq!(WeightsQuery::decode(&q.encode()), Ok(q));
        assert_eq!(
            Join::decode(&Join { wire_version: 2, actor_id: 1 }.encode()),
            Ok(Join { wire_version: 2, actor_id: 1 })
        );
        for a in [Ack::Forwarded, Ack::AlreadyForwarded, Ack::Rejoin, Ack::NoNewer, Ack::Refused("why".into())] {
            assert_eq!(Ack::decode(&a.encode()), Ok(a));
        }
    }

    #[test]
    fn garbage_and_cut_messages_are_errors_not_panics() {
        let ts: Vec<Transition> = (0..2).map(transition).collect();
        let good = encode_share(1, &header(), &ts);
        for cut in 0..good.len() {
            assert!(ShareView::decode(&good[..cut]).is_err(), "a share cut at {cut} bytes is refused");
        }
        let mut longer = good.clone();
        longer.push(0);
        assert!(matches!(ShareView::decode(&longer), Err(CodecError::Length { .. })));
        // A length field claiming more transitions than the bytes hold.
        let mut lying = good.clone();
        let at = 4 + 8 + ROLLOUT_HEADER_BYTES;
        lying[at..at + 8].copy_from_slice(&u64::MAX.to_le_bytes());
        assert!(ShareView::decode(&lying).is_err());
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for n in 0..400 {
            let junk: Vec<u8> = (0..n)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    x as u8
                })
                .collect();
            let _ = (ShareView::decode(&junk), Joined::decode(&junk), decode_weights(&junk), Ack::decode(&junk));
            let mut tagged = b"DTK1".to_vec();
            tagged.extend_from_slice(&junk);
            let _ = Joined::decode(&tagged);
            let mut tagged = b"DTW1".to_vec();
            tagged.extend_from_slice(&junk);
            let _ = decode_weights(&tagged);
        }
        assert!(matches!(Join::decode(b"GET / HTTP/1.1"), Err(CodecError::Tag { .. })));
    }
}
