//! `--json`: a command's summary for scripts on stdout, its human text and progress on stderr.

use std::io::Write;

/// Runs `command` with its human text on `out`, or, with `json`, on stderr and its summary as
/// pretty JSON on `out` once it is done.
pub fn text_or_json(
    json: bool,
    out: &mut dyn Write,
    command: impl FnOnce(&mut dyn Write) -> anyhow::Result<serde_json::Value>,
) -> anyhow::Result<()> {
    if !json {
        return command(out).map(|_| ());
    }
    let summary = command(&mut std::io::stderr().lock())?;
    writeln!(out, "{}", serde_json::to_string_pretty(&summary)?)?;
    Ok(())
}
