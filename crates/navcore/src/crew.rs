//! Helper threads that stay awake between a planner's decisions.
//!
//! A decision of LA-5 A = 5 with two AUVs, searched on two threads, takes 30–50 µs. A rayon pool
//! thread that has gone to sleep between two such decisions took a mean 2–4 µs to start on the next
//! (measured on this 2-core VM, 2026-12-22; 30–75 µs while another process was busy on the other
//! core), and the scope the planner spawned it in cost a wake-up per decision. A [`Crew`] keeps
//! its helpers spinning for a while after each decision instead, so that a whole mission's
//! decisions, which come one after the other, find them awake (0.2–0.3 µs to start).
//!
//! The helpers are rayon tasks ([`rayon::spawn`]), so they start only when a pool thread looks
//! for work: an idle one, or the calling thread itself when it next waits inside rayon (by then
//! the crew has usually been dropped, and the task ends at once). A decision never waits for a
//! helper to start: the calling thread takes every job that no helper takes. In a busy pool (a
//! sweep's runs, each on its own thread) helpers start only when a thread runs out of other work,
//! which rayon takes first when it steals (the oldest first); once started, a helper stays as long
//! as decisions keep coming within about a millisecond, spinning in between. A helper that has had
//! no work for [`LINGER_SPINS`] spins ends its task; the next decision spawns another.

use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;

/// How many times a helper with nothing to do waits a spin-loop hint (plus a load of the posted
/// work) before it ends: 1.0–1.15 ms on this VM's processor (measured; the hint's length
/// depends on the processor). Long enough to span the gap between two
/// decisions of a mission planned at once; short enough that a planner deciding once per ping
/// burns next to nothing.
const LINGER_SPINS: u32 = 1 << 15;

/// One unit of posted work: `call(work, workers, id)` runs the work on worker `id` of the
/// `len` workers; `epoch` is the post's.
struct Task {
    epoch: u64,
    work: *const (),
    workers: *mut (),
    len: usize,
    call: unsafe fn(*const (), *mut (), usize),
}

/// What a crew's helpers and the calling thread share.
#[derive(Default)]
struct Shared {
    /// The work of the decision in progress, or null between decisions. The calling thread sets it
    /// before it advances `epoch` and clears it when its own part is done; a helper touches the work
    /// only while it is counted in `active` and has seen this non-null after counting itself.
    task: AtomicPtr<Task>,
    /// Bumped once per posted decision. A helper joins a post only while it is the task's, and
    /// at most once.
    epoch: AtomicU64,
    /// Helpers inside the posted work.
    active: AtomicUsize,
    /// Whether helper `id` (1-based, as its worker) has a task spawned that has not ended.
    alive: Vec<AtomicBool>,
    /// Set when a helper's work panicked, for the calling thread to report.
    panicked: AtomicBool,
    /// Set when the crew is dropped: helpers end at once.
    dropped: AtomicBool,
}

/// Helpers for [`Crew::run`]: up to `helpers` other threads of the current rayon pool.
pub(crate) struct Crew {
    shared: Arc<Shared>,
}

impl Crew {
    /// A crew of at most `helpers` helpers; none is started until the first [`Crew::run`].
    pub(crate) fn new(helpers: usize) -> Self {
        Self {
            shared: Arc::new(Shared {
                alive: (0..helpers).map(|_| AtomicBool::new(false)).collect(),
                ..Default::default()
            }),
        }
    }

    /// Calls `work(&mut workers[0])` on this thread and `work(&mut workers[id])` on helper `id`
    /// (1 ≤ id < `workers.len()`, up to the crew's size) if it is awake in time to join; returns
    /// when every call has returned. `work` must share out what is to be done itself (the calls
    /// run at the same time, and a helper may not join at all). Panics, after every call has
    /// returned, if one panicked.
    pub(crate) fn run<W: Send, F: Fn(&mut W) + Sync>(&mut self, workers: &mut [W], work: &F) {
        assert!(!workers.is_empty(), "the calling thread needs a worker");
        let shared = &self.shared;
        let helpers = shared.alive.len().min(workers.len().saturating_sub(1));
        // A panic of a round whose calling thread panicked too has been reported with it.
        shared.panicked.store(false, Ordering::Release);
        // Only this thread (`&mut self`) posts, so the epoch is its own to count.
        let seen = shared.epoch.load(Ordering::Relaxed);
        for id in 1..=helpers {
            if !shared.alive[id - 1].swap(true, Ordering::AcqRel) {
                let shared = Arc::clone(shared);
                rayon::spawn(move || help(&shared, id, seen));
            }
        }
        let len = workers.len();
        let workers = workers.as_mut_ptr();
        let task = Task {
            epoch: seen + 1,
            work: work as *const F as *const (),
            workers: workers as *mut (),
            len,
            call: call::<W, F>,
        };
        shared
            .task
            .store(&task as *const Task as *mut Task, Ordering::SeqCst);
        shared.epoch.store(seen + 1, Ordering::Release);
        {
            // Closes the work and waits for the helpers inside it, even if this thread's part
            // panics: until then they may hold pointers into `workers` and `work`.
            let _close = Close(shared);
            // SAFETY: helpers only take workers 1..=helpers, so worker 0 is this thread's alone.
            work(unsafe { &mut *workers });
        }
        if shared.panicked.swap(false, Ordering::AcqRel) {
            panic!("a planner helper thread panicked");
        }
    }
}

impl Drop for Crew {
    fn drop(&mut self) {
        self.shared.dropped.store(true, Ordering::Release);
    }
}

/// A new crew of the same size: its helpers belong to one planner's workers.
impl Clone for Crew {
    fn clone(&self) -> Self {
        Self::new(self.shared.alive.len())
    }
}

impl std::fmt::Debug for Crew {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Crew")
            .field("helpers", &self.shared.alive.len())
            .finish_non_exhaustive()
    }
}

/// Clears the posted work and waits until no helper is inside it.
struct Close<'a>(&'a Shared);

impl Drop for Close<'_> {
    fn drop(&mut self) {
        self.0.task.store(std::ptr::null_mut(), Ordering::SeqCst);
        while self.0.active.load(Ordering::SeqCst) != 0 {
            std::hint::spin_loop();
        }
    }
}

/// `work` (an `F`) called on worker `id` of `workers` (a `[W]`).
///
/// # Safety
/// The pointers must be a live `F` and a live slice of more than `id` workers, worker `id` not
/// otherwise borrowed.
unsafe fn call<W, F: Fn(&mut W)>(work: *const (), workers: *mut (), id: usize) {
    let work = &*(work as *const F);
    work(&mut *(workers as *mut W).add(id))
}

/// Helper `id`'s task: joins each decision posted after `seen`, until it has waited
/// [`LINGER_SPINS`] spins for one or the crew is dropped.
fn help(shared: &Shared, id: usize, mut seen: u64) {
    let mut idle = 0;
    while idle < LINGER_SPINS && !shared.dropped.load(Ordering::Acquire) {
        let epoch = shared.epoch.load(Ordering::Acquire);
        if epoch == seen {
            idle += 1;
            std::hint::spin_loop();
            continue;
        }
        seen = epoch;
        idle = 0;
        // Counted before looking at the work, so that the calling thread, which clears the work
        // before it waits for the count to fall to zero, either waits for this helper or is seen
        // to have closed the work (both sequentially consistent).
        shared.active.fetch_add(1, Ordering::SeqCst);
        let task = shared.task.load(Ordering::SeqCst);
        // SAFETY: the work is posted, and cannot be closed while this helper is active. A task of
        // a later post than the one seen is left for the next turn of the loop, which sees its
        // epoch: so a helper joins each post at most once.
        if let Some(task) =
            unsafe { task.as_ref() }.filter(|task| task.epoch == seen && id < task.len)
        {
            // SAFETY: worker `id` is this helper's alone: one task per id is alive at a time,
            // and the calling thread takes worker 0.
            let ran = panic::catch_unwind(AssertUnwindSafe(|| unsafe {
                (task.call)(task.work, task.workers, id)
            }));
            if ran.is_err() {
                shared.panicked.store(true, Ordering::Release);
            }
        }
        shared.active.fetch_sub(1, Ordering::SeqCst);
    }
    shared.alive[id - 1].store(false, Ordering::Release);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a pool")
    }

    /// Many rounds in a row, each sharing out its items through a counter: every item is done
    /// exactly once per round, by whichever thread takes it, the calling thread's worker takes
    /// part in every round, and the helper takes part in some (it is awake between rounds).
    #[test]
    fn every_round_does_all_its_work_once_with_the_helpers_that_join() {
        pool(2).install(|| {
            let mut crew = Crew::new(1);
            let mut workers = vec![(0u64, 0u64); 2];
            let mut helped = 0;
            for round in 0..2000u64 {
                let next = AtomicUsize::new(0);
                let items = 50;
                let done: Vec<AtomicUsize> = (0..items).map(|_| AtomicUsize::new(0)).collect();
                workers.iter_mut().for_each(|w| *w = (0, 0));
                crew.run(&mut workers, &|w: &mut (u64, u64)| {
                    w.0 += 1;
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        if k >= items {
                            break;
                        }
                        done[k].fetch_add(1, Ordering::Relaxed);
                        w.1 += round;
                        // Long enough (about a microsecond) for a helper to join the round.
                        for _ in 0..200 {
                            std::hint::spin_loop();
                        }
                    }
                });
                assert!(done.iter().all(|d| d.load(Ordering::Relaxed) == 1));
                assert_eq!(workers[0].0, 1, "the calling thread works every round");
                assert!(workers[1].0 <= 1, "a helper joins a round at most once");
                assert_eq!(workers[0].1 + workers[1].1, round * items as u64);
                helped += workers[1].0;
            }
            assert!(helped > 0, "the helper never joined");
        });
    }

    /// With no pool thread free (the only one is the caller) the caller does everything.
    #[test]
    fn a_crew_in_a_busy_pool_works_alone() {
        pool(1).install(|| {
            let mut crew = Crew::new(1);
            let mut workers = vec![0usize; 2];
            let next = AtomicUsize::new(0);
            crew.run(&mut workers, &|w: &mut usize| {
                while next.fetch_add(1, Ordering::Relaxed) < 10 {
                    *w += 1;
                }
            });
            assert_eq!(workers, [10, 0]);
        });
    }

    /// A helper's panic reaches the calling thread, after the round, and the crew works on.
    #[test]
    fn a_helpers_panic_is_reported_by_the_caller() {
        pool(2).install(|| {
            let mut crew = Crew::new(1);
            let mut workers = vec![0usize, 1];
            let mut reported = false;
            for _ in 0..2000 {
                let go = AtomicBool::new(false);
                let outcome = panic::catch_unwind(AssertUnwindSafe(|| {
                    crew.run(&mut workers, &|w: &mut usize| {
                        if *w == 1 {
                            go.store(true, Ordering::Release);
                            panic!("helper fails");
                        }
                        // The caller waits a little for the helper, so that most rounds have it.
                        for _ in 0..100_000 {
                            if go.load(Ordering::Acquire) {
                                break;
                            }
                            std::hint::spin_loop();
                        }
                    })
                }));
                if let Err(e) = outcome {
                    let message = e.downcast_ref::<&str>().copied().unwrap_or_default();
                    assert_eq!(message, "a planner helper thread panicked");
                    reported = true;
                    break;
                }
            }
            assert!(reported, "the helper's panic was never reported");
        });
    }
}
