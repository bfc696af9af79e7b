//! A bounded history the screen shares: the newest items, and an `Arc`
//! copy of them that is rebuilt only after a change. A snapshot every 10 ms
//! must not copy 200 log lines each time, and the control thread must not
//! allocate for a copy nobody asked for.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::sync::Arc;

pub struct SharedRing<T> {
    items: VecDeque<T>,
    capacity: usize,
    shared: RefCell<Option<Arc<Vec<T>>>>,
}

impl<T: Clone> SharedRing<T> {
    #[must_use]
    pub fn new(capacity: usize) -> Self {
        Self {
            items: VecDeque::new(),
            capacity: capacity.max(1),
            shared: RefCell::new(None),
        }
    }

    /// Adds `item`, dropping the oldest when full.
    pub fn push(&mut self, item: T) {
        if self.items.len() >= self.capacity {
            self.items.pop_front();
        }
        self.items.push_back(item);
        self.shared.replace(None);
    }

    /// The items, oldest first, as one shared value.
    #[must_use]
    pub fn shared(&self) -> Arc<Vec<T>> {
        self.shared
            .borrow_mut()
            .get_or_insert_with(|| Arc::new(self.items.iter().cloned().collect()))
            .clone()
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.items.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_newest_and_shares_one_copy_until_a_change() {
        let mut r = SharedRing::new(3);
        for k in 0..5 {
            r.push(k);
        }
        assert_eq!(*r.shared(), vec![2, 3, 4], "the oldest dropped");
        let (a, b) = (r.shared(), r.shared());
        assert!(Arc::ptr_eq(&a, &b), "no copy while nothing changed");
        r.push(5);
        let c = r.shared();
        assert!(!Arc::ptr_eq(&a, &c), "a change makes a new copy");
        assert_eq!(*c, vec![3, 4, 5]);
        assert_eq!(*a, vec![2, 3, 4], "the old copy is left as it was");
    }
}
