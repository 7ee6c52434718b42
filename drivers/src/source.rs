//! Which sender a UDP listener takes datagrams from.
//!
//! The glove stream and the deadman pendant are plain UDP: anyone on the network can send to
//! their ports. A listener keeps only what comes from the device the rig file names (its IP, or
//! its IP and port) and counts the rest as spoofed. [`SourceFilter::Any`] is for tests and
//! emulators that cannot know their peer in advance; a real rig never gets it from a file.

use std::net::{IpAddr, SocketAddr};
use std::str::FromStr;

/// The senders a listener accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceFilter {
    /// Every sender (tests; never from a rig file).
    Any,
    /// Any port of this host.
    Only(IpAddr),
    /// This host and port only.
    OnlyAddr(SocketAddr),
}

impl SourceFilter {
    /// Whether a datagram from `sender` is taken. An IPv4 sender seen through an IPv6 socket
    /// (`::ffff:a.b.c.d`) matches its IPv4 address.
    pub fn accepts(&self, sender: SocketAddr) -> bool {
        let ip = canonical(sender.ip());
        match *self {
            SourceFilter::Any => true,
            SourceFilter::Only(want) => ip == canonical(want),
            SourceFilter::OnlyAddr(want) => {
                ip == canonical(want.ip()) && sender.port() == want.port()
            }
        }
    }
}

fn canonical(ip: IpAddr) -> IpAddr {
    match ip {
        IpAddr::V6(v6) => v6.to_ipv4_mapped().map_or(IpAddr::V6(v6), IpAddr::V4),
        v4 => v4,
    }
}

impl std::fmt::Display for SourceFilter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SourceFilter::Any => write!(f, "any sender"),
            SourceFilter::Only(ip) => write!(f, "{ip}"),
            SourceFilter::OnlyAddr(address) => write!(f, "{address}"),
        }
    }
}

/// A source that is neither an IP address nor IP:port.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("source {0:?} is not an IP address or IP:port (e.g. 192.168.1.20 or 192.168.1.20:9763)")]
pub struct SourceFilterError(pub String);

impl FromStr for SourceFilter {
    type Err = SourceFilterError;

    /// `192.168.1.20` (any port of that host) or `192.168.1.20:9763` / `[fe80::1]:9763`. There is
    /// no spelling for [`SourceFilter::Any`]: a rig file always names its device.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let text = text.trim();
        if let Ok(ip) = text.parse::<IpAddr>() {
            if ip.is_unspecified() {
                return Err(SourceFilterError(text.into()));
            }
            return Ok(SourceFilter::Only(ip));
        }
        match text.parse::<SocketAddr>() {
            Ok(address) if !address.ip().is_unspecified() && address.port() != 0 => {
                Ok(SourceFilter::OnlyAddr(address))
            }
            _ => Err(SourceFilterError(text.into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filters_parse_and_match_what_they_name() {
        let host: SourceFilter = "192.168.1.20".parse().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(host, SourceFilter::Only([192, 168, 1, 20].into()));
        assert!(host.accepts(([192, 168, 1, 20], 9763).into()));
        assert!(host.accepts(([192, 168, 1, 20], 1).into()));
        assert!(!host.accepts(([192, 168, 1, 21], 9763).into()));
        // The same host seen through a dual-stack socket.
        let mapped: SocketAddr = "[::ffff:192.168.1.20]:5000"
            .parse()
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(host.accepts(mapped));

        let port: SourceFilter = "127.0.0.1:9000".parse().unwrap_or_else(|e| panic!("{e}"));
        assert!(port.accepts(([127, 0, 0, 1], 9000).into()));
        assert!(!port.accepts(([127, 0, 0, 1], 9001).into()));

        assert!(SourceFilter::Any.accepts(([10, 0, 0, 1], 1).into()));
        for bad in [
            "",
            "any",
            "0.0.0.0",
            "0.0.0.0:9763",
            "127.0.0.1:0",
            "host:1",
            "::",
        ] {
            assert!(bad.parse::<SourceFilter>().is_err(), "{bad:?} parsed");
        }
    }
}
