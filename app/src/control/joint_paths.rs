//! A way between two poses through free space, for the tour's entry into a
//! branch: RRT-Connect (Kuffner and LaValle, 2000) in a box of joint
//! coordinates scaled to `[0, 1]`, then shortened by shortcuts.
//!
//! Written here, not taken from the registry: the `rrt` crate shortens its
//! paths with `thread_rng` (a plan would differ from run to run, where the
//! tour must be the same every time and its tests see it) and would bring a
//! second `rand` into the build. Here every draw comes from the given seed.

/// A point of the unit box.
pub type Point<const D: usize> = [f64; D];

fn distance<const D: usize>(a: &Point<D>, b: &Point<D>) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt()
}

/// `a` moved towards `b` by at most `step`.
fn towards<const D: usize>(a: &Point<D>, b: &Point<D>, step: f64) -> Point<D> {
    let d = distance(a, b);
    if d <= step {
        return *b;
    }
    let f = step / d;
    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * f)
}

/// Every point of the segment `a b` free, checked every `resolution`.
fn segment_free<const D: usize>(a: &Point<D>, b: &Point<D>, resolution: f64, free: &impl Fn(&Point<D>) -> bool) -> bool {
    let n = (distance(a, b) / resolution).ceil().max(1.0) as usize;
    (1..=n).all(|k| {
        let f = k as f64 / n as f64;
        free(&std::array::from_fn(|i| a[i] + (b[i] - a[i]) * f))
    })
}

struct Tree<const D: usize> {
    nodes: Vec<(Point<D>, Option<usize>)>,
}

impl<const D: usize> Tree<D> {
    fn nearest(&self, q: &Point<D>) -> usize {
        let mut best = (0, f64::INFINITY);
        for (k, (p, _)) in self.nodes.iter().enumerate() {
            let d = distance(p, q);
            if d < best.1 {
                best = (k, d);
            }
        }
        best.0
    }

    /// One step from the node nearest `q` towards it: the new node, and
    /// whether it is `q` itself.
    fn extend(&mut self, q: &Point<D>, s: &Search<'_, D, impl Fn(&Point<D>) -> bool>) -> Option<(usize, bool)> {
        let near = self.nearest(q);
        let from = self.nodes[near].0;
        let to = towards(&from, q, s.step);
        if !segment_free(&from, &to, s.resolution, s.free) {
            return None;
        }
        self.nodes.push((to, Some(near)));
        Some((self.nodes.len() - 1, to == *q))
    }

    /// The way from the root to node `k`.
    fn way_to(&self, mut k: usize) -> Vec<Point<D>> {
        let mut way = vec![self.nodes[k].0];
        while let Some(parent) = self.nodes[k].1 {
            way.push(self.nodes[parent].0);
            k = parent;
        }
        way.reverse();
        way
    }
}

/// What a search needs: which points are free, how far a step goes, how
/// finely a segment is checked.
pub struct Search<'a, const D: usize, F: Fn(&Point<D>) -> bool> {
    pub free: &'a F,
    pub step: f64,
    pub resolution: f64,
    /// Samples drawn at most.
    pub max_samples: usize,
    /// Shortcuts tried on the way found.
    pub shortcuts: usize,
    pub seed: u64,
}

impl<const D: usize, F: Fn(&Point<D>) -> bool> Search<'_, D, F> {
    /// A way from `start` to `goal` whose every segment is free, its
    /// corners first and last `start` and `goal`; none when the samples run
    /// out (or either end is not free).
    #[must_use]
    pub fn connect(&self, start: &Point<D>, goal: &Point<D>) -> Option<Vec<Point<D>>> {
        if !(self.free)(start) || !(self.free)(goal) {
            return None;
        }
        if segment_free(start, goal, self.resolution, self.free) {
            return Some(vec![*start, *goal]);
        }
        let mut rng = fastrand::Rng::with_seed(self.seed);
        let mut a = Tree {
            nodes: vec![(*start, None)],
        };
        let mut b = Tree {
            nodes: vec![(*goal, None)],
        };
        // `a` grows from the start while this is false
        let mut swapped = false;
        for _ in 0..self.max_samples {
            let q: Point<D> = std::array::from_fn(|_| rng.f64());
            if let Some((new, _)) = a.extend(&q, self) {
                let target = a.nodes[new].0;
                // the other tree reaches for the new node, step by step
                loop {
                    match b.extend(&target, self) {
                        Some((reached, true)) => {
                            let (mut from_a, mut from_b) = (a.way_to(new), b.way_to(reached));
                            from_b.pop(); // the meeting point, once
                            from_b.reverse();
                            from_a.extend(from_b);
                            if swapped {
                                from_a.reverse();
                            }
                            return Some(self.shorten(from_a, &mut rng));
                        }
                        Some((_, false)) => {}
                        None => break,
                    }
                }
            }
            std::mem::swap(&mut a, &mut b);
            swapped = !swapped;
        }
        None
    }

    /// Shortcuts between two corners of `way` where the segment is free.
    fn shorten(&self, mut way: Vec<Point<D>>, rng: &mut fastrand::Rng) -> Vec<Point<D>> {
        for _ in 0..self.shortcuts {
            if way.len() < 3 {
                break;
            }
            let i = rng.usize(..way.len() - 2);
            let j = rng.usize(i + 2..way.len());
            if segment_free(&way[i], &way[j], self.resolution, self.free) {
                way.drain(i + 1..j);
            }
        }
        way
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A wall across the square with a narrow gap at its top.
    fn free(p: &Point<2>) -> bool {
        !((0.45..=0.55).contains(&p[0]) && p[1] < 0.85)
    }

    #[test]
    fn finds_the_gap_in_a_wall_and_every_segment_of_its_way_is_free() {
        let s = Search {
            free: &free,
            step: 0.05,
            resolution: 0.005,
            max_samples: 5000,
            shortcuts: 100,
            seed: 7,
        };
        let way = s.connect(&[0.1, 0.1], &[0.9, 0.1]).expect("a way through the gap");
        assert_eq!(way.first(), Some(&[0.1, 0.1]));
        assert_eq!(way.last(), Some(&[0.9, 0.1]));
        assert!(way.len() >= 3, "around the wall: {way:?}");
        assert!(way.iter().any(|p| p[1] > 0.85), "through the gap: {way:?}");
        for w in way.windows(2) {
            assert!(segment_free(&w[0], &w[1], 0.001, &free), "{w:?}");
        }
        // the same seed, the same way
        assert_eq!(s.connect(&[0.1, 0.1], &[0.9, 0.1]), Some(way));
    }

    #[test]
    fn a_closed_wall_or_a_blocked_end_gives_no_way() {
        let closed = |p: &Point<2>| !(0.45..=0.55).contains(&p[0]);
        let s = Search {
            free: &closed,
            step: 0.05,
            resolution: 0.005,
            max_samples: 500,
            shortcuts: 10,
            seed: 1,
        };
        assert_eq!(s.connect(&[0.1, 0.5], &[0.9, 0.5]), None);
        assert_eq!(s.connect(&[0.5, 0.5], &[0.9, 0.5]), None, "the start in the wall");
    }
}
