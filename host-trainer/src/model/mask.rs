//! The dilated-attention key pattern, computed from absolute sample indices.
//!
//! Branch `(span, r)` of a block lets position `t` attend to itself and to the `span / r` most
//! recent positions `s < t` with `s mod r == 0`. The branches of a block are combined as one
//! softmax over the union of their keys (what LongNet's softmax-denominator weighting
//! computes). Each key carries a learned bias for its *slot* (self, or the j-th most recent
//! key of a branch): relative position in units of the branch's dilation, so nothing depends
//! on where a chunk starts. The integer engine on the MCU keeps exactly these keys in its
//! per-branch caches; the float model gathers them by slot ([`slot_keys`]), and
//! [`slot_table`] is the same pattern as a full query-by-key table (the reference the gather
//! form is tested against).

use super::config::BlockConfig;

/// Slot index used for "no attention" in [`slot_table`].
pub const NO_KEY: usize = usize::MAX;

/// Number of bias slots of a block: self plus every key of every branch.
pub fn slots(block: &BlockConfig) -> usize {
    1 + block.branches.iter().map(|b| b.keys()).sum::<usize>()
}

/// The slot of key `s` for query `t` (absolute indices), or `None` when `t` does not attend to
/// `s`. Indices may be negative (left padding before a series start).
pub fn slot(block: &BlockConfig, t: i64, s: i64) -> Option<usize> {
    if s == t {
        return Some(0);
    }
    if s > t {
        return None;
    }
    let mut base = 1;
    for b in &block.branches {
        let r = b.dilation as i64;
        if s.rem_euclid(r) == 0 {
            // Most recent multiple of r strictly before t, then count back.
            let newest = (t - 1).div_euclid(r) * r;
            let j = (newest - s) / r; // 0 for the newest key
            if (j as usize) < b.keys() {
                return Some(base + j as usize);
            }
        }
        base += b.keys();
    }
    None
}

/// Row-major `[len, len]` table of slots for a chunk whose first position has absolute index
/// `start`; [`NO_KEY`] where there is no attention.
pub fn slot_table(block: &BlockConfig, start: i64, len: usize) -> Vec<usize> {
    let mut out = vec![NO_KEY; len * len];
    for q in 0..len {
        for k in 0..=q {
            if let Some(s) = slot(block, start + q as i64, start + k as i64) {
                out[q * len + k] = s;
            }
        }
    }
    out
}

/// Key positions per query and slot for a chunk of `len` positions starting at absolute
/// index `start`: `(positions, present)`, both row-major `[len, slots]`. `positions` holds the
/// chunk-relative row of each slot's key (0 where absent); `present` is false for a slot
/// whose key lies before the chunk or belongs to an earlier branch (the union counts each
/// key once). This is the gather form of [`slot_table`] used by the float model.
pub fn slot_keys(block: &BlockConfig, start: i64, len: usize) -> (Vec<i64>, Vec<bool>) {
    let n = slots(block);
    let mut pos = vec![0i64; len * n];
    let mut present = vec![false; len * n];
    for q in 0..len {
        let t = start + q as i64;
        let mut put = |slot_index: usize, s: i64| {
            let row = s - start;
            if row >= 0 && slot(block, t, s) == Some(slot_index) {
                pos[q * n + slot_index] = row;
                present[q * n + slot_index] = true;
            }
        };
        put(0, t);
        let mut base = 1;
        for b in &block.branches {
            let r = b.dilation as i64;
            let newest = (t - 1).div_euclid(r) * r;
            for j in 0..b.keys() {
                put(base + j, newest - j as i64 * r);
            }
            base += b.keys();
        }
    }
    (pos, present)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::config::{BlockConfig, BranchConfig};

    fn block() -> BlockConfig {
        BlockConfig::new(vec![BranchConfig::new(4, 1), BranchConfig::new(16, 4)])
    }

    #[test]
    fn keys_are_self_recent_and_dilated_multiples() {
        let b = block();
        let t = 21;
        let keys: Vec<i64> = (0..=t).filter(|&s| slot(&b, t, s).is_some()).collect();
        // Near branch: 17..20; far branch: the four most recent multiples of 4 before 21.
        assert_eq!(keys, vec![8, 12, 16, 17, 18, 19, 20, 21]);
        assert_eq!(slot(&b, t, 20), Some(1));
        assert_eq!(slot(&b, t, 16), Some(5 + 1)); // far branch j = 1 (its j = 0 is 20, owned by the near branch)
        assert_eq!(slot(&b, t, 8), Some(5 + 3));
        assert_eq!(slots(&b), 9);
    }

    #[test]
    fn gather_form_matches_the_table() {
        let b = block();
        for start in [-7i64, 0, 5, 16] {
            let len = 45;
            let table = slot_table(&b, start, len);
            let (pos, present) = slot_keys(&b, start, len);
            let n = slots(&b);
            for q in 0..len {
                let mut from_gather: Vec<(usize, usize)> = (0..n)
                    .filter(|&j| present[q * n + j])
                    .map(|j| (pos[q * n + j] as usize, j))
                    .collect();
                from_gather.sort_unstable();
                let from_table: Vec<(usize, usize)> = (0..len)
                    .filter(|&k| table[q * len + k] != NO_KEY)
                    .map(|k| (k, table[q * len + k]))
                    .collect();
                assert_eq!(from_gather, from_table, "start {start}, query {q}");
            }
        }
    }

    #[test]
    fn pattern_depends_only_on_relative_position_within_the_period() {
        let b = block();
        let a = slot_table(&b, 3, 40);
        let c = slot_table(&b, 3 + 16 * 5, 40);
        assert_eq!(a, c);
        assert_ne!(a, slot_table(&b, 4, 40));
        // Negative indices (left padding) follow the same rule.
        assert_eq!(slot(&b, 1, -4), Some(5 + 1));
    }
}
