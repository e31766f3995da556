//! The columns of a localization table, in the order and with the names
//! of the CSV table ([`crate::table::LOC_HEADER`], 3-D and `group_size` /
//! merged variants): each with its unit and how its value comes from a
//! row. The Parquet writer and the Python package's `Table` build their
//! columns from this one list.

use smlm_core::Localization;

/// The columns of an output table beyond the 2-D ones.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TableColumns {
    /// z and its errors.
    pub three_d: bool,
    /// A `group_size` column (multi-emitter fits). HDF5 tables always have it.
    pub group_size: bool,
    /// Merged events (`detections`, `first/last_frame`): rows go in by
    /// [`crate::TableWriter::push_merged`].
    pub merged: bool,
}

/// One output row: the localization and its table-only values.
pub struct Row<'a> {
    pub loc: &'a Localization,
    /// 1-based row number.
    pub id: u64,
    /// Frames merged into the row (1 for a single fit).
    pub detections: u32,
    /// 0-based last frame of a merged row.
    pub last_frame: usize,
}

/// How a column's value comes from a row.
#[derive(Clone, Copy)]
pub enum Get {
    F(fn(&Row<'_>) -> f64),
    I(fn(&Row<'_>) -> i64),
    U(fn(&Row<'_>) -> u32),
}

/// The columns of a table: name, unit ("" for none), value.
pub fn columns(cols: TableColumns) -> Vec<(&'static str, &'static str, Get)> {
    use Get::{F, I, U};
    let z = cols.three_d;
    let mut c: Vec<(&'static str, &'static str, Get, bool)> = vec![
        ("id", "", I(|r| r.id as i64), true),
        ("frame", "", I(|r| r.loc.frame as i64 + 1), true),
        ("x [nm]", "nm", F(|r| r.loc.x_nm), true),
        ("y [nm]", "nm", F(|r| r.loc.y_nm), true),
        ("z [nm]", "nm", F(|r| r.loc.z_nm), z),
        ("sigma [nm]", "nm", F(|r| r.loc.sigma_nm), true),
        ("intensity [photon]", "photon", F(|r| r.loc.photons), true),
        ("offset [photon]", "photon", F(|r| r.loc.background), true),
        ("bkgstd [photon]", "photon", F(|r| r.loc.bkgstd), true),
        ("uncertainty_xy [nm]", "nm", F(|r| r.loc.uncertainty_nm()), true),
        ("uncertainty_x [nm]", "nm", F(|r| r.loc.unc_x_nm), true),
        ("uncertainty_y [nm]", "nm", F(|r| r.loc.unc_y_nm), true),
        ("uncertainty_z [nm]", "nm", F(|r| r.loc.unc_z_nm), z),
        ("crlb_x [nm]", "nm", F(|r| r.loc.crlb_x_nm), true),
        ("crlb_y [nm]", "nm", F(|r| r.loc.crlb_y_nm), true),
        ("crlb_z [nm]", "nm", F(|r| r.loc.crlb_z_nm), z),
        ("intensity_err [photon]", "photon", F(|r| r.loc.unc_photons), true),
        ("snr", "", F(|r| r.loc.snr), true),
        ("chi2", "", F(|r| r.loc.chi2), true),
        ("dof", "", I(|r| r.loc.dof as i64), true),
        ("iterations", "", U(|r| r.loc.iterations), true),
        ("status", "", U(|r| u32::from(r.loc.status.code())), true),
        ("saturated_px", "", U(|r| r.loc.saturated_px), true),
        (
            "group_size",
            "",
            U(|r| r.loc.group_size),
            cols.group_size && !cols.merged,
        ),
        ("detections", "", U(|r| r.detections), cols.merged),
        ("first_frame", "", I(|r| r.loc.frame as i64 + 1), cols.merged),
        ("last_frame", "", I(|r| r.last_frame as i64 + 1), cols.merged),
    ];
    c.retain(|e| e.3);
    c.into_iter().map(|(n, u, g, _)| (n, u, g)).collect()
}
