//! dtppo actor: steps environments at their physics step, repeats actions for the cycle
//! time, and writes rollouts straight into iceoryx2 shared memory for the learner.
pub mod cli;
pub mod env;
pub mod rollout;
pub mod run;
pub mod task;
