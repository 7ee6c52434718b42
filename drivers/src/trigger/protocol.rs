//! The trigger box's line protocol (`docs/trigger-protocol.md`): checksummed ASCII lines.

/// XOR of the bytes, the `*HH` checksum.
pub fn checksum(text: &str) -> u8 {
    text.bytes().fold(0, |a, b| a ^ b)
}

/// `text*HH\n`.
pub fn encode(text: &str) -> String {
    format!("{text}*{:02X}\n", checksum(text))
}

/// A line from the box, parsed.
#[derive(Debug, Clone, PartialEq)]
pub enum BoxLine {
    Hello { firmware: String, outputs: u32 },
    Ok { command: String, value: String },
    Err { reason: String },
    Pulse { id: u64, box_time_us: u64 },
}

/// Why a line was not understood.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LineError {
    #[error("no checksum (expected `*HH` at the end)")]
    NoChecksum,
    #[error("checksum {found:02X} does not match the line ({expected:02X})")]
    Checksum { expected: u8, found: u8 },
    #[error("not a line of the trigger protocol")]
    Unknown,
}

/// Parses one line from the box (without its `\n`; a trailing `\r` is ignored).
pub fn parse_box_line(line: &str) -> Result<BoxLine, LineError> {
    let line = line.trim_end_matches('\r');
    let (text, sum) = line.rsplit_once('*').ok_or(LineError::NoChecksum)?;
    let found = u8::from_str_radix(sum, 16).map_err(|_| LineError::NoChecksum)?;
    if sum.len() != 2 {
        return Err(LineError::NoChecksum);
    }
    let expected = checksum(text);
    if found != expected {
        return Err(LineError::Checksum { expected, found });
    }
    let words: Vec<&str> = text.split(' ').collect();
    match words.as_slice() {
        ["P", id, t] => Ok(BoxLine::Pulse {
            id: id.parse().map_err(|_| LineError::Unknown)?,
            box_time_us: t.parse().map_err(|_| LineError::Unknown)?,
        }),
        ["HELLO", "rig-trigger", firmware, outputs] => Ok(BoxLine::Hello {
            firmware: (*firmware).to_owned(),
            outputs: outputs.parse().map_err(|_| LineError::Unknown)?,
        }),
        ["OK", command, value] => Ok(BoxLine::Ok {
            command: (*command).to_owned(),
            value: (*value).to_owned(),
        }),
        ["ERR", ..] => Ok(BoxLine::Err {
            reason: words[1..].join(" "),
        }),
        _ => Err(LineError::Unknown),
    }
}

/// A command from the host.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    Hello,
    Start { hz: f64 },
    Stop,
    Count,
}

/// The rates a box accepts, Hz.
pub const RATE_RANGE: std::ops::RangeInclusive<f64> = 1.0..=240.0;

impl Command {
    pub fn line(&self) -> String {
        match self {
            Command::Hello => encode("HELLO"),
            Command::Start { hz } => encode(&format!("START {hz}")),
            Command::Stop => encode("STOP"),
            Command::Count => encode("COUNT"),
        }
    }

    /// Parses a command line as the box does (checksum optional); `Err` holds the reply reason.
    pub fn parse(line: &str) -> Result<Self, String> {
        let line = line.trim_end_matches('\r');
        let text = match line.rsplit_once('*') {
            Some((text, sum)) if sum.len() == 2 && u8::from_str_radix(sum, 16).is_ok() => {
                if u8::from_str_radix(sum, 16).ok() != Some(checksum(text)) {
                    return Err("bad checksum".into());
                }
                text
            }
            _ => line,
        };
        let words: Vec<&str> = text.split_whitespace().collect();
        match words.as_slice() {
            ["HELLO"] => Ok(Command::Hello),
            ["STOP"] => Ok(Command::Stop),
            ["COUNT"] => Ok(Command::Count),
            ["START", hz] => match hz.parse::<f64>() {
                Ok(hz) if RATE_RANGE.contains(&hz) => Ok(Command::Start { hz }),
                _ => Err(format!("rate {hz} out of range 1..240")),
            },
            _ => Err(format!("unknown command {text:?}")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_example_lines_parse() {
        assert_eq!(encode("P 0 1250000"), "P 0 1250000*56\n");
        assert_eq!(
            parse_box_line("P 1 1283333*5A"),
            Ok(BoxLine::Pulse {
                id: 1,
                box_time_us: 1_283_333
            })
        );
        assert_eq!(
            parse_box_line("HELLO rig-trigger 1.0 16*63\r"),
            Ok(BoxLine::Hello {
                firmware: "1.0".into(),
                outputs: 16
            })
        );
        assert_eq!(
            parse_box_line("OK STOP 2*2E"),
            Ok(BoxLine::Ok {
                command: "STOP".into(),
                value: "2".into()
            })
        );
        assert_eq!(
            parse_box_line("OK START 30*47"),
            Ok(BoxLine::Ok {
                command: "START".into(),
                value: "30".into()
            })
        );
    }

    #[test]
    fn garbled_lines_are_refused() {
        assert!(matches!(
            parse_box_line("P 1 1283334*5A"),
            Err(LineError::Checksum { .. })
        ));
        assert_eq!(parse_box_line("P 1 1283333"), Err(LineError::NoChecksum));
        assert_eq!(
            parse_box_line(encode("Q 1 2").trim_end()),
            Err(LineError::Unknown)
        );
    }

    #[test]
    fn commands_round_trip_and_bad_rates_are_named() {
        for c in [
            Command::Hello,
            Command::Start { hz: 30.0 },
            Command::Stop,
            Command::Count,
        ] {
            assert_eq!(Command::parse(c.line().trim_end()), Ok(c));
        }
        assert_eq!(Command::parse("START 30"), Ok(Command::Start { hz: 30.0 }));
        assert!(Command::parse("START 500").is_err_and(|e| e.contains("500")));
    }
}
