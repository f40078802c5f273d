//! Real-robot actor: UR-Reacher-2 over RTDE, and a UR5 emulator.
//!
//! - [`rtde`]: the RTDE wire codec (pure bytes, fuzzed).
//! - [`client`]: RTDE, URScript and dashboard clients over TCP.
//! - [`script`]: the URScript control program and its register layout.
//! - [`kinematics`]: UR5 forward/inverse kinematics, safety box and joint limits.
//! - [`env`]: the UR-Reacher-2 task: observation, reward, targets, safety correction.
//! - [`realtime`]: wall-clock pacing and cycle-time statistics.
//! - [`actor`]: the robot actor loop that joins a learner over iceoryx2.
//! - [`emulator`]: a UR5 emulator serving RTDE, URScript and dashboard ports.
//! - [`urscript`]: the emulator's URScript interpreter.
//! - [`cli`]: flags of `actor robot` and of the `ur5-emulator` binary.
pub mod actor;
pub mod cli;
pub mod client;
pub mod emulator;
pub mod env;
pub mod kinematics;
pub mod realtime;
pub mod rtde;
pub mod script;
pub mod urscript;
