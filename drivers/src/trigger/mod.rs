//! The camera trigger box: a microcontroller that fires numbered hardware trigger pulses and
//! reports each over serial. The protocol is written down in `docs/trigger-protocol.md` so that a
//! lab can flash a matching firmware; [`driver::TriggerBox`] is the host side (over `serialport`),
//! [`emulator::TriggerEmulator`] a box on a pseudo-terminal.

pub mod driver;
pub mod emulator;
pub mod protocol;
