//! Tests of the detector.
use super::*;

#[allow(clippy::too_many_arguments)]
fn input<'a>(
    d: &'a [f32],
    noise: &'a [f32],
    idx: &'a [usize],
    bl: &'a [bool],
    fill: f32,
    w: usize,
    h: usize,
) -> DetectInput<'a> {
    let min_noise_e2 = noise.iter().copied().fold(f32::INFINITY, f32::min);
    DetectInput {
        width: w,
        height: h,
        d_e: d,
        noise_e2: noise,
        blemish_idx: idx,
        blemish: bl,
        fill_var_e2: fill,
        min_noise_e2,
    }
}

fn spot(w: usize, h: usize, cx: f64, cy: f64, n: f64, s: f64, bg: f32) -> Vec<f32> {
    let mut v = vec![bg; w * h];
    for y in 0..h {
        for x in 0..w {
            let dx = x as f64 + 0.5 - cx;
            let dy = y as f64 + 0.5 - cy;
            v[y * w + x] +=
                (n / (2.0 * std::f64::consts::PI * s * s) * (-(dx * dx + dy * dy) / (2.0 * s * s)).exp()) as f32;
        }
    }
    v
}

#[test]
fn finds_a_spot_and_its_position() {
    let (w, h) = (32, 24);
    let d = spot(w, h, 12.3, 9.8, 800.0, 1.4, 10.0);
    let noise: Vec<f32> = d.iter().map(|v| 1.0 + v + 1.0).collect();
    let mut det = Detector::new(DetectConfig::default());
    let mut c = Vec::new();
    det.detect(&input(&d, &noise, &[], &vec![false; w * h], 1.0, w, h), &mut c);
    assert_eq!(c.len(), 1, "{c:?}");
    assert_eq!((c[0].col, c[0].row), (12, 9));
    assert!((c[0].x_px - 12.3).abs() < 0.3 && (c[0].y_px - 9.8).abs() < 0.3);
}

#[test]
fn noisy_pixel_raises_its_noise_instead_of_detecting() {
    let (w, h) = (32, 32);
    let mut d = vec![5.0f32; w * h];
    let mut noise: Vec<f32> = d.iter().map(|v| 1.0 + v + 1.0).collect();
    // A 30 e⁻ rms pixel that happens to read +90 e⁻ (3σ of its own noise).
    d[16 * w + 16] = 95.0;
    noise[16 * w + 16] = 900.0 + 95.0 + 1.0;
    let mut det = Detector::new(DetectConfig::default());
    let mut c = Vec::new();
    det.detect(&input(&d, &noise, &[], &vec![false; w * h], 1.0, w, h), &mut c);
    assert!(c.is_empty(), "{c:?}");
    // With its noise ignored (uniform ε²) the same pixel is a false detection.
    let flat: Vec<f32> = vec![7.0; w * h];
    det.detect(&input(&d, &flat, &[], &vec![false; w * h], 1.0, w, h), &mut c);
    assert_eq!(c.len(), 1);
}

#[test]
fn blemish_next_to_a_spot_does_not_hide_it() {
    let (w, h) = (32, 32);
    let mut d = spot(w, h, 16.5, 16.5, 1000.0, 1.4, 5.0);
    let mut noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
    let mut bl = vec![false; w * h];
    let i = 16 * w + 14;
    d[i] = 5000.0;
    noise[i] = 1e8;
    bl[i] = true;
    let mut det = Detector::new(DetectConfig::default());
    let mut c = Vec::new();
    det.detect(&input(&d, &noise, &[16 * w + 14], &bl, 2.0, w, h), &mut c);
    assert_eq!(c.len(), 1, "{c:?}");
    assert_eq!((c[0].col, c[0].row), (16, 16));
}

#[test]
fn ring_slots_equal_the_remainder() {
    let data = vec![0.0f32; 1];
    for rows in (1..300).chain([511, 512, 1000, 4095, 65_537, 1 << 20, u32::MAX as usize]) {
        let r = Rows::new(&data, 0, rows);
        let ys = (0..2000).chain([rows - 1, rows, rows + 1, 3 * rows - 1, 123_456_789, u32::MAX as usize]);
        for y in ys.chain([u32::MAX as usize + 5, usize::MAX]) {
            assert_eq!(r.slot(y), y % rows, "{y} mod {rows}");
        }
    }
}

#[test]
fn dog_variance_is_exact_at_borders_and_inside() {
    // Brute force: the weight of pixel q in D(p) is the DoG of an impulse at q, read at p.
    let (w, h) = (26, 24);
    let mut det = Detector::new(DetectConfig::default());
    let noise: Vec<f32> = (0..w * h).map(|i| 1.0 + (i % 7) as f32 * 3.0).collect();
    for (x, y) in [(0, 0), (2, 13), (25, 23), (12, 12), (5, 1)] {
        let mut brute = 0.0f64;
        let mut imp = vec![0.0f32; w * h];
        let mut out = vec![0.0f32; w * h];
        for q in 0..w * h {
            imp.iter_mut().for_each(|v| *v = 0.0);
            imp[q] = 1.0;
            det.dog.apply(&imp, w, h, &mut out);
            let k = out[y * w + x] as f64;
            brute += k * k * noise[q] as f64;
        }
        let v = dog_variance(&det.k2, &mut det.folds, Rows::new(&noise, w, h), w, h, x, y);
        assert!((v / brute - 1.0).abs() < 1e-4, "({x},{y}): {v} vs {brute}");
    }
}

/// The definition of a candidate's reach, written out by brute force:
/// true if `dog[y][x]` is the maximum of the pixels within Euclidean
/// distance r (and its 8 neighbours), ties to the first in raster order.
fn is_disc_max_brute(dog: &[f32], w: usize, h: usize, x: usize, y: usize, r: usize) -> bool {
    let v = dog[y * w + x];
    (0..h).all(|yy| {
        (0..w).all(|xx| {
            let (dx, dy) = (xx.abs_diff(x), yy.abs_diff(y));
            let reach = dx * dx + dy * dy <= r * r || (dx <= 1 && dy <= 1);
            let u = dog[yy * w + xx];
            !reach || !(u > v || ((yy, xx) < (y, x) && u == v))
        })
    })
}

#[test]
fn disc_half_widths_are_the_disc() {
    for r in 0..40usize {
        let half = disc_half_widths(r);
        assert_eq!(half.len(), r.max(1) + 1);
        for (dy, &hw) in half.iter().enumerate() {
            let inside = |dx: usize| dx * dx + dy * dy <= r * r || (dx <= 1 && dy <= 1);
            assert!(inside(hw) && !inside(hw + 1), "r {r}, dy {dy}: {hw}");
        }
    }
}

/// The prefilters only skip work: on noisy frames with spots, noisy
/// pixels and borders, `detect` finds exactly what the definition (every
/// pixel: maximum within the minimum distance, a disc, and exact SNR ≥
/// threshold) finds, at several minimum distances.
#[test]
fn prefilters_reject_nothing_the_definition_keeps() {
    let (w, h) = (67, 53);
    let mut s = 12345u64;
    let mut u = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    for trial in 0..6 {
        let bg = [0.0, 2.0, 10.0, 50.0, 100.0, 5.0][trial];
        let mut d = vec![bg as f32; w * h];
        // Random spots, and bright ones in the last interior column and
        // next to the left border (where the vector runs end).
        for k in 0..14 {
            let (cx, cy, n) = match k {
                12 => (w as f64 - 1.5, h as f64 / 3.0, 3000.0),
                13 => (1.5, 2.0 * h as f64 / 3.0, 3000.0),
                _ => (u() * w as f64, u() * h as f64, 100.0 + 2000.0 * u()),
            };
            d.iter_mut()
                .zip(spot(w, h, cx, cy, n, 1.4, 0.0))
                .for_each(|(a, b)| *a += b);
        }
        // Per-pixel read noise, 3 % of pixels noisy (10–40 e⁻ rms).
        let rn: Vec<f32> = (0..w * h)
            .map(|_| if u() < 0.03 { (10.0 + 30.0 * u()).powi(2) } else { 1.0 + 3.0 * u() } as f32)
            .collect();
        for (v, &r) in d.iter_mut().zip(&rn) {
            let z = (-2.0 * u().max(1e-300).ln()).sqrt() * (std::f64::consts::TAU * u()).cos();
            *v += (z * (r as f64 + v.max(0.0) as f64).sqrt()) as f32;
        }
        let noise: Vec<f32> = d.iter().zip(&rn).map(|(&v, &r)| r + v.max(0.0) + 1.0).collect();
        let cfg = DetectConfig {
            threshold_snr: [5.0, 3.0, 5.0, 8.0, 4.0, 2.0][trial],
            min_distance_px: [3, 2, 5, 3, 1, 4][trial],
            ..DetectConfig::default()
        };
        let mut det = Detector::new(cfg);
        let mut got = Vec::new();
        det.detect(&input(&d, &noise, &[], &vec![false; w * h], 1.0, w, h), &mut got);
        let mut dog = vec![0.0f32; w * h];
        det.dog.apply(&d, w, h, &mut dog);
        let r = cfg.min_distance_px;
        let mut want = Vec::new();
        for y in 0..h {
            for x in 0..w {
                if !is_disc_max_brute(&dog, w, h, x, y, r) {
                    continue;
                }
                let var = dog_variance(&det.k2, &mut det.folds, Rows::new(&noise, w, h), w, h, x, y);
                let snr = dog[y * w + x] as f64 / var.sqrt();
                if snr >= cfg.threshold_snr {
                    let (x_px, y_px) = centroid3(Rows::new(&dog, w, h), w, h, x, y);
                    want.push(Candidate {
                        row: y,
                        col: x,
                        x_px,
                        y_px,
                        snr,
                    });
                }
            }
        }
        assert!(
            want.len() >= 3,
            "trial {trial}: too few candidates to test ({})",
            want.len()
        );
        assert_eq!(got, want, "trial {trial}");
        // Every instruction set's prefilter (not only the one this CPU
        // picks) flags every interior candidate.
        let t2 = (cfg.threshold_snr * cfg.threshold_snr) as f32;
        let min_noise = noise.iter().copied().fold(f32::INFINITY, f32::min);
        let floor = (cfg.threshold_snr * (det.sum_k2 * min_noise as f64).sqrt()) as f32;
        let bound = (det.k2_centre[4], floor, t2);
        type Pre = fn(Rows, Rows, usize, usize, (f32, f32), (f32, f32, f32), &mut [f32], &mut [u8]) -> bool;
        let mut paths: Vec<(&str, Pre)> = vec![("portable", prefilter_interior_impl)];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the features were just checked.
                paths.push(("avx2", |a, b, c, d, e, f, g, h| unsafe {
                    prefilter_interior_avx2(a, b, c, d, e, f, g, h)
                }));
            }
            if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512bw") {
                // SAFETY: as above.
                paths.push(("avx512", |a, b, c, d, e, f, g, h| unsafe {
                    prefilter_interior_avx512(a, b, c, d, e, f, g, h)
                }));
            }
        }
        for (name, pre) in paths {
            let (mut sv, mut flags) = (vec![0.0f32; w], vec![0u8; w]);
            for y in 1..h - 1 {
                let (dr, nr) = (Rows::new(&dog, w, h), Rows::new(&noise, w, h));
                let any = pre(dr, nr, y, w, det.u_sep, bound, &mut sv, &mut flags);
                for c in want.iter().filter(|c| c.row == y && c.col > 0 && c.col + 1 < w) {
                    assert!(
                        any && flags[c.col] == 1,
                        "{name} misses ({}, {y}) in trial {trial}",
                        c.col
                    );
                }
            }
        }
    }
}

/// Streamed detection from a source that keeps only a ring of
/// [`Detector::source_ring_rows`] rows (unprepared rows hold NaN) finds
/// what detection on the finished frame finds, blemish filling included,
/// for frames shorter and taller than the ring, and reports each
/// candidate through `found` while its ROI rows are still held.
#[test]
fn streamed_detection_equals_whole_frame_detection() {
    struct Lazy<'a> {
        d: Vec<f32>,
        noise: Vec<f32>,
        full: (&'a [f32], &'a [f32]),
        idx: &'a [usize],
        bl: &'a [bool],
        w: usize,
        h: usize,
        ring: usize,
        rows: usize,
        copied: usize,
        filled: usize,
        found: Vec<Candidate>,
    }
    impl RowSource for Lazy<'_> {
        fn prepare(&mut self, upto: usize) {
            assert!(upto >= self.rows, "prepare must not go back");
            let (w, ring) = (self.w, self.ring);
            for y in self.copied..(upto + 1).min(self.h) {
                let s = (y % ring) * w;
                self.d[s..s + w].copy_from_slice(&self.full.0[y * w..(y + 1) * w]);
                self.noise[s..s + w].copy_from_slice(&self.full.1[y * w..(y + 1) * w]);
            }
            self.copied = self.copied.max((upto + 1).min(self.h));
            while self.filled < self.idx.len() && self.idx[self.filled] < upto * w {
                let i = self.idx[self.filled];
                fill_blemish_ring(&mut self.d, &mut self.noise, ring, i, self.bl, 2.0, w, self.h);
                self.filled += 1;
            }
            self.rows = upto;
        }
        fn d(&self) -> Rows<'_> {
            Rows::new(&self.d, self.w, self.ring)
        }
        fn noise(&self) -> Rows<'_> {
            Rows::new(&self.noise, self.w, self.ring)
        }
        fn found(&mut self, c: &Candidate) {
            // The ROI rows (half size 5) are prepared and still in the ring.
            let (r0, r1) = (c.row.saturating_sub(5), (c.row + 6).min(self.h));
            assert!(
                r1 <= self.copied && r0 + self.ring >= self.copied,
                "ROI of {c:?} not held"
            );
            for r in r0..r1 {
                let s = (r % self.ring) * self.w;
                assert!(self.d[s..s + self.w].iter().all(|v| v.is_finite()));
            }
            self.found.push(*c);
        }
    }
    for (w, h) in [(45, 90), (31, 7), (64, 33), (40, 200)] {
        let mut d = vec![4.0f32; w * h];
        let spots = [
            (10.5, 3.2, 900.0),
            (30.1, h as f64 - 2.4, 1500.0),
            (20.0, h as f64 / 2.0, 700.0),
            (12.0, h as f64 * 0.8, 1200.0),
        ];
        for (cx, cy, n) in spots {
            d.iter_mut()
                .zip(spot(w, h, cx, cy, n, 1.4, 0.0))
                .for_each(|(a, b)| *a += b);
        }
        let mut noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
        let mut bl = vec![false; w * h];
        let idx: Vec<usize> = vec![3 * w + 11, (h / 2) * w + 19, (h - 1) * w + w - 1];
        for &i in &idx {
            d[i] = 4000.0;
            noise[i] = 1e8;
            bl[i] = true;
        }
        let mut det = Detector::new(DetectConfig::default());
        let mut want = Vec::new();
        det.detect(&input(&d, &noise, &idx, &bl, 2.0, w, h), &mut want);
        // A fresh detector: no DoG rows left over from the run above.
        let mut det = Detector::new(DetectConfig::default());
        let ring = det.source_ring_rows(5);
        let mut lazy = Lazy {
            d: vec![f32::NAN; w * ring],
            noise: vec![f32::NAN; w * ring],
            full: (&d, &noise),
            idx: &idx,
            bl: &bl,
            w,
            h,
            ring,
            rows: 0,
            copied: 0,
            filled: 0,
            found: Vec::new(),
        };
        let min_noise = noise.iter().copied().fold(f32::INFINITY, f32::min);
        let mut got = Vec::new();
        det.detect_rows(w, h, min_noise, &mut lazy, &mut got);
        assert!(want.len() >= 2, "{w}×{h}: nothing to compare");
        assert_eq!(got, want, "{w}×{h}");
        assert_eq!(lazy.found, want, "{w}×{h}: found()");
        assert_eq!(lazy.rows, h);
    }
}

#[test]
fn spot_at_the_corner_is_found() {
    let (w, h) = (20, 20);
    let d = spot(w, h, 0.7, 0.6, 1500.0, 1.4, 5.0);
    let noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
    let mut det = Detector::new(DetectConfig::default());
    let mut c = Vec::new();
    det.detect(&input(&d, &noise, &[], &vec![false; w * h], 2.0, w, h), &mut c);
    assert_eq!(c.len(), 1, "{c:?}");
    assert_eq!((c[0].col, c[0].row), (0, 0));
}

/// The minimum distance is Euclidean: with r = 3 px, two spots 4 px
/// apart on a diagonal (their pixels (3, 3) apart, 4.24 px, which the
/// old square window merged) are both found; two spots 2 px apart are
/// one candidate; isolated spots are one candidate each, at their pixel.
#[test]
fn min_distance_is_a_disc() {
    // Pixel 100 nm, FWHM 230 nm: σ = 0.977 px.
    let s = 230.0 / 2.354_820_045 / 100.0;
    let (w, h) = (40, 40);
    let cfg = DetectConfig {
        psf_sigma_px: s,
        min_distance_px: 3,
        ..DetectConfig::default()
    };
    let detect = |spots: &[(f64, f64)]| {
        let mut d = vec![10.0f32; w * h];
        for &(cx, cy) in spots {
            d.iter_mut()
                .zip(spot(w, h, cx, cy, 1000.0, s, 0.0))
                .for_each(|(a, b)| *a += b);
        }
        let noise: Vec<f32> = d.iter().map(|v| 2.0 + v + 1.0).collect();
        let mut det = Detector::new(cfg);
        let mut c = Vec::new();
        det.detect(&input(&d, &noise, &[], &vec![false; w * h], 2.0, w, h), &mut c);
        c
    };
    let d4 = 4.0 / std::f64::consts::SQRT_2;
    // Pixel centres: the spots sit at (3, 3) px from each other, 4.24 px apart.
    for (x0, y0) in [(15.5, 15.5), (15.5, 25.5)] {
        let (x1, y1) = (x0 + 3.0, y0 + if y0 < 20.0 { 3.0 } else { -3.0 });
        let c = detect(&[(x0, y0), (x1, y1)]);
        assert_eq!(c.len(), 2, "(3, ±3) px apart: {c:?}");
    }
    // 4 px apart on a diagonal at sub-pixel positions.
    let c = detect(&[(15.3, 15.4), (15.3 + d4, 15.4 + d4)]);
    assert_eq!(c.len(), 2, "4 px apart on a diagonal: {c:?}");
    // 2 px apart: the minimum distance keeps one.
    let c = detect(&[(15.5, 15.5), (17.5, 15.5)]);
    assert_eq!(c.len(), 1, "2 px apart: {c:?}");
    let c = detect(&[(15.5, 15.5), (16.9, 16.9)]);
    assert_eq!(c.len(), 1, "2 px apart on a diagonal: {c:?}");
    // Isolated spots: one candidate each, at their pixel.
    let c = detect(&[(12.3, 9.8), (28.6, 30.1)]);
    assert_eq!(c.len(), 2, "{c:?}");
    assert_eq!([(c[0].col, c[0].row), (c[1].col, c[1].row)], [(12, 9), (28, 30)]);
}
