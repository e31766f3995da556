//! Event merging: a molecule that stays on over consecutive frames gives one
//! localization per frame; linked into one event and averaged, it is one
//! localization of better precision (as PYME's event clumping and Picasso's
//! `link` do).
//!
//! Linking, frame by frame: a trusted localization joins the open event
//! nearest to it — an event seen in one of the last `gap + 1` frames, at its
//! current inverse-variance mean — if it is within the linking radius, each
//! event taking at most one localization a frame (pairs nearest first). The
//! radius is fixed (`radius_nm`) or, by default, `sigmas` × √(σ_e² + σ_l²)
//! from the event's and the localization's lateral uncertainties σ (per
//! axis, the mean of x and y): two positions of one molecule differ by
//! N(0, σ_e² + σ_l²) per axis, so at 3 the chance of a pair farther apart
//! is e^(−9/2) ≈ 1.1 %. The uncertainty-based radius is capped at `sigmas`
//! × √2 × the 99th percentile of σ, so that one wild row cannot link
//! across the field.
//!
//! Merging: x, y (and z) are inverse-variance weighted means (weights
//! 1/σ² per axis), their uncertainty and CRLB 1/√Σ(1/σ²); photons and
//! χ² and degrees of freedom are summed, the photons' uncertainty in
//! quadrature; background, its noise, σ and SNR are means; `frame` is the
//! first frame. Untrusted rows are not linked: they pass through as events
//! of one, with their status.

use crate::PostError;
use smlm_core::Localization;
use std::collections::HashMap;

/// How localizations are linked (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MergeSpec {
    /// A fixed linking radius (nm); None: from the uncertainties.
    pub radius_nm: Option<f64>,
    /// The radius in units of the pair's combined uncertainty.
    pub sigmas: f64,
    /// Dark frames an event may skip and still be continued.
    pub gap_frames: usize,
}

impl Default for MergeSpec {
    fn default() -> Self {
        MergeSpec {
            radius_nm: None,
            sigmas: 3.0,
            gap_frames: 1,
        }
    }
}

/// One merged event: its localization (the first frame as `frame`), how
/// many localizations it merges and its last frame (0-based).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    pub loc: Localization,
    pub detections: u32,
    pub last_frame: usize,
}

/// What a merge did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MergeSummary {
    /// Rows read, events written.
    pub rows: usize,
    pub events: usize,
    /// Events of more than one localization.
    pub linked_events: usize,
    /// Untrusted rows passed through unlinked.
    pub untrusted: usize,
    /// The uncertainty-based radius's cap (nm; NaN with a fixed radius).
    pub radius_cap_nm: f64,
}

/// The sums of an open event.
#[derive(Debug, Clone, Copy)]
struct Open {
    first: usize,
    /// Index of the first row (output order).
    first_row: usize,
    last: usize,
    n: u32,
    /// Σ w, Σ w·v for x, y, z; Σ 1/crlb² for x, y, z.
    wx: f64,
    wxx: f64,
    wy: f64,
    wyy: f64,
    wz: f64,
    wzz: f64,
    cx: f64,
    cy: f64,
    cz: f64,
    /// Plain sums (the position when some row has no uncertainty).
    sx: f64,
    sy: f64,
    sz: f64,
    nz: u32,
    photons: f64,
    photons_var: f64,
    background: f64,
    bkgstd: f64,
    sigma: f64,
    snr: f64,
    chi2: f64,
    dof: usize,
    iterations: u64,
    saturated: u32,
    group: u32,
    /// Whether every row had finite lateral uncertainties (else the weights are 1).
    weighted: bool,
    cell: (i64, i64),
}

/// A row's lateral weights 1/σ² (1 when its uncertainties are not finite).
fn weights(l: &Localization) -> (f64, f64, bool) {
    let ok = |u: f64| u.is_finite() && u > 0.0;
    if ok(l.unc_x_nm) && ok(l.unc_y_nm) {
        (1.0 / (l.unc_x_nm * l.unc_x_nm), 1.0 / (l.unc_y_nm * l.unc_y_nm), true)
    } else {
        (1.0, 1.0, false)
    }
}

/// A row's lateral σ per axis (nm): the mean of its x and y uncertainties.
fn sigma_of(l: &Localization) -> f64 {
    0.5 * (l.unc_x_nm + l.unc_y_nm)
}

fn inv2(v: f64) -> f64 {
    if v.is_finite() && v > 0.0 {
        1.0 / (v * v)
    } else {
        0.0
    }
}

impl Open {
    fn new(l: &Localization, row: usize, cell: (i64, i64)) -> Self {
        let mut o = Open {
            first: l.frame,
            first_row: row,
            last: l.frame,
            n: 0,
            wx: 0.0,
            wxx: 0.0,
            wy: 0.0,
            wyy: 0.0,
            wz: 0.0,
            wzz: 0.0,
            cx: 0.0,
            cy: 0.0,
            cz: 0.0,
            sx: 0.0,
            sy: 0.0,
            sz: 0.0,
            nz: 0,
            photons: 0.0,
            photons_var: 0.0,
            background: 0.0,
            bkgstd: 0.0,
            sigma: 0.0,
            snr: 0.0,
            chi2: 0.0,
            dof: 0,
            iterations: 0,
            saturated: 0,
            group: 0,
            weighted: true,
            cell,
        };
        o.add(l);
        o
    }

    fn add(&mut self, l: &Localization) {
        let (wx, wy, ok) = weights(l);
        self.weighted &= ok;
        self.last = l.frame;
        self.n += 1;
        (self.wx, self.wxx) = (self.wx + wx, self.wxx + wx * l.x_nm);
        (self.wy, self.wyy) = (self.wy + wy, self.wyy + wy * l.y_nm);
        (self.sx, self.sy) = (self.sx + l.x_nm, self.sy + l.y_nm);
        if l.z_nm.is_finite() {
            (self.sz, self.nz) = (self.sz + l.z_nm, self.nz + 1);
            let wz = if l.unc_z_nm.is_finite() && l.unc_z_nm > 0.0 {
                inv2(l.unc_z_nm)
            } else {
                1.0
            };
            (self.wz, self.wzz) = (self.wz + wz, self.wzz + wz * l.z_nm);
        }
        self.cx += inv2(l.crlb_x_nm);
        self.cy += inv2(l.crlb_y_nm);
        self.cz += inv2(l.crlb_z_nm);
        self.photons += l.photons;
        self.photons_var += l.unc_photons * l.unc_photons;
        self.background += l.background;
        self.bkgstd += l.bkgstd;
        self.sigma += l.sigma_nm;
        self.snr += l.snr;
        self.chi2 += l.chi2;
        self.dof += l.dof;
        self.iterations += u64::from(l.iterations);
        self.saturated = self.saturated.max(l.saturated_px);
        self.group = self.group.max(l.group_size);
    }

    /// The event's position (nm) and lateral σ per axis (nm): the
    /// weighted mean, or the plain mean (σ NaN) when a row had no uncertainty.
    fn position(&self) -> (f64, f64, f64) {
        if self.weighted {
            let s = 0.5 * (1.0 / self.wx.sqrt() + 1.0 / self.wy.sqrt());
            (self.wxx / self.wx, self.wyy / self.wy, s)
        } else {
            let n = f64::from(self.n);
            (self.sx / n, self.sy / n, f64::NAN)
        }
    }

    fn event(&self) -> Event {
        let n = f64::from(self.n);
        let (x, y, _) = self.position();
        let un = |w: f64| if self.weighted { 1.0 / w.sqrt() } else { f64::NAN };
        let cr = |c: f64| if c > 0.0 { 1.0 / c.sqrt() } else { f64::NAN };
        let (z, uz) = if self.nz == 0 {
            (f64::NAN, f64::NAN)
        } else if self.weighted {
            (self.wzz / self.wz, 1.0 / self.wz.sqrt())
        } else {
            (self.sz / f64::from(self.nz), f64::NAN)
        };
        Event {
            loc: Localization {
                frame: self.first,
                x_nm: x,
                y_nm: y,
                z_nm: z,
                unc_z_nm: uz,
                crlb_z_nm: cr(self.cz),
                sigma_nm: self.sigma / n,
                photons: self.photons,
                background: self.background / n,
                bkgstd: self.bkgstd / n,
                unc_x_nm: un(self.wx),
                unc_y_nm: un(self.wy),
                crlb_x_nm: cr(self.cx),
                crlb_y_nm: cr(self.cy),
                unc_photons: self.photons_var.sqrt(),
                chi2: self.chi2,
                dof: self.dof,
                iterations: self.iterations.min(u64::from(u32::MAX)) as u32,
                status: smlm_core::LocStatus::Ok,
                saturated_px: self.saturated,
                snr: self.snr / n,
                group_size: self.group,
            },
            detections: self.n,
            last_frame: self.last,
        }
    }
}

/// Takes event `k` out of grid cell `cell`, and the cell out of the grid
/// when it empties (else every cell ever visited stays: 10⁷ of them for a
/// 10⁷-row table).
fn unlist(grid: &mut HashMap<(i64, i64), Vec<usize>>, cell: (i64, i64), k: usize) {
    if let Some(v) = grid.get_mut(&cell) {
        v.retain(|&e| e != k);
        if v.is_empty() {
            grid.remove(&cell);
        }
    }
}

/// The `q` quantile of `v` (sorted in place; NaN-free).
fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Links and merges `locs` (any order) into events, in the order of their
/// first rows by frame (see the module docs).
pub fn merge(locs: &[Localization], spec: &MergeSpec) -> Result<(Vec<Event>, MergeSummary), PostError> {
    if let Some(r) = spec.radius_nm {
        if !(r > 0.0 && r.is_finite()) {
            return Err(PostError::Invalid(format!(
                "the linking radius must be a positive length (nm), got {r}"
            )));
        }
    }
    if !(spec.sigmas > 0.0 && spec.sigmas.is_finite()) {
        return Err(PostError::Invalid(format!(
            "the linking radius in uncertainties must be positive, got {}",
            spec.sigmas
        )));
    }
    let trusted = |l: &Localization| l.status.trusted() && l.x_nm.is_finite() && l.y_nm.is_finite();
    let cap = match spec.radius_nm {
        Some(r) => r,
        None => {
            let mut s: Vec<f64> = locs
                .iter()
                .filter(|l| trusted(l))
                .map(sigma_of)
                .filter(|s| s.is_finite() && *s > 0.0)
                .collect();
            let n_trusted = locs.iter().filter(|l| trusted(l)).count();
            if s.len() < n_trusted {
                return Err(PostError::Invalid(format!(
                    "{} of {n_trusted} localizations have no lateral uncertainty: give a fixed --radius (nm)",
                    n_trusted - s.len()
                )));
            }
            spec.sigmas * std::f64::consts::SQRT_2 * quantile(&mut s, 0.99)
        }
    };
    let mut summary = MergeSummary {
        rows: locs.len(),
        radius_cap_nm: if spec.radius_nm.is_some() { f64::NAN } else { cap },
        ..MergeSummary::default()
    };
    let mut order: Vec<usize> = (0..locs.len()).collect();
    order.sort_by_key(|&i| (locs[i].frame, i));
    // Open events by grid cell (of the cap's size) of their current position.
    let cell_nm = if cap.is_finite() && cap > 0.0 { cap } else { 1.0 };
    let cell_of = |x: f64, y: f64| ((x / cell_nm).floor() as i64, (y / cell_nm).floor() as i64);
    let mut open: Vec<Option<Open>> = Vec::new();
    let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    let mut free: Vec<usize> = Vec::new();
    let mut done: Vec<(usize, Event)> = Vec::new();
    let mut a = 0;
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    let mut taken_loc: Vec<bool> = Vec::new();
    let mut taken_ev: HashMap<usize, ()> = HashMap::new();
    while a < order.len() {
        let frame = locs[order[a]].frame;
        let mut b = a;
        while b < order.len() && locs[order[b]].frame == frame {
            b += 1;
        }
        let rows = &order[a..b];
        // Close the events too old to continue.
        let stale: Vec<usize> = open
            .iter()
            .enumerate()
            .filter_map(|(k, o)| o.as_ref().filter(|o| frame > o.last + spec.gap_frames + 1).map(|_| k))
            .collect();
        for k in stale {
            if let Some(o) = open[k].take() {
                unlist(&mut grid, o.cell, k);
                done.push((o.first_row, o.event()));
                free.push(k);
            }
        }
        // Candidate pairs within the radius, nearest first.
        pairs.clear();
        for (ri, &i) in rows.iter().enumerate() {
            let l = &locs[i];
            if !trusted(l) {
                continue;
            }
            let (cx, cy) = cell_of(l.x_nm, l.y_nm);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    let Some(v) = grid.get(&(cx + dx, cy + dy)) else {
                        continue;
                    };
                    for &k in v {
                        let Some(o) = open[k].as_ref() else { continue };
                        if o.last >= frame {
                            continue;
                        }
                        let (ex, ey, es) = o.position();
                        let d = (l.x_nm - ex).hypot(l.y_nm - ey);
                        let r = match spec.radius_nm {
                            Some(r) => r,
                            None => (spec.sigmas * es.hypot(sigma_of(l))).min(cap),
                        };
                        if d <= r {
                            pairs.push((d, ri, k));
                        }
                    }
                }
            }
        }
        pairs.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)).then(p.2.cmp(&q.2)));
        taken_loc.clear();
        taken_loc.resize(rows.len(), false);
        taken_ev.clear();
        for &(_, ri, k) in &pairs {
            if taken_loc[ri] || taken_ev.contains_key(&k) {
                continue;
            }
            taken_loc[ri] = true;
            taken_ev.insert(k, ());
            let Some(o) = open[k].as_mut() else { continue };
            o.add(&locs[rows[ri]]);
            let (x, y, _) = o.position();
            let c = cell_of(x, y);
            if c != o.cell {
                let old = std::mem::replace(&mut o.cell, c);
                unlist(&mut grid, old, k);
                grid.entry(c).or_default().push(k);
            }
        }
        // The rest start events (trusted) or pass through (untrusted).
        for (ri, &i) in rows.iter().enumerate() {
            if taken_loc[ri] {
                continue;
            }
            let l = &locs[i];
            if !trusted(l) {
                summary.untrusted += 1;
                done.push((
                    i,
                    Event {
                        loc: *l,
                        detections: 1,
                        last_frame: l.frame,
                    },
                ));
                continue;
            }
            let c = cell_of(l.x_nm, l.y_nm);
            let o = Open::new(l, i, c);
            let k = match free.pop() {
                Some(k) => {
                    open[k] = Some(o);
                    k
                }
                None => {
                    open.push(Some(o));
                    open.len() - 1
                }
            };
            grid.entry(c).or_default().push(k);
        }
        a = b;
    }
    for o in open.into_iter().flatten() {
        done.push((o.first_row, o.event()));
    }
    done.sort_by_key(|(row, e)| (e.loc.frame, *row));
    let events: Vec<Event> = done.into_iter().map(|(_, e)| e).collect();
    summary.events = events.len();
    summary.linked_events = events.iter().filter(|e| e.detections > 1).count();
    Ok((events, summary))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_distr::{Distribution, Normal};
    use smlm_core::LocStatus;

    fn loc(frame: usize, x: f64, y: f64, s: f64) -> Localization {
        Localization {
            frame,
            x_nm: x,
            y_nm: y,
            unc_x_nm: s,
            unc_y_nm: s,
            crlb_x_nm: s,
            crlb_y_nm: s,
            photons: 1000.0,
            unc_photons: 30.0,
            status: LocStatus::Ok,
            ..Localization::default()
        }
    }

    /// Molecules on for a few frames each, at positions far apart, with
    /// the precision each row says: every molecule becomes one event, with
    /// the weighted mean's precision (σ/√n).
    #[test]
    fn blinking_molecules_become_one_event_each_at_the_merged_precision() {
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(3);
        let noise = Normal::new(0.0, 1.0).unwrap();
        let (mut locs, mut truth) = (Vec::new(), Vec::new());
        for m in 0..2000usize {
            let (x, y) = ((m % 50) as f64 * 1000.0, (m / 50) as f64 * 1000.0);
            let start = rng.random_range(0..100usize);
            let on = rng.random_range(1..=6usize);
            let s = 10.0;
            for f in start..start + on {
                locs.push(loc(
                    f,
                    x + s * noise.sample(&mut rng),
                    y + s * noise.sample(&mut rng),
                    s,
                ));
            }
            truth.push((x, y, on));
        }
        let (ev, sum) = merge(&locs, &MergeSpec::default()).unwrap();
        assert_eq!(sum.rows, locs.len());
        // One event per molecule, unless the 3σ radius cut one short (1.1 %
        // of pairs in 2-D; more molecules than that split would be a bug).
        let split = ev.len() - truth.len();
        assert!(
            split as f64 <= 0.03 * truth.len() as f64,
            "{} events of {}",
            ev.len(),
            truth.len()
        );
        // The merged error over its reported uncertainty is N(0, 1) per axis.
        let (mut z2, mut n) = (0.0, 0);
        for e in &ev {
            let (tx, ty) = (
                (e.loc.x_nm / 1000.0).round() * 1000.0,
                (e.loc.y_nm / 1000.0).round() * 1000.0,
            );
            z2 += ((e.loc.x_nm - tx) / e.loc.unc_x_nm).powi(2) + ((e.loc.y_nm - ty) / e.loc.unc_y_nm).powi(2);
            n += 2;
            assert!(e.detections >= 1 && e.last_frame >= e.loc.frame);
            assert!(e.last_frame - e.loc.frame + 1 >= e.detections as usize);
            assert!((e.loc.photons - 1000.0 * e.detections as f64).abs() < 1e-6);
        }
        // Var of a χ²(n)/n estimate is 2/n: 5 standard errors.
        let r = z2 / n as f64;
        assert!((r - 1.0).abs() < 5.0 * (2.0 / n as f64).sqrt(), "{r}");
    }

    #[test]
    fn a_gap_longer_than_allowed_splits_an_event_and_a_far_row_is_not_linked() {
        let locs = vec![
            loc(0, 0.0, 0.0, 10.0),
            loc(1, 1.0, 0.0, 10.0),
            loc(3, 0.0, 1.0, 10.0),   // one dark frame: linked (gap 1)
            loc(6, 0.0, 0.0, 10.0),   // two dark frames: a new event
            loc(7, 200.0, 0.0, 10.0), // 200 nm: beyond 3·√(σ² + σ²)
        ];
        let (ev, sum) = merge(&locs, &MergeSpec::default()).unwrap();
        let n: Vec<u32> = ev.iter().map(|e| e.detections).collect();
        assert_eq!(n, vec![3, 1, 1]);
        assert_eq!((ev[0].loc.frame, ev[0].last_frame), (0, 3));
        assert_eq!(sum.linked_events, 1);
        let (ev0, _) = merge(
            &locs,
            &MergeSpec {
                gap_frames: 0,
                ..MergeSpec::default()
            },
        )
        .unwrap();
        assert_eq!(ev0.iter().map(|e| e.detections).collect::<Vec<_>>(), vec![2, 1, 1, 1]);
        let (ev2, _) = merge(
            &locs,
            &MergeSpec {
                radius_nm: Some(500.0),
                gap_frames: 3,
                ..MergeSpec::default()
            },
        )
        .unwrap();
        assert_eq!(ev2.iter().map(|e| e.detections).collect::<Vec<_>>(), vec![5]);
    }

    #[test]
    fn untrusted_rows_pass_through_and_one_event_takes_one_row_a_frame() {
        let mut bad = loc(1, 0.0, 0.0, 10.0);
        bad.status = LocStatus::MaxIterations;
        let locs = vec![
            loc(0, 0.0, 0.0, 10.0),
            bad,
            loc(1, 2.0, 0.0, 10.0),
            loc(1, -3.0, 0.0, 10.0),
        ];
        let (ev, sum) = merge(&locs, &MergeSpec::default()).unwrap();
        assert_eq!(sum.untrusted, 1);
        assert_eq!(ev.len(), 3);
        assert_eq!(
            ev.iter().filter(|e| e.loc.status == LocStatus::MaxIterations).count(),
            1
        );
        // The nearer of the two frame-1 rows joined the event.
        let joined = ev.iter().find(|e| e.detections == 2).unwrap();
        assert!((joined.loc.x_nm - 1.0).abs() < 1e-9);
    }

    #[test]
    fn rows_without_uncertainties_need_a_fixed_radius() {
        let mut l = loc(0, 0.0, 0.0, 10.0);
        l.unc_x_nm = f64::NAN;
        let e = merge(&[l], &MergeSpec::default()).unwrap_err().to_string();
        assert!(e.contains("--radius"), "{e}");
        let (ev, _) = merge(
            &[l, loc(1, 5.0, 0.0, 10.0)],
            &MergeSpec {
                radius_nm: Some(50.0),
                ..MergeSpec::default()
            },
        )
        .unwrap();
        assert_eq!(ev.len(), 1);
        assert!((ev[0].loc.x_nm - 2.5).abs() < 1e-9 && ev[0].loc.unc_x_nm.is_nan());
        assert!(merge(
            &[],
            &MergeSpec {
                radius_nm: Some(-1.0),
                ..MergeSpec::default()
            }
        )
        .is_err());
    }
}
