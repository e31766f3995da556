//! The sCMOS camera model of Lin et al. 2017 (§2–3).
//!
//! A [`Camera`] holds full-sensor maps: offset o (ADU), read-noise variance
//! σ²_RN (e⁻²), local flat field f (dimensionless, mean 1), a blemish mask,
//! and the average gain g (e⁻/ADU). [`Camera::for_roi`] precomputes the
//! per-pixel terms for the region a movie covers, once per movie.

use thiserror::Error;

/// Variance given to a blemish pixel (e⁻²), so it carries no weight (paper §3).
pub const BLEMISH_VARIANCE_E2: f32 = 1e8;

#[derive(Debug, Error)]
pub enum CameraError {
    #[error("gain must be a positive number of e⁻ per ADU, got {0}")]
    BadGain(f64),
    #[error("{name} map is {got_w}×{got_h} px but the sensor is {w}×{h} px")]
    MapSize {
        name: &'static str,
        got_w: usize,
        got_h: usize,
        w: usize,
        h: usize,
    },
    #[error("{name} map has a non-finite value at pixel (row {row}, column {col})")]
    NonFinite { name: &'static str, row: usize, col: usize },
    #[error("{name} map has an invalid value {value} at pixel (row {row}, column {col}): variances must be ≥ 0 and flat-field values > 0")]
    Negative {
        name: &'static str,
        value: f32,
        row: usize,
        col: usize,
    },
    #[error(
        "the movie ({w}×{h} px at origin column {x0}, row {y0}) is not covered by the camera maps ({sw}×{sh} px); check --roi-origin (the movie's top-left pixel on the sensor) and that the maps cover the full sensor"
    )]
    NotCovered {
        x0: usize,
        y0: usize,
        w: usize,
        h: usize,
        sw: usize,
        sh: usize,
    },
    #[error("{0}")]
    Invalid(String),
}

/// A camera: full-sensor maps plus the average gain. Row-major maps.
#[derive(Debug, Clone)]
pub struct Camera {
    /// Sensor width (px).
    pub width: usize,
    /// Sensor height (px).
    pub height: usize,
    /// Average gain g_av (e⁻ per ADU), eq. 3.
    pub gain_e_per_adu: f64,
    /// Per-pixel offset o (ADU): the mean of a dark series.
    pub offset_adu: Vec<f32>,
    /// Per-pixel read-noise variance σ²_RN (e⁻²): dark temporal variance × g².
    pub variance_e2: Vec<f32>,
    /// Per-pixel local flat field f (multiplier, mean 1), eq. 1–2.
    pub flat: Vec<f32>,
    /// Blemish mask: true marks a bad pixel (variance 10⁸ e⁻² at use).
    pub blemish: Vec<bool>,
    /// True when the maps were uniform scalars (no map files).
    pub uniform: bool,
    /// Pixels that [`from_maps`](Self::from_maps) made blemishes because
    /// their map values could not be used (see [`flag_unusable`](Self::flag_unusable)),
    /// so that the user can be told.
    pub unusable_px: usize,
}

impl Camera {
    /// A uniform camera of scalar offset (ADU) and read noise (e⁻ rms): the
    /// fallback when a camera directory has no map files.
    pub fn uniform(
        width: usize,
        height: usize,
        gain_e_per_adu: f64,
        offset_adu: f32,
        read_noise_e: f32,
    ) -> Result<Self, CameraError> {
        let n = width * height;
        let cam = Camera {
            width,
            height,
            gain_e_per_adu,
            offset_adu: vec![offset_adu; n],
            variance_e2: vec![read_noise_e * read_noise_e; n],
            flat: vec![1.0; n],
            blemish: vec![false; n],
            uniform: true,
            unusable_px: 0,
        };
        cam.validate()?;
        Ok(cam)
    }

    /// Builds a camera from measured maps; checks sizes and signs, and makes
    /// blemishes of the pixels whose values cannot be used
    /// ([`flag_unusable`](Self::flag_unusable), counted in `unusable_px`).
    /// Negative variances and flat-field values ≤ 0 stay errors: no dark or
    /// flat series makes them, so the file is wrong, not one pixel.
    pub fn from_maps(
        width: usize,
        height: usize,
        gain_e_per_adu: f64,
        offset_adu: Vec<f32>,
        variance_e2: Vec<f32>,
        flat: Option<Vec<f32>>,
        blemish: Option<Vec<bool>>,
    ) -> Result<Self, CameraError> {
        let n = width * height;
        let mut cam = Camera {
            width,
            height,
            gain_e_per_adu,
            offset_adu,
            variance_e2,
            flat: flat.unwrap_or_else(|| vec![1.0; n]),
            blemish: blemish.unwrap_or_else(|| vec![false; n]),
            uniform: false,
            unusable_px: 0,
        };
        cam.validate_sizes()?;
        cam.unusable_px = cam.flag_unusable();
        if n > 0 && cam.unusable_px == n {
            return Err(CameraError::Invalid(
                "no pixel of the camera maps is usable (every variance is 0 or non-finite, or the offset or flat field is non-finite)".into(),
            ));
        }
        cam.validate()?;
        Ok(cam)
    }

    /// Makes a blemish (variance 10⁸ e⁻² at use, no weight) of every pixel
    /// whose maps would mis-weight or poison its data: a read-noise variance
    /// of 0 on a sensor whose median variance is > 0 (a dead or stuck pixel:
    /// its raw value never changed in the dark series, and weight 1/(0 + d + 1)
    /// would count its meaningless data ~13× an ordinary pixel at a 10 e⁻
    /// background), or a
    /// non-finite variance, offset or flat value. Non-finite values are
    /// replaced by finite stand-ins (variance 10⁸ e⁻², the median offset,
    /// flat 1) so the maps stay valid. Returns how many pixels it newly
    /// flagged (pixels already blemishes are not counted). A map of only
    /// zeros (a noiseless model camera) is left as it is.
    pub fn flag_unusable(&mut self) -> usize {
        let n = self.width * self.height;
        if [
            self.offset_adu.len(),
            self.variance_e2.len(),
            self.flat.len(),
            self.blemish.len(),
        ] != [n; 4]
        {
            return 0;
        }
        // The medians (a copy and a selection of a full-sensor map) only when needed.
        let zero_is_dead = self.variance_e2.contains(&0.0) && crate::stats::median_f32(&self.variance_e2) > 0.0;
        let median_offset = if self.offset_adu.iter().all(|v| v.is_finite()) {
            0.0
        } else {
            crate::stats::median_f32(&self.offset_adu)
        };
        let mut count = 0;
        for i in 0..n {
            let v = self.variance_e2[i];
            let bad_var = !v.is_finite() || (zero_is_dead && v == 0.0);
            let bad_off = !self.offset_adu[i].is_finite();
            let bad_flat = !self.flat[i].is_finite();
            if !(bad_var || bad_off || bad_flat) {
                continue;
            }
            if !v.is_finite() {
                self.variance_e2[i] = BLEMISH_VARIANCE_E2;
            }
            if bad_off {
                self.offset_adu[i] = median_offset;
            }
            if bad_flat {
                self.flat[i] = 1.0;
            }
            count += !self.blemish[i] as usize;
            self.blemish[i] = true;
        }
        count
    }

    /// Checks the gain and the maps' sizes.
    fn validate_sizes(&self) -> Result<(), CameraError> {
        if !(self.gain_e_per_adu.is_finite() && self.gain_e_per_adu > 0.0) {
            return Err(CameraError::BadGain(self.gain_e_per_adu));
        }
        let n = self.width * self.height;
        let (w, h) = (self.width, self.height);
        let size = |name, len: usize| {
            if len != n {
                Err(CameraError::MapSize {
                    name,
                    got_w: len,
                    got_h: 1,
                    w,
                    h,
                })
            } else {
                Ok(())
            }
        };
        size("offset", self.offset_adu.len())?;
        size("variance", self.variance_e2.len())?;
        size("flatfield", self.flat.len())?;
        size("blemish", self.blemish.len())
    }

    /// Checks the gain and every map (sizes; finite values, variances ≥ 0,
    /// flat-field values > 0).
    pub fn validate(&self) -> Result<(), CameraError> {
        self.validate_sizes()?;
        let w = self.width;
        for (name, map, nonneg) in [
            ("offset", &self.offset_adu, false),
            ("variance", &self.variance_e2, true),
            ("flatfield", &self.flat, true),
        ] {
            for (i, &v) in map.iter().enumerate() {
                if !v.is_finite() {
                    return Err(CameraError::NonFinite {
                        name,
                        row: i / w.max(1),
                        col: i % w.max(1),
                    });
                }
                // A flat-field multiplier of 0 would erase the pixel's data.
                if (nonneg && v < 0.0) || (name == "flatfield" && v <= 0.0) {
                    return Err(CameraError::Negative {
                        name,
                        value: v,
                        row: i / w.max(1),
                        col: i % w.max(1),
                    });
                }
            }
        }
        Ok(())
    }

    /// The paper's fallback ("uncorrected localization", §3): a chip-uniform
    /// offset and read noise equal to the medians of the maps, no flat field
    /// and no blemish mask.
    pub fn medians(&self) -> Camera {
        let n = self.width * self.height;
        let o = crate::stats::median_f32(&self.offset_adu);
        let v = crate::stats::median_f32(&self.variance_e2);
        Camera {
            width: self.width,
            height: self.height,
            gain_e_per_adu: self.gain_e_per_adu,
            offset_adu: vec![o; n],
            variance_e2: vec![v; n],
            flat: vec![1.0; n],
            blemish: vec![false; n],
            uniform: true,
            unusable_px: 0,
        }
    }

    /// The per-pixel terms for a movie of `w`×`h` px whose top-left pixel is
    /// at sensor column `x0`, row `y0`. Maps that do not cover it are an error.
    pub fn for_roi(&self, x0: usize, y0: usize, w: usize, h: usize) -> Result<CameraRoi, CameraError> {
        let fits = |o: usize, n: usize, max: usize| o.checked_add(n).is_some_and(|e| e <= max);
        if !fits(x0, w, self.width) || !fits(y0, h, self.height) {
            return Err(CameraError::NotCovered {
                x0,
                y0,
                w,
                h,
                sw: self.width,
                sh: self.height,
            });
        }
        let n = w * h;
        let mut offset_adu = Vec::with_capacity(n);
        let mut scale = Vec::with_capacity(n);
        let mut var_e2 = Vec::with_capacity(n);
        let mut blemish = Vec::with_capacity(n);
        let g = self.gain_e_per_adu as f32;
        for r in 0..h {
            let row = (y0 + r) * self.width + x0;
            for c in 0..w {
                let i = row + c;
                offset_adu.push(self.offset_adu[i]);
                scale.push(g * self.flat[i]);
                let b = self.blemish[i];
                blemish.push(b);
                var_e2.push(if b { BLEMISH_VARIANCE_E2 } else { self.variance_e2[i] });
            }
        }
        let typical = crate::stats::median_f32(&var_e2);
        let blemish_idx = blemish.iter().enumerate().filter(|(_, &b)| b).map(|(i, _)| i).collect();
        let min_var_e2 = var_e2.iter().copied().fold(f32::INFINITY, f32::min);
        Ok(CameraRoi {
            width: w,
            height: h,
            offset_adu,
            scale_e_per_adu: scale,
            var_e2,
            blemish,
            blemish_idx,
            median_var_e2: typical,
            min_var_e2,
            saturation_adu: f32::INFINITY,
        })
    }
}

/// Per-pixel camera terms for one movie region, computed once per movie.
#[derive(Debug, Clone)]
pub struct CameraRoi {
    pub width: usize,
    pub height: usize,
    /// Offset o (ADU).
    pub offset_adu: Vec<f32>,
    /// g·f (e⁻ per ADU), eq. 3.
    pub scale_e_per_adu: Vec<f32>,
    /// Read-noise variance σ²_RN (e⁻²); 10⁸ for blemish pixels.
    pub var_e2: Vec<f32>,
    /// Blemish mask, and the indices of its set pixels.
    pub blemish: Vec<bool>,
    pub blemish_idx: Vec<usize>,
    /// Median read-noise variance over the region (e⁻²), used where a
    /// blemish pixel needs a stand-in value (detection).
    pub median_var_e2: f32,
    /// Smallest read-noise variance over the region (e⁻²): ε² ≥ this + 1.
    pub min_var_e2: f32,
    /// Raw level (ADU) at and above which a pixel is saturated (clipped by
    /// the ADC or the camera): such pixels are censored in fits (no
    /// weight). Infinite: no saturation level known.
    pub saturation_adu: f32,
}

impl CameraRoi {
    /// Eq. 3: d = g·f·(raw − o), photo-electrons, in place.
    pub fn correct(&self, raw_adu: &[f32], out_e: &mut [f32]) {
        for (((o, &r), &off), &s) in out_e
            .iter_mut()
            .zip(raw_adu)
            .zip(&self.offset_adu)
            .zip(&self.scale_e_per_adu)
        {
            *o = s * (r - off);
        }
    }

    /// Eq. 3 and eq. 9 in one pass over memory: d = g·f·(raw − o) (e⁻) and
    /// ε² = σ²_RN + max(d, 0) + 1 (e⁻²). A non-finite raw value (NaN/Inf in a
    /// float movie) becomes d = 0 with blemish variance; returns how many.
    pub fn correct_and_noise(&self, raw_adu: &[f32], out_e: &mut [f32], out_e2: &mut [f32]) -> usize {
        let n = out_e.len();
        self.correct_into(raw_adu, 0..n, out_e, out_e2)
    }

    /// Corrects the frame pixels `px` (row-major indices into `raw_adu` and
    /// the maps) into `out_e`, `out_e2` of `px.len()` values each (e.g. a
    /// slot of a ring of rows). Returns the NaN/Inf count, as
    /// [`correct_and_noise`](Self::correct_and_noise).
    pub fn correct_into<R: RawSample>(
        &self,
        raw_adu: &[R],
        px: std::ops::Range<usize>,
        out_e: &mut [f32],
        out_e2: &mut [f32],
    ) -> usize {
        let n = px.len();
        let args = (
            &raw_adu[px.clone()],
            &self.offset_adu[px.clone()],
            &self.scale_e_per_adu[px.clone()],
            &self.var_e2[px],
            &mut out_e[..n],
            &mut out_e2[..n],
        );
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F (checked just above).
                return unsafe { correct_and_noise_avx512(args) };
            }
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked just above).
                return unsafe { correct_and_noise_avx2(args) };
            }
        }
        correct_and_noise_impl(args)
    }

    /// Eq. 9: ε² = σ²_RN + max(d, 0) + 1 (e⁻²).
    pub fn noise(&self, d_e: &[f32], out_e2: &mut [f32]) {
        for ((o, &d), &v) in out_e2.iter_mut().zip(d_e).zip(&self.var_e2) {
            *o = v + d.max(0.0) + 1.0;
        }
    }
}

/// A raw pixel value: f32 ADU, or a uint16 camera count.
pub trait RawSample: Copy + Into<f32> {}
impl RawSample for f32 {}
impl RawSample for u16 {}

/// Inputs of [`CameraRoi::correct_and_noise`]: raw (ADU), offset (ADU),
/// scale g·f (e⁻/ADU), σ²_RN (e⁻²), and the outputs d (e⁻) and ε² (e⁻²).
type CorrectArgs<'a, R = f32> = (&'a [R], &'a [f32], &'a [f32], &'a [f32], &'a mut [f32], &'a mut [f32]);

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn correct_and_noise_avx512<R: RawSample>(args: CorrectArgs<R>) -> usize {
    correct_and_noise_impl(args)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn correct_and_noise_avx2<R: RawSample>(args: CorrectArgs<R>) -> usize {
    correct_and_noise_impl(args)
}

/// The loop of [`CameraRoi::correct_and_noise`], written so it vectorizes
/// (indexing over equal-length slices, a branch-free finiteness test).
#[inline(always)]
fn correct_and_noise_impl<R: RawSample>((raw, off, scale, var, d, e): CorrectArgs<R>) -> usize {
    let n = d.len();
    let (raw, off, scale, var, e) = (&raw[..n], &off[..n], &scale[..n], &var[..n], &mut e[..n]);
    let mut bad = 0u32;
    for i in 0..n {
        let x = scale[i] * (raw[i].into() - off[i]);
        // False for NaN and ±Inf.
        let ok = x.abs() < f32::INFINITY;
        bad += !ok as u32;
        d[i] = if ok { x } else { 0.0 };
        e[i] = if ok {
            var[i] + x.max(0.0) + 1.0
        } else {
            BLEMISH_VARIANCE_E2
        };
    }
    bad as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn correct_and_noise_matches_eq3_eq9_on_every_path() {
        // 37 pixels: a vector body and a tail; NaN and ±Inf raw values.
        let n = 37;
        let raw: Vec<f32> = (0..n)
            .map(|i| match i {
                5 => f32::NAN,
                17 => f32::INFINITY,
                30 => f32::NEG_INFINITY,
                _ => 90.0 + (i * 7 % 13) as f32,
            })
            .collect();
        let off: Vec<f32> = (0..n).map(|i| 100.0 + (i % 3) as f32).collect();
        let scale: Vec<f32> = (0..n).map(|i| 0.5 + 0.01 * i as f32).collect();
        let var: Vec<f32> = (0..n).map(|i| 2.0 + (i % 5) as f32).collect();
        let check = |name: &str, f: &dyn Fn(CorrectArgs) -> usize| {
            let (mut d, mut e) = (vec![-1.0; n], vec![-1.0; n]);
            let bad = f((&raw, &off, &scale, &var, &mut d, &mut e));
            assert_eq!(bad, 3, "{name}");
            for i in 0..n {
                let x = scale[i] * (raw[i] - off[i]);
                if x.is_finite() {
                    assert_eq!(d[i], x, "{name} {i}");
                    assert_eq!(e[i], var[i] + x.max(0.0) + 1.0, "{name} {i}");
                } else {
                    assert_eq!((d[i], e[i]), (0.0, BLEMISH_VARIANCE_E2), "{name} {i}");
                }
            }
        };
        check("portable", &|a| correct_and_noise_impl(a));
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: AVX2 is available (checked above).
                check("avx2", &|a| unsafe { correct_and_noise_avx2(a) });
            }
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: AVX-512F is available (checked above).
                check("avx512", &|a| unsafe { correct_and_noise_avx512(a) });
            }
        }
    }

    #[test]
    fn uint16_counts_are_corrected_like_their_float_values() {
        let (w, h) = (7, 5);
        let n = w * h;
        let off: Vec<f32> = (0..n).map(|i| 100.0 + (i % 3) as f32 * 0.25).collect();
        let var: Vec<f32> = (0..n).map(|i| 2.0 + (i % 5) as f32).collect();
        let flat: Vec<f32> = (0..n).map(|i| 0.95 + 0.003 * i as f32).collect();
        let cam = Camera::from_maps(w, h, 0.47, off, var, Some(flat), None).unwrap();
        let roi = cam.for_roi(0, 0, w, h).unwrap();
        let raw16: Vec<u16> = (0..n).map(|i| (90 + i * 37 % 200) as u16).collect();
        let raw: Vec<f32> = raw16.iter().map(|&v| v as f32).collect();
        let (mut d, mut e) = (vec![0.0; n], vec![0.0; n]);
        roi.correct_and_noise(&raw, &mut d, &mut e);
        // In two parts, as the streamed pipeline does.
        let (mut d16, mut e16) = (vec![-1.0; n], vec![-1.0; n]);
        let (d0, d1) = d16.split_at_mut(2 * w);
        let (e0, e1) = e16.split_at_mut(2 * w);
        assert_eq!(roi.correct_into(&raw16, 0..2 * w, d0, e0), 0);
        assert_eq!(roi.correct_into(&raw16, 2 * w..n, d1, e1), 0);
        assert_eq!((d16, e16), (d, e));
    }

    #[test]
    fn correction_and_noise_follow_eq3_and_eq9() {
        let cam = Camera::from_maps(
            2,
            1,
            0.5,
            vec![100.0, 110.0],
            vec![4.0, 9.0],
            Some(vec![1.0, 1.1]),
            Some(vec![false, true]),
        )
        .unwrap();
        let roi = cam.for_roi(0, 0, 2, 1).unwrap();
        let mut d = [0.0; 2];
        roi.correct(&[120.0, 100.0], &mut d);
        assert!((d[0] - 10.0).abs() < 1e-5);
        assert!((d[1] - 0.5 * 1.1 * -10.0).abs() < 1e-5);
        let mut e = [0.0; 2];
        roi.noise(&d, &mut e);
        assert!((e[0] - (4.0 + 10.0 + 1.0)).abs() < 1e-4);
        assert_eq!(e[1], BLEMISH_VARIANCE_E2 + 1.0);
        let (mut d2, mut e2) = ([0.0; 2], [0.0; 2]);
        roi.correct_and_noise(&[120.0, 100.0], &mut d2, &mut e2);
        assert_eq!((d2, e2), (d, e));
    }

    #[test]
    fn bad_gain_and_invalid_maps_are_errors() {
        assert!(matches!(
            Camera::uniform(2, 2, 0.0, 100.0, 1.0),
            Err(CameraError::BadGain(_))
        ));
        let e = Camera::from_maps(2, 1, 1.0, vec![1.0, 1.0], vec![1.0, -1.0], None, None);
        assert!(matches!(e, Err(CameraError::Negative { name: "variance", .. })));
        let e = Camera::from_maps(2, 1, 1.0, vec![1.0; 2], vec![1.0; 2], Some(vec![1.0, 0.0]), None);
        assert!(matches!(e, Err(CameraError::Negative { name: "flatfield", .. })));
        // Every pixel unusable: nothing to localize with.
        let e = Camera::from_maps(2, 1, 1.0, vec![f32::NAN; 2], vec![1.0; 2], None, None);
        assert!(matches!(e, Err(CameraError::Invalid(_))), "{e:?}");
        // A directly built camera with NaN is still refused (e.g. before writing it).
        let mut cam = Camera::uniform(2, 1, 1.0, 100.0, 1.0).unwrap();
        cam.offset_adu[1] = f32::NAN;
        assert!(matches!(
            cam.validate(),
            Err(CameraError::NonFinite {
                name: "offset",
                col: 1,
                ..
            })
        ));
    }

    /// Zero or non-finite variances and non-finite offsets or flat values
    /// become blemishes (no weight), counted once per pixel; good pixels and
    /// existing blemishes are left alone; a noiseless uniform model is kept.
    #[test]
    fn unusable_map_values_become_blemishes() {
        let nan = f32::NAN;
        let cam = Camera::from_maps(
            7,
            1,
            0.5,
            vec![100.0, 101.0, nan, 100.0, 99.0, f32::INFINITY, 100.0],
            vec![2.0, 0.0, 2.0, f32::INFINITY, 2.0, 0.0, 0.0],
            Some(vec![1.0, 1.0, 1.0, 1.0, nan, 1.0, 1.0]),
            Some(vec![false, false, false, false, false, false, true]),
        )
        .unwrap();
        assert_eq!(cam.blemish, vec![false, true, true, true, true, true, true]);
        assert_eq!(cam.unusable_px, 5);
        assert!(cam.validate().is_ok());
        assert_eq!(cam.offset_adu[2], 100.0, "median of the finite offsets");
        assert_eq!(cam.flat[4], 1.0);
        let roi = cam.for_roi(0, 0, 7, 1).unwrap();
        assert_eq!(roi.var_e2[0], 2.0);
        assert!(roi.var_e2[1..].iter().all(|&v| v == BLEMISH_VARIANCE_E2));
        let (mut d, mut e) = (vec![0.0; 7], vec![0.0; 7]);
        // No NaN reaches the data: the stand-ins are finite.
        assert_eq!(roi.correct_and_noise(&[100.0; 7], &mut d, &mut e), 0);
        // A uniform camera without read noise (a model, not a dead sensor).
        let cam = Camera::from_maps(3, 1, 1.0, vec![100.0; 3], vec![0.0; 3], Some(vec![1.0, 1.1, 0.9]), None).unwrap();
        assert_eq!((cam.unusable_px, cam.blemish.iter().any(|&b| b)), (0, false));
    }

    #[test]
    fn roi_outside_sensor_is_an_error() {
        let cam = Camera::uniform(8, 8, 1.0, 100.0, 1.0).unwrap();
        assert!(cam.for_roi(4, 0, 5, 8).is_err());
        assert!(cam.for_roi(3, 0, 5, 8).is_ok());
    }

    #[test]
    fn medians_drop_the_pixel_structure() {
        let cam = Camera::from_maps(
            3,
            1,
            1.0,
            vec![1.0, 2.0, 50.0],
            vec![1.0, 1.0, 900.0],
            None,
            Some(vec![false, false, true]),
        )
        .unwrap();
        let m = cam.medians();
        assert_eq!(m.offset_adu, vec![2.0; 3]);
        assert_eq!(m.variance_e2, vec![1.0; 3]);
        assert!(m.blemish.iter().all(|b| !b));
    }
}
