//! Tick positions and labels.
//!
//! Each function builds candidate tick sets from the most to the least
//! preferred and returns the first one that `fits` accepts (the caller checks
//! the count and that the labels do not overlap at the axis' pixel length).

/// A labelled tick.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Tick {
    pub value: f64,
    pub label: String,
}

/// Labelled (major) and unlabelled (minor) ticks of one axis, in data units.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct AxisTicks {
    pub major: Vec<Tick>,
    pub minor: Vec<f64>,
}

/// At most this many candidates' ticks are built.
const MAX_TICKS: f64 = 60.0;

/// Ticks at multiples of 1, 2, 2.5 or 5 × 10ⁿ in [lo, hi], densest first.
pub(crate) fn linear(lo: f64, hi: f64, fits: &dyn Fn(&[Tick]) -> bool) -> AxisTicks {
    let span = hi - lo;
    if !span.is_finite() || span <= 0.0 {
        return AxisTicks::default();
    }
    let e0 = span.log10().floor() as i32 - 2;
    let mut last = Vec::new();
    for e in e0..=e0 + 3 {
        for m in [1.0, 2.0, 2.5, 5.0] {
            let step = m * 10f64.powi(e);
            let first = (lo / step - 1e-9).ceil();
            let end = (hi / step + 1e-9).floor();
            let count = end - first + 1.0;
            if !(1.0..=MAX_TICKS).contains(&count) {
                continue;
            }
            let values: Vec<f64> = (0..count as i64)
                .map(|k| {
                    let v = (first + k as f64) * step;
                    if v.abs() < step * 1e-9 {
                        0.0
                    } else {
                        v
                    }
                })
                .collect();
            let ticks = linear_labels(&values, step, m);
            if fits(&ticks) {
                return AxisTicks {
                    major: ticks,
                    minor: Vec::new(),
                };
            }
            last = ticks;
        }
    }
    // Nothing fits: keep the sparsest set's outermost tick only.
    last.truncate(1);
    AxisTicks {
        major: last,
        minor: Vec::new(),
    }
}

fn linear_labels(values: &[f64], step: f64, mantissa: f64) -> Vec<Tick> {
    let e = step.log10().floor() as i32;
    let extra = i32::from(mantissa == 2.5);
    let max = values.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let scientific = max >= 1e6 || (max > 0.0 && max < 1e-3);
    values
        .iter()
        .map(|&v| {
            let label = if scientific {
                let digits = if v == 0.0 {
                    0
                } else {
                    (v.abs().log10().floor() as i32 - e + extra).clamp(0, 6)
                };
                sci(v, digits as usize)
            } else {
                fixed(v, (extra - e).max(0) as usize)
            };
            Tick { value: v, label }
        })
        .collect()
}

/// Ticks for a log axis over [lo, hi] (both > 0): decades (every k-th if
/// crowded), else 1-2-5, else 1…9 per decade, else linear steps.
pub(crate) fn log(lo: f64, hi: f64, fits: &dyn Fn(&[Tick]) -> bool) -> AxisTicks {
    if !(lo > 0.0 && hi > lo && hi.is_finite()) {
        return AxisTicks::default();
    }
    let d_lo = lo.log10().floor() as i32;
    let d_hi = hi.log10().ceil() as i32;
    let decades = d_hi - d_lo;
    let inside = |v: f64| v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9);
    let values = |mantissas: &[f64], stride: i32| -> Vec<(f64, i32, f64)> {
        let mut out = Vec::new();
        for d in d_lo..=d_hi {
            if d.rem_euclid(stride) != 0 {
                continue;
            }
            for &m in mantissas {
                let v = m * 10f64.powi(d);
                if inside(v) {
                    out.push((v, d, m));
                }
            }
        }
        out
    };
    let all_mantissas = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0];
    let minor_of = |major: &[(f64, i32, f64)], pool: Vec<(f64, i32, f64)>| -> Vec<f64> {
        pool.into_iter()
            .filter(|p| !major.iter().any(|q| (q.0 / p.0 - 1.0).abs() < 1e-9))
            .map(|p| p.0)
            .collect()
    };

    let dec = values(&[1.0], 1);
    if dec.len() >= 3 {
        for stride in [1, 2, 3, 4, 5, 10, 20, 50, 100] {
            let major = values(&[1.0], stride);
            let ticks = log_labels(&major);
            if major.len() <= 2 || fits(&ticks) {
                let pool = if stride == 1 && decades <= 12 {
                    values(&all_mantissas, 1)
                } else {
                    dec.clone()
                };
                return AxisTicks {
                    minor: minor_of(&major, pool),
                    major: ticks,
                };
            }
        }
    }
    if decades <= 6 {
        let b = values(&[1.0, 2.0, 5.0], 1);
        if b.len() >= 3 {
            let ticks = log_labels(&b);
            if fits(&ticks) {
                return AxisTicks {
                    minor: minor_of(&b, values(&all_mantissas, 1)),
                    major: ticks,
                };
            }
        }
        let a = values(&all_mantissas, 1);
        if a.len() >= 3 {
            let ticks = log_labels(&a);
            if fits(&ticks) {
                return AxisTicks {
                    major: ticks,
                    minor: Vec::new(),
                };
            }
        }
    }
    let lin = linear(lo, hi, &|t: &[Tick]| t.len() >= 2 && fits(t));
    if lin.major.len() >= 2 {
        return lin;
    }
    // A very short span with room for little: whatever decade or 1-2-5 tick there is.
    let some = if dec.is_empty() {
        values(&[1.0, 2.0, 5.0], 1)
    } else {
        dec
    };
    let mut major = log_labels(&some);
    major.truncate(2);
    AxisTicks {
        major,
        minor: Vec::new(),
    }
}

/// Labels m × 10^d: plain numbers when all ticks lie in [0.01, 10⁴], else
/// powers of ten.
fn log_labels(ticks: &[(f64, i32, f64)]) -> Vec<Tick> {
    let plain = ticks.iter().all(|&(_, d, _)| (-2..=4).contains(&d));
    ticks
        .iter()
        .map(|&(v, d, m)| {
            let label = if plain {
                fixed(v, (-d).max(0) as usize)
            } else if m == 1.0 {
                format!("10{}", superscript(d))
            } else {
                format!("{m}×10{}", superscript(d))
            };
            Tick { value: v, label }
        })
        .collect()
}

/// `v` with `decimals` decimals, a true minus sign and no "−0".
pub(crate) fn fixed(v: f64, decimals: usize) -> String {
    let s = format!("{v:.decimals$}");
    let negative_zero = s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.');
    if negative_zero {
        s[1..].to_string()
    } else if let Some(rest) = s.strip_prefix('-') {
        format!("−{rest}")
    } else {
        s
    }
}

/// `v` as "m×10ⁿ" with `digits` mantissa decimals (trailing zeros dropped).
pub(crate) fn sci(v: f64, digits: usize) -> String {
    if v == 0.0 {
        return "0".to_string();
    }
    let s = format!("{v:.digits$e}");
    let (mant, exp) = s.split_once('e').unwrap_or((&s, "0"));
    let mant = if mant.contains('.') {
        mant.trim_end_matches('0').trim_end_matches('.')
    } else {
        mant
    };
    let exp: i32 = exp.parse().unwrap_or(0);
    let mant = mant.replace('-', "−");
    if mant == "1" {
        format!("10{}", superscript(exp))
    } else if mant == "−1" {
        format!("−10{}", superscript(exp))
    } else {
        format!("{mant}×10{}", superscript(exp))
    }
}

/// An integer in Unicode superscript digits.
pub(crate) fn superscript(n: i32) -> String {
    n.to_string()
        .chars()
        .map(|c| match c {
            '-' => '⁻',
            '0' => '⁰',
            '1' => '¹',
            '2' => '²',
            '3' => '³',
            '4' => '⁴',
            '5' => '⁵',
            '6' => '⁶',
            '7' => '⁷',
            '8' => '⁸',
            '9' => '⁹',
            other => other,
        })
        .collect()
}

/// A short label for a category value (heatmap axes): up to 4 significant
/// digits, no trailing zeros.
pub(crate) fn category(v: f64) -> String {
    if !v.is_finite() {
        return if v.is_nan() {
            "NaN".into()
        } else if v > 0.0 {
            "∞".into()
        } else {
            "−∞".into()
        };
    }
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e6).contains(&a) {
        return sci(v, 3);
    }
    let decimals = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let s = fixed(v, decimals);
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(t: &AxisTicks) -> Vec<&str> {
        t.major.iter().map(|t| t.label.as_str()).collect()
    }

    #[test]
    fn linear_picks_nice_steps() {
        let t = linear(0.0, 10.0, &|t| t.len() <= 6);
        assert_eq!(labels(&t), ["0", "2", "4", "6", "8", "10"]);
        let t = linear(-0.3, 0.3, &|t| t.len() <= 7);
        assert_eq!(labels(&t), ["−0.3", "−0.2", "−0.1", "0.0", "0.1", "0.2", "0.3"]);
        let t = linear(0.0, 1.0, &|t| t.len() <= 5);
        assert_eq!(labels(&t), ["0.00", "0.25", "0.50", "0.75", "1.00"]);
        let t = linear(0.0, 3e6, &|t| t.len() <= 4);
        assert_eq!(labels(&t), ["0", "10⁶", "2×10⁶", "3×10⁶"]);
    }

    #[test]
    fn log_decades_and_short_spans() {
        let t = log(80.0, 12000.0, &|t| t.len() <= 8);
        assert_eq!(labels(&t), ["100", "1000", "10000"]);
        assert!(t.minor.contains(&200.0) && t.minor.contains(&9000.0));
        let t = log(80.0, 1.2e5, &|t| t.len() <= 8);
        assert_eq!(labels(&t), ["10²", "10³", "10⁴", "10⁵"]);
        let t = log(3.0, 150.0, &|t| t.len() <= 8);
        assert_eq!(labels(&t), ["5", "10", "20", "50", "100"]);
        let t = log(1e-12, 1e12, &|t| t.len() <= 7);
        assert_eq!(labels(&t).len(), 7);
        let t = log(12.0, 18.0, &|t| t.len() <= 8);
        assert!(t.major.len() >= 2, "{t:?}");
        let t = log(0.02, 0.9, &|t| t.len() <= 8);
        assert_eq!(labels(&t), ["0.02", "0.05", "0.1", "0.2", "0.5"]);
    }

    #[test]
    fn number_formats() {
        assert_eq!(fixed(-0.0001, 2), "0.00");
        assert_eq!(fixed(-1.5, 1), "−1.5");
        assert_eq!(sci(2.5e-7, 1), "2.5×10⁻⁷");
        assert_eq!(category(0.5), "0.5");
        assert_eq!(category(1.6), "1.6");
        assert_eq!(category(200.0), "200");
        assert_eq!(category(12.25), "12.25");
        assert_eq!(category(1e7), "10⁷");
    }
}
