//! The deadman switch teleop waits on, opened as the operator chose it: the simulated rig's own
//! emulated pendant (a fresh key, held down), none (the robot moves whenever the glove streams),
//! or a real pendant on the rig's network, whose key is read before its listener opens.

use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::time::Duration;

use drivers::deadman::{Deadman, PendantConfig, PendantEmulator, PendantKey, SourceFilter};

use crate::{Error, Result};

/// Which deadman switch teleop waits on.
#[derive(Debug, Clone, PartialEq)]
pub enum DeadmanChoice {
    /// The simulated rig's pendant emulator on loopback, pressed.
    Simulated,
    /// No switch.
    Absent,
    /// A pendant sending to `listen` from `source`, signed with the key in `key_file`.
    Pendant {
        listen: SocketAddr,
        key_file: PathBuf,
        source: SourceFilter,
    },
}

fn pendant_error(what: String) -> impl FnOnce(std::io::Error) -> Error {
    move |source| Error::Pendant { what, source }
}

/// Opens the switch; a pendant's datagrams older than `timeout` release it. With the simulated
/// pendant comes its emulator, which presses the switch while it is kept.
pub fn open(
    choice: &DeadmanChoice,
    timeout: Duration,
) -> Result<(Deadman, Option<PendantEmulator>)> {
    match choice {
        DeadmanChoice::Absent => Ok((Deadman::absent(), None)),
        DeadmanChoice::Simulated => {
            let loopback: IpAddr = [127, 0, 0, 1].into();
            let key = PendantKey::ephemeral()?;
            let deadman = Deadman::pendant(
                (loopback, 0).into(),
                SourceFilter::Only(loopback),
                key.clone(),
                timeout,
            )
            .map_err(pendant_error("listening on loopback".into()))?;
            let address = deadman.local_address().ok_or_else(|| Error::Pendant {
                what: "the listener's address".into(),
                source: std::io::ErrorKind::AddrNotAvailable.into(),
            })?;
            let pendant = PendantEmulator::start(address, Duration::from_millis(10), true, key)
                .map_err(pendant_error(format!("the emulator sending to {address}")))?;
            // Only the rig's own emulated pendant presses the switch.
            deadman.set_source(SourceFilter::OnlyAddr(pendant.local_address()));
            Ok((deadman, Some(pendant)))
        }
        DeadmanChoice::Pendant {
            listen,
            key_file,
            source,
        } => {
            let key = PendantKey::load(key_file)?;
            // Beside the key: the highest sequence accepted, so that no datagram captured in an
            // earlier run is accepted in this one.
            let mut sequence_file = key_file.as_os_str().to_owned();
            sequence_file.push(".sequence");
            let deadman = Deadman::listen(PendantConfig {
                listen: *listen,
                source: *source,
                key,
                timeout,
                sequence_file: Some(sequence_file.into()),
            })
            .map_err(pendant_error(format!("listening on {listen}")))?;
            Ok((deadman, None))
        }
    }
}
