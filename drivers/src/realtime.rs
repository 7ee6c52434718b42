//! Real-time scheduling of the control threads: SCHED_FIFO at a priority from the rig file,
//! memory locked, and a warning that says why when the OS refuses.
//!
//! The threads that hold deadlines call [`promote`] as they start, each with its [`Role`]; each is
//! a thread of its own (the teleop arm loop too), so that no caller's thread is left real-time. A role's priority is
//! the configured one less the role's offset, so that the Allegro PD loop (its torque frames due
//! within one 3 ms period of each position frame) preempts the teleop arm loop (250 Hz), which
//! preempts the hand worker and the async runtime's threads (the servo stream's replies, the
//! glove receiver, the deadman pendant). The capture's camera workers, the tracker and the video
//! encoders never ask: they run SCHED_OTHER, below every control thread, so that however busy the
//! cameras keep the cores they cannot delay a control loop (the kernel's RT throttling,
//! `sched_rt_runtime_us`, still leaves them 5 % of each second should a control thread spin).
//!
//! Refusal is not an error: without CAP_SYS_NICE (root, or `setcap cap_sys_nice+ep`) or an
//! `rtprio` limit at least the priority, the OS answers EPERM, the thread stays SCHED_OTHER, and
//! one warning per role says so and how to grant it (docs/realtime.md). [`report`] lists what
//! every thread got, for the run's summary.

use std::sync::Mutex;

use thread_priority::unix::{
    RealtimeThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
    thread_native_id,
};
use thread_priority::{ThreadPriority, ThreadPriorityValue};

/// How the control threads are scheduled (`[realtime]` in a rig file).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeConfig {
    /// Ask for SCHED_FIFO; false leaves every thread SCHED_OTHER.
    pub enabled: bool,
    /// The PD loop's SCHED_FIFO priority; the other control threads run 1–3 below it.
    pub priority: u8,
    /// Lock the process's memory (`mlockall` of the pages mapped then) once the first control
    /// thread is promoted, so that no page fault on them delays a loop.
    pub lock_memory: bool,
}

impl Default for RealtimeConfig {
    /// SCHED_FIFO 80 (ros2_control's and libfranka's control threads run at 50–99; 80 leaves the
    /// kernel's own threads at 99 above), memory locked.
    fn default() -> Self {
        Self {
            enabled: true,
            priority: 80,
            lock_memory: true,
        }
    }
}

/// A real-time setting that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "realtime priority {0} is out of range: SCHED_FIFO priorities run 1–99, and the control threads need {min}–98 (the PD loop at the priority, the others up to 3 below)",
    min = MAX_OFFSET + 1
)]
pub struct InvalidPriority(pub u8);

/// The largest offset of a role below the configured priority.
const MAX_OFFSET: u8 = 3;

impl RealtimeConfig {
    /// No real-time scheduling: every thread stays SCHED_OTHER.
    pub fn off() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }

    /// Checks the priority (every role's priority must be a valid SCHED_FIFO priority below the
    /// kernel's watchdog threads at 99).
    pub fn check(&self) -> Result<(), InvalidPriority> {
        if (MAX_OFFSET + 1..=98).contains(&self.priority) {
            Ok(())
        } else {
            Err(InvalidPriority(self.priority))
        }
    }
}

/// What a thread does, which sets its priority below the configured one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    /// The Allegro's host-side PD loop (driven by the hand's position frames).
    HandPd,
    /// The emulated hand's firmware (the simulated rig's stand-in for the hand's own hardware).
    HandFirmware,
    /// The teleop arm loop (mapping, safety checks, servo targets at 250 Hz).
    ArmLoop,
    /// The teleop hand worker (retargeting the glove's hand into joint targets).
    HandWorker,
    /// The async runtime's threads: the servo stream's socket, the glove receiver, the pendant.
    Io,
}

impl Role {
    /// How far below the configured priority this role runs.
    fn offset(self) -> u8 {
        match self {
            Role::HandPd => 0,
            Role::ArmLoop => 1,
            Role::HandWorker => 2,
            // The emulated firmware may step a physics world each tick: below the loops.
            Role::Io | Role::HandFirmware => MAX_OFFSET,
        }
    }

    /// The role's name in warnings and reports.
    pub fn name(self) -> &'static str {
        match self {
            Role::HandPd => "Allegro PD loop",
            Role::HandFirmware => "emulated hand firmware",
            Role::ArmLoop => "teleop arm loop",
            Role::HandWorker => "teleop hand worker",
            Role::Io => "device I/O runtime",
        }
    }
}

/// How a thread is scheduled after asking.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Scheduling {
    /// SCHED_FIFO at this priority.
    Fifo { priority: u8 },
    /// SCHED_OTHER: real-time scheduling is off, or the OS refused it (the reason).
    Normal { reason: String },
}

impl std::fmt::Display for Scheduling {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Scheduling::Fifo { priority } => write!(f, "SCHED_FIFO {priority}"),
            Scheduling::Normal { reason } => write!(f, "SCHED_OTHER ({reason})"),
        }
    }
}

/// What a role's threads got, and whether the process's memory is locked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RoleScheduling {
    pub role: Role,
    pub scheduling: Scheduling,
    /// Threads of this role promoted so far.
    pub threads: u32,
}

/// The process's setting and what each role got.
#[derive(Debug, Default)]
struct State {
    config: Option<RealtimeConfig>,
    roles: Vec<RoleScheduling>,
    /// `None`: not tried yet; `Some(Err)`: the reason it failed.
    memory: Option<Result<(), String>>,
}

static STATE: Mutex<State> = Mutex::new(State {
    config: None,
    roles: Vec::new(),
    memory: None,
});

fn state() -> std::sync::MutexGuard<'static, State> {
    STATE.lock().unwrap_or_else(|p| p.into_inner())
}

/// Sets how the control threads started from now on are scheduled (the rig file's
/// `[realtime]`, or the command line's `--no-realtime`). Until it is called the default applies.
pub fn configure(config: RealtimeConfig) -> Result<(), InvalidPriority> {
    if config.enabled {
        config.check()?;
    }
    state().config = Some(config);
    Ok(())
}

/// The setting in force.
pub fn config() -> RealtimeConfig {
    state().config.unwrap_or_default()
}

/// Asks for the current thread's real-time priority for `role`, and locks the memory on the
/// first promotion if the setting asks. The thread keeps it until it ends: call it only on a
/// thread of the control loop's own.
pub fn promote(role: Role) -> Scheduling {
    let config = config();
    let scheduling = promote_with(role, &config, set_fifo);
    if matches!(scheduling, Scheduling::Fifo { .. }) && config.lock_memory {
        lock_memory_once();
    }
    record(role, &scheduling);
    scheduling
}

/// What every role has got so far, and whether the memory is locked (`None`: not tried).
pub fn report() -> (Vec<RoleScheduling>, Option<Result<(), String>>) {
    let s = state();
    (s.roles.clone(), s.memory.clone())
}

/// The report on one line: `SCHED_FIFO: Allegro PD loop 80, teleop arm loop 79; memory locked`.
pub fn summary() -> String {
    let (roles, memory) = report();
    if roles.is_empty() {
        return "no control thread has started".into();
    }
    let mut fifo = Vec::new();
    let mut normal = Vec::new();
    for r in &roles {
        match &r.scheduling {
            Scheduling::Fifo { priority } => fifo.push(format!("{} {priority}", r.role.name())),
            Scheduling::Normal { reason } => normal.push(format!("{} ({reason})", r.role.name())),
        }
    }
    let mut parts = Vec::new();
    if !fifo.is_empty() {
        parts.push(format!("SCHED_FIFO: {}", fifo.join(", ")));
    }
    if !normal.is_empty() {
        parts.push(format!("SCHED_OTHER: {}", normal.join(", ")));
    }
    match memory {
        Some(Ok(())) => parts.push("memory locked".into()),
        Some(Err(reason)) => parts.push(format!("memory not locked ({reason})")),
        None => {}
    }
    parts.join("; ")
}

/// The decision, with the OS call passed in (so that a refusal can be tested as root).
fn promote_with(
    role: Role,
    config: &RealtimeConfig,
    os: impl FnOnce(u8) -> Result<(), i32>,
) -> Scheduling {
    if !config.enabled {
        return Scheduling::Normal {
            reason: "real-time scheduling is off".into(),
        };
    }
    let priority = config.priority.saturating_sub(role.offset()).max(1);
    match os(priority) {
        Ok(()) => Scheduling::Fifo { priority },
        Err(errno) => Scheduling::Normal {
            reason: refusal(priority, errno),
        },
    }
}

/// Why the OS refused, and how to grant it.
fn refusal(priority: u8, errno: i32) -> String {
    if errno == libc_eperm() {
        format!(
            "the OS refused SCHED_FIFO {priority} (EPERM): run as root, give the binary CAP_SYS_NICE (setcap cap_sys_nice,cap_ipc_lock+ep), or raise the user's rtprio limit to {priority} or more (docs/realtime.md)"
        )
    } else {
        format!(
            "the OS refused SCHED_FIFO {priority}: {}",
            std::io::Error::from_raw_os_error(errno)
        )
    }
}

/// EPERM, without a libc dependency of our own.
fn libc_eperm() -> i32 {
    nix::errno::Errno::EPERM as i32
}

/// SCHED_FIFO at `priority` for the calling thread.
fn set_fifo(priority: u8) -> Result<(), i32> {
    let value =
        ThreadPriorityValue::try_from(priority).map_err(|_| nix::errno::Errno::EINVAL as i32)?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(errno) => errno,
        _ => nix::errno::Errno::EINVAL as i32,
    })
}

/// Records a role's result; warns once per role when it was refused.
fn record(role: Role, scheduling: &Scheduling) {
    let mut s = state();
    match s.roles.iter_mut().find(|r| r.role == role) {
        Some(r) => {
            r.threads += 1;
            r.scheduling = scheduling.clone();
        }
        None => {
            if let Scheduling::Normal { reason } = scheduling
                && config_enabled(&s)
            {
                tracing::warn!("{}: stays SCHED_OTHER: {reason}", role.name());
            }
            s.roles.push(RoleScheduling {
                role,
                scheduling: scheduling.clone(),
                threads: 1,
            });
        }
    }
}

fn config_enabled(s: &State) -> bool {
    s.config.unwrap_or_default().enabled
}

/// Locks the process's pages mapped now, once; warns if the OS refuses.
fn lock_memory_once() {
    let mut s = state();
    if s.memory.is_some() {
        return;
    }
    use nix::sys::mman::{MlockAllFlags, mlockall};
    // The pages mapped now (the code, the control threads' stacks, what the devices allocated
    // at start), not future ones: with MCL_FUTURE every later allocation of the capture (frames,
    // encoders) is populated under the process's memory-map lock, and a control thread's page
    // fault waits behind it (16 simulated cameras stalled the arm loop 101 ms, tripping the
    // servo watchdog; without the lock 45 ms; docs/realtime.md).
    let result = mlockall(MlockAllFlags::MCL_CURRENT).map_err(|e| {
        format!("mlockall: {e}: needs CAP_IPC_LOCK or a memlock limit above the process's size (ulimit -l)")
    });
    if let Err(reason) = &result {
        tracing::warn!("memory not locked: {reason}");
    }
    s.memory = Some(result);
}

#[cfg(test)]
mod tests {
    use super::*;
    use thread_priority::NormalThreadSchedulePolicy;
    use thread_priority::unix::thread_schedule_policy_param;

    #[test]
    fn roles_run_below_the_configured_priority() {
        let config = RealtimeConfig::default();
        let mut asked = Vec::new();
        for role in [Role::HandPd, Role::ArmLoop, Role::HandWorker, Role::Io] {
            let s = promote_with(role, &config, |p| {
                asked.push(p);
                Ok(())
            });
            assert!(matches!(s, Scheduling::Fifo { .. }), "{s}");
        }
        assert_eq!(asked, [80, 79, 78, 77]);
    }

    #[test]
    fn a_refusal_says_why_and_how_to_grant_it() {
        let s = promote_with(Role::HandPd, &RealtimeConfig::default(), |_| {
            Err(libc_eperm())
        });
        let Scheduling::Normal { reason } = s else {
            panic!("a refusal gave {s}");
        };
        assert!(
            reason.contains("EPERM") && reason.contains("CAP_SYS_NICE"),
            "{reason}"
        );
        assert!(reason.contains("docs/realtime.md"), "{reason}");
        let off = promote_with(Role::HandPd, &RealtimeConfig::off(), |_| {
            panic!("asked the OS although real-time scheduling is off")
        });
        assert_eq!(off.to_string(), "SCHED_OTHER (real-time scheduling is off)");
    }

    #[test]
    fn out_of_range_priorities_are_refused_before_any_thread_asks() {
        for p in [0, 1, 3, 99, 255] {
            let config = RealtimeConfig {
                priority: p,
                ..RealtimeConfig::default()
            };
            assert_eq!(config.check(), Err(InvalidPriority(p)));
        }
        assert!(
            InvalidPriority(99)
                .to_string()
                .starts_with("realtime priority 99 is out of range")
        );
        assert_eq!(RealtimeConfig::default().check(), Ok(()));
    }

    /// The real OS call: either the thread is SCHED_FIFO at the priority afterwards, or it was
    /// refused and is still SCHED_OTHER.
    #[test]
    fn the_os_gives_what_the_report_says() {
        std::thread::spawn(|| {
            let config = RealtimeConfig {
                lock_memory: false,
                ..RealtimeConfig::default()
            };
            let s = promote_with(Role::Io, &config, set_fifo);
            let now = thread_schedule_policy_param(thread_native_id())
                .unwrap_or_else(|e| panic!("{e:?}"));
            match &s {
                Scheduling::Fifo { priority } => {
                    assert_eq!(
                        now.0,
                        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo)
                    );
                    assert_eq!(now.1.sched_priority, i32::from(*priority));
                }
                Scheduling::Normal { reason } => {
                    assert_eq!(
                        now.0,
                        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
                        "refused ({reason}) yet not SCHED_OTHER"
                    );
                }
            }
        })
        .join()
        .unwrap_or_else(|_| panic!("the promoted thread panicked"));
    }
}
