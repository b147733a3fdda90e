//! Built plans by key, bounded: a robot whose frame size or options change now and then
//! keeps the plans it uses, not every plan it ever built. The least recently used plan is
//! dropped (with its GPU buffers) when a new one would exceed the capacity.

use std::collections::HashMap;
use std::hash::Hash;

/// Plans an engine keeps unless told otherwise ([`crate::Engine::set_plan_capacity`]).
pub const DEFAULT_PLAN_CAPACITY: usize = 8;

pub(crate) struct PlanCache<K, V> {
    entries: HashMap<K, (V, u64)>,
    clock: u64,
    capacity: usize,
}

impl<K: Hash + Eq + Clone, V> PlanCache<K, V> {
    pub(crate) fn new(capacity: usize) -> Self {
        PlanCache {
            entries: HashMap::new(),
            clock: 0,
            capacity: capacity.max(1),
        }
    }

    pub(crate) fn contains(&self, key: &K) -> bool {
        self.entries.contains_key(key)
    }

    /// Inserts a plan, first dropping the least recently used ones to make room.
    pub(crate) fn insert(&mut self, key: K, value: V) {
        self.keep_at_most(self.capacity - 1);
        self.clock += 1;
        self.entries.insert(key, (value, self.clock));
    }

    /// The plan for `key`, marked as just used.
    pub(crate) fn get_mut(&mut self, key: &K) -> Option<&mut V> {
        self.clock += 1;
        let clock = self.clock;
        self.entries.get_mut(key).map(|(v, used)| {
            *used = clock;
            v
        })
    }

    pub(crate) fn get(&self, key: &K) -> Option<&V> {
        self.entries.get(key).map(|(v, _)| v)
    }

    pub(crate) fn values(&self) -> impl Iterator<Item = &V> {
        self.entries.values().map(|(v, _)| v)
    }

    pub(crate) fn len(&self) -> usize {
        self.entries.len()
    }

    pub(crate) fn clear(&mut self) {
        self.entries.clear();
    }

    /// Changes the capacity, dropping the least recently used plans beyond it.
    pub(crate) fn set_capacity(&mut self, capacity: usize) {
        self.capacity = capacity.max(1);
        self.keep_at_most(self.capacity);
    }

    /// Drops the least recently used plans until at most `n` remain.
    fn keep_at_most(&mut self, n: usize) {
        while self.entries.len() > n {
            let oldest = self
                .entries
                .iter()
                .min_by_key(|(_, (_, used))| *used)
                .map(|(k, _)| k.clone())
                .expect("not empty");
            self.entries.remove(&oldest);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_least_recently_used_plan_goes_first() {
        let mut c = PlanCache::new(2);
        c.insert("a", 1);
        c.insert("b", 2);
        assert_eq!(c.get_mut(&"a"), Some(&mut 1)); // a is now newer than b
        c.insert("c", 3);
        assert!(c.contains(&"a") && c.contains(&"c") && !c.contains(&"b"));
        c.set_capacity(1);
        assert!(c.contains(&"c") && c.len() == 1);
        c.clear();
        assert_eq!(c.len(), 0);
    }
}
