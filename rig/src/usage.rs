//! Errors in how the command was asked for rather than in what it met: the binary exits with 2
//! on them (as clap does on a bad option), before anything is opened or written.

use std::io::IsTerminal;

/// A request the command cannot serve as given (exit code 2). The message names the option.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UsageError {
    /// What is wrong, naming the option at fault.
    pub message: String,
}

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for UsageError {}

/// The exit code of a [`UsageError`], as clap's own for a bad command line.
pub const EXIT_USAGE: u8 = 2;

/// `option` (an interactive one such as `--console`) needs stdin and stdout to be a terminal;
/// the error says which is not, and what to run instead.
pub fn require_terminal(option: &str, instead: &str) -> Result<(), UsageError> {
    let missing: Vec<&str> = [
        ("stdin", std::io::stdin().is_terminal()),
        ("stdout", std::io::stdout().is_terminal()),
    ]
    .into_iter()
    .filter(|(_, terminal)| !terminal)
    .map(|(name, _)| name)
    .collect();
    if missing.is_empty() {
        return Ok(());
    }
    Err(UsageError {
        message: format!(
            "{option} needs a terminal, and {} {} not one; {instead}",
            missing.join(" and "),
            if missing.len() == 1 { "is" } else { "are" }
        ),
    })
}
