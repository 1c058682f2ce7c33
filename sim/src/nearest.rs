//! Exact nearest-neighbour queries on a small point cloud, through a uniform grid of cells.
//!
//! ICP asks a step's cloud (a few hundred points on a surface) for the nearest point of a
//! few hundred queries that already lie close to it, iteration after iteration: seeded with
//! the last iteration's answer, a query scans only the few cells within that distance.

/// A point set prepared for nearest-point queries.
pub struct Grid {
    /// The lower corner of cell (0, 0, 0), metres.
    lo: [f64; 3],
    /// 1 / cell side.
    inv: f64,
    side: f64,
    dims: [usize; 3],
    /// `points[starts[c]..starts[c + 1]]` lie in cell `c` (x fastest).
    starts: Vec<u32>,
    /// The points in cell order, each with its index in the input.
    points: Vec<([f64; 3], u32)>,
    /// Each input point's place in `points`.
    position: Vec<u32>,
}

/// The squared distance, summed in axis order.
fn dist2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

/// The points per occupied cell a grid aims at.
const PER_CELL: f64 = 4.0;

/// The most cells per point a grid is given.
const MAX_CELLS_PER_POINT: f64 = 16.0;

/// The shells of cells searched around a query for a first candidate.
const MAX_SHELL: usize = 2;

/// The most cells along one axis: a flat or stretched cloud still gets a small grid.
const MAX_DIM: usize = 256;

impl Grid {
    /// `None` for an empty set or one with a coordinate that is not finite.
    pub fn new(points: &[[f64; 3]]) -> Option<Grid> {
        if points.is_empty() || points.iter().flatten().any(|x| !x.is_finite()) {
            return None;
        }
        let mut lo = points[0];
        let mut hi = points[0];
        for p in points {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        let longest = ext[0].max(ext[1]).max(ext[2]);
        // About one cell per point over the box's volume (a surface's points then fill a
        // few per occupied cell), never finer than MAX_DIM cells along the longest side.
        let volume = ext.iter().map(|e| e.max(longest / MAX_DIM as f64)).product::<f64>();
        let mut g = Grid::empty(lo, ext, (volume / points.len() as f64).cbrt());
        let (mut cells, mut starts) = g.count(points);
        // A surface's points crowd into few of the cells: make them finer, to about
        // PER_CELL points per occupied cell, within MAX_CELLS_PER_POINT cells per point.
        let occupied = starts.iter().filter(|&&k| k > 0).count().max(1);
        let crowd = points.len() as f64 / occupied as f64;
        if crowd > 2.0 * PER_CELL {
            let finer = g.side * (PER_CELL / crowd).sqrt();
            let limit = (volume / (MAX_CELLS_PER_POINT * points.len() as f64)).cbrt();
            g = Grid::empty(lo, ext, finer.max(limit));
            (cells, starts) = g.count(points);
        }
        let n = starts.len() - 1;
        for c in 1..=n {
            starts[c] += starts[c - 1];
        }
        let mut fill = starts.clone();
        g.points.resize(points.len(), ([0.0; 3], 0));
        g.position.resize(points.len(), 0);
        for (i, (&c, p)) in cells.iter().zip(points).enumerate() {
            g.points[fill[c] as usize] = (*p, i as u32);
            g.position[i] = fill[c];
            fill[c] += 1;
        }
        g.starts = starts;
        Some(g)
    }

    /// A grid of cells of `side` (at least a MAX_DIM-th of the longest extent) over the box
    /// from `lo` of extent `ext`, with no points yet.
    fn empty(lo: [f64; 3], ext: [f64; 3], side: f64) -> Grid {
        let longest = ext[0].max(ext[1]).max(ext[2]);
        let side = side.max(longest / MAX_DIM as f64).max(1e-9);
        let inv = 1.0 / side;
        let dims = ext.map(|e| ((e * inv) as usize + 1).min(MAX_DIM));
        Grid { lo, inv, side, dims, starts: Vec::new(), points: Vec::new(), position: Vec::new() }
    }

    /// Each point's cell, and per cell c the count of its points at c + 1.
    fn count(&self, points: &[[f64; 3]]) -> (Vec<usize>, Vec<u32>) {
        let cells: Vec<usize> = points.iter().map(|p| self.cell_of(p)).collect();
        let mut starts = vec![0u32; self.dims.iter().product::<usize>() + 1];
        for &c in &cells {
            starts[c + 1] += 1;
        }
        (cells, starts)
    }

    /// The cell coordinate along axis `a` of `x`, clamped into the grid (NaN to 0). Through
    /// i64, which x86-64 converts to in one instruction (to usize it takes about ten).
    #[inline(always)]
    fn coord(&self, x: f64, a: usize) -> usize {
        (((x - self.lo[a]) * self.inv) as i64).clamp(0, self.dims[a] as i64 - 1) as usize
    }

    /// The cell coordinates of `p` moved by `by` along every axis, clamped into the grid.
    #[inline(always)]
    fn coords(&self, p: &[f64; 3], by: f64) -> [usize; 3] {
        [self.coord(p[0] + by, 0), self.coord(p[1] + by, 1), self.coord(p[2] + by, 2)]
    }

    fn cell_of(&self, p: &[f64; 3]) -> usize {
        let [x, y, z] = self.coords(p, 0.0);
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    /// The nearest point to `q` within `max_d2` (squared metres), as (squared distance, index
    /// in the input), or `None` when every point is farther. `hint` (an index in the input,
    /// such as the answer for a nearby query) only speeds the search up. Of points at exactly
    /// the same distance, any one.
    pub fn nearest_within(&self, q: &[f64; 3], max_d2: f64, hint: Option<usize>) -> Option<(f64, usize)> {
        let mut best = match hint {
            Some(h) => (dist2(self.point(h), q), h as u32),
            None => self.candidate(q),
        };
        // Every point nearer than the best so far lies in the cells that the box of that
        // radius around q overlaps (cell indices are monotone in the coordinate).
        // Widened by a hair for the rounding of the distances and of q -/+ reach.
        let reach = best.0.min(max_d2).sqrt() * (1.0 + 1e-9) + 1e-12;
        let lo = self.coords(q, -reach);
        let hi = self.coords(q, reach);
        let cells = (hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1) * (hi[2] - lo[2] + 1);
        if cells > self.points.len() {
            self.scan(0, self.starts.len() - 2, q, &mut best);
        } else {
            self.scan_block(lo, hi, q, &mut best);
        }
        (best.0 <= max_d2).then_some((best.0, best.1 as usize))
    }

    /// Some point near `q`, from the cells around its own: the nearest in the first shell of
    /// cells that holds any, or (INFINITY, 0) when none within MAX_SHELL does.
    fn candidate(&self, q: &[f64; 3]) -> (f64, u32) {
        let c = self.coords(q, 0.0);
        let mut best = (f64::INFINITY, 0u32);
        for r in 0..=MAX_SHELL {
            let lo = [c[0].saturating_sub(r), c[1].saturating_sub(r), c[2].saturating_sub(r)];
            let hi = [
                (c[0] + r).min(self.dims[0] - 1),
                (c[1] + r).min(self.dims[1] - 1),
                (c[2] + r).min(self.dims[2] - 1),
            ];
            self.scan_block(lo, hi, q, &mut best);
            if best.0.is_finite() {
                break;
            }
        }
        best
    }

    /// [`Grid::scan`] of the cells from `lo` to `hi` (inclusive, per axis).
    fn scan_block(&self, lo: [usize; 3], hi: [usize; 3], q: &[f64; 3], best: &mut (f64, u32)) {
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                let row = (z * self.dims[1] + y) * self.dims[0];
                self.scan(row + lo[0], row + hi[0], q, best);
            }
        }
    }

    /// The point of input index `i`.
    pub fn point(&self, i: usize) -> &[f64; 3] {
        &self.points[self.position[i] as usize].0
    }

    /// Offers the points of cells `from..=to` (in cell order) to `best`.
    fn scan(&self, from: usize, to: usize, q: &[f64; 3], best: &mut (f64, u32)) {
        let (a, b) = (self.starts[from] as usize, self.starts[to + 1] as usize);
        for (p, i) in &self.points[a..b] {
            let d = dist2(p, q);
            // A query's nearer points come in no order a predictor learns.
            *best = std::hint::select_unpredictable(d < best.0, (d, *i), *best);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn brute(points: &[[f64; 3]], q: &[f64; 3]) -> f64 {
        points.iter().map(|p| dist2(p, q)).fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn the_nearest_point_is_the_one_a_full_scan_finds() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for case in 0..200 {
            let n = r.random_range(1..700);
            // Surfaces (a box's faces), flat sheets and lines, as clouds and their parts are.
            let half = [r.random_range(0.0..0.1), r.random_range(0.0..0.1), r.random_range(0.0..0.1)];
            let points: Vec<[f64; 3]> = (0..n)
                .map(|_| {
                    let mut p: [f64; 3] = std::array::from_fn(|a| {
                        if half[a] > 0.0 { r.random_range(-half[a]..=half[a]) } else { 0.0 }
                    });
                    let face = r.random_range(0..3);
                    p[face] = if r.random_bool(0.5) { half[face] } else { -half[face] };
                    p
                })
                .collect();
            let grid = Grid::new(&points).unwrap();
            for _ in 0..50 {
                let q: [f64; 3] = std::array::from_fn(|_| r.random_range(-0.15..0.15));
                let max_d2 = if case % 2 == 0 { f64::INFINITY } else { 0.05 * 0.05 };
                let truth = brute(&points, &q);
                let hint = (case % 3 == 0).then(|| r.random_range(0..n));
                match grid.nearest_within(&q, max_d2, hint) {
                    Some((d2, i)) => {
                        assert_eq!(d2, truth, "case {case}");
                        assert_eq!(dist2(&points[i], &q), d2);
                    }
                    None => assert!(truth > max_d2, "case {case}: missed a point at {truth}"),
                }
            }
        }
    }

    #[test]
    fn one_point_and_repeated_points_are_found() {
        let g = Grid::new(&[[1.0, 2.0, 3.0]]).unwrap();
        assert_eq!(g.nearest_within(&[0.0, 0.0, 0.0], f64::INFINITY, None), Some((14.0, 0)));
        assert_eq!(g.nearest_within(&[0.0, 0.0, 0.0], 1.0, Some(0)), None);
        let g = Grid::new(&[[0.5; 3]; 5]).unwrap();
        assert_eq!(g.nearest_within(&[0.5; 3], 0.0, None).map(|h| h.0), Some(0.0));
        assert!(Grid::new(&[]).is_none());
        assert!(Grid::new(&[[f64::NAN, 0.0, 0.0]]).is_none());
    }
}
