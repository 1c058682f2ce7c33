//! Quadratic Bezier curves traversed at constant speed along the arc.
//!
//! Arc length is tabulated once per curve (3-point Gauss-Legendre on 128 sub-intervals, exact
//! to ~1e-10 for these smooth speeds) and inverted with a bracketed Newton step, so a sample
//! costs a binary search and two or three square roots.

use nalgebra::{Point3, Vector3};

const SUBDIV: usize = 128;
// 3-point Gauss-Legendre nodes and weights on [0, 1].
const GL_X: [f64; 3] = [0.112_701_665_379_258_3, 0.5, 0.887_298_334_620_741_7];
const GL_W: [f64; 3] = [5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0];

#[derive(Clone, Debug)]
pub struct Bezier {
    pub p0: Point3<f64>,
    pub key: Point3<f64>,
    pub p1: Point3<f64>,
    /// `cum[i]`: arc length from u = 0 to u = i / SUBDIV.
    cum: Vec<f64>,
}

impl Bezier {
    pub fn new(p0: Point3<f64>, key: Point3<f64>, p1: Point3<f64>) -> Bezier {
        let mut b = Bezier { p0, key, p1, cum: Vec::with_capacity(SUBDIV + 1) };
        let mut s = 0.0;
        b.cum.push(0.0);
        let h = 1.0 / SUBDIV as f64;
        for i in 0..SUBDIV {
            s += b.partial(i as f64 * h, h);
            b.cum.push(s);
        }
        b
    }

    pub fn point(&self, u: f64) -> Point3<f64> {
        let v = 1.0 - u;
        Point3::from(self.p0.coords * (v * v) + self.key.coords * (2.0 * u * v) + self.p1.coords * (u * u))
    }

    pub fn derivative(&self, u: f64) -> Vector3<f64> {
        (self.key - self.p0) * (2.0 * (1.0 - u)) + (self.p1 - self.key) * (2.0 * u)
    }

    pub fn length(&self) -> f64 {
        self.cum[SUBDIV]
    }

    /// Arc length over [u0, u0 + h].
    fn partial(&self, u0: f64, h: f64) -> f64 {
        (0..3).map(|k| GL_W[k] * self.derivative(u0 + GL_X[k] * h).norm()).sum::<f64>() * h
    }

    /// Arc length from 0 to u.
    pub fn arc_length(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        let i = ((u * SUBDIV as f64) as usize).min(SUBDIV - 1);
        let u0 = i as f64 / SUBDIV as f64;
        self.cum[i] + self.partial(u0, u - u0)
    }

    /// The curve parameter at arc length `s` (clamped to the curve).
    pub fn param_at_length(&self, s: f64) -> f64 {
        let total = self.length();
        if s <= 0.0 || total <= 0.0 {
            return 0.0;
        }
        if s >= total {
            return 1.0;
        }
        // The sub-interval holding s, then Newton kept inside it.
        let i = self.cum.partition_point(|&c| c <= s).clamp(1, SUBDIV) - 1;
        let (lo, hi) = (i as f64 / SUBDIV as f64, (i + 1) as f64 / SUBDIV as f64);
        let frac = (s - self.cum[i]) / (self.cum[i + 1] - self.cum[i]).max(1e-300);
        // Safeguarded Newton: keep a bracket and bisect whenever a step would leave it, so a
        // near-cusp (speed close to zero) cannot stall the inversion.
        let (mut a, mut b) = (lo, hi);
        let mut u = lo + frac * (hi - lo);
        for _ in 0..40 {
            let f = self.arc_length(u) - s;
            if f.abs() < 1e-13 {
                break;
            }
            if f < 0.0 {
                a = u
            } else {
                b = u
            }
            let d = self.derivative(u).norm();
            let newton = if d > 1e-12 { u - f / d } else { f64::NAN };
            u = if newton > a && newton < b { newton } else { 0.5 * (a + b) };
            if b - a < 1e-15 {
                break;
            }
        }
        u
    }

    /// The point at arc length `s`.
    pub fn point_at_length(&self, s: f64) -> Point3<f64> {
        self.point(self.param_at_length(s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_length_and_midpoint() {
        let b = Bezier::new(Point3::origin(), Point3::new(0.5, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0));
        assert!((b.length() - 1.0).abs() < 1e-12);
        assert!((b.point_at_length(0.25) - Point3::new(0.25, 0.0, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn parabola_length_matches_closed_form() {
        // y = x^2 on [0, 1]: P0 (0,0), key (0.5, 0), P1 (1, 1); length = sqrt(5)/2 + asinh(2)/4.
        let b = Bezier::new(Point3::origin(), Point3::new(0.5, 0.0, 0.0), Point3::new(1.0, 1.0, 0.0));
        let exact = 5f64.sqrt() / 2.0 + 2f64.asinh() / 4.0;
        assert!((b.length() - exact).abs() < 1e-9, "{} vs {exact}", b.length());
    }

    #[test]
    fn inversion_is_consistent() {
        let b =
            Bezier::new(Point3::new(0.1, 0.2, 0.3), Point3::new(0.9, -0.4, 1.3), Point3::new(0.2, 0.1, 1.0));
        for k in 0..=100 {
            let s = b.length() * k as f64 / 100.0;
            let u = b.param_at_length(s);
            assert!((b.arc_length(u) - s).abs() < 1e-9);
        }
    }
}
