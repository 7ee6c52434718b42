//! `rig completions` and `rig man`: the shell completion scripts and the manual pages, generated
//! from the same clap tree as `--help` (clap_complete, clap_mangen), so they never drift from it.

use std::io::Write;

use anyhow::Context;
use clap::CommandFactory;

use crate::cli::{Cli, CompletionsArgs, ManArgs};

/// `rig completions SHELL`: the script on `out`.
pub fn completions(args: &CompletionsArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let mut command = Cli::command();
    let mut script = Vec::new();
    clap_complete::generate(args.shell, &mut command, "rig", &mut script);
    out.write_all(&script)
        .with_context(|| format!("cannot write the {} completion script", args.shell))?;
    Ok(())
}

/// `rig man [--out DIR]`: the top page on `out`, or one page per command into DIR (the names of
/// how many were written is printed).
pub fn man(args: &ManArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let command = Cli::command();
    let Some(dir) = &args.out else {
        let mut page = Vec::new();
        clap_mangen::Man::new(command)
            .render(&mut page)
            .context("cannot render the manual page")?;
        out.write_all(&page)
            .context("cannot write the manual page")?;
        return Ok(());
    };
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create the manual directory {}", dir.display()))?;
    clap_mangen::generate_to(command, dir)
        .with_context(|| format!("cannot write the manual pages into {}", dir.display()))?;
    let pages: Vec<String> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|entry| entry.ok())
        .map(|entry| entry.file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with("rig") && name.ends_with(".1"))
        .collect();
    writeln!(
        out,
        "wrote {} manual pages into {} (rig.1 and one per command, such as rig-record-mocap.1); \
         read one with `man -l {}/rig.1`, or put the directory's parent on MANPATH",
        pages.len(),
        dir.display(),
        dir.display()
    )?;
    Ok(())
}
