//! What the learner accepts from actors: every rollout sample is checked — header first,
//! then its place in the actor's sequence — before its payload is read; a refused sample
//! is counted under the one reason that refused it.

use common::config::{Protocol, Resolved};
use common::wire::{RolloutHeader, WIRE_VERSION};

/// Why a rollout sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RejectReason {
    /// The header's wire version is not [`WIRE_VERSION`].
    WireVersion,
    /// Observation or action size differ from the run's task.
    Sizes,
    /// The actor id is not part of the run.
    ActorId,
    /// Header length or payload length is not the actor's share.
    Length,
    /// The actor runs another config.
    ConfigHash,
    /// The episode statistics are non-finite or impossible.
    EpisodeStats,
    /// Collected with another policy version than the current one.
    Stale,
    /// The share's first transition index does not continue the actor's sequence.
    OutOfOrder,
    /// A second share from the same actor for the same update.
    Duplicate,
}

impl RejectReason {
    /// Every reason, in the order the checks run.
    pub const ALL: [RejectReason; 9] = [
        RejectReason::WireVersion,
        RejectReason::Sizes,
        RejectReason::ActorId,
        RejectReason::Length,
        RejectReason::ConfigHash,
        RejectReason::EpisodeStats,
        RejectReason::Stale,
        RejectReason::Duplicate,
        RejectReason::OutOfOrder,
    ];

    /// The reason's name (its `metrics.csv` column is `rejected/<name>`).
    pub fn name(self) -> &'static str {
        match self {
            RejectReason::WireVersion => "wire_version",
            RejectReason::Sizes => "sizes",
            RejectReason::ActorId => "actor_id",
            RejectReason::Length => "length",
            RejectReason::ConfigHash => "config_hash",
            RejectReason::EpisodeStats => "episode_stats",
            RejectReason::Stale => "stale",
            RejectReason::OutOfOrder => "out_of_order",
            RejectReason::Duplicate => "duplicate",
        }
    }
}

/// A refused sample: the reason and what was wrong, with the value and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejected {
    /// The counter it goes to.
    pub reason: RejectReason,
    /// For the log.
    pub message: String,
}

fn reject(reason: RejectReason, message: String) -> Rejected {
    Rejected { reason, message }
}

/// Counters of refused samples, one per [`RejectReason`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct Rejections {
    /// [`RejectReason::WireVersion`].
    pub wire_version: u64,
    /// [`RejectReason::Sizes`].
    pub sizes: u64,
    /// [`RejectReason::ActorId`].
    pub actor_id: u64,
    /// [`RejectReason::Length`].
    pub length: u64,
    /// [`RejectReason::ConfigHash`].
    pub config_hash: u64,
    /// [`RejectReason::EpisodeStats`].
    pub episode_stats: u64,
    /// [`RejectReason::Stale`].
    pub stale: u64,
    /// [`RejectReason::OutOfOrder`].
    pub out_of_order: u64,
    /// [`RejectReason::Duplicate`].
    pub duplicate: u64,
}

impl Rejections {
    /// The counter of `reason`.
    pub fn get(&self, reason: RejectReason) -> u64 {
        match reason {
            RejectReason::WireVersion => self.wire_version,
            RejectReason::Sizes => self.sizes,
            RejectReason::ActorId => self.actor_id,
            RejectReason::Length => self.length,
            RejectReason::ConfigHash => self.config_hash,
            RejectReason::EpisodeStats => self.episode_stats,
            RejectReason::Stale => self.stale,
            RejectReason::OutOfOrder => self.out_of_order,
            RejectReason::Duplicate => self.duplicate,
        }
    }

    /// Counts one refusal.
    pub fn count(&mut self, reason: RejectReason) {
        let c = match reason {
            RejectReason::WireVersion => &mut self.wire_version,
            RejectReason::Sizes => &mut self.sizes,
            RejectReason::ActorId => &mut self.actor_id,
            RejectReason::Length => &mut self.length,
            RejectReason::ConfigHash => &mut self.config_hash,
            RejectReason::EpisodeStats => &mut self.episode_stats,
            RejectReason::Stale => &mut self.stale,
            RejectReason::OutOfOrder => &mut self.out_of_order,
            RejectReason::Duplicate => &mut self.duplicate,
        };
        *c += 1;
    }

    /// All refusals.
    pub fn total(&self) -> u64 {
        RejectReason::ALL.iter().map(|&r| self.get(r)).sum()
    }
}

/// Checks a header against the run before anything else is read: layout, sizes, actor id,
/// length, config and episode statistics.
pub fn check_header(h: &RolloutHeader, payload_len: usize, r: &Resolved) -> Result<(), Rejected> {
    use RejectReason as R;
    if h.wire_version != WIRE_VERSION {
        return Err(reject(R::WireVersion, format!("wire version {} (expected {WIRE_VERSION})", h.wire_version)));
    }
    if h.obs_dim as usize != r.obs_dim || h.act_dim as usize != r.act_dim {
        return Err(reject(
            R::Sizes,
            format!(
                "observation/action sizes {} / {} (this run's task {} has {} / {})",
                h.obs_dim,
                h.act_dim,
                r.config.task.name(),
                r.obs_dim,
                r.act_dim
            ),
        ));
    }
    let actor = h.actor_id as usize;
    if actor >= r.config.actors {
        return Err(reject(R::ActorId, format!("actor id {actor} (allowed 0..{})", r.config.actors)));
    }
    let share = r.share(actor);
    if h.len as usize != share || payload_len != share {
        return Err(reject(R::Length, format!("length {} / payload {payload_len} (expected {share})", h.len)));
    }
    if h.config_hash != r.config_hash {
        return Err(reject(
            R::ConfigHash,
            format!(
                "config hash {:016x} (expected {:016x}: the actor runs another config — task, δt or hyper-parameters differ)",
                h.config_hash, r.config_hash
            ),
        ));
    }
    check_episode_stats(h, r).map_err(|m| reject(R::EpisodeStats, m))
}

/// The share's episode statistics are possible: at most one episode ends per transition
/// (plus the one that ends in a discarded surplus), the return sum is finite, each episode
/// lasted 1..=the episode length in physics steps, and a surplus exists only under
/// `protocol = "paper"`, shorter than an episode, k physics steps per transition at most.
fn check_episode_stats(h: &RolloutHeader, r: &Resolved) -> Result<(), String> {
    let (dt, dp) = (h.discarded_transitions, h.discarded_physics_steps);
    let max_len = r.episode_physics_steps as u64;
    match r.config.protocol {
        Protocol::ExactBatch if dt != 0 || dp != 0 => {
            return Err(format!(
                "discarded_transitions {dt} / discarded_physics_steps {dp} under protocol exact-batch (must be 0)"
            ));
        }
        Protocol::Paper if dt >= max_len || dp < dt || dp > dt.saturating_mul(r.action_repeat as u64) => {
            return Err(format!(
                "discarded_transitions {dt} / discarded_physics_steps {dp} (allowed: fewer than {max_len} transitions, 1..={} physics steps each)",
                r.action_repeat
            ));
        }
        _ => {}
    }
    let episodes = u64::from(h.episodes);
    let most = u64::from(h.len) + u64::from(dt > 0);
    if episodes > most {
        return Err(format!("episodes {episodes} in a share of {} transitions (allowed 0..={most})", h.len));
    }
    if !h.episode_return_sum.is_finite() {
        return Err(format!("episode_return_sum {} (must be finite)", h.episode_return_sum));
    }
    if episodes == 0 && h.episode_return_sum != 0.0 {
        return Err(format!("episode_return_sum {} with no episode ended (must be 0)", h.episode_return_sum));
    }
    let (lo, hi) = (episodes, episodes.saturating_mul(max_len));
    if h.episode_length_sum < lo || h.episode_length_sum > hi {
        return Err(format!(
            "episode_length_sum {} for {episodes} episodes (allowed {lo}..={hi}: 1..={max_len} physics steps each)",
            h.episode_length_sum
        ));
    }
    Ok(())
}

/// Where each actor's transition sequence stands, for the order check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sequences {
    /// Next expected transition index per actor.
    pub next_index: Vec<u64>,
    /// Incarnation of each actor's last accepted share (None: none accepted by this process).
    pub incarnation: Vec<Option<u64>>,
}

impl Sequences {
    /// Sequences of a run with `next_index` expected next per actor (zeros for a new run;
    /// a resumed run's checkpoint), no incarnation seen yet.
    pub fn new(next_index: Vec<u64>) -> Self {
        let n = next_index.len();
        Sequences { next_index, incarnation: vec![None; n] }
    }

    /// Decides on a share whose header passed [`check_header`], for the update collected with
    /// `version`; `has_share` says whether this update already holds one from the actor.
    /// Nothing changes unless it is accepted: a refused sample cannot disturb the order
    /// check of the real actor's next share.
    pub fn accept(
        &mut self,
        h: &RolloutHeader,
        first_index: Option<u64>,
        version: u64,
        has_share: bool,
    ) -> Result<(), Rejected> {
        use RejectReason as R;
        let a = h.actor_id as usize;
        if h.policy_version != version {
            return Err(reject(
                R::Stale,
                format!("actor {a}: policy version {} (current {version})", h.policy_version),
            ));
        }
        if has_share {
            return Err(reject(R::Duplicate, format!("actor {a}: a second share for policy version {version}")));
        }
        let expected = match self.incarnation[a] {
            Some(known) if known == h.incarnation => self.next_index[a],
            // A restarted actor process under this id: its transitions count from 0.
            Some(_) => 0,
            // The first share this learner process sees from the actor: it continues the
            // count (a resumed actor replayed its shares) or starts one (a fresh actor).
            None if first_index == Some(0) => 0,
            None => self.next_index[a],
        };
        if first_index != Some(expected) {
            return Err(reject(
                R::OutOfOrder,
                format!(
                    "actor {a} (incarnation {:016x}): share starts at transition {} (expected {expected})",
                    h.incarnation,
                    first_index.map_or("none".to_owned(), |i| i.to_string())
                ),
            ));
        }
        if self.incarnation[a].is_some_and(|k| k != h.incarnation) {
            tracing::info!("actor {a} rejoined (new incarnation {:016x})", h.incarnation);
        }
        self.incarnation[a] = Some(h.incarnation);
        self.next_index[a] = expected + u64::from(h.len);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::RunConfig;

    fn resolved() -> Resolved {
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/reacher.toml"));
        let cfg = RunConfig::load(path, &Default::default()).expect("configs/reacher.toml loads");
        cfg.resolve().expect("config resolves")
    }

    fn good(r: &Resolved) -> RolloutHeader {
        RolloutHeader {
            config_hash: r.config_hash,
            policy_version: 3,
            len: r.share(1) as u32,
            obs_dim: r.obs_dim as u32,
            act_dim: r.act_dim as u32,
            actor_id: 1,
            episodes: 2,
            episode_return_sum: -12.5,
            episode_length_sum: 2 * r.episode_physics_steps as u64,
            incarnation: 0xaa,
            ..RolloutHeader::default()
        }
    }

    #[test]
    fn each_header_defect_is_refused_under_its_own_reason() {
        let r = resolved();
        let g = good(&r);
        let n = g.len as usize;
        assert_eq!(check_header(&g, n, &r), Ok(()));
        let cases: Vec<(RolloutHeader, usize, RejectReason, &str)> = vec![
            (RolloutHeader { wire_version: 99, ..g }, n, RejectReason::WireVersion, "wire version 99"),
            (RolloutHeader { obs_dim: 3, ..g }, n, RejectReason::Sizes, "sizes 3 /"),
            (RolloutHeader { act_dim: 1, ..g }, n, RejectReason::Sizes, "/ 1"),
            (RolloutHeader { actor_id: 7, ..g }, n, RejectReason::ActorId, "actor id 7"),
            (RolloutHeader { len: g.len + 1, ..g }, n + 1, RejectReason::Length, "expected"),
            (g, n - 1, RejectReason::Length, "payload"),
            (RolloutHeader { config_hash: g.config_hash ^ 1, ..g }, n, RejectReason::ConfigHash, "config hash"),
            (RolloutHeader { episode_return_sum: f64::NAN, ..g }, n, RejectReason::EpisodeStats, "NaN"),
            (RolloutHeader { episode_return_sum: f64::INFINITY, ..g }, n, RejectReason::EpisodeStats, "inf"),
            (RolloutHeader { episodes: g.len + 1, ..g }, n, RejectReason::EpisodeStats, "episodes"),
            (RolloutHeader { episodes: u32::MAX, ..g }, n, RejectReason::EpisodeStats, "episodes 4294967295"),
            (RolloutHeader { episode_length_sum: 1, ..g }, n, RejectReason::EpisodeStats, "episode_length_sum 1"),
            (
                RolloutHeader { episode_length_sum: 2 * r.episode_physics_steps as u64 + 1, ..g },
                n,
                RejectReason::EpisodeStats,
                "episode_length_sum",
            ),
            (
                RolloutHeader { episodes: 0, episode_length_sum: 0, ..g },
                n,
                RejectReason::EpisodeStats,
                "no episode ended",
            ),
            (
                RolloutHeader { discarded_transitions: 3, discarded_physics_steps: 12, ..g },
                n,
                RejectReason::EpisodeStats,
                "exact-batch",
            ),
        ];
        for (h, len, reason, says) in cases {
            let e = check_header(&h, len, &r).expect_err(says);
            assert_eq!(e.reason, reason, "{}", e.message);
            assert!(e.message.contains(says), "{:?} should say {says:?}", e.message);
        }
        // No episode ended: zero sums are fine.
        let none = RolloutHeader { episodes: 0, episode_return_sum: 0.0, episode_length_sum: 0, ..g };
        assert_eq!(check_header(&none, n, &r), Ok(()));
    }

    #[test]
    fn paper_protocol_surplus_must_be_possible() {
        let mut o = common::config::Overrides::default();
        o.set_raw("protocol=\"paper\"").expect("override");
        o.set_raw("actors=1").expect("override");
        let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/reacher.toml"));
        let r = RunConfig::load(path, &o).expect("loads").resolve().expect("resolves");
        let k = r.action_repeat as u64;
        let g = RolloutHeader { actor_id: 0, len: r.share(0) as u32, ..good(&r) };
        let n = g.len as usize;
        let ok = RolloutHeader { discarded_transitions: 10, discarded_physics_steps: 10 * k, ..g };
        assert_eq!(check_header(&ok, n, &r), Ok(()));
        // The episode that ended in the surplus counts: one more than the share's rows.
        let every = RolloutHeader { episodes: g.len + 1, episode_length_sum: u64::from(g.len + 1), ..ok };
        assert_eq!(check_header(&every, n, &r), Ok(()));
        let bad = [
            RolloutHeader { episodes: g.len + 2, episode_length_sum: u64::from(g.len + 2), ..ok },
            RolloutHeader { discarded_physics_steps: 10 * k + 1, ..ok },
            RolloutHeader { discarded_physics_steps: 9, ..ok },
            RolloutHeader {
                discarded_transitions: r.episode_physics_steps as u64,
                discarded_physics_steps: r.episode_physics_steps as u64,
                ..ok
            },
        ];
        for h in bad {
            let e = check_header(&h, n, &r).expect_err("impossible surplus");
            assert_eq!(e.reason, RejectReason::EpisodeStats, "{}", e.message);
        }
    }

    #[test]
    fn order_checks_refuse_stale_duplicate_and_gapped_shares_without_changing_state() {
        let r = resolved();
        let g = good(&r);
        let share = u64::from(g.len);
        let mut s = Sequences::new(vec![0, 0]);
        let before = s.clone();
        let e = s.accept(&RolloutHeader { policy_version: 2, ..g }, Some(0), 3, false).expect_err("stale");
        assert_eq!(e.reason, RejectReason::Stale);
        let e = s.accept(&g, Some(5), 3, false).expect_err("gap");
        assert_eq!(e.reason, RejectReason::OutOfOrder);
        let e = s.accept(&RolloutHeader { incarnation: 0xbb, ..g }, Some(5), 3, false).expect_err("rogue");
        assert_eq!(e.reason, RejectReason::OutOfOrder);
        let e = s.accept(&g, Some(0), 3, true).expect_err("duplicate");
        assert_eq!(e.reason, RejectReason::Duplicate);
        assert_eq!(s, before, "refused samples leave the sequences alone");
        s.accept(&g, Some(0), 3, false).expect("a fresh actor starts at 0");
        assert_eq!(s.next_index[1], share);
        // The same incarnation must continue; a repeat of its first share is out of order.
        let e = s.accept(&RolloutHeader { policy_version: 4, ..g }, Some(0), 4, false).expect_err("repeat");
        assert_eq!(e.reason, RejectReason::OutOfOrder);
        // A rogue incarnation claiming to continue does not reset the real one's count.
        let e = s.accept(&RolloutHeader { policy_version: 4, incarnation: 0xbb, ..g }, Some(7), 4, false);
        assert_eq!(e.map_err(|e| e.reason), Err(RejectReason::OutOfOrder));
        s.accept(&RolloutHeader { policy_version: 4, ..g }, Some(share), 4, false).expect("continues");
        // A restarted actor (new incarnation) starts again at 0.
        s.accept(&RolloutHeader { policy_version: 5, incarnation: 0xcc, ..g }, Some(0), 5, false).expect("rejoins");
        assert_eq!((s.next_index[1], s.incarnation[1]), (share, Some(0xcc)));
        // A resumed learner: the actor replayed its shares and continues its count.
        let mut resumed = Sequences::new(vec![0, 7 * share]);
        let e = resumed.accept(&g, Some(6 * share), 3, false).expect_err("gap after resume");
        assert_eq!(e.reason, RejectReason::OutOfOrder);
        resumed.accept(&g, Some(7 * share), 3, false).expect("continues after resume");
    }

    #[test]
    fn counters_keep_reasons_apart() {
        let mut c = Rejections::default();
        for (i, &reason) in RejectReason::ALL.iter().enumerate() {
            for _ in 0..=i {
                c.count(reason);
            }
        }
        for (i, &reason) in RejectReason::ALL.iter().enumerate() {
            assert_eq!(c.get(reason), i as u64 + 1, "{}", reason.name());
        }
        assert_eq!(c.total(), (1..=9).sum::<u64>());
    }
}
