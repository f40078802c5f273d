use super::*;
use common::config::Overrides;

fn resolved(protocol: &str) -> Resolved {
    let mut o = Overrides::default();
    for kv in ["batch_size=200", "minibatch_size=50", "scheme=\"default\"", "actors=1"] {
        o.set_raw(kv).expect("valid override");
    }
    o.set_raw(&format!("protocol=\"{protocol}\"")).expect("valid override");
    RunConfig::from_toml_str(include_str!("../../../configs/reacher.toml"), "test", &o)
        .and_then(|c| c.resolve())
        .expect("valid config")
}

fn actor_parts(r: &Resolved) -> (Repeated<Box<dyn crate::env::Env>>, Sampler) {
    let env = env::make(r.config.task, 0.002, r.config.dynamics).expect("reacher");
    let stepper = Repeated::new(env, r.action_repeat, r.episode_physics_steps, ChaCha8Rng::seed_from_u64(3));
    let shape = PolicyShape { obs_dim: r.obs_dim, act_dim: r.act_dim };
    let weights: Vec<f32> = (0..shape.flat_len()).map(|i| ((i % 7) as f32 - 3.0) * 0.05).collect();
    let policy = FlatPolicy::new(shape, weights).expect("shape fits");
    (stepper, Sampler::new(policy, ChaCha8Rng::seed_from_u64(4)))
}

#[test]
fn an_actor_id_beyond_the_configs_actors_is_refused_before_any_port_opens() {
    let dir = std::env::temp_dir().join(format!("dtppo-actor-id-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch");
    std::fs::write(dir.join("config.toml"), include_str!("../../../configs/reacher.toml")).expect("config");
    let args = ActorArgs {
        run_dir: dir.clone(),
        run_id: format!("t-actor-id-{}", std::process::id()),
        actor_id: 99,
        learner_timeout: Duration::from_millis(1),
        replay_until: 0,
        exit_with_parent: false,
        malformed_copy: None,
    };
    let e = run(&args).expect_err("actor 99 of a 2-actor run");
    assert!(matches!(e, ActorError::ActorId { actor_id: 99, actors: 2 }), "{e}");
    assert!(!dir.join("sent").exists(), "nothing was recorded");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Collects one share of b = 200 transitions with fresh [`actor_parts`]: the stepper after it,
/// the share's header and the next transition index.
fn one_share(r: &Resolved) -> (Repeated<Box<dyn crate::env::Env>>, RolloutHeader, u64) {
    let (mut stepper, mut sampler) = actor_parts(r);
    let mut slots = vec![std::mem::MaybeUninit::<Transition>::uninit(); 200];
    let mut header = RolloutHeader::default();
    let mut next = 0u64;
    let stepping = Stepping { stepper: &mut stepper, sampler: &mut sampler, r, next_index: &mut next };
    stepping.collect_share(&mut header, slots.iter_mut());
    (stepper, header, next)
}

/// Under `protocol = "paper"` the share holds the first b transitions and the actor plays
/// the running episode to its end: checked against an independent stepper driven by the
/// same policy and noise for b + surplus agent steps.
#[test]
fn paper_share_plays_its_last_episode_out_and_discards_the_surplus() {
    let r = resolved("paper");
    // δt = 16 ms: an episode is 1200 / 8 = 150 transitions, so b = 200 ends inside the
    // second episode, whose last 100 transitions are the surplus.
    assert_eq!((r.hp.batch_size, r.action_repeat, r.episode_physics_steps), (200, 8, 1200));
    let (stepper, header, next) = one_share(&r);
    assert_eq!((header.discarded_transitions, header.discarded_physics_steps), (100, 800));
    assert_eq!((header.episodes, header.episode_length_sum), (2, 2400), "both episodes ended and count");
    assert_eq!(next, 200, "only kept transitions take indices");

    let (mut reference, mut ref_sampler) = actor_parts(&r);
    let (mut action, mut fin) = ([0f32; MAX_ACT], [0f32; MAX_OBS]);
    for i in 0..300 {
        if i == 200 {
            assert_eq!(&header.bootstrap_obs[..r.obs_dim], reference.obs(), "bootstrap = obs after row 200");
        }
        ref_sampler.sample(reference.obs(), &mut action);
        reference.step(&action[..r.act_dim], &mut fin);
    }
    assert_eq!(stepper.obs(), reference.obs(), "the next share starts the episode after the surplus");
    // A fresh Reacher episode starts at rest: the velocity terms of the observation are 0.
    assert_eq!((stepper.obs()[6], stepper.obs()[8]), (0.0, 0.0));
}

#[test]
fn exact_batch_share_discards_nothing_and_continues_the_episode() {
    let r = resolved("exact-batch");
    let (stepper, header, _) = one_share(&r);
    assert_eq!((header.discarded_transitions, header.discarded_physics_steps, header.episodes), (0, 0, 1));
    assert_eq!(&header.bootstrap_obs[..r.obs_dim], stepper.obs(), "the episode goes on from here");
    assert_ne!(stepper.obs()[6], 0.0, "mid-episode, the arm moves");
}
