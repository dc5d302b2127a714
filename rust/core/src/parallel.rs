//! Parallel work that a caller can cancel: one convention for every loop of
//! the crate (and of the neural fields). A cancel flag is an `AtomicBool`
//! the caller sets from another thread; work checks it with [`check`] before
//! each item it starts, and a cancelled operation returns `Err(Cancelled)`
//! and nothing else. Results keep their items' order, so what a loop returns
//! does not depend on the thread count or the scheduling.

use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use rayon::prelude::*;

use crate::output::Cancelled;

/// Indices per chunk in [`map_chunks`]: enough work per task to amortise the
/// scheduling, and four-ray lockstep batches that rarely run short.
pub const CHUNK: usize = 256;

/// `Err(Cancelled)` once `cancel` is set.
#[inline]
pub fn check(cancel: &AtomicBool) -> Result<(), Cancelled> {
    if cancel.load(Ordering::Relaxed) {
        Err(Cancelled)
    } else {
        Ok(())
    }
}

/// `f` on every item in parallel, results in the items' order. An item
/// starts only while `cancel` is unset; the whole is `Err(Cancelled)` if
/// `cancel` was set by the end or any item answered `Err(Cancelled)`.
pub fn try_map<I: Sync, T: Send>(
    items: &[I],
    cancel: &AtomicBool,
    f: impl Fn(&I) -> Result<T, Cancelled> + Sync,
) -> Result<Vec<T>, Cancelled> {
    let out: Vec<Result<T, Cancelled>> = items
        .par_iter()
        .map(|item| {
            check(cancel)?;
            f(item)
        })
        .collect();
    check(cancel)?;
    out.into_iter().collect()
}

/// `f` on the indices 0..n in chunks of [`CHUNK`], in parallel: `f` gets a
/// range and returns one result per index, in order. `done` counts the
/// indices finished.
pub fn map_chunks<T: Send>(
    n: usize,
    done: &AtomicUsize,
    cancel: &AtomicBool,
    f: impl Fn(Range<usize>) -> Vec<T> + Sync,
) -> Result<Vec<T>, Cancelled> {
    let chunks: Vec<Range<usize>> = (0..n.div_ceil(CHUNK)).map(|c| c * CHUNK..((c + 1) * CHUNK).min(n)).collect();
    let out = try_map(&chunks, cancel, |ids| {
        let out = f(ids.clone());
        done.fetch_add(ids.len(), Ordering::Relaxed);
        Ok(out)
    })?;
    Ok(out.into_iter().flatten().collect())
}

/// `f` on each index 0..n, in parallel chunks ([`map_chunks`]).
pub fn map_indexed<T: Send>(n: usize, done: &AtomicUsize, cancel: &AtomicBool, f: impl Fn(usize) -> T + Sync) -> Result<Vec<T>, Cancelled> {
    map_chunks(n, done, cancel, |ids| ids.map(&f).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_keep_the_order_and_done_counts_every_index() {
        let done = AtomicUsize::new(0);
        let n = 3 * CHUNK + 17;
        let out = map_indexed(n, &done, &AtomicBool::new(false), |i| 2 * i).unwrap();
        assert_eq!(out, (0..n).map(|i| 2 * i).collect::<Vec<_>>());
        assert_eq!(done.load(Ordering::Relaxed), n);
    }

    #[test]
    fn chunks_cover_the_indices_once() {
        let out = map_chunks(2 * CHUNK + 1, &AtomicUsize::new(0), &AtomicBool::new(false), |ids| {
            assert!(ids.len() <= CHUNK && !ids.is_empty());
            ids.collect()
        })
        .unwrap();
        assert_eq!(out, (0..2 * CHUNK + 1).collect::<Vec<_>>());
        assert!(map_chunks(0, &AtomicUsize::new(0), &AtomicBool::new(false), |ids| ids.collect::<Vec<_>>()).unwrap().is_empty());
    }

    #[test]
    fn a_set_flag_cancels_before_any_work() {
        let done = AtomicUsize::new(0);
        let cancel = AtomicBool::new(true);
        assert_eq!(check(&cancel), Err(Cancelled));
        assert_eq!(map_indexed(1000, &done, &cancel, |i| i), Err(Cancelled));
        assert_eq!(done.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn cancelling_midway_returns_nothing() {
        let cancel = AtomicBool::new(false);
        let items: Vec<usize> = (0..64).collect();
        let out = try_map(&items, &cancel, |&i| {
            if i == 10 {
                cancel.store(true, Ordering::Relaxed);
            }
            Ok(i)
        });
        assert_eq!(out, Err(Cancelled));
    }

    #[test]
    fn an_item_that_is_cancelled_cancels_the_whole() {
        let items = [1, 2, 3];
        let out = try_map(&items, &AtomicBool::new(false), |&i| if i == 2 { Err(Cancelled) } else { Ok(i) });
        assert_eq!(out, Err(Cancelled));
        assert_eq!(try_map(&items, &AtomicBool::new(false), |&i| Ok(i + 1)), Ok(vec![2, 3, 4]));
    }
}
