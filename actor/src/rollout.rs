//! Action repeat and episode bookkeeping: turns an [`Env`] stepped at its physics step
//! into agent steps at the cycle time δt = k · physics step.

use rand_chacha::ChaCha8Rng;

use crate::env::Env;

/// One agent step: the action held for up to k physics steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentStep {
    /// Sum of the physics-step rewards.
    pub reward: f32,
    /// Physics steps actually taken (k, or fewer when the episode ended inside the repeat).
    pub physics_steps: u32,
    /// The episode ended in a terminal state.
    pub terminated: bool,
    /// The episode hit its time limit (and did not terminate).
    pub truncated: bool,
}

/// A finished episode's statistics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeEnd {
    /// Undiscounted return.
    pub episode_return: f64,
    /// Length in physics steps.
    pub physics_steps: u64,
}

/// An environment with action repeat k and a time limit in physics steps.
pub struct Repeated<E> {
    env: E,
    action_repeat: usize,
    max_physics_steps: usize,
    episode_physics_steps: usize,
    episode_return: f64,
    rng: ChaCha8Rng,
    obs: Vec<f32>,
    nonfinite_resets: u64,
}

impl<E: Env> Repeated<E> {
    /// Wraps `env`; the first episode starts immediately, drawn from `rng`.
    pub fn new(mut env: E, action_repeat: usize, max_physics_steps: usize, mut rng: ChaCha8Rng) -> Self {
        env.reset(&mut rng);
        let mut obs = vec![0.0; env.obs_dim()];
        env.observe(&mut obs);
        Repeated {
            env,
            action_repeat: action_repeat.max(1),
            max_physics_steps,
            episode_physics_steps: 0,
            episode_return: 0.0,
            rng,
            obs,
            nonfinite_resets: 0,
        }
    }

    /// The current observation (the one the next action is chosen from).
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// The wrapped environment.
    pub fn env(&self) -> &E {
        &self.env
    }

    /// Episodes reset because the environment produced a non-finite value.
    pub fn nonfinite_resets(&self) -> u64 {
        self.nonfinite_resets
    }

    /// Holds `action` for k physics steps (fewer if the episode ends first).
    ///
    /// When the step ends the episode, `final_obs` receives the last observation of that
    /// episode and a new episode is started: [`Repeated::obs`] is then its first
    /// observation. Returns the step and, when an episode ended, its statistics.
    pub fn step(&mut self, action: &[f32], final_obs: &mut [f32]) -> (AgentStep, Option<EpisodeEnd>) {
        self.env.set_action(action);
        let mut reward = 0f32;
        let mut taken = 0u32;
        let mut terminated = false;
        for _ in 0..self.action_repeat {
            let s = self.env.step();
            reward += s.reward;
            taken += 1;
            self.episode_physics_steps += 1;
            if s.terminated {
                terminated = true;
                break;
            }
            if self.episode_physics_steps >= self.max_physics_steps {
                break;
            }
        }
        let truncated = !terminated && self.episode_physics_steps >= self.max_physics_steps;
        self.env.observe(&mut self.obs);
        let faulty = !reward.is_finite() || self.obs.iter().any(|x| !x.is_finite());
        if faulty {
            // A buggy environment must not poison training: end the episode as terminal
            // with zero reward, count it and start a fresh one.
            self.nonfinite_resets += 1;
            self.obs.iter_mut().for_each(|x| *x = 0.0);
            reward = 0.0;
        }
        self.episode_return += f64::from(reward);
        let step = AgentStep {
            reward,
            physics_steps: taken,
            terminated: terminated || faulty,
            truncated: truncated && !faulty,
        };
        if step.terminated || step.truncated {
            final_obs[..self.obs.len()].copy_from_slice(&self.obs);
            let end =
                EpisodeEnd { episode_return: self.episode_return, physics_steps: self.episode_physics_steps as u64 };
            self.env.reset(&mut self.rng);
            self.env.observe(&mut self.obs);
            self.episode_physics_steps = 0;
            self.episode_return = 0.0;
            (step, Some(end))
        } else {
            (step, None)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{PhysicsStep, Spec};
    use rand::SeedableRng;

    /// A counter env: reward 1 per physics step, observation = steps taken, optional
    /// termination after `term_after` steps.
    struct Counter {
        steps: usize,
        term_after: Option<usize>,
    }

    impl Env for Counter {
        fn spec(&self) -> Spec {
            Spec { obs_dim: 1, act_dim: 1, physics_dt_s: 0.002 }
        }
        fn reset(&mut self, _rng: &mut ChaCha8Rng) {
            self.steps = 0;
        }
        fn set_action(&mut self, _action: &[f32]) {}
        fn step(&mut self) -> PhysicsStep {
            self.steps += 1;
            PhysicsStep { reward: 1.0, terminated: self.term_after == Some(self.steps) }
        }
        fn observe(&self, out: &mut [f32]) {
            out[0] = self.steps as f32;
        }
    }

    fn wrap(k: usize, limit: usize, term_after: Option<usize>) -> Repeated<Counter> {
        Repeated::new(Counter { steps: 0, term_after }, k, limit, ChaCha8Rng::seed_from_u64(0))
    }

    #[test]
    fn rewards_are_summed_over_the_repeat() {
        let mut r = wrap(8, 1200, None);
        let mut fin = [0f32; 1];
        let (s, end) = r.step(&[0.0], &mut fin);
        assert_eq!((s.reward, s.physics_steps, s.terminated, s.truncated), (8.0, 8, false, false));
        assert!(end.is_none());
        assert_eq!(r.obs(), &[8.0]);
    }

    #[test]
    fn time_limit_inside_a_repeat_is_one_partial_transition() {
        // 1200 physics steps at k = 32: 37 full repeats and one of 16.
        let mut r = wrap(32, 1200, None);
        let mut fin = [0f32; 1];
        for _ in 0..37 {
            let (s, end) = r.step(&[0.0], &mut fin);
            assert!(!s.truncated && end.is_none());
        }
        let (s, end) = r.step(&[0.0], &mut fin);
        assert_eq!((s.reward, s.physics_steps, s.truncated, s.terminated), (16.0, 16, true, false));
        assert_eq!(fin, [1200.0]);
        let end = end.expect("episode ended");
        assert_eq!((end.episode_return, end.physics_steps), (1200.0, 1200));
        assert_eq!(r.obs(), &[0.0], "a new episode started");
    }

    /// An env whose third physics step returns NaN in the observation.
    struct Faulty {
        steps: usize,
    }

    impl Env for Faulty {
        fn spec(&self) -> Spec {
            Spec { obs_dim: 2, act_dim: 1, physics_dt_s: 0.002 }
        }
        fn reset(&mut self, _rng: &mut ChaCha8Rng) {
            self.steps = 0;
        }
        fn set_action(&mut self, _action: &[f32]) {}
        fn step(&mut self) -> PhysicsStep {
            self.steps += 1;
            PhysicsStep { reward: if self.steps == 3 { f32::INFINITY } else { 1.0 }, terminated: false }
        }
        fn observe(&self, out: &mut [f32]) {
            out[0] = self.steps as f32;
            out[1] = if self.steps == 3 { f32::NAN } else { 0.0 };
        }
    }

    #[test]
    fn non_finite_values_end_the_episode_and_are_counted() {
        let mut r = Repeated::new(Faulty { steps: 0 }, 1, 100, ChaCha8Rng::seed_from_u64(0));
        let mut fin = [0f32; 2];
        r.step(&[0.0], &mut fin);
        r.step(&[0.0], &mut fin);
        let (s, end) = r.step(&[0.0], &mut fin);
        assert!(s.terminated && !s.truncated, "the faulty step ends the episode");
        assert_eq!(s.reward, 0.0, "no infinite reward reaches the learner");
        assert!(fin.iter().all(|x| x.is_finite()));
        assert!(end.is_some());
        assert_eq!(r.nonfinite_resets(), 1);
        assert_eq!(r.obs(), &[0.0, 0.0], "a fresh episode started");
        assert!(r.obs().iter().all(|x| x.is_finite()));
    }

    #[test]
    fn termination_inside_a_repeat_stops_the_repeat() {
        let mut r = wrap(8, 1200, Some(13));
        let mut fin = [0f32; 1];
        r.step(&[0.0], &mut fin);
        let (s, end) = r.step(&[0.0], &mut fin);
        assert_eq!((s.reward, s.physics_steps, s.terminated, s.truncated), (5.0, 5, true, false));
        assert_eq!(end.map(|e| e.physics_steps), Some(13));
    }
}
