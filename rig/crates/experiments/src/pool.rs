//! A fixed number of worker threads over a list of jobs, for runs whose jobs are independent
//! (evaluated episodes, recorded demos): each worker takes the next job not yet taken, the
//! caller hears of each as it ends, and the results come back in the jobs' order whatever the
//! number of workers.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Runs `work` over `jobs` on `workers` threads (at least one, at most one per job), named
/// `name-0`, `name-1`, …; `work` hears which worker runs the job (0, 1, …) and the job. `done`
/// hears of each job as it ends, in the order they end: its index, its result and the wall time
/// it took. The first error (of a job or of `done`) stops the run: no job starts after it, those
/// under way end, and it is returned. A worker that cannot be started is `spawn_error`'s error.
pub fn run_ordered<J, R, E>(
    jobs: &[J],
    workers: usize,
    name: &str,
    work: &(dyn Fn(usize, &J) -> Result<R, E> + Sync),
    done: &mut dyn FnMut(usize, &R, Duration) -> Result<(), E>,
    spawn_error: fn(std::io::Error) -> E,
) -> Result<Vec<R>, E>
where
    J: Sync,
    R: Send,
    E: Send,
{
    let n = jobs.len();
    let next = AtomicUsize::new(0);
    let (sender, receiver) = std::sync::mpsc::channel();
    std::thread::scope(|scope| {
        for w in 0..workers.clamp(1, n.max(1)) {
            let (sender, next) = (sender.clone(), &next);
            let spawned = std::thread::Builder::new()
                .name(format!("{name}-{w}"))
                .spawn_scoped(scope, move || {
                    loop {
                        let index = next.fetch_add(1, Ordering::SeqCst);
                        let Some(job) = jobs.get(index) else {
                            break;
                        };
                        let started = Instant::now();
                        let result = work(w, job);
                        if sender.send((index, result, started.elapsed())).is_err() {
                            break;
                        }
                    }
                });
            if let Err(e) = spawned {
                next.store(n, Ordering::SeqCst);
                return Err(spawn_error(e));
            }
        }
        drop(sender);
        let mut results: Vec<Option<R>> = (0..n).map(|_| None).collect();
        let mut first_error = None;
        for (index, result, wall) in receiver {
            let outcome = result.and_then(|result| {
                done(index, &result, wall)?;
                results[index] = Some(result);
                Ok(())
            });
            if let Err(e) = outcome {
                // No new job starts; those under way end.
                next.store(n, Ordering::SeqCst);
                first_error.get_or_insert(e);
            }
        }
        match first_error {
            Some(e) => Err(e),
            None => Ok(results.into_iter().flatten().collect()),
        }
    })
}
