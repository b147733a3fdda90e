//! Activation memory planning: tensors whose lifetimes do not overlap share a buffer.
//!
//! Each activation is an interval [first_use, last_use] of op indices (inclusive) and a
//! size. Slots are whole buffers rather than offsets in one buffer, because wgpu tracks
//! usage per buffer: an op that reads one slot and writes another must see two buffers.

/// One activation's lifetime and size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lifetime {
    pub first_use: usize,
    pub last_use: usize,
    pub bytes: u64,
}

/// The result: a slot per activation and each slot's size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArenaLayout {
    pub slot_of: Vec<usize>,
    pub slot_bytes: Vec<u64>,
}

impl ArenaLayout {
    pub fn total_bytes(&self) -> u64 {
        self.slot_bytes.iter().sum()
    }
}

/// Greedy best-fit assignment in order of first use: a free slot that is big enough and
/// smallest wins; else the largest free slot grows; else a new slot opens.
pub fn plan_arena(lifetimes: &[Lifetime]) -> ArenaLayout {
    let mut order: Vec<usize> = (0..lifetimes.len()).collect();
    order.sort_by_key(|&i| {
        (
            lifetimes[i].first_use,
            std::cmp::Reverse(lifetimes[i].bytes),
        )
    });
    let mut slot_of = vec![usize::MAX; lifetimes.len()];
    let mut slot_bytes: Vec<u64> = Vec::new();
    let mut busy_until: Vec<usize> = Vec::new();
    for i in order {
        let t = lifetimes[i];
        let free = (0..slot_bytes.len()).filter(|&s| busy_until[s] < t.first_use);
        let fitting = free
            .clone()
            .filter(|&s| slot_bytes[s] >= t.bytes)
            .min_by_key(|&s| slot_bytes[s]);
        let slot = match fitting.or_else(|| free.max_by_key(|&s| slot_bytes[s])) {
            Some(s) => s,
            None => {
                slot_bytes.push(0);
                busy_until.push(0);
                slot_bytes.len() - 1
            }
        };
        slot_bytes[slot] = slot_bytes[slot].max(t.bytes);
        busy_until[slot] = t.last_use;
        slot_of[i] = slot;
    }
    ArenaLayout {
        slot_of,
        slot_bytes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lt(first_use: usize, last_use: usize, bytes: u64) -> Lifetime {
        Lifetime {
            first_use,
            last_use,
            bytes,
        }
    }

    #[test]
    fn overlapping_lifetimes_never_share_a_slot() {
        // A pseudo-random chain of ops with varied lifetimes.
        let mut ls = Vec::new();
        let mut seed = 12345u32;
        for op in 0..200 {
            seed = seed.wrapping_mul(1664525).wrapping_add(1013904223);
            let span = (seed >> 24) as usize % 7;
            ls.push(lt(op, op + span, 64 + (seed >> 16) as u64 % 4096));
        }
        let layout = plan_arena(&ls);
        for i in 0..ls.len() {
            assert!(layout.slot_bytes[layout.slot_of[i]] >= ls[i].bytes);
            for j in i + 1..ls.len() {
                let overlap =
                    ls[i].first_use <= ls[j].last_use && ls[j].first_use <= ls[i].last_use;
                if overlap {
                    assert_ne!(
                        layout.slot_of[i], layout.slot_of[j],
                        "{:?} and {:?} share a slot",
                        ls[i], ls[j]
                    );
                }
            }
        }
        let naive: u64 = ls.iter().map(|l| l.bytes).sum();
        assert!(
            layout.total_bytes() * 4 < naive,
            "reuse saved too little: {} of {naive}",
            layout.total_bytes()
        );
    }

    #[test]
    fn a_chain_needs_two_slots() {
        // x0 -> x1 -> x2 -> x3: each tensor is read by the next op only.
        let ls: Vec<_> = (0..4).map(|i| lt(i, i + 1, 100)).collect();
        let layout = plan_arena(&ls);
        assert_eq!(layout.slot_bytes.len(), 2);
        assert_eq!(layout.total_bytes(), 200);
    }
}
