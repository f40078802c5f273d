//! dtppo actor: steps environments at their physics step, repeats actions for the cycle
//! time, and writes rollouts straight into iceoryx2 shared memory for the learner; the
//! robot module drives a real or emulated UR5 over RTDE; the remote module carries a run's
//! rollouts and weights between hosts over zenoh.
pub mod cli;
pub mod env;
pub mod remote;
pub mod render;
pub mod robot;
pub mod rollout;
pub mod run;
pub mod task;
