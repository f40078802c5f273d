//! Robot actor against the UR5 emulator.
