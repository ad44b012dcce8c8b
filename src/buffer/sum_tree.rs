//! A binary sum tree over the replay buffer's slots, with a min tree beside it: the
//! handbook's structure for prioritised replay (chapter 5.5.1), sampling slot `i` with
//! probability `p_i / sum p` and reading the smallest priority in O(log n).
//!
//! The trees are arrays of `2 * width` nodes (`width` the capacity rounded up to a power of
//! two), node 1 the root and node `k`'s children `2k` and `2k + 1`, leaves from `width`.
//! Unlike the handbook's, a parent is recomputed from its two children on every change
//! rather than moved by the difference, so no rounding drift builds up over millions of
//! updates, and sums are kept in f64 (priorities come in f32 TD errors).

/// Priorities of `capacity` slots, each 0 (never sampled) until set.
#[derive(Debug, Clone, PartialEq)]
pub struct SumTree {
    capacity: usize,
    width: usize,
    sums: Vec<f64>,
    /// Slots never set hold +infinity, so they never count as the minimum.
    mins: Vec<f64>,
}

impl SumTree {
    /// A tree of `capacity` slots (at least 1), all 0.
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let width = capacity.next_power_of_two();
        Self {
            capacity,
            width,
            sums: vec![0.0; 2 * width],
            mins: vec![f64::INFINITY; 2 * width],
        }
    }

    /// Bytes a tree of `capacity` slots holds (its two arrays of f64), for memory limits
    /// before allocating it.
    pub fn bytes_for(capacity: usize) -> usize {
        2 * 2 * capacity.max(1).next_power_of_two() * std::mem::size_of::<f64>()
    }

    /// Number of slots.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Sets slot `i`'s priority (finite, >= 0).
    ///
    /// # Panics
    ///
    /// If `i` is out of range or `priority` is negative or not finite: a caller's bug, as
    /// priorities are made by [`crate::buffer::Prioritized`] from finite TD errors.
    pub fn set(&mut self, i: usize, priority: f64) {
        assert!(i < self.capacity, "slot {i} of {}", self.capacity);
        assert!(
            priority.is_finite() && priority >= 0.0,
            "priority {priority} of slot {i}"
        );
        let mut k = self.width + i;
        self.sums[k] = priority;
        self.mins[k] = priority;
        while k > 1 {
            k /= 2;
            self.sums[k] = self.sums[2 * k] + self.sums[2 * k + 1];
            self.mins[k] = self.mins[2 * k].min(self.mins[2 * k + 1]);
        }
    }

    /// Slot `i`'s priority.
    pub fn get(&self, i: usize) -> f64 {
        self.sums[self.width + i]
    }

    /// The sum of all priorities.
    pub fn total(&self) -> f64 {
        self.sums[1]
    }

    /// The smallest priority of the slots set so far (+infinity before any).
    pub fn min(&self) -> f64 {
        self.mins[1]
    }

    /// The slot where the running sum of priorities, left to right, passes `mass`: slot `i`
    /// for `mass` in `[sum_{j<i} p_j, sum_{j<=i} p_j)`. A `mass` at or past the total (which
    /// rounding can give) picks the last slot with a priority, never an empty one.
    ///
    /// # Panics
    ///
    /// If every priority is 0.
    pub fn find(&self, mass: f64) -> usize {
        assert!(self.total() > 0.0, "sampling from a sum tree of zeros");
        let mut mass = mass.max(0.0);
        let mut k = 1;
        while k < self.width {
            let left = self.sums[2 * k];
            // `right > 0` keeps a mass lost to rounding at the boundary out of empty subtrees.
            if mass < left || self.sums[2 * k + 1] <= 0.0 {
                k *= 2;
            } else {
                mass -= left;
                k = 2 * k + 1;
            }
        }
        k - self.width
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_and_minimum_follow_every_update() {
        let mut t = SumTree::new(5);
        assert_eq!((t.total(), t.min()), (0.0, f64::INFINITY));
        for (i, p) in [0.5, 0.3, 0.7, 0.2].into_iter().enumerate() {
            t.set(i, p);
        }
        // The handbook's example (figure 5.4): total 1.7.
        assert!((t.total() - 1.7).abs() < 1e-12);
        assert_eq!(t.min(), 0.2);
        t.set(3, 0.9);
        assert!((t.total() - 2.4).abs() < 1e-12);
        assert_eq!(t.min(), 0.3);
        t.set(4, 0.05);
        assert_eq!(t.min(), 0.05);
        assert_eq!(t.get(2), 0.7);
    }

    #[test]
    fn find_walks_the_prefix_sums() {
        let mut t = SumTree::new(4);
        for (i, p) in [0.5, 0.3, 0.7, 0.2].into_iter().enumerate() {
            t.set(i, p);
        }
        // The handbook's retrievals (figure 5.5): 0.7 -> slot 1, 1.2 -> slot 2.
        assert_eq!(t.find(0.7), 1);
        assert_eq!(t.find(1.2), 2);
        assert_eq!(t.find(0.0), 0);
        assert_eq!(t.find(0.4999), 0);
        assert_eq!(t.find(0.5), 1);
        assert_eq!(t.find(1.69), 3);
        // Past the total: the last slot with a priority.
        assert_eq!(t.find(5.0), 3);
        t.set(3, 0.0);
        assert_eq!(t.find(5.0), 2, "never an empty slot");
        t.set(0, 0.0);
        assert_eq!(t.find(0.0), 1, "an empty slot has no mass");
    }

    #[test]
    fn a_capacity_that_is_not_a_power_of_two_leaves_the_padding_empty() {
        let mut t = SumTree::new(3);
        for i in 0..3 {
            t.set(i, 1.0);
        }
        assert_eq!(t.total(), 3.0);
        assert_eq!(t.find(2.999_999), 2);
        assert_eq!(t.find(3.5), 2);
    }
}
