//! The Allegro hand over CAN: the codec ([`codec`]), the driver with the host-side PD loop
//! ([`driver`]) behind the [`Hand`](crate::hand::Hand) capability, its gains with the vendor
//! drivers' sets as presets ([`gains`]) and a rig file's settings of them ([`settings`]), and an emulator of the hand on a CAN bus ([`emulator`]).
//!
//! Facts and sources: the project's notes `allegro-and-mocap.md` §1.

pub mod codec;
pub mod driver;
pub mod emulator;
pub mod gains;
pub mod settings;
