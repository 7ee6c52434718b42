//! The log lines on stderr and the colour of what the binary prints: the filter from `RIG_LOG`
//! (which wins) or `RUST_LOG`, default `info`; no colour where `NO_COLOR` is set to anything but
//! the empty string (<https://no-color.org>) or stderr is not a terminal.

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

/// The filter used when neither variable is set (or the one set is not a valid filter).
pub const DEFAULT_FILTER: &str = "info";

/// Where the log filter came from, and the warning to give if it could not be used.
#[derive(Debug)]
pub struct LogFilter {
    /// The filter in force.
    pub filter: EnvFilter,
    /// Set where a variable held a filter that does not parse: names it, its value and why.
    pub warning: Option<String>,
}

/// The filter of `RIG_LOG` if set (and not empty), else of `RUST_LOG`, else [`DEFAULT_FILTER`].
/// A value that does not parse falls back to the default, with a warning that names it.
pub fn filter_of(rig_log: Option<&str>, rust_log: Option<&str>) -> LogFilter {
    let chosen = [("RIG_LOG", rig_log), ("RUST_LOG", rust_log)]
        .into_iter()
        .find_map(|(name, value)| value.filter(|v| !v.trim().is_empty()).map(|v| (name, v)));
    let Some((name, value)) = chosen else {
        return LogFilter {
            filter: EnvFilter::new(DEFAULT_FILTER),
            warning: None,
        };
    };
    match EnvFilter::try_new(value) {
        Ok(filter) => LogFilter {
            filter,
            warning: None,
        },
        Err(e) => LogFilter {
            filter: EnvFilter::new(DEFAULT_FILTER),
            warning: Some(format!(
                "{name}={value:?} is not a log filter ({e}); logging at {DEFAULT_FILTER}"
            )),
        },
    }
}

/// Whether `NO_COLOR` asks for no colour: set to anything but the empty string.
pub fn no_color_requested(no_color: Option<&str>) -> bool {
    no_color.is_some_and(|v| !v.is_empty())
}

/// Whether this process may print colour: `NO_COLOR` is not set (or empty).
pub fn colour_allowed() -> bool {
    !no_color_requested(std::env::var("NO_COLOR").ok().as_deref())
}

/// Installs the log subscriber on stderr from the process's environment; the log lines are
/// coloured only where stderr is a terminal and `NO_COLOR` allows it.
pub fn init() {
    let rig_log = std::env::var("RIG_LOG").ok();
    let rust_log = std::env::var("RUST_LOG").ok();
    let chosen = filter_of(rig_log.as_deref(), rust_log.as_deref());
    tracing_subscriber::fmt()
        .with_env_filter(chosen.filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal() && colour_allowed())
        .init();
    if let Some(warning) = chosen.warning {
        tracing::warn!("{warning}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rig_log_wins_over_rust_log_and_the_default_is_info() {
        assert_eq!(filter_of(None, None).filter.to_string(), "info");
        assert_eq!(filter_of(None, Some("debug")).filter.to_string(), "debug");
        assert_eq!(
            filter_of(Some("warn"), Some("debug")).filter.to_string(),
            "warn"
        );
        // An empty RIG_LOG does not hide RUST_LOG.
        assert_eq!(
            filter_of(Some(""), Some("capture=trace"))
                .filter
                .to_string(),
            "capture=trace"
        );
    }

    #[test]
    fn a_filter_that_does_not_parse_is_named_and_the_default_used() {
        let chosen = filter_of(None, Some("capture=notalevel"));
        assert_eq!(chosen.filter.to_string(), "info");
        let warning = chosen.warning.unwrap_or_default();
        assert!(
            warning.contains("RUST_LOG=\"capture=notalevel\""),
            "{warning}"
        );
    }

    #[test]
    fn no_color_is_any_non_empty_value() {
        assert!(!no_color_requested(None));
        assert!(!no_color_requested(Some("")));
        assert!(no_color_requested(Some("1")));
        assert!(no_color_requested(Some("0")));
    }
}
