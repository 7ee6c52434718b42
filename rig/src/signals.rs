//! SIGINT and SIGTERM: every command that ends on a signal goes through [`on_signal`]. The
//! recordings stop and keep what they captured ([`SignalStop`]); teleop and replay trigger their
//! e-stop ([`estop_on_signal`]). A second signal quits at once.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use teleop::EStop;

/// SIGINT (Ctrl-C) or SIGTERM triggers the e-stop: the teleop loop then stops the arm and
/// switches the hand off before the command returns. A second signal ends the process at once.
/// The handlers are in place when this returns.
pub fn estop_on_signal(runtime: &tokio::runtime::Handle, estop: &EStop) -> anyhow::Result<()> {
    let estop = estop.clone();
    on_signal(
        runtime,
        "e-stop (the arm stops, the hand is switched off)",
        move || estop.trigger(),
    )
}

/// Watches SIGINT and SIGTERM on `runtime`: the first logs `what` and calls `first`, a second
/// quits at once (exit 130). Every command that ends on a signal goes through here.
pub(crate) fn on_signal(
    runtime: &tokio::runtime::Handle,
    what: &'static str,
    first: impl FnOnce() + Send + 'static,
) -> anyhow::Result<()> {
    use tokio::signal::unix::{SignalKind, signal};
    let _context = runtime.enter();
    let mut interrupt = signal(SignalKind::interrupt()).context("cannot watch SIGINT")?;
    let mut terminate = signal(SignalKind::terminate()).context("cannot watch SIGTERM")?;
    runtime.spawn(async move {
        tokio::select! {
            _ = interrupt.recv() => {}
            _ = terminate.recv() => {}
        }
        tracing::warn!("signal: {what}; again to quit at once");
        first();
        tokio::select! {
            _ = interrupt.recv() => {}
            _ = terminate.recv() => {}
        }
        std::process::exit(130);
    });
    Ok(())
}

/// A SIGINT / SIGTERM watcher for the recording commands: the first signal asks the capture to
/// stop (the episode is finished and the summary printed, as the operator's stop does); a second
/// quits at once (the next start recovers the episode).
pub(crate) struct SignalStop {
    stop: Arc<AtomicBool>,
    _runtime: tokio::runtime::Runtime,
}

impl SignalStop {
    /// Watches the signals from now on.
    pub(crate) fn watch() -> anyhow::Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("signals")
            .enable_all()
            .build()
            .context("cannot start the signal watcher")?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        on_signal(
            runtime.handle(),
            "stopping (what was captured is finished and kept)",
            move || flag.store(true, Ordering::Release),
        )?;
        Ok(Self {
            stop,
            _runtime: runtime,
        })
    }

    /// A signal has come.
    pub(crate) fn signalled(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }
}
