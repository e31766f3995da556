//! One worker's frame: corrected (eq. 3) with its noise (eq. 9) a few rows
//! at a time, its candidates detected and fitted — batched in SIMD lanes
//! where the model allows, joint fits where spots overlap — and its rows
//! made, duplicates marked. [`crate::run_loop`] runs one per thread.

use crate::config::BackgroundMode;
use crate::config::LocalizeConfig;
use crate::streamed::Background;
use crate::streamed::FrameCtx;
use crate::streamed::Raw;
use crate::streamed::Streamed;
use crate::streamed::AHEAD_ROWS;
use crate::summary::StageTimes;
use smlm_core::{CameraRoi, LocStatus, Localization};
use smlm_detect::{Candidate, DetectConfig, Detector};
use smlm_fit::{
    fit_within, Astig3d, Estimator, EstimatorKind, FitBatch, FitOutput, Gauss2d, Gauss2dFixedSigma, Gauss2dPlane,
    LaneModel, LmConfig, Mle, PsfModel, Roi, Spline3d, Wls,
};

use crate::multi::{MultiFitter, Neighbour};
use crate::psf3d::Psf3d;
use crate::roi_store::{localization, RoiMeta, RoiStore};

/// Per-thread state: buffers, detector and model, reused for every frame.
pub struct FrameWorker<'a> {
    cam: &'a CameraRoi,
    cfg: LocalizeConfig,
    detector: Detector,
    /// The run's 5-parameter model (2-D Gaussian or a 3-D PSF) and its
    /// batch of full-size ROIs.
    psf: Psf5,
    /// The model with a tilted-plane background (`BackgroundMode::Plane`).
    plane: Option<Gauss2dPlane>,
    /// The model for candidates within [`EDGE_PX`] of the frame edge: σ
    /// fixed at the movie's measured PSF width (see [`edge_sigma_px`]).
    edge: Option<Gauss2dFixedSigma>,
    /// Joint fits of overlapping candidates (`cfg.multi`).
    multi: Option<MultiFitter>,
    /// Rings of corrected rows (e⁻) and their noise (e⁻²): only the rows in
    /// use are held, so they stay in cache for any frame size.
    d: Vec<f32>,
    noise: Vec<f32>,
    ring_rows: usize,
    cands: Vec<Candidate>,
    /// Multi-emitter: the frame less every fit (e⁻) and its peaks.
    resid: Vec<f32>,
    peaks: Vec<Candidate>,
    /// The fit ROIs of this frame's candidates, copied out as they are found.
    rois: RoiStore,
    /// Frames whose tables are not complete yet (at most the one just
    /// detected and the one before), in frame order.
    pending: std::collections::VecDeque<Pending>,
    /// The fits in the batch, by job id: frame, candidate index, candidate
    /// and ROI (for the table row).
    jobs: Vec<Option<Job>>,
    /// Blemish pixels' own values while detection sees them filled.
    saved: Vec<(f32, f32)>,
    /// Time spent per stage by this worker.
    pub times: StageTimes,
}

impl<'a> FrameWorker<'a> {
    pub fn new(cam: &'a CameraRoi, cfg: LocalizeConfig) -> Self {
        let s = cfg.psf_sigma_px();
        FrameWorker {
            cam,
            detector: Detector::new(DetectConfig {
                psf_sigma_px: s,
                threshold_snr: cfg.threshold_snr,
                min_distance_px: cfg.min_distance_px,
                ..DetectConfig::default()
            }),
            psf: Psf5::new(&cfg),
            plane: (cfg.background == BackgroundMode::Plane).then(|| Gauss2dPlane::new(s)),
            multi: cfg.multi.map(|m| MultiFitter::new(m, s, cfg.threshold_snr, s)),
            cfg,
            edge: None,
            d: Vec::new(),
            noise: Vec::new(),
            ring_rows: 1,
            cands: Vec::new(),
            resid: Vec::new(),
            peaks: Vec::new(),
            rois: RoiStore::default(),
            saved: Vec::new(),
            pending: Default::default(),
            jobs: Vec::new(),
            times: StageTimes::default(),
        }
    }

    /// Fits candidates within [`EDGE_PX`] of the frame edge with σ fixed at
    /// `sigma_px` (the PSF's width measured on full ROIs, [`edge_sigma_px`]),
    /// or free (None, the default). 2-D only: a 3-D PSF fits its own model
    /// there too.
    pub fn set_edge_sigma(&mut self, sigma_px: Option<f64>) {
        let two_d = matches!(self.psf, Psf5::Gauss2d(_));
        self.edge = sigma_px.filter(|_| two_d).map(Gauss2dFixedSigma::new);
        if let (Some(m), Some(s)) = (self.multi.as_mut(), sigma_px) {
            m.set_sigma_px(s);
        }
    }

    /// Localizes one raw frame (ADU) into `out` (after the tables of any
    /// frames still in flight from [`feed`](Self::feed)).
    pub fn process(&mut self, frame: usize, raw_adu: &[f32], out: &mut Vec<Localization>) {
        self.process_one(frame, Raw::F32(raw_adu), out);
    }

    /// [`process`](Self::process) for a uint16 frame's own counts (ADU).
    pub fn process_u16(&mut self, frame: usize, raw_adu: &[u16], out: &mut Vec<Localization>) {
        self.process_one(frame, Raw::U16(raw_adu), out);
    }

    fn process_one(&mut self, frame: usize, raw: Raw, out: &mut Vec<Localization>) {
        let mut got = |_: usize, locs: Vec<Localization>| out.extend(locs);
        self.feed_raw(frame, raw, None, &mut got);
        self.finish(&mut got);
    }

    /// Localizes one raw frame (ADU) of a stream of frames; `done(frame,
    /// table)` gets each frame's table once it is complete: this frame's,
    /// or the frame before's (the batched fits of a frame finish while the
    /// next is detected). Call [`finish`](Self::finish) after the last frame.
    pub fn feed(&mut self, frame: usize, raw_adu: &[f32], done: &mut impl FnMut(usize, Vec<Localization>)) {
        self.feed_raw(frame, Raw::F32(raw_adu), None, done);
    }

    /// [`feed`](Self::feed) for a uint16 frame's own counts (ADU).
    pub fn feed_u16(&mut self, frame: usize, raw_adu: &[u16], done: &mut impl FnMut(usize, Vec<Localization>)) {
        self.feed_raw(frame, Raw::U16(raw_adu), None, done);
    }

    /// [`feed`](Self::feed) on top of a known per-pixel background `bg_e`
    /// (e⁻/px, e.g. [`crate::background`]'s temporal median) whose estimate
    /// has variance `bg_var_e2` (e⁻²): detection sees the frame minus it, and
    /// the fit models the emitter plus a constant on top of it.
    pub fn feed_on_background(
        &mut self,
        frame: usize,
        raw_adu: &[f32],
        bg_e: &[f32],
        bg_var_e2: &[f32],
        done: &mut impl FnMut(usize, Vec<Localization>),
    ) {
        let n = self.cam.width * self.cam.height;
        assert!(
            bg_e.len() == n && bg_var_e2.len() == n,
            "background of the frame's size"
        );
        self.feed_raw(frame, Raw::F32(raw_adu), Some((bg_e, bg_var_e2)), done);
    }

    /// Completes the fits still in flight and hands over their tables.
    pub fn finish(&mut self, done: &mut impl FnMut(usize, Vec<Localization>)) {
        let t = std::time::Instant::now();
        match self.cfg.estimator {
            EstimatorKind::Wls => self.fit_until::<Wls>(None),
            EstimatorKind::Mle => self.fit_until::<Mle>(None),
        }
        self.times.fit += t.elapsed().as_secs_f64();
        self.emit(done);
    }

    fn feed_raw(&mut self, frame: usize, raw: Raw, bg: Background, done: &mut impl FnMut(usize, Vec<Localization>)) {
        let t1 = std::time::Instant::now();
        let cam = self.cam;
        // The frame is corrected (eq. 3, 9) a few rows ahead of the DoG into
        // rings of rows, blemish pixels are filled for detection as soon as
        // their neighbours are corrected, and each candidate's fit ROI is
        // copied out (with the blemishes' own values) as soon as it is found.
        let (mut correct_s, bad) = self.detect_streamed(raw, bg, &cam.blemish, &cam.blemish_idx);
        let mut own: Option<(Vec<bool>, Vec<usize>)> = None;
        if let (Some(bad), Raw::F32(raw_adu)) = (bad, raw) {
            if bad > 0 {
                // NaN/Inf pixels of this frame are blemishes for detection too
                // (rare: detect again, with a mask built for this frame).
                let mask = cam
                    .blemish
                    .iter()
                    .zip(raw_adu)
                    .map(|(&b, r)| b || !r.is_finite())
                    .collect::<Vec<bool>>();
                let idx = mask
                    .iter()
                    .enumerate()
                    .filter(|(_, &b)| b)
                    .map(|(i, _)| i)
                    .collect::<Vec<usize>>();
                correct_s += self.detect_streamed(raw, bg, &mask, &idx).0;
                own = Some((mask, idx));
            }
        }
        let (blemish, blemish_idx) = match &own {
            Some((m, i)) => (&m[..], &i[..]),
            None => (&cam.blemish[..], &cam.blemish_idx[..]),
        };
        let ctx = FrameCtx {
            raw,
            bg,
            blemish,
            blemish_idx,
        };
        let t2 = std::time::Instant::now();
        match self.cfg.estimator {
            EstimatorKind::Wls => self.fit_all::<Wls>(frame, &ctx),
            EstimatorKind::Mle => self.fit_all::<Mle>(frame, &ctx),
        }
        let t3 = std::time::Instant::now();
        self.emit(done);
        // Correction ran inside detection, a few rows at a time.
        self.times.correct += correct_s;
        self.times.detect += (t2 - t1).as_secs_f64() - correct_s;
        self.times.fit += (t3 - t2).as_secs_f64();
    }

    /// Streamed detection of the frame `raw` with these blemishes; fills
    /// `cands` and `rois`. Returns the seconds spent correcting and the
    /// NaN/Inf pixels met (None where the raw type has none).
    fn detect_streamed(
        &mut self,
        raw: Raw,
        bg: Background,
        blemish: &[bool],
        blemish_idx: &[usize],
    ) -> (f64, Option<usize>) {
        let (w, h) = (self.cam.width, self.cam.height);
        // The ring also holds the rows corrected ahead of the filter's need.
        // Multi-emitter fits look at the whole frame again (its residual).
        self.ring_rows = if self.multi.is_some() {
            h.max(1)
        } else {
            (self.detector.source_ring_rows(self.cfg.roi_half_size) + AHEAD_ROWS).min(h.max(1))
        };
        self.d.resize(self.ring_rows * w, 0.0);
        self.noise.resize(self.ring_rows * w, 0.0);
        self.cands.clear();
        self.rois.clear();
        self.saved.clear();
        let mut src = Streamed {
            bg,
            cam: self.cam,
            raw,
            d: &mut self.d,
            noise: &mut self.noise,
            ring: smlm_detect::Ring::new(self.ring_rows),
            corrected: 0,
            blemish,
            blemish_idx,
            next_blemish: 0,
            saved: &mut self.saved,
            rois: &mut self.rois,
            roi_half: self.cfg.roi_half_size,
            non_finite: 0,
            seconds: 0.0,
        };
        self.detector
            .detect_rows(w, h, self.cam.min_var_e2 + 1.0, &mut src, &mut self.cands);
        let bad = matches!(raw, Raw::F32(_)).then_some(src.non_finite);
        (src.seconds, bad)
    }

    /// Fits every candidate of the frame into a table in candidate order:
    /// full-size ROIs eight at a time in SIMD lanes ([`FitBatch`], the same
    /// results as one by one), ROIs clipped by the frame edge one by one.
    /// Fits of this frame may stay in the batch; those of earlier frames are
    /// finished before this returns (a frame is at most one frame late).
    fn fit_all<E: Estimator>(&mut self, frame: usize, ctx: &FrameCtx) {
        let n = self.cands.len();
        debug_assert_eq!(self.rois.meta.len(), n);
        self.pending.push_back(Pending {
            frame,
            locs: vec![Localization::default(); n],
            left: n,
        });
        let p = self.cfg.pixel_size_nm;
        // Multi-emitter: groups of overlapping candidates fitted jointly
        // first (the added emitters' rows follow the candidates' rows).
        let mut grouped = Vec::new();
        let mut joint: Vec<(Vec<usize>, Vec<Localization>)> = Vec::new();
        if let Some(mf) = self.multi.as_mut() {
            grouped.resize(n, false);
            let max = self.cfg.multi.map_or(1, |m| m.max_emitters);
            let link = crate::multi::LINK_SIGMA * mf.sigma_px();
            let gmax = max.min(crate::multi::GROUP_CANDIDATES);
            for g in crate::multi::groups(&self.rois.meta, &self.cands, gmax, link) {
                let Some((rows, extra)) = mf.fit_group::<E>(
                    frame,
                    &g,
                    &self.cands,
                    &self.rois,
                    &[],
                    &[],
                    0.0,
                    false,
                    &self.cfg.lm,
                    p,
                ) else {
                    continue;
                };
                let f = self.pending.back_mut().expect("this frame is pending");
                for &(k, l) in &rows {
                    f.locs[k] = l;
                    f.left -= 1;
                    grouped[k] = true;
                }
                joint.push((g, extra));
            }
        }
        for k in 0..n {
            if grouped.get(k).copied().unwrap_or(false) {
                continue;
            }
            let (c, m) = (self.cands[k], self.rois.meta[k]);
            if let Some(plane) = self.plane.as_mut() {
                // Seven parameters: fitted one by one (no batched evaluation yet).
                let roi = self.rois.roi(k);
                let start = plane.start(&roi, c.x_px - m.c0 as f64, c.y_px - m.r0 as f64);
                let o = fit_within::<_, E, 7>(plane, &roi, start, &self.cfg.lm, m.bounds());
                let f = self.pending.back_mut().expect("this frame is pending");
                let bg = Gauss2dPlane::background_at(&o.theta, m.w, m.h, o.theta[0], o.theta[1]);
                f.locs[k] = localization(p, frame, &c, &m, &o, bg);
                f.left -= 1;
                continue;
            }
            if let Some(edge) = self
                .edge
                .as_mut()
                .filter(|_| near_edge(&c, self.cam.width, self.cam.height))
            {
                let roi = self.rois.roi(k);
                let start = edge.start(&roi, c.x_px - m.c0 as f64, c.y_px - m.r0 as f64);
                let o = with_sigma(
                    &fit_within::<_, E, 4>(edge, &roi, start, &self.cfg.lm, m.bounds()),
                    edge.sigma_px(),
                );
                let f = self.pending.back_mut().expect("this frame is pending");
                f.locs[k] = localization(p, frame, &c, &m, &o, o.theta[3] + m.bg_shift);
                f.left -= 1;
                continue;
            }
            let job = Job { frame, k, c, m };
            let mut fits = InFlight {
                jobs: &mut self.jobs,
                pending: &mut self.pending,
                lm: &self.cfg.lm,
                pixel_size_nm: p,
            };
            with_psf5!(&mut self.psf, b => b.fit::<E>(&mut fits, job, self.rois.roi(k)));
        }
        if self.multi.is_some() {
            // This frame's single fits finish now, while its ROIs are here.
            self.fit_until::<E>(None);
            self.refit_jointly::<E>(frame, joint, &grouped, ctx);
        } else {
            self.fit_until::<E>(Some(frame));
        }
    }

    /// Multi-emitter, once a frame's first fits are done: every group
    /// (its candidates and the rows of the emitters its residual added), every
    /// single fit whose ROI overlaps another's, and every other single fit
    /// that fits poorly (its cost more than [`crate::multi::SINGLE_COST_SD`]
    /// standard deviations above its degrees of freedom, or a failed fit:
    /// it may hide a second emitter within the detector's minimum
    /// distance) is fitted again, in turn, with the light of every other
    /// trusted fit of the frame (at its latest values) held fixed in its
    /// box, [`crate::multi::REFIT_PASSES`] times over the frame (as
    /// 3D-DAOSTORM iterates): a group cut from a dense cluster no longer
    /// pulls its emitters toward neighbours it does not model, and an
    /// emitter added in one group is a neighbour, not a new emitter, for
    /// the next. A poor single fit keeps its single fit unless an emitter
    /// from the residual paid for itself; isolated good fits are not touched.
    fn refit_jointly<E: Estimator>(
        &mut self,
        frame: usize,
        mut joint: Vec<(Vec<usize>, Vec<Localization>)>,
        grouped: &[bool],
        ctx: &FrameCtx,
    ) {
        let Some(mf) = self.multi.as_mut() else { return };
        let Some(f) = self.pending.back_mut().filter(|f| f.frame == frame) else {
            return;
        };
        let p = self.cfg.pixel_size_nm;
        // The candidates' rows (more come from the frame's residual).
        let n0 = f.locs.len();
        let mut n = n0;
        // The single fits refitted, and the rows of the poor ones, kept unless
        // their refit adds an emitter or their neighbours' light matters.
        let mut kept: Vec<(usize, Localization)> = Vec::new();
        // Groups and poor single fits are always refitted; good crowded single
        // fits only where their neighbours' light matters.
        let mut min_chi2 = vec![0.0; joint.len()];
        for (k, c) in crate::multi::crowded(&self.rois.meta).into_iter().enumerate() {
            if grouped[k] {
                continue;
            }
            let poor = crate::multi::worth_a_second_look(&f.locs[k]);
            if c {
                min_chi2.push(if poor { 0.0 } else { crate::multi::NEIGHBOUR_MIN_CHI2 });
                joint.push((vec![k], Vec::new()));
            } else if poor {
                kept.push((joint.len(), f.locs[k]));
                min_chi2.push(0.0);
                joint.push((vec![k], Vec::new()));
            }
        }
        let emitter = |l: &Localization| {
            (l.status.trusted() && l.photons.is_finite()).then_some((l.x_nm / p, l.y_nm / p, l.photons))
        };
        let mut member = vec![usize::MAX; n];
        for (gi, (g, _)) in joint.iter().enumerate() {
            for &k in g {
                member[k] = gi;
            }
        }
        let mut boxes: Vec<[f64; 4]> = joint
            .iter()
            .map(|(g, _)| crate::multi::unit_box(&self.rois.meta, g))
            .collect();
        // Which units hold a candidate found in the frame's residual.
        let mut born = vec![false; joint.len()];
        let reach = crate::multi::NEIGHBOUR_REACH_SIGMA * mf.sigma_px() + 1.0;
        let near = |boxes: &[[f64; 4]], a: usize, b: usize| {
            let (u, v) = (boxes[a], boxes[b]);
            u[0] < v[2] + reach && v[0] < u[2] + reach && u[1] < v[3] + reach && v[1] < u[3] + reach
        };
        let emitters_of = |locs: &[Localization], (g, extra): &(Vec<usize>, Vec<Localization>)| -> Vec<Neighbour> {
            g.iter()
                .map(|&k| &locs[k])
                .chain(extra)
                .map(|l| (l.x_nm / p, l.y_nm / p, l.photons))
                .collect()
        };
        let same = |a: &[Neighbour], b: &[Neighbour]| {
            let tol = crate::multi::UNCHANGED_PX;
            a.len() == b.len()
                && a.iter().zip(b).all(|(u, v)| {
                    (u.0 - v.0).abs() <= tol && (u.1 - v.1).abs() <= tol && (u.2 - v.2).abs() <= tol * u.2.abs()
                        || (u.2.is_nan() && v.2.is_nan())
                })
        };
        // Whether a unit's emitters changed in the last pass (the first fits: all new).
        let mut changed = vec![true; joint.len()];
        // Whether its last fit had neighbours' light that matters in its box.
        let mut lit = vec![false; joint.len()];
        let mut nb = Vec::new();
        let mut pass = 0;
        loop {
            let mut now = vec![false; joint.len()];
            for gi in 0..joint.len() {
                if joint[gi].0.is_empty() {
                    continue;
                }
                let due = pass == 0
                    || (0..joint.len()).any(|gj| gj != gi && (changed[gj] || now[gj]) && near(&boxes, gi, gj));
                if !due {
                    continue;
                }
                nb.clear();
                nb.extend((0..n).filter(|&k| member[k] != gi).filter_map(|k| emitter(&f.locs[k])));
                for (gj, (_, extra)) in joint.iter().enumerate() {
                    if gj != gi {
                        nb.extend(extra.iter().filter_map(emitter));
                    }
                }
                let (g, starts) = (&joint[gi].0, &joint[gi].1);
                let Some((rows, extra)) = mf.fit_group::<E>(
                    frame,
                    g,
                    &self.cands,
                    &self.rois,
                    &nb,
                    starts,
                    min_chi2[gi],
                    born[gi],
                    &self.cfg.lm,
                    p,
                ) else {
                    continue;
                };
                lit[gi] = mf.neighbour_chi2() >= crate::multi::NEIGHBOUR_MIN_CHI2;
                let before = emitters_of(&f.locs, &joint[gi]);
                for (k, l) in rows {
                    f.locs[k] = l;
                }
                joint[gi].1 = extra;
                now[gi] = !same(&before, &emitters_of(&f.locs, &joint[gi]));
            }
            // An added emitter belongs to the unit with the nearest
            // candidate: fitted there, next pass, jointly with it rather
            // than as its fixed neighbour.
            for u in 0..joint.len() {
                let mut k = 0;
                while k < joint[u].1.len() {
                    let l = joint[u].1[k];
                    let (x, y) = (l.x_nm / p, l.y_nm / p);
                    let d = |v: usize| {
                        joint[v]
                            .0
                            .iter()
                            .map(|&c| (self.cands[c].x_px - x).hypot(self.cands[c].y_px - y))
                            .fold(f64::INFINITY, f64::min)
                    };
                    let best = (0..joint.len()).min_by(|&a, &b| d(a).total_cmp(&d(b))).unwrap_or(u);
                    if best != u && d(best) < d(u) {
                        joint[u].1.remove(k);
                        joint[best].1.push(l);
                        (now[u], now[best]) = (true, true);
                    } else {
                        k += 1;
                    }
                }
            }
            // Two fits of one emitter (candidates closer than the detector
            // could tell apart, in different units) each hold the other's
            // light fixed and share it: the weaker goes now (as at the end
            // of the frame, `mark_duplicates`), not as a neighbour any more,
            // and the units of both are fitted again.
            let mut found = false;
            if pass + 1 < crate::multi::MAX_REFIT_PASSES {
                // The candidates' rows, then every unit's added emitters.
                let mut all: Vec<Localization> = f.locs[..n].to_vec();
                let mut origin: Vec<(usize, usize)> = Vec::new();
                for (u, (_, extra)) in joint.iter().enumerate() {
                    for (q, l) in extra.iter().enumerate() {
                        all.push(*l);
                        origin.push((u, q));
                    }
                }
                let pairs = mark_duplicates(&mut all, p);
                let unit_of = |member: &[usize], i: usize| if i < n { member[i] } else { origin[i - n].0 };
                let mut gone: Vec<(usize, usize)> = Vec::new();
                for (loser, winner) in pairs {
                    let (u, uw) = (unit_of(&member, loser), unit_of(&member, winner));
                    if (loser >= n || winner >= n) && u == uw {
                        // Emitters of one joint fit: its own test kept both.
                        continue;
                    }
                    found = true;
                    if loser >= n {
                        // An added emitter: it leaves its unit.
                        gone.push(origin[loser - n]);
                        now[u] = true;
                    } else if u != usize::MAX {
                        if joint[u].0.len() == 1 && !joint[u].1.is_empty() {
                            // Its unit's added emitters go with the winner.
                            if uw == usize::MAX || uw == u {
                                continue;
                            }
                            let e = std::mem::take(&mut joint[u].1);
                            joint[uw].1.extend(e);
                        }
                        f.locs[loser].status = LocStatus::Duplicate;
                        joint[u].0.retain(|&c| c != loser);
                        member[loser] = usize::MAX;
                        now[u] = true;
                    } else {
                        f.locs[loser].status = LocStatus::Duplicate;
                    }
                    if uw != usize::MAX {
                        now[uw] = true;
                    }
                }
                gone.sort_unstable_by(|a, b| b.cmp(a));
                gone.dedup();
                for (u, q) in gone {
                    if q < joint[u].1.len() {
                        joint[u].1.remove(q);
                    }
                }
            }
            if pass == 0 {
                // Emitters no fit holds: a dim spot beside bright ones (whose
                // DoG response the outer Gaussian took down) or one a unit
                // lost. The frame less every fit is searched as the frame was
                // (the same DoG, noise and threshold); a peak 1 px or more
                // from every fit becomes a candidate of its own unit, which
                // must pay for itself as an added emitter does.
                let mut ems: Vec<Neighbour> = (0..n).filter_map(|k| emitter(&f.locs[k])).collect();
                for (_, extra) in &joint {
                    ems.extend(extra.iter().filter_map(emitter));
                }
                let (w, h) = (self.cam.width, self.cam.height);
                mf.residual_of(w, h, &self.d, &ems, &mut self.resid);
                self.peaks.clear();
                let (fill, min) = (self.cam.median_var_e2, self.cam.min_var_e2 + 1.0);
                let input = smlm_detect::DetectInput::without_blemishes(w, h, &self.resid, &self.noise, fill, min);
                self.detector.detect(&input, &mut self.peaks);
                let mut src = Streamed {
                    cam: self.cam,
                    bg: ctx.bg,
                    raw: ctx.raw,
                    d: &mut self.d,
                    noise: &mut self.noise,
                    ring: smlm_detect::Ring::new(self.ring_rows),
                    corrected: h,
                    blemish: ctx.blemish,
                    blemish_idx: ctx.blemish_idx,
                    next_blemish: self.saved.len(),
                    saved: &mut self.saved,
                    rois: &mut self.rois,
                    roi_half: self.cfg.roi_half_size,
                    non_finite: 0,
                    seconds: 0.0,
                };
                for c in &self.peaks {
                    if !ems.iter().all(|e| (c.x_px - e.0).hypot(c.y_px - e.1) >= 1.0) {
                        continue;
                    }
                    let k = self.cands.len();
                    self.cands.push(*c);
                    smlm_detect::RowSource::found(&mut src, c);
                    let row = Localization {
                        frame,
                        photons: f64::NAN,
                        status: LocStatus::Duplicate,
                        ..Localization::default()
                    };
                    f.locs.insert(n, row);
                    n += 1;
                    member.push(joint.len());
                    boxes.push(crate::multi::unit_box(&src.rois.meta, &[k]));
                    joint.push((vec![k], Vec::new()));
                    min_chi2.push(0.0);
                    lit.push(false);
                    now.push(true);
                    born.push(true);
                }
            }
            changed = now;
            pass += 1;
            // Past REFIT_PASSES only while duplicates were just resolved:
            // their winners take the light the losers held.
            if pass >= crate::multi::MAX_REFIT_PASSES || (pass >= crate::multi::REFIT_PASSES && !found) {
                break;
            }
        }
        for (gi, l) in kept {
            // (Refitted with its neighbours' light held fixed, a poor fit
            // whose box holds some is better than the fit that ignored it.)
            if joint[gi].1.is_empty() && joint[gi].0.len() == 1 && !lit[gi] {
                f.locs[joint[gi].0[0]] = l;
            }
        }
        // Candidates from the residual whose emitter did not pay go.
        let mut i = 0;
        f.locs.retain(|l| {
            i += 1;
            i <= n0 || l.status.trusted()
        });
        for (_, extra) in joint {
            f.locs.extend(extra);
        }
        // Fits within 1 px of each other go now (as they would when the
        // frame is handed over), so that no bound below counts them twice.
        mark_duplicates(&mut f.locs, p);
        let cam = self.cam;
        let sat = cam.saturation_adu;
        let rn_at = |i: usize| {
            let raw: f32 = match ctx.raw {
                Raw::F32(r) => r[i],
                Raw::U16(r) => r[i].into(),
            };
            if ctx.blemish[i] || !raw.is_finite() || (sat.is_finite() && raw >= sat) {
                smlm_core::BLEMISH_VARIANCE_E2
            } else {
                cam.var_e2[i] + ctx.bg.map_or(0.0, |(bg, _)| bg[i])
            }
        };
        let (w, h, s) = (cam.width, cam.height, mf.sigma_px());
        crate::multi::joint_bounds(&mut f.locs, w, h, rn_at, ctx.bg.is_some(), s, self.cfg.roi_half_size, p);
    }

    /// Steps the batch until no frame but `keep` (None: no frame) has fits
    /// in flight.
    fn fit_until<E: Estimator>(&mut self, keep: Option<usize>) {
        while self.pending.iter().any(|f| f.left > 0 && Some(f.frame) != keep) {
            if with_psf5!(&self.psf, b => b.is_idle()) {
                debug_assert!(false, "a frame waits for fits that are not in the batch");
                break;
            }
            let mut fits = InFlight {
                jobs: &mut self.jobs,
                pending: &mut self.pending,
                lm: &self.cfg.lm,
                pixel_size_nm: self.cfg.pixel_size_nm,
            };
            with_psf5!(&mut self.psf, b => b.step::<E>(&mut fits));
        }
    }

    /// Hands over the complete tables at the front of the pending frames.
    fn emit(&mut self, done: &mut impl FnMut(usize, Vec<Localization>)) {
        while self.pending.front().is_some_and(|f| f.left == 0) {
            if let Some(mut f) = self.pending.pop_front() {
                mark_duplicates(&mut f.locs, self.cfg.pixel_size_nm);
                done(f.frame, f.locs);
            }
        }
    }
}

/// Marks [`LocStatus::Duplicate`] every trusted fit of a frame that lies
/// within 1 px of a trusted fit with a higher detection SNR: two candidates
/// whose fits converged to one emitter (one-emitter fits cannot resolve
/// two emitters that close anyway). A sweep over the fits sorted by x.
/// Returns the pairs (marked, the fit it lost to).
fn mark_duplicates(locs: &mut [Localization], pixel_size_nm: f64) -> Vec<(usize, usize)> {
    let r = pixel_size_nm;
    let mut marked = Vec::new();
    let mut idx: Vec<usize> = (0..locs.len()).filter(|&i| locs[i].status.trusted()).collect();
    if idx.len() < 2 {
        return marked;
    }
    idx.sort_by(|&a, &b| locs[a].x_nm.total_cmp(&locs[b].x_nm));
    for (k, &i) in idx.iter().enumerate() {
        for &j in &idx[k + 1..] {
            if locs[j].x_nm - locs[i].x_nm >= r {
                break;
            }
            let (a, b) = (&locs[i], &locs[j]);
            if !(a.status.trusted() && b.status.trusted()) {
                continue;
            }
            if (a.x_nm - b.x_nm).hypot(a.y_nm - b.y_nm) < r {
                // The weaker detection (ties: the later candidate) goes.
                let (loser, winner) = if (b.snr, j) > (a.snr, i) { (i, j) } else { (j, i) };
                locs[loser].status = LocStatus::Duplicate;
                marked.push((loser, winner));
            }
        }
    }
    marked
}

/// A frame whose table waits for fits still in the batch.
#[derive(Debug)]
struct Pending {
    frame: usize,
    locs: Vec<Localization>,
    /// Fits not finished yet.
    left: usize,
}

/// A 5-parameter PSF model the localizer fits, θ = [x (px), y (px), N (e⁻),
/// b (e⁻/px), ·] (σ for the 2-D Gaussian, z (nm) for a 3-D PSF): batched
/// through [`LaneModel`], and how a fit becomes a table row.
trait LocModel: LaneModel<5> {
    /// Fit `o` of candidate `c` in ROI `m` (pixel size `p` nm) as a table row.
    fn row(&self, p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>) -> Localization;
}

impl LocModel for Gauss2d {
    fn row(&self, p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>) -> Localization {
        localization(p, frame, c, m, o, o.theta[3] + m.bg_shift)
    }
}

impl LocModel for Astig3d {
    /// The σ column holds √(σₓσ_y) at the fitted z.
    fn row(&self, p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>) -> Localization {
        let (sx, sy) = self.sigmas(o.theta[4]);
        row_3d(p, frame, c, m, o, (sx * sy).sqrt())
    }
}

impl LocModel for Spline3d {
    /// The σ column holds √(σₓσ_y) of the spline's core at the fitted z.
    fn row(&self, p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>) -> Localization {
        let (sx, sy) = self.psf().widths_px(o.theta[4]);
        row_3d(p, frame, c, m, o, (sx * sy).sqrt())
    }
}

/// A 3-D fit (x, y, N, b, z) as a table row, with `sigma_px` (the PSF's
/// width at the fitted z, not a fitted parameter) in the σ column.
fn row_3d(p: f64, frame: usize, c: &Candidate, m: &RoiMeta, o: &FitOutput<5>, sigma_px: f64) -> Localization {
    let mut l = localization(p, frame, c, m, &with_z(o, sigma_px), o.theta[3]);
    l.z_nm = o.theta[4];
    if l.status < LocStatus::MaxIterations {
        (l.unc_z_nm, l.crlb_z_nm) = (o.var[4].sqrt(), o.crlb_var[4].sqrt());
    }
    l
}

/// The run's 5-parameter model, one arm per model; each is fitted by the
/// same [`Batched`] code. A new model implements [`LocModel`] (and
/// [`LaneModel`] in smlm-fit), gets an arm here, in [`with_psf5`] and in
/// [`Psf5::new`].
enum Psf5 {
    Gauss2d(Batched<Gauss2d>),
    Astig3d(Batched<Astig3d>),
    Spline3d(Batched<Spline3d>),
}

/// `$body` with `$b` bound to the [`Batched`] model of whichever arm `$psf`
/// is: the one place that lists the arms (monomorphized code per model).
macro_rules! with_psf5 {
    ($psf:expr, $b:ident => $body:expr) => {
        match $psf {
            Psf5::Gauss2d($b) => $body,
            Psf5::Astig3d($b) => $body,
            Psf5::Spline3d($b) => $body,
        }
    };
}
// (Imported by path, so that the worker's methods above may use it.)
use with_psf5;

impl Psf5 {
    /// The model `cfg` asks for: its 3-D PSF, else the 2-D Gaussian.
    fn new(cfg: &LocalizeConfig) -> Self {
        let side = 2 * cfg.roi_half_size + 1;
        match &cfg.psf3d {
            Some(Psf3d::Astig(cal)) => Psf5::Astig3d(Batched::new(Astig3d::from_calibration(cal), side)),
            Some(Psf3d::Spline(psf)) => Psf5::Spline3d(Batched::new(Spline3d::new(psf.clone()), side)),
            None => Psf5::Gauss2d(Batched::new(Gauss2d::new(cfg.psf_sigma_px()), side)),
        }
    }
}

/// A model and its batch of full-size (side × side) ROIs, None where the CPU
/// lacks FMA. The batch's lanes carry over from one frame to the next: the
/// last fits of a frame finish beside the first of the next instead of in
/// half-empty lanes.
struct Batched<M: LocModel> {
    model: M,
    batch: Option<FitBatch<M, 5>>,
}

/// The worker's fits in flight and where their rows go.
struct InFlight<'a> {
    /// The fits in the batch, by job id.
    jobs: &'a mut Vec<Option<Job>>,
    /// Frames whose tables are not complete yet.
    pending: &'a mut std::collections::VecDeque<Pending>,
    lm: &'a LmConfig,
    pixel_size_nm: f64,
}

impl<M: LocModel> Batched<M> {
    fn new(model: M, side: usize) -> Self {
        Batched {
            model,
            // (A model whose single fit is as fast fits one by one.)
            batch: (M::BATCH_PAYS && FitBatch::available()).then(|| FitBatch::new(side, side)),
        }
    }

    /// Fits `job`'s candidate in `roi`: a full-size ROI in the batch (the
    /// same result as one by one), any other one by one into its frame's
    /// table (the newest pending frame's).
    fn fit<E: Estimator>(&mut self, fits: &mut InFlight, job: Job, roi: Roi) {
        let (c, m) = (job.c, job.m);
        let start = self.model.start(&roi, c.x_px - m.c0 as f64, c.y_px - m.r0 as f64);
        let bounds = m.bounds();
        match self.batch.as_mut().filter(|b| b.size() == (m.w, m.h)) {
            Some(b) => {
                while !b.has_room() {
                    Self::step_batch::<E>(b, &self.model, fits);
                }
                let id = match fits.jobs.iter().position(|j| j.is_none()) {
                    Some(i) => i,
                    None => {
                        fits.jobs.push(None);
                        fits.jobs.len() - 1
                    }
                };
                fits.jobs[id] = Some(job);
                b.push::<E>(id, &self.model, &roi, start, bounds);
            }
            None => {
                let o = fit_within::<_, E, 5>(&mut self.model, &roi, start, fits.lm, bounds);
                let f = fits.pending.back_mut().expect("this frame is pending");
                f.locs[job.k] = self.model.row(fits.pixel_size_nm, job.frame, &c, &m, &o);
                f.left -= 1;
            }
        }
    }

    /// True if no fit is in the batch.
    fn is_idle(&self) -> bool {
        self.batch.as_ref().is_none_or(|b| b.is_empty())
    }

    /// One batched evaluation and LM step; finished fits go to their frames' tables.
    fn step<E: Estimator>(&mut self, fits: &mut InFlight) {
        if let Some(b) = self.batch.as_mut() {
            Self::step_batch::<E>(b, &self.model, fits);
        }
    }

    fn step_batch<E: Estimator>(b: &mut FitBatch<M, 5>, model: &M, fits: &mut InFlight) {
        let (jobs, pending, p) = (&mut *fits.jobs, &mut *fits.pending, fits.pixel_size_nm);
        b.step::<E>(model, fits.lm, |id, o| {
            let Some(j) = jobs[id].take() else { return };
            if let Some(f) = pending.iter_mut().find(|f| f.frame == j.frame) {
                f.locs[j.k] = model.row(p, j.frame, &j.c, &j.m, &o);
                f.left -= 1;
            }
        });
    }
}

/// A fit in the batch: its frame, candidate index, candidate and ROI.
#[derive(Debug, Clone, Copy)]
struct Job {
    frame: usize,
    k: usize,
    c: Candidate,
    m: RoiMeta,
}

/// Candidates this close to the frame edge (px) are fitted with σ fixed
/// where the movie's PSF width is known: their ROIs lose a side of the spot.
pub const EDGE_PX: usize = 2;

fn near_edge(c: &Candidate, w: usize, h: usize) -> bool {
    c.col < EDGE_PX || c.col + EDGE_PX >= w || c.row < EDGE_PX || c.row + EDGE_PX >= h
}

/// A fixed-σ fit as a fit of the 5-parameter Gaussian with σ = `sigma_px`
/// (its variance and bound 0: it was not fitted).
fn with_sigma(o: &FitOutput<4>, sigma_px: f64) -> FitOutput<5> {
    let ext = |v: &[f64; 4], last: f64| [v[0], v[1], v[2], v[3], last];
    FitOutput {
        theta: ext(&o.theta, sigma_px),
        var: ext(&o.var, 0.0),
        crlb_var: ext(&o.crlb_var, 0.0),
        cost: o.cost,
        dof: o.dof,
        iterations: o.iterations,
        status: o.status,
    }
}

/// An astigmatic fit (x, y, N, b, z) as a row of the 2-D layout, with σ =
/// `sigma_px` (its value at the fitted z; not a fitted parameter) in z's
/// slot; the caller fills in z.
fn with_z(o: &FitOutput<5>, sigma_px: f64) -> FitOutput<5> {
    let mut r = *o;
    r.theta[4] = sigma_px;
    (r.var[4], r.crlb_var[4]) = (0.0, 0.0);
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spot_fitted_twice_is_marked_once() {
        let at = |x: f64, y: f64, snr: f64| Localization {
            x_nm: x,
            y_nm: y,
            snr,
            ..Localization::default()
        };
        // 100 nm pixels: 50 nm apart is one spot; 150 nm apart are two.
        let mut locs = vec![
            at(1000.0, 1000.0, 20.0),
            at(1040.0, 1030.0, 25.0),
            at(1150.0, 1000.0, 10.0),
            at(5000.0, 0.0, 5.0),
        ];
        locs[3].status = LocStatus::MaxIterations;
        let mut far = at(5010.0, 0.0, 6.0);
        far.status = LocStatus::Ok;
        locs.push(far);
        mark_duplicates(&mut locs, 100.0);
        let st: Vec<LocStatus> = locs.iter().map(|l| l.status).collect();
        assert_eq!(
            st,
            [
                LocStatus::Duplicate,
                LocStatus::Ok,
                LocStatus::Ok,
                LocStatus::MaxIterations,
                LocStatus::Ok
            ]
        );
    }
}
