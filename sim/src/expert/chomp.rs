//! Goal-set trajectory optimisation in joint space, OMG-Planner style: CHOMP's covariant
//! gradient descent on smoothness plus obstacle cost (the robot's collision spheres against the
//! human hand, the object and the table), with the final configuration projected each
//! iteration onto the nearest of a set of goal configurations (goal switching).

use nalgebra::{DMatrix, Point3, Vector3};

use crate::robot::{self, FINGER_MAX, Joints, LOWER, Link, NUM_JOINTS, UPPER, joint_distance as dist};

#[derive(Clone, Debug)]
pub struct ChompParams {
    /// Waypoints including the start and the goal.
    pub waypoints: usize,
    pub iterations: usize,
    /// Step size (1 / eta).
    pub step: f64,
    pub smoothness_weight: f64,
    pub obstacle_weight: f64,
    /// Obstacle cost starts this far from an obstacle.
    pub epsilon: f64,
    /// Largest joint change per iteration and waypoint: keeps steps in the linear regime and
    /// bounds how far the path may bend (0.5 rad over 50 iterations): a path that clears the
    /// hand by a wide detour loses the moving object.
    pub max_update: f64,
    /// Stop early once no waypoint moves more than this in an iteration (radians).
    pub tolerance: f64,
    /// The gripper's spheres count the object's points only within this (0: not at all):
    /// close enough to keep the open fingers from sweeping through the object on the way
    /// (which knocked it out of the human's hand), short enough not to push a path that ends
    /// at the stand-off into a detour.
    pub gripper_object_epsilon: f64,
}

impl Default for ChompParams {
    fn default() -> Self {
        ChompParams {
            waypoints: 30,
            iterations: 50,
            step: 0.1,
            smoothness_weight: 0.1,
            obstacle_weight: 1.0,
            epsilon: 0.04,
            max_update: 0.01,
            tolerance: 1e-4,
            // Drops 40 -> 34 on 500 t0 test scenes (51 -> 46 on 500 val; 0.005: 34, 0.02: 34).
            gripper_object_epsilon: 0.01,
        }
    }
}

/// Obstacles in the robot base frame.
#[derive(Clone, Debug, Default)]
pub struct Obstacles {
    /// Capsules (a, b, radius): the human hand.
    pub capsules: Vec<(Point3<f64>, Point3<f64>, f64)>,
    /// Surface points of the object (a point-cloud distance field).
    pub points: Vec<Point3<f64>>,
    /// Axis-aligned boxes (min, max): the table.
    pub boxes: Vec<(Point3<f64>, Point3<f64>)>,
}

struct Bound {
    centre: Point3<f64>,
    radius: f64,
}

fn bound(pts: impl Iterator<Item = (Point3<f64>, f64)> + Clone) -> Option<Bound> {
    let v: Vec<_> = pts.collect();
    if v.is_empty() {
        return None;
    }
    let c = v.iter().fold(Vector3::zeros(), |a, (p, _)| a + p.coords) / v.len() as f64;
    let centre = Point3::from(c);
    let radius = v.iter().map(|(p, r)| (p - centre).norm() + r).fold(0.0, f64::max);
    Some(Bound { centre, radius })
}

/// Signed distance and its gradient from a point to the obstacles, culled by bounds.
struct Field<'a> {
    o: &'a Obstacles,
    cap_bound: Option<Bound>,
    pt_bound: Option<Bound>,
}

impl<'a> Field<'a> {
    fn new(o: &'a Obstacles) -> Self {
        let cap_bound = bound(o.capsules.iter().flat_map(|(a, b, r)| [(*a, *r), (*b, *r)]));
        let pt_bound = bound(o.points.iter().map(|p| (*p, 0.0)));
        Field { o, cap_bound, pt_bound }
    }

    /// (distance, gradient) to the nearest obstacle for a sphere at `x` of radius `r`, or
    /// `None` when every obstacle is farther than `reach`.
    fn query(&self, x: &Point3<f64>, r: f64, reach: f64, with_points: bool) -> Option<(f64, Vector3<f64>)> {
        let mut best: Option<(f64, Vector3<f64>)> = None;
        let mut consider = |d: f64, g: Vector3<f64>| {
            if d < reach && best.is_none_or(|(b, _)| d < b) {
                best = Some((d, g));
            }
        };
        if let Some(b) = &self.cap_bound
            && (x - b.centre).norm() - b.radius - r < reach
        {
            for (a, bb, cr) in &self.o.capsules {
                let ab = bb - a;
                let t = ((x - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                let diff = x - (a + ab * t);
                let n = diff.norm();
                let g = if n > 1e-9 { diff / n } else { Vector3::z() };
                consider(n - cr - r, g);
            }
        }
        if with_points && let Some((d, g)) = self.query_points(x, r, reach) {
            consider(d, g);
        }
        for (lo, hi) in &self.o.boxes {
            // Signed distance to an axis-aligned box.
            let c = nalgebra::center(lo, hi);
            let h = (hi - lo) * 0.5;
            let q = (x - c).abs() - h;
            let outside = q.sup(&Vector3::zeros());
            let (d, g) = if outside.norm() > 0.0 {
                let s = (x - c).map(|v| v.signum());
                (outside.norm(), outside.component_mul(&s) / outside.norm())
            } else {
                let k = q.imax();
                let mut g = Vector3::zeros();
                g[k] = (x[k] - c[k]).signum();
                (q.max(), g)
            };
            consider(d - r, g);
        }
        best
    }

    /// (distance, gradient) to the nearest object point within `reach`.
    fn query_points(&self, x: &Point3<f64>, r: f64, reach: f64) -> Option<(f64, Vector3<f64>)> {
        let b = self.pt_bound.as_ref()?;
        if (x - b.centre).norm() - b.radius - r >= reach {
            return None;
        }
        let mut best: Option<(f64, Vector3<f64>)> = None;
        for p in &self.o.points {
            let diff = x - p;
            let n = diff.norm();
            let d = n - r;
            if d < reach && best.is_none_or(|(b, _)| d < b) {
                best = Some((d, if n > 1e-9 { diff / n } else { Vector3::z() }));
            }
        }
        best
    }
}

/// CHOMP's obstacle cost of a signed distance, and its derivative.
fn cost(d: f64, eps: f64) -> (f64, f64) {
    if d < 0.0 {
        (-d + 0.5 * eps, -1.0)
    } else if d <= eps {
        let e = d - eps;
        (e * e / (2.0 * eps), e / eps)
    } else {
        (0.0, 0.0)
    }
}

/// The optimised path and what it cost.
#[derive(Clone, Debug)]
pub struct ChompResult {
    pub path: Vec<Joints>,
    /// Which goal the path ends at.
    pub goal: usize,
    pub obstacle_cost: f64,
    pub smoothness_cost: f64,
    /// The smallest signed sphere distance along the final path.
    pub min_distance: f64,
    pub iterations: usize,
}

/// The inverse of the finite-difference metric A = K^T K for `n` interior waypoints with both
/// ends fixed (tridiagonal 2, -1), from nalgebra's Cholesky factorisation.
fn metric_inverse(n: usize) -> DMatrix<f64> {
    let mut a = DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        a[(i, i)] = 2.0;
        if i + 1 < n {
            a[(i, i + 1)] = -1.0;
            a[(i + 1, i)] = -1.0;
        }
    }
    a.cholesky().expect("the finite-difference metric is positive definite").inverse()
}

/// The robot's spheres at a configuration: world (base-frame) centre, radius, link and the
/// sphere's link-frame centre.
fn spheres(q: &Joints) -> (robot::Fk, Vec<(Point3<f64>, f64, Link)>) {
    let f = robot::fk(q, FINGER_MAX);
    let mut out = Vec::with_capacity(80);
    for ls in robot::sphere_model() {
        let pose = f.pose(ls.link);
        for s in &ls.spheres {
            out.push((pose * s.centre, s.radius, ls.link));
        }
    }
    (f, out)
}

/// Is the link part of the gripper (allowed near the object)?
fn gripper(l: Link) -> bool {
    matches!(l, Link::Hand | Link::LeftFinger | Link::RightFinger)
}

/// Optimises a path from `start` to one of `goals`, beginning with the straight line to
/// `goals[first]`. The object's points count for the arm's spheres, and for the gripper's only
/// within `gripper_object_epsilon`: the gripper has to come to the object, and its last stretch
/// is the straight stand-off approach (repelling it from as far as the arm pushed every path
/// that ended near the object into a detour).
pub fn optimise(
    start: &Joints,
    goals: &[Joints],
    first: usize,
    obstacles: &Obstacles,
    p: &ChompParams,
) -> ChompResult {
    optimise_among(start, goals, first, std::slice::from_ref(obstacles), p)
}

/// [`optimise`] with obstacles that move: `obstacles[i]` holds at waypoint `i` (the last for
/// the waypoints beyond the slice).
pub fn optimise_among(
    start: &Joints,
    goals: &[Joints],
    first: usize,
    obstacles: &[Obstacles],
    p: &ChompParams,
) -> ChompResult {
    assert!(!goals.is_empty(), "at least one goal");
    assert!(!obstacles.is_empty(), "obstacles for at least one waypoint");
    let t = p.waypoints.max(3);
    let n = t - 2;
    let inv = metric_inverse(n);
    let fields: Vec<Field> = obstacles.iter().map(Field::new).collect();
    let field_at = |i: usize| &fields[i.min(fields.len() - 1)];
    let mut goal = first;
    let mut xi: Vec<Joints> = (1..=n)
        .map(|i| {
            let s = i as f64 / (t - 1) as f64;
            std::array::from_fn(|k| start[k] + (goals[goal][k] - start[k]) * s)
        })
        .collect();
    let mut iterations = 0;
    for _ in 0..p.iterations {
        iterations += 1;
        // Gradient per waypoint (n x 7): smoothness A xi + b plus the obstacle term.
        let mut grad = DMatrix::<f64>::zeros(n, NUM_JOINTS);
        // The spheres at every waypoint, the fixed ends included, for their velocities.
        let all: Vec<_> = std::iter::once(start)
            .chain(xi.iter())
            .chain(std::iter::once(&goals[goal]))
            .map(spheres)
            .collect();
        for i in 0..n {
            let prev = if i == 0 { start } else { &xi[i - 1] };
            let next = if i + 1 == n { &goals[goal] } else { &xi[i + 1] };
            for k in 0..NUM_JOINTS {
                grad[(i, k)] = p.smoothness_weight * (2.0 * xi[i][k] - prev[k] - next[k]);
            }
            let (f, sph) = &all[i + 1];
            let field = field_at(i + 1);
            for (s, (x, r, link)) in sph.iter().enumerate() {
                let near =
                    field.query(x, *r, p.epsilon, !gripper(*link)).map(|(d, g)| (cost(d, p.epsilon).1, g));
                let eg = p.gripper_object_epsilon;
                let touching = if gripper(*link) && eg > 0.0 {
                    field.query_points(x, *r, eg).map(|(d, g)| (cost(d, eg).1, g))
                } else {
                    None
                };
                for (dc, mut g) in near.into_iter().chain(touching) {
                    if dc == 0.0 {
                        continue;
                    }
                    // CHOMP's workspace gradient: only the part across the sphere's motion. Along
                    // the motion it would only slide the waypoint back or forth along the path
                    // (an obstacle ahead of the gripper pushed the whole path backwards).
                    let v = all[i + 2].1[s].0 - all[i].1[s].0;
                    let vn = v.norm();
                    if vn > 1e-9 {
                        let u = v / vn;
                        g -= u * u.dot(&g);
                    }
                    // The linear rows of the sphere centre's Jacobian.
                    let j = robot::point_jacobian(f, *link, &x.coords);
                    let jt = j.fixed_rows::<3>(0).transpose() * (g * (dc * p.obstacle_weight));
                    for k in 0..NUM_JOINTS {
                        grad[(i, k)] += jt[k];
                    }
                }
            }
        }
        // Covariant step: A^-1 times the gradient, clipped per waypoint.
        let step = &inv * grad * p.step;
        // Converged: the path no longer moves (a free straight line converges at once).
        let converged = step.amax() < p.tolerance;
        for (i, w) in xi.iter_mut().enumerate() {
            let row = step.row(i);
            let m = row.amax();
            let scale = if m > p.max_update { p.max_update / m } else { 1.0 };
            for k in 0..NUM_JOINTS {
                w[k] = (w[k] - row[k] * scale).clamp(LOWER[k], UPPER[k]);
            }
        }
        // Goal switching: the goal nearest the last interior waypoint.
        let last = &xi[n - 1];
        goal = (0..goals.len())
            .min_by(|&a, &b| dist(last, &goals[a]).total_cmp(&dist(last, &goals[b])))
            .expect("goals");
        if converged {
            break;
        }
    }
    let mut path = Vec::with_capacity(t);
    path.push(*start);
    path.extend_from_slice(&xi);
    path.push(goals[goal]);
    let (mut oc, mut sc, mut min_d) = (0.0, 0.0, f64::INFINITY);
    for (i, w) in path.iter().enumerate() {
        if i > 0 {
            sc += 0.5 * dist(&path[i - 1], w).powi(2);
        }
        for (x, r, link) in spheres(w).1 {
            if let Some((d, _)) = field_at(i).query(&x, r, f64::INFINITY, !gripper(link)) {
                oc += cost(d, p.epsilon).0;
                min_d = min_d.min(d);
            }
        }
    }
    ChompResult { path, goal, obstacle_cost: oc, smoothness_cost: sc, min_distance: min_d, iterations }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::READY;

    fn path_cost(path: &[Joints], o: &Obstacles, p: &ChompParams) -> (f64, f64) {
        let field = Field::new(o);
        let mut oc = 0.0;
        let mut min_d = f64::INFINITY;
        for w in path {
            for (x, r, _) in spheres(w).1 {
                if let Some((d, _)) = field.query(&x, r, f64::INFINITY, true) {
                    oc += cost(d, p.epsilon).0;
                    min_d = min_d.min(d);
                }
            }
        }
        (oc, min_d)
    }

    #[test]
    fn metric_inverse_inverts() {
        let inv = metric_inverse(5);
        let mut a = DMatrix::<f64>::zeros(5, 5);
        for i in 0..5 {
            a[(i, i)] = 2.0;
            if i + 1 < 5 {
                a[(i, i + 1)] = -1.0;
                a[(i + 1, i)] = -1.0;
            }
        }
        assert!((a * inv - DMatrix::identity(5, 5)).amax() < 1e-12);
    }

    /// An outstretched arm swinging q1 by 1.6 rad (the hand sweeps an arc of radius ~0.6 m):
    /// its start, its goal, and where the hand passes halfway.
    fn swing() -> (Joints, Joints, Point3<f64>) {
        let start: Joints = [-0.8, 0.4, 0.0, -1.6, 0.0, 2.0, 0.785];
        let mut goal = start;
        goal[0] = 0.8;
        let mut m = start;
        m[0] = 0.0;
        (start, goal, Point3::from(robot::fk_link(&m, Link::Hand, 0.04).translation.vector))
    }

    /// The straight line from `start` to `goal` over `t` waypoints.
    fn straight(start: &Joints, goal: &Joints, t: usize) -> Vec<Joints> {
        (0..t)
            .map(|i| {
                let s = i as f64 / (t - 1) as f64;
                std::array::from_fn(|k| start[k] + (goal[k] - start[k]) * s)
            })
            .collect()
    }

    #[test]
    fn clears_an_obstacle_on_the_straight_line_path() {
        // A ball (a human hand's capsule of zero length) in the middle of the swing's arc
        // blocks the straight-line path.
        let (start, goal, mid) = swing();
        let obstacles = Obstacles { capsules: vec![(mid, mid, 0.05)], ..Default::default() };
        let p = ChompParams::default();
        let line = straight(&start, &goal, p.waypoints);
        let (line_cost, line_min) = path_cost(&line, &obstacles, &p);
        assert!(
            path_cost(&line[..1], &obstacles, &p).1 > 0.0
                && path_cost(&line[p.waypoints - 1..], &obstacles, &p).1 > 0.0
        );
        assert!(line_min < 0.0, "the straight line must collide ({line_min})");
        let r = optimise(&start, &[goal], 0, &obstacles, &p);
        let (opt_cost, opt_min) = path_cost(&r.path, &obstacles, &p);
        assert!(opt_cost < line_cost * 0.2, "{opt_cost} vs {line_cost}");
        assert!(opt_min > 0.0, "still colliding: {opt_min}");
        assert_eq!(r.path[0], start);
        assert_eq!(*r.path.last().unwrap(), goal);
    }

    #[test]
    fn the_gripper_keeps_off_the_object_on_its_way() {
        // The swing, with a ball of object points where the hand passes halfway: the arm's
        // spheres are far from it, the gripper's go through.
        let (start, goal, mid) = swing();
        let points = (0..200)
            .map(|k| {
                let (a, b) = (k as f64 * 2.399, (k as f64 + 0.5) / 200.0);
                let z = 1.0 - 2.0 * b;
                let r = (1.0 - z * z).sqrt();
                mid + Vector3::new(r * a.cos(), r * a.sin(), z) * 0.03
            })
            .collect();
        let obstacles = Obstacles { points, ..Default::default() };
        let gripper_gap = |path: &[Joints]| {
            let field = Field::new(&obstacles);
            path.iter()
                .flat_map(|w| spheres(w).1)
                .filter(|(_, _, l)| gripper(*l))
                .filter_map(|(x, r, _)| field.query_points(&x, r, f64::INFINITY).map(|(d, _)| d))
                .fold(f64::INFINITY, f64::min)
        };
        let off = ChompParams { gripper_object_epsilon: 0.0, ..Default::default() };
        let through = optimise(&start, &[goal], 0, &obstacles, &off);
        assert!(gripper_gap(&through.path) < 0.0, "{}", gripper_gap(&through.path));
        let kept = optimise(&start, &[goal], 0, &obstacles, &ChompParams::default());
        assert!(gripper_gap(&kept.path) > 0.0, "{}", gripper_gap(&kept.path));
    }

    #[test]
    fn an_obstacle_counts_where_it_is_when_the_arm_passes() {
        // The swing, and the ball halfway along it: there only while the arm passes (the
        // middle waypoints), the path goes round it; there only while the arm is still at the
        // start of its swing, the path stays the straight line.
        let (start, goal, mid) = swing();
        let ball = Obstacles { capsules: vec![(mid, mid, 0.05)], ..Default::default() };
        let p = ChompParams::default();
        let t = p.waypoints;
        let line = straight(&start, &goal, t);
        let during = |range: std::ops::Range<usize>| -> Vec<Obstacles> {
            (0..t).map(|i| if range.contains(&i) { ball.clone() } else { Obstacles::default() }).collect()
        };
        let passing = t / 2 - 3..t / 2 + 3;
        assert!(passing.clone().any(|i| path_cost(&line[i..=i], &ball, &p).1 < 0.0));
        let r = optimise_among(&start, &[goal], 0, &during(passing.clone()), &p);
        for i in passing {
            let gap = path_cost(&r.path[i..=i], &ball, &p).1;
            assert!(gap > 0.0, "waypoint {i} still in the ball: {gap}");
        }
        let early = 0..3;
        assert_eq!(path_cost(&line[early.clone()], &ball, &p).0, 0.0, "the start is clear of the ball");
        let r = optimise_among(&start, &[goal], 0, &during(early), &p);
        for (w, l) in r.path.iter().zip(&line) {
            assert!(dist(w, l) < 1e-9, "the path left the straight line");
        }
        // The same ball at every waypoint moves the path (the test above).
        let r = optimise(&start, &[goal], 0, &ball, &p);
        assert!(r.path.iter().zip(&line).any(|(w, l)| dist(w, l) > 0.05));
    }

    #[test]
    fn goal_switching_picks_the_reachable_goal() {
        let start = READY;
        let mut g1 = READY;
        g1[0] = 1.0;
        let mut g2 = READY;
        g2[0] = -1.0;
        // Start towards g1; the second goal is as good; nothing in the way: stays on g1.
        let r = optimise(&start, &[g1, g2], 0, &Obstacles::default(), &ChompParams::default());
        assert_eq!(r.goal, 0);
    }
}
