//! GenH2R's constant-step resampling (supplementary Eq. 3).

/// Resamples a joint-space path to a constant step length `l`.
///
/// With s_i the accumulated length up to C_i, the result is C'_0 = C_0, ..., C'_M = C_N with
/// (M - 1) l < s_N <= M l, and for 1 <= i <= M - 1, where s_j <= i l <= s_{j+1},
/// C'_i = (s_{j+1} - i l) / (s_{j+1} - s_j) C_j + (i l - s_j) / (s_{j+1} - s_j) C_{j+1}.
/// Every step is exactly `l` long except the last, which is at most `l`.
pub fn resample<const D: usize>(path: &[[f64; D]], l: f64) -> Vec<[f64; D]> {
    assert!(l > 0.0, "step length must be positive");
    let Some(first) = path.first() else { return Vec::new() };
    let mut s = Vec::with_capacity(path.len());
    s.push(0.0);
    for w in path.windows(2) {
        let d = w[0].iter().zip(&w[1]).map(|(a, b)| (b - a).powi(2)).sum::<f64>().sqrt();
        s.push(s.last().expect("seeded") + d);
    }
    let total = *s.last().expect("seeded");
    let last = *path.last().expect("non-empty");
    if total <= 0.0 {
        return vec![*first];
    }
    // M: the smallest integer with M l >= s_N.
    let m = (total / l).ceil() as usize;
    let mut out = Vec::with_capacity(m + 1);
    out.push(*first);
    let mut j = 0;
    for i in 1..m {
        let target = i as f64 * l;
        while j + 1 < s.len() - 1 && s[j + 1] < target {
            j += 1;
        }
        let (sj, sj1) = (s[j], s[j + 1]);
        let w = if sj1 > sj { (target - sj) / (sj1 - sj) } else { 0.0 };
        out.push(std::array::from_fn(|k| (1.0 - w) * path[j][k] + w * path[j + 1][k]));
    }
    out.push(last);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dist<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
    }

    #[test]
    fn straight_line_hand_computed() {
        // 0 -> 1 in one step, L = 0.3: s_N = 1, M = 4 (0.9 < 1 <= 1.2): 0, 0.3, 0.6, 0.9, 1.
        let r = resample(&[[0.0], [1.0]], 0.3);
        let xs: Vec<f64> = r.iter().map(|p| p[0]).collect();
        let expect = [0.0, 0.3, 0.6, 0.9, 1.0];
        assert_eq!(xs.len(), expect.len());
        for (a, b) in xs.iter().zip(expect) {
            assert!((a - b).abs() < 1e-12, "{xs:?}");
        }
    }

    #[test]
    fn exact_multiple_has_no_zero_step() {
        // s_N = 0.8 = 4 L with L = 0.2: M = 4, points 0, .2, .4, .6, .8 (the last step is L).
        let r = resample(&[[0.0, 0.0], [0.8, 0.0]], 0.2);
        assert_eq!(r.len(), 5);
        assert!((r[4][0] - 0.8).abs() < 1e-12);
        assert!((dist(&r[3], &r[4]) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn corner_path_interpolates_linearly_on_each_segment() {
        // (0,0) -> (1,0) -> (1,1), L = 0.4: s = [0, 1, 2], M = 5 (1.6 < 2 <= 2.0).
        // i l = 0.4, 0.8 on the first segment; 1.2, 1.6 on the second.
        let r = resample(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], 0.4);
        let expect = [[0.0, 0.0], [0.4, 0.0], [0.8, 0.0], [1.0, 0.2], [1.0, 0.6], [1.0, 1.0]];
        assert_eq!(r.len(), expect.len());
        for (a, b) in r.iter().zip(expect) {
            assert!(dist(a, &b) < 1e-12, "{r:?}");
        }
    }

    #[test]
    fn steps_are_l_except_the_last_and_endpoints_are_kept() {
        let path: Vec<[f64; 9]> = (0..30)
            .map(|i| {
                let t = i as f64 / 29.0;
                std::array::from_fn(|k| (t * (k as f64 + 1.0)).sin() * 0.7 + 0.1 * k as f64 * t * t)
            })
            .collect();
        let l = 0.08;
        let r = resample(&path, l);
        assert_eq!(r[0], path[0]);
        assert_eq!(*r.last().unwrap(), *path.last().unwrap());
        // Steps along the original polyline are exactly L; chords can only be shorter.
        for w in r.windows(2).take(r.len() - 2) {
            assert!(dist(&w[0], &w[1]) <= l + 1e-12);
        }
        let last = dist(&r[r.len() - 2], &r[r.len() - 1]);
        assert!(last > 0.0 && last <= l + 1e-12);
    }

    #[test]
    fn degenerate_paths() {
        assert!(resample::<3>(&[], 0.1).is_empty());
        assert_eq!(resample(&[[1.0, 2.0]], 0.1), vec![[1.0, 2.0]]);
        assert_eq!(resample(&[[1.0], [1.0]], 0.1), vec![[1.0]]);
    }
}
