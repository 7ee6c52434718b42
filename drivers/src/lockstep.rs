//! Where the devices' time comes from: the machine's clock, or a simulated clock on which the
//! emulators, the drivers and the application advance in lockstep.
//!
//! On a real rig every loop waits on the machine's clock ([`DeviceClock::Wall`]). In the
//! simulated evaluation the same loops, protocols and transports run on a [`Lockstep`] clock
//! instead: nothing waits for wall time, so a replay runs as fast as the CPU allows, and the
//! result is the same on any machine and any number of threads.
//!
//! The lockstep is a discrete-event schedule over the loops that wait on time, the *actors* (the
//! xArm emulator's servo tick and report streams, the Allegro emulator's 1 ms tick, the hand's
//! PD loop, the replay's streaming, the evaluation's sampler). Time stands still while any actor
//! runs or any message is on its way to a receiver that reacts to it (a report on its TCP
//! stream: [`Lockstep::sent`] before writing, [`Lockstep::handled`] once read). When every
//! actor waits and nothing is in flight, the clock jumps to the earliest wake-up and wakes that
//! one actor, so exactly one actor runs at a time. Ties go to the device (the firmware emits
//! before the host reacts: [`Role`]), then to whoever went to sleep first; both orders follow
//! from what ran before, so the whole schedule is a function of the inputs.
//!
//! A request and its reply (a servo command on the xArm's command port) need no accounting: the
//! requesting actor is running until the reply is in. Nor do the hand's CAN frames: the Allegro
//! emulator and the PD loop are both actors on the same 1 ms grid, each taking what its queue
//! holds at its turn (the emulator first, so the PD loop handles a position set in the tick it
//! was sent). Sleepers outside the lockstep (a watchdog
//! on a runtime worker, which is no actor) are woken at their time without holding it up.
//! A message that never arrives (a receiver that died) would stop the clock: a guard thread
//! notices after ten wall seconds without progress (a loaded machine starves a reader for less), counts the message as lost
//! ([`Lockstep::lost`]) and lets time go on, so a broken run ends instead of hanging.

use std::cell::Cell;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::sync::{Arc, Mutex, MutexGuard, Weak};
use std::time::{Duration, Instant};

use tokio::sync::oneshot;

/// Who an actor is, for the order of actors woken at the same instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// A device's firmware (the emulators): steps and emits first.
    Device,
    /// A host driver's loop (the hand's PD loop): reacts to what the devices emitted.
    Driver,
    /// The application (the replay's streaming, the evaluation).
    Application,
}

/// The devices' clock.
#[derive(Clone, Default)]
pub enum DeviceClock {
    /// The machine's monotonic clock: the real rig.
    #[default]
    Wall,
    /// A simulated clock shared by every device and loop of one simulated rig.
    Lockstep(Arc<Lockstep>),
}

/// Two clocks are equal when both are the machine's or both the same lockstep.
impl PartialEq for DeviceClock {
    fn eq(&self, other: &Self) -> bool {
        match (self, other) {
            (Self::Wall, Self::Wall) => true,
            (Self::Lockstep(a), Self::Lockstep(b)) => Arc::ptr_eq(a, b),
            _ => false,
        }
    }
}

impl std::fmt::Debug for DeviceClock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Wall => f.write_str("Wall"),
            Self::Lockstep(clock) => write!(f, "Lockstep(at {:?})", clock.elapsed()),
        }
    }
}

impl DeviceClock {
    /// Now, on this clock (a simulated instant counts from the clock's creation).
    pub fn now(&self) -> Instant {
        match self {
            Self::Wall => Instant::now(),
            Self::Lockstep(clock) => clock.now(),
        }
    }

    pub fn is_lockstep(&self) -> bool {
        matches!(self, Self::Lockstep(_))
    }

    /// Waits until `deadline` on this clock: the calling thread's actor sleeps (see
    /// [`Lockstep::enter`]), or, on a thread that is none, a sleeper outside the lockstep.
    pub async fn sleep_until(&self, deadline: Instant) {
        match self {
            Self::Wall => tokio::time::sleep_until(deadline.into()).await,
            Self::Lockstep(clock) => clock.sleep_until(current_actor(clock), deadline).await,
        }
    }

    pub async fn sleep(&self, duration: Duration) {
        self.sleep_until(self.now() + duration).await;
    }

    /// As [`sleep_until`](Self::sleep_until), blocking the thread (outside an async runtime).
    pub fn sleep_until_blocking(&self, deadline: Instant) {
        match self {
            Self::Wall => {
                let now = Instant::now();
                if deadline > now {
                    std::thread::sleep(deadline - now);
                }
            }
            Self::Lockstep(clock) => clock.sleep_until_blocking(current_actor(clock), deadline),
        }
    }

    /// A message leaves for a receiver that reacts to it: time stands still until
    /// [`handled`](Self::handled). Nothing on the wall clock.
    pub fn sent(&self) {
        if let Self::Lockstep(clock) = self {
            clock.sent();
        }
    }

    /// A message counted by [`sent`](Self::sent) has been taken in.
    pub fn handled(&self) {
        if let Self::Lockstep(clock) = self {
            clock.handled();
        }
    }
}

/// The loop pacer's clock ([`crate::pacer::LoopPacer`]) on the device clock: the machine's
/// (sleep, then spin) or the calling thread's actor on the lockstep.
#[derive(Debug, Clone, Default)]
pub struct PacerClock {
    pub clock: DeviceClock,
    pub wall: crate::pacer::SystemClock,
}

impl PacerClock {
    pub fn new(clock: DeviceClock) -> Self {
        Self {
            clock,
            wall: crate::pacer::SystemClock::default(),
        }
    }
}

impl crate::pacer::Clock for PacerClock {
    fn now(&self) -> Instant {
        self.clock.now()
    }

    fn sleep_until(&mut self, deadline: Instant) {
        match &self.clock {
            DeviceClock::Wall => self.wall.sleep_until(deadline),
            lockstep => lockstep.sleep_until_blocking(deadline),
        }
    }
}

/// How long the guard waits without progress before it counts the messages in flight as lost.
const GUARD_PERIOD: Duration = Duration::from_secs(10);

/// How long a sleep on a released clock takes, on the machine's clock.
const RELEASED_WAIT: Duration = Duration::from_millis(1);

/// An actor's place in the lockstep.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    Running,
    /// Asleep, to be woken by the waiter of this sequence number.
    Waiting(u64),
}

/// A wake-up to come: (when, the actor's role, the order it went to sleep in).
type Key = Reverse<(Duration, Role, u64)>;

struct Waiter {
    /// The actor woken (None: a sleeper outside the lockstep).
    actor: Option<u64>,
    wake: oneshot::Sender<()>,
}

#[derive(Default)]
struct State {
    /// Simulated time since the clock's creation.
    now: Duration,
    /// Actors not asleep.
    running: usize,
    in_flight: usize,
    queue: BinaryHeap<Key>,
    waiters: HashMap<u64, Waiter>,
    /// Each actor's role and status.
    actors: HashMap<u64, (Role, Status)>,
    next_seq: u64,
    next_actor: u64,
    /// Times the clock moved or an actor was woken (the guard's sign of progress).
    progress: u64,
    lost: u64,
    released: bool,
}

/// A simulated clock on which actors advance in lockstep (see the module's documentation).
pub struct Lockstep {
    epoch: Instant,
    state: Mutex<State>,
}

impl std::fmt::Debug for Lockstep {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.lock();
        f.debug_struct("Lockstep")
            .field("now", &s.now)
            .field("running", &s.running)
            .field("in_flight", &s.in_flight)
            .field("waiting", &s.waiters.len())
            .finish()
    }
}

/// An actor of a lockstep: registered on creation, gone when dropped.
#[derive(Debug)]
pub struct Actor {
    clock: Arc<Lockstep>,
    id: u64,
}

impl Actor {
    /// Sleeps until `deadline` (an instant of this clock).
    pub async fn sleep_until(&self, deadline: Instant) {
        self.clock.sleep_until(Some(self.id), deadline).await;
    }

    /// As [`sleep_until`](Self::sleep_until), blocking the thread.
    pub fn sleep_until_blocking(&self, deadline: Instant) {
        self.clock.sleep_until_blocking(Some(self.id), deadline);
    }

    pub fn clock(&self) -> &Arc<Lockstep> {
        &self.clock
    }

    /// The calling thread runs as this actor: the [`DeviceClock`] sleeps on it are this
    /// actor's (a loop that takes its time from a [`PacerClock`], a driver's waits).
    pub fn on_this_thread(self) -> Entered {
        let previous = CURRENT.replace(Some((Arc::as_ptr(&self.clock) as usize, self.id)));
        Entered {
            actor: self,
            previous,
        }
    }
}

impl Drop for Actor {
    fn drop(&mut self) {
        let mut s = self.clock.lock();
        match s.actors.remove(&self.id) {
            Some((_, Status::Running)) => s.running -= 1,
            Some((_, Status::Waiting(seq))) => {
                s.waiters.remove(&seq);
            }
            None => {}
        }
        Lockstep::advance(&mut s);
    }
}

thread_local! {
    /// The actor this thread runs as: (its clock's address, its id).
    static CURRENT: Cell<Option<(usize, u64)>> = const { Cell::new(None) };
}

fn current_actor(clock: &Arc<Lockstep>) -> Option<u64> {
    let address = Arc::as_ptr(clock) as usize;
    CURRENT
        .get()
        .and_then(|(c, id)| (c == address).then_some(id))
}

/// The calling thread as an actor (see [`Lockstep::enter`]); dropping it leaves the lockstep.
#[derive(Debug)]
pub struct Entered {
    actor: Actor,
    previous: Option<(usize, u64)>,
}

impl Entered {
    pub fn actor(&self) -> &Actor {
        &self.actor
    }
}

impl Drop for Entered {
    fn drop(&mut self) {
        CURRENT.set(self.previous);
    }
}

impl Lockstep {
    /// A clock at zero with no actor: it moves once actors wait on it. Its guard thread (see the
    /// module's documentation) ends with the clock.
    pub fn new() -> Arc<Self> {
        let clock = Arc::new(Self {
            epoch: Instant::now(),
            state: Mutex::new(State::default()),
        });
        let weak = Arc::downgrade(&clock);
        let _ = std::thread::Builder::new()
            .name("lockstep-guard".into())
            .spawn(move || guard(weak));
        clock
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Simulated time since the clock's creation.
    pub fn elapsed(&self) -> Duration {
        self.lock().now
    }

    pub fn now(&self) -> Instant {
        self.epoch + self.elapsed()
    }

    /// The first instant after `after` on the grid of `period` from the clock's start (loops
    /// of the same period on one grid take their turns at the same instants: the device's
    /// first, see [`Role`]).
    pub fn next_on_grid(&self, after: Instant, period: Duration) -> Instant {
        let p = period.as_nanos().max(1);
        let since = after.saturating_duration_since(self.epoch).as_nanos();
        let k = since / p + 1;
        self.epoch + Duration::from_nanos((k * p) as u64)
    }

    /// Messages counted as lost by the guard (a receiver that never took them in): a run with
    /// any is not reproducible.
    pub fn lost(&self) -> u64 {
        self.lock().lost
    }

    /// A new actor, asleep until now: it runs when its turn comes, after whoever runs now. Its
    /// first wait (any deadline) begins with that turn.
    pub fn actor(self: &Arc<Self>, role: Role) -> Actor {
        let mut s = self.lock();
        let id = s.next_actor;
        s.next_actor += 1;
        let at = s.now;
        let (wake, _) = oneshot::channel();
        let seq = Self::queue(&mut s, at, role, Some(id), wake);
        s.actors.insert(id, (role, Status::Waiting(seq)));
        Self::advance(&mut s);
        drop(s);
        Actor {
            clock: self.clone(),
            id,
        }
    }

    /// The calling thread becomes a running actor: until the guard is dropped, the
    /// [`DeviceClock`] sleeps on this thread (the replay's, the drivers' waits in
    /// `block_on`) are this actor's, and time stands still while it runs.
    pub fn enter(self: &Arc<Self>, role: Role) -> Entered {
        let mut s = self.lock();
        let id = s.next_actor;
        s.next_actor += 1;
        s.actors.insert(id, (role, Status::Running));
        s.running += 1;
        drop(s);
        let previous = CURRENT.replace(Some((Arc::as_ptr(self) as usize, id)));
        Entered {
            actor: Actor {
                clock: self.clone(),
                id,
            },
            previous,
        }
    }

    /// A message leaves for a receiver that reacts to it.
    pub fn sent(&self) {
        self.lock().in_flight += 1;
    }

    /// A message counted by [`sent`](Self::sent) has been taken in.
    pub fn handled(&self) {
        let mut s = self.lock();
        s.in_flight = s.in_flight.saturating_sub(1);
        Self::advance(&mut s);
    }

    /// Ends the lockstep: every sleeper is woken and every later sleep returns at once, so that
    /// the loops see their stop signals and end.
    pub fn release(&self) {
        let mut s = self.lock();
        s.released = true;
        s.queue.clear();
        for (_, waiter) in s.waiters.drain() {
            let _ = waiter.wake.send(());
        }
        for (_, status) in s.actors.values_mut() {
            *status = Status::Running;
        }
        s.running = s.actors.len();
    }

    fn queue(
        s: &mut State,
        at: Duration,
        role: Role,
        actor: Option<u64>,
        wake: oneshot::Sender<()>,
    ) -> u64 {
        let seq = s.next_seq;
        s.next_seq += 1;
        s.queue.push(Reverse((at.max(s.now), role, seq)));
        s.waiters.insert(seq, Waiter { actor, wake });
        seq
    }

    /// Puts `actor` (or a sleeper outside the lockstep) to sleep until `deadline`; None once
    /// released (return at once). What the caller waits on, and the actor's sleep guard.
    fn begin_sleep(
        self: &Arc<Self>,
        actor: Option<u64>,
        deadline: Instant,
    ) -> Option<(oneshot::Receiver<()>, SleepGuard)> {
        let mut s = self.lock();
        if s.released {
            return None;
        }
        let at = deadline.saturating_duration_since(self.epoch);
        let (wake, woken) = oneshot::channel();
        match actor.and_then(|id| s.actors.get(&id).copied().map(|a| (id, a))) {
            // The actor's first turn (see `actor`): wait for it, then sleep on if need be.
            Some((_, (_, Status::Waiting(first)))) => {
                s.waiters.get_mut(&first)?.wake = wake;
                Self::advance(&mut s);
            }
            // A deadline that has come: no sleep (and no turn given up).
            Some((_, (_, Status::Running))) if at <= s.now => return None,
            Some((id, (role, Status::Running))) => {
                let seq = Self::queue(&mut s, at, role, Some(id), wake);
                s.actors.insert(id, (role, Status::Waiting(seq)));
                s.running -= 1;
                Self::advance(&mut s);
            }
            _ if at <= s.now => return None,
            _ => {
                Self::queue(&mut s, at, Role::Application, None, wake);
                Self::advance(&mut s);
            }
        }
        Some((
            woken,
            SleepGuard {
                clock: self.clone(),
                actor,
            },
        ))
    }

    async fn sleep_until(self: &Arc<Self>, actor: Option<u64>, deadline: Instant) {
        loop {
            let Some((woken, guard)) = self.begin_sleep(actor, deadline) else {
                if self.lock().released {
                    // The loops of a released clock wait a little on the machine's clock until
                    // they see their stop signals (and stay points where a task can stop).
                    tokio::time::sleep(RELEASED_WAIT).await;
                }
                return;
            };
            let _ = woken.await;
            drop(guard);
            if self.now() >= deadline || self.lock().released {
                return;
            }
        }
    }

    fn sleep_until_blocking(self: &Arc<Self>, actor: Option<u64>, deadline: Instant) {
        loop {
            let Some((woken, guard)) = self.begin_sleep(actor, deadline) else {
                if self.lock().released {
                    std::thread::sleep(RELEASED_WAIT);
                }
                return;
            };
            let _ = woken.blocking_recv();
            drop(guard);
            if self.now() >= deadline || self.lock().released {
                return;
            }
        }
    }

    /// While nobody runs and nothing is in flight: time jumps to the earliest wake-up, and that
    /// sleeper is woken (sleepers outside the lockstep, and on, up to the first actor).
    fn advance(s: &mut State) {
        while s.running == 0 && s.in_flight == 0 && !s.released {
            let Some(Reverse((at, _, seq))) = s.queue.pop() else {
                return;
            };
            let Some(waiter) = s.waiters.remove(&seq) else {
                continue;
            };
            s.now = s.now.max(at);
            s.progress += 1;
            if let Some(id) = waiter.actor
                && let Some((_, status)) = s.actors.get_mut(&id)
            {
                *status = Status::Running;
                s.running += 1;
            }
            // A sleeper that is gone (its future dropped) is nobody: its guard, run before
            // or after this, finds it running and leaves it so.
            let _ = waiter.wake.send(());
        }
    }
}

/// Undoes a sleep that ends before its wake-up (its future dropped, as in a `select!`): the
/// actor runs again, its wake-up is taken back.
struct SleepGuard {
    clock: Arc<Lockstep>,
    actor: Option<u64>,
}

impl Drop for SleepGuard {
    fn drop(&mut self) {
        let Some(id) = self.actor else {
            return;
        };
        let mut s = self.clock.lock();
        if let Some((role, Status::Waiting(seq))) = s.actors.get(&id).copied() {
            s.waiters.remove(&seq);
            s.actors.insert(id, (role, Status::Running));
            s.running += 1;
        }
    }
}

/// The guard thread: counts messages as lost when nothing has moved for [`GUARD_PERIOD`] with
/// every actor asleep and messages in flight; ends with the clock.
fn guard(clock: Weak<Lockstep>) {
    let mut last = u64::MAX;
    loop {
        std::thread::sleep(GUARD_PERIOD);
        let Some(clock) = clock.upgrade() else {
            return;
        };
        let mut s = clock.lock();
        if s.released {
            return;
        }
        if s.progress == last && s.running == 0 && s.in_flight > 0 {
            tracing::error!(
                "simulated clock: {} message(s) in flight for {} s with every loop waiting; counted as lost, time goes on (this run is not reproducible)",
                s.in_flight,
                GUARD_PERIOD.as_secs()
            );
            s.lost += s.in_flight as u64;
            s.in_flight = 0;
            Lockstep::advance(&mut s);
        }
        last = s.progress;
    }
}

/// The calling thread kept on one CPU while this lives, and with it every thread it starts
/// meanwhile (a thread starts with its creator's CPUs): the actors of one lockstep rig, which run
/// one at a time and hand the turn over at each of their ticks (1 kHz, 333 Hz, 250 Hz, …). On
/// one CPU each hand-over is a switch on that CPU; spread over two, each was a cross-CPU wake-up,
/// and on this project's 2-vCPU VM a replay ran at 3.0–3.6× real time spread and 4.1–4.9× on one
/// CPU (the same bytes either way: the schedule is the lockstep's, not the OS's). Dropping it
/// gives the thread back its former CPUs; the threads it started keep the one.
#[derive(Debug)]
pub struct OneCpu {
    saved: nix::sched::CpuSet,
    cpu: usize,
    /// Affinity is the thread's: the guard stays on it.
    _thread: std::marker::PhantomData<*const ()>,
}

impl OneCpu {
    /// Keeps the calling thread on the `slot`-th of the CPUs it may run on (modulo their number:
    /// the workers of a pool take `slot` 0, 1, … and share the CPUs evenly). `None` where the OS
    /// refuses: the threads then run where the scheduler puts them, slower, with the same results.
    pub fn pin(slot: usize) -> Option<Self> {
        use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
        use nix::unistd::Pid;
        let this_thread = Pid::from_raw(0);
        let saved = sched_getaffinity(this_thread).ok()?;
        let allowed: Vec<usize> = (0..CpuSet::count())
            .filter(|&cpu| saved.is_set(cpu).unwrap_or(false))
            .collect();
        let cpu = *allowed.get(slot % allowed.len().max(1))?;
        let mut one = CpuSet::new();
        one.set(cpu).ok()?;
        sched_setaffinity(this_thread, &one).ok()?;
        Some(Self {
            saved,
            cpu,
            _thread: std::marker::PhantomData,
        })
    }

    /// The CPU the thread is kept on.
    pub fn cpu(&self) -> usize {
        self.cpu
    }
}

impl Drop for OneCpu {
    fn drop(&mut self) {
        let _ = nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &self.saved);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `period_ms`-periodic blocking actors for `until_ms` simulated ms, each logging
    /// (time in ms, its name) at every turn.
    fn periodic(
        clock: &Arc<Lockstep>,
        actors: &[(&'static str, Role, u64)],
        until_ms: u64,
    ) -> Vec<(u64, &'static str)> {
        let log = Arc::new(Mutex::new(Vec::new()));
        let main = clock.enter(Role::Application);
        let threads: Vec<_> = actors
            .iter()
            .map(|&(name, role, period)| {
                let actor = clock.actor(role);
                let log = log.clone();
                let epoch = clock.epoch;
                std::thread::spawn(move || {
                    let mut t = 0;
                    while t <= until_ms {
                        actor.sleep_until_blocking(epoch + Duration::from_millis(t));
                        let now = actor.clock().elapsed().as_millis() as u64;
                        log.lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push((now, name));
                        t += period;
                    }
                })
            })
            .collect();
        // The main actor sleeps past the end, letting the others run.
        main.actor()
            .sleep_until_blocking(clock.epoch + Duration::from_millis(until_ms + 1));
        for t in threads {
            t.join()
                .unwrap_or_else(|_| panic!("an actor's thread panicked"));
        }
        drop(main);
        let log = log.lock().unwrap_or_else(|p| p.into_inner());
        log.clone()
    }

    #[test]
    fn actors_take_turns_in_time_order_and_ties_go_to_the_device() {
        let actors = [("app", Role::Application, 2), ("device", Role::Device, 3)];
        let log = periodic(&Lockstep::new(), &actors, 6);
        assert_eq!(
            log,
            vec![
                (0, "device"),
                (0, "app"),
                (2, "app"),
                (3, "device"),
                (4, "app"),
                (6, "device"),
                (6, "app"),
            ]
        );
        // The same on a second clock: the schedule is a function of the actors alone.
        assert_eq!(periodic(&Lockstep::new(), &actors, 6), log);
    }

    #[test]
    fn time_stands_still_while_a_message_is_in_flight() {
        let clock = Lockstep::new();
        let main = clock.enter(Role::Application);
        let ticker = clock.actor(Role::Device);
        let ticks = Arc::new(Mutex::new(Vec::new()));
        let thread = {
            let ticks = ticks.clone();
            let epoch = clock.epoch;
            std::thread::spawn(move || {
                for k in 0..=10 {
                    ticker.sleep_until_blocking(epoch + Duration::from_millis(k));
                    ticks
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .push(ticker.clock().elapsed());
                }
            })
        };
        clock.sent();
        // Main sleeps; the ticker may run its turn at 0 ms but time cannot move past it.
        let receiver = {
            let clock = clock.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(50));
                let at = clock.elapsed();
                clock.handled();
                at
            })
        };
        main.actor()
            .sleep_until_blocking(clock.epoch + Duration::from_millis(10));
        assert_eq!(
            receiver
                .join()
                .unwrap_or_else(|_| panic!("an actor's thread panicked")),
            Duration::ZERO,
            "time moved with a message in flight"
        );
        thread
            .join()
            .unwrap_or_else(|_| panic!("an actor's thread panicked"));
        assert_eq!(ticks.lock().unwrap_or_else(|p| p.into_inner()).len(), 11);
        assert_eq!(clock.elapsed(), Duration::from_millis(10));
        assert_eq!(clock.lost(), 0);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_sleep_given_up_in_a_select_leaves_its_actor_running() {
        let clock = Lockstep::new();
        // While the test's thread runs as an actor, time stands still.
        let main = clock.enter(Role::Application);
        let actor = clock.actor(Role::Application);
        let far = clock.now() + Duration::from_secs(60);
        tokio::select! {
            biased;
            () = actor.sleep_until(far) => panic!("time moved while an actor ran"),
            () = std::future::ready(()) => {}
        }
        drop(main);
        // The actor whose sleep was given up runs: a second actor's turn cannot come.
        let other = clock.actor(Role::Device);
        let woke = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let task = {
            let woke = woke.clone();
            tokio::spawn(async move {
                other.sleep_until(other.clock().now()).await;
                woke.store(true, std::sync::atomic::Ordering::SeqCst);
            })
        };
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert!(!woke.load(std::sync::atomic::Ordering::SeqCst));
        assert_eq!(clock.elapsed(), Duration::ZERO);
        // Its sleep hands the turn over.
        actor
            .sleep_until(clock.now() + Duration::from_millis(1))
            .await;
        task.await.unwrap_or_else(|e| panic!("{e}"));
        assert!(woke.load(std::sync::atomic::Ordering::SeqCst));
        assert_eq!(clock.elapsed(), Duration::from_millis(1));
    }

    /// The CPUs the calling thread may run on.
    fn cpus() -> Vec<usize> {
        let set = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0))
            .unwrap_or_else(|e| panic!("sched_getaffinity: {e}"));
        (0..nix::sched::CpuSet::count())
            .filter(|&c| set.is_set(c).unwrap_or(false))
            .collect()
    }

    #[test]
    fn one_cpu_keeps_the_thread_and_those_it_starts_on_one_cpu_and_gives_the_rest_back() {
        // On a thread of its own: the test harness's threads are left as they were.
        std::thread::spawn(|| {
            let before = cpus();
            for slot in [0, 1, before.len(), before.len() + 1] {
                let Some(pinned) = OneCpu::pin(slot) else {
                    panic!("slot {slot}: the OS refused to pin the thread");
                };
                let cpu = before[slot % before.len()];
                assert_eq!(pinned.cpu(), cpu, "slot {slot}");
                assert_eq!(cpus(), vec![cpu], "slot {slot}: this thread");
                let started = std::thread::spawn(cpus)
                    .join()
                    .unwrap_or_else(|_| panic!("the started thread panicked"));
                assert_eq!(
                    started,
                    vec![cpu],
                    "slot {slot}: a thread started meanwhile"
                );
                drop(pinned);
                assert_eq!(cpus(), before, "slot {slot}: given back");
            }
        })
        .join()
        .unwrap_or_else(|_| panic!("the test's thread panicked"));
    }
}
