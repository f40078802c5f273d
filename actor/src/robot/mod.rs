//! Real-robot actor: UR-Reacher-2 over RTDE, and a UR5 emulator.
