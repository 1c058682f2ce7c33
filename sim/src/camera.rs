//! The egocentric wrist camera: ray-cast segmentation of the object and the human hand,
//! deprojected into the end-effector (`panda_hand`) frame and resampled to a fixed count.
//!
//! Only rays that can hit something are cast: the object's box and every hand capsule's box
//! are projected into the image first, and a pixel is traced only against what covers it.
//! Each frame bins the object's triangles by the pixel tiles their projected boxes cover, and
//! marks the capsules' boxes by column and row, nearest first, so a ray tests the few that can
//! be in front (the result is the one a full ray cast gives, bit for bit: the same triangle and
//! capsule tests decide it).

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use parry3d::query::details::local_ray_intersection_with_triangle;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Capsule, TriMesh};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::config::CameraConfig;
use crate::geometry;
use crate::hand::HandCapsule;
use crate::math::Pose;

/// What a point belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum Label {
    Object = 0,
    Hand = 1,
}

/// Labelled points in the end-effector frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PointCloud {
    pub points: Vec<[f32; 3]>,
    pub labels: Vec<u8>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The same points expressed in another frame: `frame_from_here` maps this cloud's frame
    /// into the new one.
    pub fn transformed(&self, frame_from_here: &Pose) -> PointCloud {
        let points = self
            .points
            .iter()
            .map(|p| {
                let q = frame_from_here * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        PointCloud { points, labels: self.labels.clone() }
    }

    pub fn count(&self, label: Label) -> usize {
        self.labels.iter().filter(|l| **l == label as u8).count()
    }
}

/// The camera in the `panda_hand` frame: (0.036, 0, 0.036), turned +pi/2 about the hand's z,
/// looking along the hand's z (OpenCV axes: x right, y down, z forward).
pub fn mount() -> Pose {
    Pose::from_parts(
        Translation3::new(0.036, 0.0, 0.036),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    )
}

/// What the camera can see this frame, in the world.
pub struct View<'a> {
    pub object_mesh: &'a TriMesh,
    /// The object mesh's bounds in its own frame.
    pub object_bounds: (Point3<f64>, Point3<f64>),
    pub object_pose: Pose,
    /// Hand capsules in the world frame.
    pub hand: &'a [HandCapsule],
}

#[derive(Clone, Copy)]
struct Rect {
    u0: i32,
    u1: i32,
    v0: i32,
    v1: i32,
}

impl Rect {
    fn contains(&self, u: i32, v: i32) -> bool {
        u >= self.u0 && u <= self.u1 && v >= self.v0 && v <= self.v1
    }

    fn union(&self, r: &Rect) -> Rect {
        Rect { u0: self.u0.min(r.u0), u1: self.u1.max(r.u1), v0: self.v0.min(r.v0), v1: self.v1.max(r.v1) }
    }
}

pub struct Camera {
    pub config: CameraConfig,
}

impl Camera {
    pub fn new(config: CameraConfig) -> Self {
        Camera { config }
    }

    /// The pixel rectangle that holds the projection of a box given by its corners in the
    /// camera frame, or `None` if it is entirely behind the near plane or outside the image.
    fn project(&self, corners: &[Point3<f64>; 8]) -> Option<Rect> {
        let c = &self.config;
        if corners.iter().all(|p| p.z < c.near) {
            return None;
        }
        let full = Rect { u0: 0, u1: c.width as i32 - 1, v0: 0, v1: c.height as i32 - 1 };
        if corners.iter().any(|p| p.z <= 1e-6) {
            return Some(full);
        }
        let (mut umin, mut umax, mut vmin, mut vmax) =
            (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for p in corners {
            let u = c.fx * p.x / p.z + c.cx;
            let v = c.fy * p.y / p.z + c.cy;
            umin = umin.min(u);
            umax = umax.max(u);
            vmin = vmin.min(v);
            vmax = vmax.max(v);
        }
        let r = Rect {
            u0: (floor_i32(umin) - 1).max(0),
            u1: (ceil_i32(umax) + 1).min(full.u1),
            v0: (floor_i32(vmin) - 1).max(0),
            v1: (ceil_i32(vmax) + 1).min(full.v1),
        };
        (r.u0 <= r.u1 && r.v0 <= r.v1).then_some(r)
    }

    /// What to trace this frame, for a hand at `hand_pose` (world); `None` when nothing that
    /// could be hit is in view.
    fn tracer<'a>(&'a self, hand_pose: &Pose, view: &'a View) -> Option<Tracer<'a>> {
        let cam_world = hand_pose * mount();
        let world_to_cam = cam_world.inverse();
        // The object, traced in its own frame.
        let cam_to_obj = view.object_pose.inverse() * cam_world;
        let obj_in_cam = world_to_cam * view.object_pose;
        let (lo, hi) = view.object_bounds;
        let obj_rect = self.project(&box_corners(&lo, &hi).map(|p| obj_in_cam * p));
        // Hand capsules, traced in the camera frame, each with its pixel box.
        let caps: Vec<Cap> = view
            .hand
            .iter()
            .filter_map(|k| {
                let a = world_to_cam * k.a;
                let b = world_to_cam * k.b;
                let r = Vector3::repeat(k.radius);
                let rect = self.project(&box_corners(&(a.inf(&b) - r), &(a.sup(&b) + r)))?;
                // The capsule is the convex hull of its end spheres, and (in front of the
                // camera) so is its image of theirs; an end wholly nearer than the near plane
                // keeps the whole box.
                let end = |c: &Point3<f64>| self.project(&box_corners(&(c - r), &(c + r)));
                let tight = match (end(&a), end(&b)) {
                    (Some(p), Some(q)) => p.union(&q),
                    _ => rect,
                };
                Some(Cap::new(a.coords, b.coords, k.radius, rect, tight))
            })
            .collect();
        // The pixels drawn from: a pure function of the boxes, as the recorded clouds were drawn.
        let mut rect: Option<Rect> = obj_rect;
        for Cap { rect: r, .. } in &caps {
            rect = Some(rect.map_or(*r, |q| q.union(r)));
        }
        let all = rect?;
        let triangles = obj_rect.and_then(|area| self.bin_triangles(view.object_mesh, &obj_in_cam, area));
        let (caps, capsules) = CapsuleMasks::new(caps, all);
        let c = &self.config;
        Some(Tracer {
            ray_u: (all.u0..=all.u1).map(|u| (u as f64 + 0.5 - c.cx) / c.fx).collect(),
            ray_v: (all.v0..=all.v1).map(|v| (v as f64 + 0.5 - c.cy) / c.fy).collect(),
            config: &self.config,
            mesh: view.object_mesh,
            origin_obj: geometry::point(&Point3::from(cam_to_obj.translation.vector)),
            cam_to_obj,
            cam_to_hand: mount(),
            obj_rect,
            triangles,
            caps,
            capsules,
            all,
        })
    }

    /// The object's triangles binned by the pixels their projections cover within `area`, or
    /// `None` for a mesh so large that binning it costs more than the BVH's ray casts, or one
    /// that reaches behind the camera.
    fn bin_triangles(&self, mesh: &TriMesh, obj_in_cam: &Pose, area: Rect) -> Option<Triangles> {
        if mesh.indices().len() > MAX_BINNED_TRIANGLES {
            return None;
        }
        let c = &self.config;
        let projected: Vec<(f64, f64, f64)> = mesh
            .vertices()
            .iter()
            .map(|v| {
                let p = obj_in_cam * Point3::new(v.x as f64, v.y as f64, v.z as f64);
                (c.fx * p.x / p.z + c.cx, c.fy * p.y / p.z + c.cy, p.z)
            })
            .collect();
        let mut edges = Vec::with_capacity(mesh.indices().len());
        let mut boxes = Vec::with_capacity(mesh.indices().len());
        for (i, t) in mesh.indices().iter().enumerate() {
            let [a, b, cc] = t.map(|k| projected[k as usize]);
            let zmin = a.2.min(b.2).min(cc.2);
            // A corner at or behind the camera's plane projects anywhere: such a triangle would
            // be tested by every ray, which the BVH does better.
            if zmin <= 1e-6 {
                return None;
            }
            edges.push(edge_lines([(a.0, a.1), (b.0, b.1), (cc.0, cc.1)]));
            // The pixels whose centres (u + 0.5, v + 0.5) the projection may hold.
            let first = |x: f64| ceil_i32(x - 0.5 - EDGE_SLACK);
            let last = |x: f64| floor_i32(x - 0.5 + EDGE_SLACK);
            let rect = Rect {
                u0: first(a.0.min(b.0).min(cc.0)),
                u1: last(a.0.max(b.0).max(cc.0)),
                v0: first(a.1.min(b.1).min(cc.1)),
                v1: last(a.1.max(b.1).max(cc.1)),
            };
            boxes.push((i as u32, rect, zmin as f32));
        }
        Some(Triangles { bins: Bins::new(area, boxes.into_iter()), edges })
    }

    /// All labelled hits, in raster order, in the `panda_hand` frame, for a hand at
    /// `hand_pose` (world).
    pub fn capture(&self, hand_pose: &Pose, view: &View) -> PointCloud {
        self.tracer(hand_pose, view).map(|t| t.raster()).unwrap_or_default()
    }

    /// [`Camera::capture`] with every object ray cast through the mesh's BVH, as the binned
    /// tracer must reproduce.
    #[cfg(test)]
    fn capture_through_bvh(&self, hand_pose: &Pose, view: &View) -> PointCloud {
        let Some(mut t) = self.tracer(hand_pose, view) else { return PointCloud::default() };
        t.triangles = None;
        t.raster()
    }

    /// `n` labelled points drawn from [`Camera::capture`]'s cloud as Handover-Sim2real and
    /// GenH2R resample it (a uniform choice without replacement, or every hit plus random
    /// repeats when there are fewer), but tracing pixels in a random order and stopping at the `n`-th hit: close up,
    /// the object fills the image and a full capture traced up to 50,000 rays for 1,024 points.
    /// The cloud is a pure function of the frame and `rng`'s stream; `rng` may be left a draw
    /// past the last one the cloud used.
    pub fn capture_sample<R: Rng>(&self, hand_pose: &Pose, view: &View, n: usize, rng: &mut R) -> PointCloud {
        let Some(t) = self.tracer(hand_pose, view) else { return PointCloud::default() };
        let (width, height) = ((t.all.u1 - t.all.u0 + 1) as u32, (t.all.v1 - t.all.v0 + 1) as u32);
        let (u0, v0) = (t.all.u0, t.all.v0);
        PIXELS.with_borrow_mut(|pixels| {
            pixels.clear();
            // The k-th pixel of the rectangle in raster order, as its row and column in 16 bits
            // each (no division per pixel), or as k for a wider image.
            if width <= 1 << 16 && height <= 1 << 16 {
                for row in 0..height {
                    pixels.extend((0..width).map(|col| (row << 16) | col));
                }
                Self::walk(&t, pixels, n, rng, |p| ((p & 0xffff) as i32 + u0, (p >> 16) as i32 + v0))
            } else {
                pixels.extend(0..width * height);
                Self::walk(&t, pixels, n, rng, |p| ((p % width) as i32 + u0, (p / width) as i32 + v0))
            }
        })
    }

    /// [`Camera::capture_sample`]'s walk over `pixels`, the tracer's rectangle in raster order
    /// with `at` giving a pixel's coordinates.
    fn walk<R: Rng>(
        t: &Tracer,
        pixels: &mut [u32],
        n: usize,
        rng: &mut R,
        at: impl Fn(u32) -> (i32, i32),
    ) -> PointCloud {
        let mut cloud = PointCloud { points: Vec::with_capacity(n), labels: Vec::with_capacity(n) };
        let len = pixels.len();
        // A Fisher-Yates shuffle, drawn only as far as it is walked. Each swap's partner is
        // drawn one pixel ahead and fetched into the cache while the pixel before is traced:
        // a close-up frame's buffer is larger than the first-level cache, and the order
        // defeats its prefetcher.
        let mut partner = if len > 0 { rng.random_range(0..len) } else { 0 };
        for i in 0..len {
            if cloud.len() == n {
                return cloud;
            }
            pixels.swap(i, partner);
            if i + 1 < len {
                partner = rng.random_range(i + 1..len);
                prefetch(&pixels[partner]);
            }
            let (u, v) = at(pixels[i]);
            if let Some((p, label)) = t.trace(u, v) {
                cloud.points.push(p);
                cloud.labels.push(label as u8);
            }
        }
        let m = cloud.len();
        if m > 0 {
            for _ in m..n {
                let k = rng.random_range(0..m);
                cloud.points.push(cloud.points[k]);
                cloud.labels.push(cloud.labels[k]);
            }
        }
        cloud
    }
}

/// A hint to bring `x` into the cache; it changes nothing else.
#[inline(always)]
fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE is part of the x86-64 baseline; a prefetch reads nothing into the program.
    unsafe {
        use core::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        _mm_prefetch::<_MM_HINT_T0>((x as *const T).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

thread_local! {
    /// The pixel order's buffer, kept between frames: a close-up frame shuffles 50,000 pixels.
    static PIXELS: std::cell::RefCell<Vec<u32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// One frame's ray caster.
struct Tracer<'a> {
    config: &'a CameraConfig,
    mesh: &'a TriMesh,
    /// The camera's centre in the object frame, where object rays start.
    origin_obj: parry3d::math::Vector,
    cam_to_obj: Pose,
    cam_to_hand: Pose,
    obj_rect: Option<Rect>,
    /// The object's triangles by pixel tile, nearest first; `None`: cast through the BVH.
    triangles: Option<Triangles>,
    /// Nearest first.
    caps: Vec<Cap>,
    /// Which of `caps` each pixel's ray may meet.
    capsules: CapsuleMasks,
    /// The pixels that can hit anything.
    all: Rect,
    /// The rays' directions (d.z = 1) by column and by row of `all`: d.x and d.y.
    ray_u: Vec<f64>,
    ray_v: Vec<f64>,
}

/// A hand capsule in the camera frame, with what rules out a ray cheaply.
struct Cap {
    shape: Capsule,
    /// The pixels of its box's image.
    rect: Rect,
    /// The pixels its image may hold (within `rect`).
    tight: Rect,
    /// Its segment's start `a` and extent `e = b - a`, with |e|^2, a.e, |a|^2.
    a: Vector3<f64>,
    e: Vector3<f64>,
    ee: f64,
    ae: f64,
    aa: f64,
    /// (radius + [`CAPSULE_SLACK`])^2.
    reach2: f64,
    /// The least depth of a point of the capsule.
    zmin: f32,
}

/// How much farther than its radius from a capsule's segment a ray may pass and still be
/// cast against it, in metres: the f32 cast's rounding, with a wide margin.
const CAPSULE_SLACK: f64 = 1e-5;

impl Cap {
    fn new(a: Vector3<f64>, b: Vector3<f64>, radius: f64, rect: Rect, tight: Rect) -> Cap {
        let e = b - a;
        let reach = radius + CAPSULE_SLACK;
        let shape = Capsule::new(geometry::point(&a.into()), geometry::point(&b.into()), radius as f32);
        Cap {
            zmin: shape.segment.a.z.min(shape.segment.b.z) - shape.radius,
            shape,
            rect,
            tight,
            a,
            e,
            ee: e.norm_squared(),
            ae: a.dot(&e),
            aa: a.norm_squared(),
            reach2: reach * reach,
        }
    }

    /// Whether the line through the camera's centre along `d` (|d|^2 = `dd`) comes within the
    /// radius (and the slack) of the segment; a ray that does not can only miss the capsule.
    fn may_meet(&self, d: &Vector3<f64>, dd: f64) -> bool {
        // The squared distance from the line to a + t e, times |d|^2, is A t^2 + 2 B t + C:
        // scaled so that d needs no normalising. Its least value over [0, 1] is within reach
        // when an end is, or when the least value C - B^2 / A at t = -B / A is and that t lies
        // inside; compared without a division or a branch (the answers come in no order a
        // predictor learns).
        let (ad, ed) = (self.a.dot(d), self.e.dot(d));
        let a2 = self.ee * dd - ed * ed;
        let b = self.ae * dd - ad * ed;
        let c = self.aa * dd - ad * ad;
        let reach = self.reach2 * dd;
        (c <= reach) | (a2 + 2.0 * b + c <= reach) | ((b < 0.0) & (-b < a2) & (a2 * (c - reach) <= b * b))
    }
}

/// Pixels per side of a tile of [`Bins`], as a power of two.
const TILE_SHIFT: u32 = 2;

/// Candidates edge-tested at once (at most 32).
const CHUNK: usize = 16;

/// Meshes with more triangles than this are ray cast through their BVH rather than binned.
const MAX_BINNED_TRIANGLES: usize = 4096;

/// How much nearer than its nearest corner a hit on a triangle or capsule can be reported, in
/// metres: rounding of the f32 ray and of the corner's depth, with a wide margin.
const DEPTH_SLACK: f32 = 1e-4;

/// How far outside a triangle's projection, in pixels, a ray is still tested against it: the
/// projection is computed in f64, its edge lines kept in f32 (about 1e-4 px of rounding in an
/// image of a few hundred pixels) and the ray test in f32, which differ by far less than this.
const EDGE_SLACK: f64 = 0.01;

/// A frame's object triangles: binned by pixel tile, and each one's projected edges.
struct Triangles {
    bins: Bins,
    /// Per triangle, its three edges as lines `a u + b v + c`, negative only well outside
    /// ([`edge_lines`]); [`edge_on`] for a triangle seen edge on,
    /// which every ray through its box is tested against.
    edges: Vec<EdgeLines>,
}

/// A triangle's three edge lines `a u + b v + c` as lanes: the three `a`s, the three `b`s and
/// the three `c`s, each padded to four so that one vector operation tests all three edges
/// (the fourth line is 0 u + 0 v + 1, never negative). Per lane the same f32 products and
/// sums as a line evaluated on its own, so the test is the same bit for bit.
#[derive(Clone, Copy)]
struct EdgeLines {
    a: lanes::F32x4,
    b: lanes::F32x4,
    c: lanes::F32x4,
}

impl EdgeLines {
    fn new(a: [f32; 4], b: [f32; 4], c: [f32; 4]) -> EdgeLines {
        EdgeLines { a: lanes::from(a), b: lanes::from(b), c: lanes::from(c) }
    }

    /// Whether a line is negative at (u, v): the point lies outside.
    #[inline(always)]
    fn outside(&self, u: f32, v: f32) -> bool {
        lanes::any_negative(self.a, self.b, self.c, u, v)
    }
}

// Four f32 lanes: SSE on x86-64 (part of its baseline), plain arrays elsewhere.
#[cfg(not(target_arch = "x86_64"))]
use portable as lanes;
#[cfg(target_arch = "x86_64")]
use sse as lanes;

#[cfg(target_arch = "x86_64")]
mod sse {
    use core::arch::x86_64::{
        __m128, _mm_add_ps, _mm_cmplt_ps, _mm_movemask_ps, _mm_mul_ps, _mm_set1_ps, _mm_setr_ps,
        _mm_setzero_ps,
    };

    pub type F32x4 = __m128;

    pub fn from(x: [f32; 4]) -> F32x4 {
        // SAFETY: SSE is part of the x86-64 baseline every build targets.
        unsafe { _mm_setr_ps(x[0], x[1], x[2], x[3]) }
    }

    /// Whether a lane of `a u + b v + c` is negative (NaN is not).
    #[inline(always)]
    pub fn any_negative(a: F32x4, b: F32x4, c: F32x4, u: f32, v: f32) -> bool {
        // SAFETY: as in `from`; register arithmetic only.
        unsafe {
            let l = _mm_add_ps(_mm_add_ps(_mm_mul_ps(a, _mm_set1_ps(u)), _mm_mul_ps(b, _mm_set1_ps(v))), c);
            _mm_movemask_ps(_mm_cmplt_ps(l, _mm_setzero_ps())) != 0
        }
    }
}

#[cfg(any(test, not(target_arch = "x86_64")))]
mod portable {
    pub type F32x4 = [f32; 4];

    pub fn from(x: [f32; 4]) -> F32x4 {
        x
    }

    /// Whether a lane of `a u + b v + c` is negative (NaN is not).
    #[inline(always)]
    pub fn any_negative(a: F32x4, b: F32x4, c: F32x4, u: f32, v: f32) -> bool {
        (0..4).any(|k| a[k] * u + b[k] * v + c[k] < 0.0)
    }
}

/// Edge lines that hold every pixel: 1 everywhere.
fn edge_on() -> EdgeLines {
    EdgeLines::new([0.0; 4], [0.0; 4], [1.0; 4])
}

/// The edges of a projected triangle as lines `a u + b v + c` that are negative only for
/// points more than [`EDGE_SLACK`] pixels outside the triangle (computed in f64, kept in f32);
/// [`edge_on`] when it is seen edge on. A line is the edge's normal scaled by its length,
/// with the slack scaled by |ex| + |ey| (at least the length): no square root per edge.
fn edge_lines(p: [(f64, f64); 3]) -> EdgeLines {
    let area2 = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[1].1 - p[0].1) * (p[2].0 - p[0].0);
    if area2.abs() < 1e-6 {
        return edge_on();
    }
    let s = area2.signum();
    let lines: [[f64; 3]; 3] = std::array::from_fn(|k| {
        let (a, b) = (p[k], p[(k + 1) % 3]);
        let (ex, ey) = (b.0 - a.0, b.1 - a.1);
        let (nu, nv) = (-ey * s, ex * s);
        [nu, nv, EDGE_SLACK * (ex.abs() + ey.abs()) - (nu * a.0 + nv * a.1)]
    });
    let lane = |j: usize, pad: f32| std::array::from_fn(|k| if k < 3 { lines[k][j] as f32 } else { pad });
    EdgeLines::new(lane(0, 0.0), lane(1, 0.0), lane(2, 1.0))
}

/// `x.floor() as i32` (saturating, NaN to 0) without a call to `floor`, which x86-64's
/// baseline instruction set lacks.
fn floor_i32(x: f64) -> i32 {
    let i = x as i32;
    i.saturating_sub(i32::from(f64::from(i) > x))
}

/// `x.ceil() as i32` (saturating, NaN to 0) without a call to `ceil`.
fn ceil_i32(x: f64) -> i32 {
    let i = x as i32;
    i.saturating_add(i32::from(f64::from(i) < x))
}

/// An integer that orders as `f32::total_cmp` orders the depths.
fn depth_key(z: f32) -> u32 {
    let b = z.to_bits();
    // Negative floats reversed, then the sign bit flipped so that they come first.
    (b ^ ((((b as i32) >> 31) as u32) >> 1)) ^ 0x8000_0000
}

/// Per column and per row of the traced rectangle, a bit for each capsule whose image's box
/// (`Cap::tight`) holds it (64 capsules a word): a pixel's capsules are its column's and its
/// row's in common.
struct CapsuleMasks {
    area: Rect,
    words: usize,
    /// `words` words per column of `area`, then per row.
    columns: Vec<u64>,
    rows: Vec<u64>,
}

impl CapsuleMasks {
    /// The capsules nearest first (by least depth, ties in the given order) and their masks.
    fn new(mut caps: Vec<Cap>, area: Rect) -> (Vec<Cap>, CapsuleMasks) {
        caps.sort_by_key(|c| depth_key(c.zmin));
        let words = caps.len().div_ceil(64).max(1);
        let (w, h) = ((area.u1 - area.u0 + 1) as usize, (area.v1 - area.v0 + 1) as usize);
        let mut columns = vec![0u64; w * words];
        let mut rows = vec![0u64; h * words];
        for (k, c) in caps.iter().enumerate() {
            let bit = 1u64 << (k % 64);
            let r = &c.tight;
            for u in r.u0.max(area.u0)..=r.u1.min(area.u1) {
                columns[(u - area.u0) as usize * words + k / 64] |= bit;
            }
            for v in r.v0.max(area.v0)..=r.v1.min(area.v1) {
                rows[(v - area.v0) as usize * words + k / 64] |= bit;
            }
        }
        (caps, CapsuleMasks { area, words, columns, rows })
    }

    /// The capsules whose images' boxes hold pixel (u, v), a pixel of the area, as words of bits.
    fn at(&self, u: i32, v: i32) -> impl Iterator<Item = u64> + Clone + '_ {
        let c = (u - self.area.u0) as usize * self.words;
        let r = (v - self.area.v0) as usize * self.words;
        self.columns[c..c + self.words].iter().zip(&self.rows[r..r + self.words]).map(|(a, b)| a & b)
    }
}

/// Items with a pixel box and a least depth, binned by the tiles of `area` that their boxes
/// cover, each tile's items in increasing depth, so a ray can stop at the first that lies
/// behind its nearest hit so far.
struct Bins {
    area: Rect,
    cols: usize,
    /// `items[starts[t]..starts[t + 1]]` are tile `t`'s.
    starts: Vec<u32>,
    /// (item, least depth).
    items: Vec<(u32, f32)>,
}

impl Bins {
    fn new(area: Rect, boxes: impl Iterator<Item = (u32, Rect, f32)>) -> Bins {
        let tile = |u: i32, u0: i32| ((u - u0) >> TILE_SHIFT) as usize;
        let cols = tile(area.u1, area.u0) + 1;
        let rows = tile(area.v1, area.v0) + 1;
        // Each box as its tile range (items come in increasing order).
        let spans: Vec<(f32, u32, [usize; 4])> = boxes
            .filter_map(|(i, r, z)| {
                let (u0, u1, v0, v1) =
                    (r.u0.max(area.u0), r.u1.min(area.u1), r.v0.max(area.v0), r.v1.min(area.v1));
                (u0 <= u1 && v0 <= v1).then(|| {
                    (z, i, [tile(u0, area.u0), tile(u1, area.u0), tile(v0, area.v0), tile(v1, area.v0)])
                })
            })
            .collect();
        // The nearest first, ties by item: one integer per span sorts faster than the spans.
        let mut order: Vec<u64> =
            spans.iter().enumerate().map(|(k, s)| (u64::from(depth_key(s.0)) << 32) | k as u64).collect();
        order.sort_unstable();
        let spans: Vec<&(f32, u32, [usize; 4])> = order.iter().map(|&o| &spans[o as u32 as usize]).collect();
        let mut starts = vec![0u32; cols * rows + 1];
        for (_, _, [c0, c1, r0, r1]) in spans.iter().copied() {
            for r in *r0..=*r1 {
                for c in *c0..=*c1 {
                    starts[r * cols + c + 1] += 1;
                }
            }
        }
        for t in 1..starts.len() {
            starts[t] += starts[t - 1];
        }
        let mut fill: Vec<u32> = starts[..cols * rows].to_vec();
        let mut items = vec![(0u32, 0f32); starts[cols * rows] as usize];
        for (z, i, [c0, c1, r0, r1]) in spans.iter().copied() {
            for r in *r0..=*r1 {
                for c in *c0..=*c1 {
                    let t = r * cols + c;
                    items[fill[t] as usize] = (*i, *z);
                    fill[t] += 1;
                }
            }
        }
        Bins { area, cols, starts, items }
    }

    /// The items whose boxes may hold pixel (u, v), nearest first.
    fn at(&self, u: i32, v: i32) -> &[(u32, f32)] {
        if !self.area.contains(u, v) {
            return &[];
        }
        let t = ((v - self.area.v0) >> TILE_SHIFT) as usize * self.cols
            + ((u - self.area.u0) >> TILE_SHIFT) as usize;
        &self.items[self.starts[t] as usize..self.starts[t + 1] as usize]
    }
}

impl Tracer<'_> {
    /// The nearest hit through pixel (u, v), in the `panda_hand` frame, with its label.
    fn trace(&self, u: i32, v: i32) -> Option<([f32; 3], Label)> {
        let c = self.config;
        let far = c.far as f32;
        // The object's candidates: none, some triangles, or the whole mesh (`None`).
        let triangles = match (&self.triangles, self.obj_rect.is_some_and(|r| r.contains(u, v))) {
            (_, false) => Some(&[][..]),
            (Some(t), true) => Some(t.bins.at(u, v)),
            (None, true) => None,
        };
        let capsules = self.capsules.at(u, v);
        if triangles.is_some_and(|t| t.is_empty()) && capsules.clone().all(|w| w == 0) {
            return None;
        }
        // Ray through the pixel centre; with d.z = 1 the hit parameter is the depth.
        let d =
            Vector3::new(self.ray_u[(u - self.all.u0) as usize], self.ray_v[(v - self.all.v0) as usize], 1.0);
        let mut best = f32::INFINITY;
        let mut label = Label::Object;
        if triangles.is_none_or(|t| !t.is_empty()) {
            let ray = Ray::new(self.origin_obj, geometry::vec(&(self.cam_to_obj.rotation * d)));
            if let Some(t) = self.cast_object(&ray, triangles, u, v, far) {
                best = t;
            }
        }
        let ray = Ray::new(parry3d::math::Vector::ZERO, geometry::vec(&d));
        let dd = d.norm_squared();
        'words: for (w, mut bits) in capsules.into_iter().enumerate() {
            while bits != 0 {
                let cap = &self.caps[w * 64 + bits.trailing_zeros() as usize];
                bits &= bits - 1;
                if cap.zmin > best.min(far) + DEPTH_SLACK {
                    break 'words;
                }
                if cap.may_meet(&d, dd)
                    && let Some(t) = cap.shape.cast_local_ray(&ray, best.min(far), true)
                    && t < best
                {
                    best = t;
                    label = Label::Hand;
                }
            }
        }
        let depth = best as f64;
        (best.is_finite() && depth >= c.near && depth <= c.far).then(|| {
            let p = self.cam_to_hand * Point3::from(d * depth);
            ([p.x as f32, p.y as f32, p.z as f32], label)
        })
    }

    /// Every labelled hit of the frame, in raster order.
    fn raster(&self) -> PointCloud {
        let mut cloud = PointCloud::default();
        for v in self.all.v0..=self.all.v1 {
            for u in self.all.u0..=self.all.u1 {
                if let Some((p, label)) = self.trace(u, v) {
                    cloud.points.push(p);
                    cloud.labels.push(label as u8);
                }
            }
        }
        cloud
    }

    /// The object's nearest hit along `ray` (object frame) through pixel (u, v), nearer than
    /// `far`, among `candidates` (the pixel's tile; `None`: the whole mesh): the minimum over
    /// the triangles a ray cast of the whole mesh would find.
    fn cast_object(
        &self,
        ray: &Ray,
        candidates: Option<&[(u32, f32)]>,
        u: i32,
        v: i32,
        far: f32,
    ) -> Option<f32> {
        let (Some(tris), Some(candidates)) = (&self.triangles, candidates) else {
            return self.mesh.cast_local_ray(ray, far, true);
        };
        let (pu, pv) = (u as f32 + 0.5, v as f32 + 0.5);
        let mut best = f32::INFINITY;
        // Candidates in chunks: the edge tests of a chunk without a branch each, then the
        // triangle tests of those whose projection holds the pixel, nearest first.
        'chunks: for chunk in candidates.chunks(CHUNK) {
            if chunk[0].1 > best.min(far) + DEPTH_SLACK {
                break;
            }
            let mut inside = 0u32;
            for (j, &(i, _)) in chunk.iter().enumerate() {
                inside |= u32::from(!tris.edges[i as usize].outside(pu, pv)) << j;
            }
            while inside != 0 {
                let (i, zmin) = chunk[inside.trailing_zeros() as usize];
                inside &= inside - 1;
                // Depths only grow along the list: the candidates skipped were no nearer.
                if zmin > best.min(far) + DEPTH_SLACK {
                    break 'chunks;
                }
                let t = self.mesh.triangle(i);
                if let Some((hit, _)) = local_ray_intersection_with_triangle(t.a, t.b, t.c, ray)
                    && hit.time_of_impact <= far
                    && hit.time_of_impact < best
                {
                    best = hit.time_of_impact;
                }
            }
        }
        (best < far).then_some(best)
    }
}

fn box_corners(lo: &Point3<f64>, hi: &Point3<f64>) -> [Point3<f64>; 8] {
    std::array::from_fn(|i| {
        Point3::new(
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;
    use rand::SeedableRng;

    /// A pose `depth` along the camera's optical axis, unrotated.
    fn along_axis(cam: &Pose, depth: f64) -> Pose {
        Pose::from_parts(Translation3::from(cam * Point3::new(0.0, 0.0, depth)), UnitQuaternion::identity())
    }

    /// The 6 cm cube that `cube_view` bounds.
    fn cube() -> TriMesh {
        geometry::trimesh(&Mesh::cuboid(Vector3::new(0.03, 0.03, 0.03))).unwrap()
    }

    fn cube_view(mesh: &TriMesh, pose: Pose) -> View<'_> {
        View {
            object_mesh: mesh,
            object_bounds: (Point3::new(-0.03, -0.03, -0.03), Point3::new(0.03, 0.03, 0.03)),
            object_pose: pose,
            hand: &[],
        }
    }

    #[test]
    fn a_box_in_front_is_seen_on_its_surface() {
        let tm = cube();
        // Hand at the origin looking along +z; the box 0.3 in front of the camera.
        let hand = Pose::identity();
        let cam = hand * mount();
        let obj = along_axis(&cam, 0.3);
        let cam_obj = Camera::new(CameraConfig::default());
        let cloud = cam_obj.capture(&hand, &cube_view(&tm, obj));
        for (p, l) in cloud.points.iter().zip(&cloud.labels) {
            assert_eq!(*l, Label::Object as u8);
            // Back into the object frame: every point on the cube's surface (within 1 mm).
            let local = obj.inverse() * (hand * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64));
            let on_face = local.coords.iter().any(|c| (c.abs() - 0.03).abs() < 1e-3);
            let inside = local.coords.iter().all(|c| c.abs() <= 0.03 + 1e-3);
            assert!(on_face && inside, "{local:?}");
            // The visible face is the one facing the camera: z = -0.03 in the object frame.
            assert!((local.z + 0.03).abs() < 1e-3);
        }
        // The face spans 0.06 m at 0.27 m depth: 112 * 0.06 / 0.27 = 24.9 pixels a side.
        let side = 112.0 * 0.06 / 0.27;
        let expect = side * side;
        assert!((cloud.len() as f64 - expect).abs() / expect < 0.1, "{} vs {expect}", cloud.len());
    }

    #[test]
    fn hand_occludes_and_is_labelled() {
        let tm = cube();
        let hand = Pose::identity();
        let cam = hand * mount();
        let obj = along_axis(&cam, 0.3);
        // A finger-sized capsule between the camera and the box, across the view.
        let caps = [HandCapsule {
            a: cam * Point3::new(-0.05, 0.0, 0.15),
            b: cam * Point3::new(0.05, 0.0, 0.15),
            radius: 0.01,
            part: crate::hand::Part::Palm,
        }];
        let view = View { hand: &caps, ..cube_view(&tm, obj) };
        let cloud = Camera::new(CameraConfig::default()).capture(&hand, &view);
        let n_hand = cloud.count(Label::Hand);
        let n_obj = cloud.count(Label::Object);
        assert!(n_hand > 100 && n_obj > 100, "{n_hand} {n_obj}");
        for (p, l) in cloud.points.iter().zip(&cloud.labels) {
            let c = mount().inverse() * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            if *l == Label::Hand as u8 {
                assert!(c.z < 0.16 && c.z > 0.139, "{c:?}");
            } else {
                assert!(c.z > 0.26);
            }
        }
    }

    #[test]
    fn nothing_behind_or_beyond_far_is_seen() {
        let tm = cube();
        let hand = Pose::identity();
        let cam = hand * mount();
        let cam_obj = Camera::new(CameraConfig::default());
        let behind = along_axis(&cam, -0.3);
        assert!(cam_obj.capture(&hand, &cube_view(&tm, behind)).is_empty());
        let far = along_axis(&cam, 2.5);
        assert!(cam_obj.capture(&hand, &cube_view(&tm, far)).is_empty());
    }

    /// The binned tracer finds, at every pixel, the hit a ray cast of the whole mesh finds, to
    /// the bit: objects of every procedural family (12 to 768 triangles), near and far, turned
    /// every way, with a hand in front.
    #[test]
    fn binned_triangles_give_the_whole_mesh_ray_cast_bit_for_bit() {
        let camera = Camera::new(CameraConfig::default());
        let hand = Pose::identity();
        let cam = hand * mount();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (mut pixels, mut families) = (0usize, std::collections::BTreeSet::new());
        for index in 0..40u64 {
            let object = crate::objects::procedural(index);
            families.insert(format!("{:?}", object.family));
            let tm = geometry::trimesh(&object.mesh).unwrap();
            let depth = r.random_range(0.08..0.9);
            let turn = UnitQuaternion::from_euler_angles(
                r.random_range(-3.1..3.1),
                r.random_range(-3.1..3.1),
                r.random_range(-3.1..3.1),
            );
            let off = Vector3::new(r.random_range(-0.05..0.05), r.random_range(-0.05..0.05), depth);
            let pose =
                Pose::from_parts(Translation3::from((cam * Point3::from(off)).coords), cam.rotation * turn);
            let caps = [HandCapsule {
                a: cam * Point3::new(-0.03, 0.0, 0.6 * depth),
                b: cam * Point3::new(0.03, 0.01, 0.6 * depth),
                radius: 0.008,
                part: crate::hand::Part::Palm,
            }];
            let view = View {
                object_mesh: &tm,
                object_bounds: object.mesh.bounds(),
                object_pose: pose,
                hand: &caps,
            };
            let binned = camera.capture(&hand, &view);
            let whole = camera.capture_through_bvh(&hand, &view);
            assert_eq!(binned, whole, "object {index} at {depth:.3} m");
            pixels += binned.len();
        }
        assert!(families.len() >= 4, "families seen: {families:?}");
        assert!(pixels > 50_000, "{pixels} hits compared");
    }

    /// A triangle with a corner just in front of the camera's plane projects that corner up to
    /// a million pixels away; its edges still cross the image as lines whose f32 rounding is
    /// far below the slack, so the binned tracer finds every hit the whole-mesh cast does.
    #[test]
    fn a_triangle_reaching_almost_to_the_camera_is_traced_bit_for_bit() {
        use rand::Rng;
        let config = CameraConfig::default();
        let camera = Camera::new(config.clone());
        let hand = Pose::identity();
        let cam = hand * mount();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut hits = 0;
        for case in 0..40 {
            let near = Point3::new(
                r.random_range(-0.03..0.03),
                r.random_range(-0.03..0.03),
                r.random_range(2e-6..2e-5),
            );
            let far = |r: &mut rand_chacha::ChaCha8Rng| {
                Point3::new(
                    r.random_range(-0.08..0.08),
                    r.random_range(-0.08..0.08),
                    r.random_range(0.1..0.4),
                )
            };
            let mesh = Mesh { vertices: vec![near, far(&mut r), far(&mut r)], triangles: vec![[0, 1, 2]] };
            let tm = geometry::trimesh(&mesh).unwrap();
            let view = View { object_mesh: &tm, object_bounds: mesh.bounds(), object_pose: cam, hand: &[] };
            let binned = camera.capture(&hand, &view);
            let whole = camera.capture_through_bvh(&hand, &view);
            assert_eq!(binned.len(), whole.len(), "case {case}: hits");
            assert_eq!(binned, whole, "case {case}");
            hits += binned.len();
        }
        assert!(hits > 50_000, "{hits} hits compared");
    }

    /// Every pixel's nearest hit found by casting every capsule and the whole mesh, with no
    /// culling, in raster order: what [`Camera::capture`] must give.
    fn capture_uncull(camera: &Camera, hand: &Pose, view: &View) -> PointCloud {
        let mut cloud = PointCloud::default();
        let Some(t) = camera.tracer(hand, view) else { return cloud };
        let c = &camera.config;
        let far = c.far as f32;
        for v in 0..c.height as i32 {
            for u in 0..c.width as i32 {
                let d = Vector3::new((u as f64 + 0.5 - c.cx) / c.fx, (v as f64 + 0.5 - c.cy) / c.fy, 1.0);
                let ray = Ray::new(t.origin_obj, geometry::vec(&(t.cam_to_obj.rotation * d)));
                let mut best = t.mesh.cast_local_ray(&ray, far, true).unwrap_or(f32::INFINITY);
                let mut label = Label::Object;
                let ray = Ray::new(parry3d::math::Vector::ZERO, geometry::vec(&d));
                for cap in &t.caps {
                    if let Some(h) = cap.shape.cast_local_ray(&ray, far, true)
                        && h < best
                    {
                        (best, label) = (h, Label::Hand);
                    }
                }
                let depth = best as f64;
                if best.is_finite() && depth >= c.near && depth <= c.far {
                    let p = t.cam_to_hand * Point3::from(d * depth);
                    cloud.points.push([p.x as f32, p.y as f32, p.z as f32]);
                    cloud.labels.push(label as u8);
                }
            }
        }
        cloud
    }

    /// The capsules' culling (pixel boxes, the line test, nearest first) changes no pixel: a
    /// whole hand of 19 capsules holding an object, near and far, turned every way.
    #[test]
    fn culled_capsules_give_every_capsule_cast_bit_for_bit() {
        let camera = Camera::new(CameraConfig::default());
        let hand = Pose::identity();
        let cam = hand * mount();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut hits = [0usize; 2];
        for index in 0..12u64 {
            let object = crate::objects::procedural(index);
            let tm = geometry::trimesh(&object.mesh).unwrap();
            let depth = r.random_range(0.1..0.6);
            let mut turn = || {
                UnitQuaternion::from_euler_angles(
                    r.random_range(-3.1..3.1),
                    r.random_range(-3.1..3.1),
                    r.random_range(-3.1..3.1),
                )
            };
            let (obj_turn, hand_turn) = (turn(), turn());
            let at = |dx: f64, z: f64| Translation3::from((cam * Point3::new(dx, 0.0, z)).coords);
            let pose = Pose::from_parts(at(0.0, depth), cam.rotation * obj_turn);
            let human = Pose::from_parts(at(0.05, depth * 0.95), cam.rotation * hand_turn);
            let side = if index % 2 == 0 { crate::hand::Side::Left } else { crate::hand::Side::Right };
            let caps =
                crate::hand::transform(&crate::hand::capsules(side, 1.0, &[0.2, 0.5, 0.7, 0.3, 1.0]), &human);
            let view = View {
                object_mesh: &tm,
                object_bounds: object.mesh.bounds(),
                object_pose: pose,
                hand: &caps,
            };
            let culled = camera.capture(&hand, &view);
            assert_eq!(culled, capture_uncull(&camera, &hand, &view), "scene {index} at {depth:.3} m");
            hits[0] += culled.count(Label::Object);
            hits[1] += culled.count(Label::Hand);
        }
        assert!(hits.iter().all(|&h| h > 5_000), "object and hand hits compared: {hits:?}");
    }

    /// The SSE edge test and the portable one agree, so a build for another architecture
    /// draws the same clouds.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_vector_edge_test_is_the_scalar_one() {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let special = [0.0, -0.0, 1e-30, -1e-30, 1.0, -1.0, 0.5, f32::NAN];
        let pick = |r: &mut rand_chacha::ChaCha8Rng| {
            if r.random_bool(0.2) {
                special[r.random_range(0..special.len())]
            } else {
                r.random_range(-300.0f32..300.0)
            }
        };
        let mut outside = 0;
        for _ in 0..100_000 {
            let l: [[f32; 4]; 3] = std::array::from_fn(|_| std::array::from_fn(|_| pick(&mut r)));
            let (u, v) = (pick(&mut r), pick(&mut r));
            let want = portable::any_negative(
                portable::from(l[0]),
                portable::from(l[1]),
                portable::from(l[2]),
                u,
                v,
            );
            let got = sse::any_negative(sse::from(l[0]), sse::from(l[1]), sse::from(l[2]), u, v);
            assert_eq!(got, want, "{l:?} at ({u}, {v})");
            outside += usize::from(want);
        }
        assert!((10_000..90_000).contains(&outside), "both answers drawn: {outside}");
    }

    #[test]
    fn floor_and_ceil_to_i32_match_the_float_functions() {
        use rand::Rng;
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let special = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.0f64.powi(31) - 0.5,
            -(2.0f64.powi(31)) - 0.5,
            3e9,
            -3e9,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        let random = (0..10_000).map(|_| r.random_range(-300.0..300.0));
        for x in special.into_iter().chain(random) {
            assert_eq!(floor_i32(x), x.floor() as i32, "floor of {x}");
            assert_eq!(ceil_i32(x), x.ceil() as i32, "ceil of {x}");
        }
    }

    #[test]
    fn a_sampled_capture_draws_from_the_full_one_without_bias() {
        let tm = cube();
        let hand = Pose::identity();
        let cam = hand * mount();
        let caps = [HandCapsule {
            a: cam * Point3::new(-0.05, 0.0, 0.1),
            b: cam * Point3::new(0.05, 0.0, 0.1),
            radius: 0.01,
            part: crate::hand::Part::Palm,
        }];
        let camera = Camera::new(CameraConfig::default());
        let key = |p: &[f32; 3]| p.map(f32::to_bits);
        // Close up: thousands of hits, some of them on the finger.
        let view = View { hand: &caps, ..cube_view(&tm, along_axis(&cam, 0.12)) };
        let full = camera.capture(&hand, &view);
        assert!(full.len() > 5000, "{}", full.len());
        let seen: std::collections::HashSet<[u32; 3]> = full.points.iter().map(key).collect();
        let draw = |seed| {
            camera.capture_sample(&hand, &view, 1024, &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed))
        };
        let a = draw(7);
        assert_eq!(a, draw(7), "deterministic for a seed");
        assert_ne!(a, draw(8));
        assert_eq!(a.len(), 1024);
        let picked: std::collections::HashSet<[u32; 3]> = a.points.iter().map(key).collect();
        assert_eq!(picked.len(), 1024, "without replacement");
        assert!(picked.is_subset(&seen), "every point is one the full capture has");
        // The finger's share over 20 draws matches its share of the full cloud.
        let share = |c: &PointCloud| c.count(Label::Hand) as f64 / c.len() as f64;
        assert!(share(&full) > 0.05, "{}", share(&full));
        let mean = (0..20).map(|s| share(&draw(s))).sum::<f64>() / 20.0;
        assert!((mean - share(&full)).abs() < 0.01, "{mean} vs {}", share(&full));
        // Far away, fewer hits than points: all of them, then repeats.
        let view = cube_view(&tm, along_axis(&cam, 0.6));
        let full = camera.capture(&hand, &view);
        assert!(full.len() < 1024 && !full.is_empty(), "{}", full.len());
        let b = camera.capture_sample(&hand, &view, 1024, &mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
        assert_eq!(b.len(), 1024);
        let picked: std::collections::HashSet<[u32; 3]> = b.points.iter().map(key).collect();
        assert_eq!(picked, full.points.iter().map(key).collect());
    }
}
